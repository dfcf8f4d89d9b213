//! Graph files through their stages: text → [`spec::GraphSpec`] → [`check::Graph`] →
//! [`plan::Deployment`]. Each stage is a plain type a test can build and compare.

pub mod check;
pub mod export;
mod files;
pub mod links;
pub mod plan;
pub mod schema;
pub mod spec;
pub mod tls;

use std::path::Path;

use crate::diagnostic::{Diagnostic, LoadError, Sources};
use crate::registry::Registry;

pub use check::{CheckedNode, Graph, Links, Wire};
pub use plan::{DEFAULT_MACHINE, Deployment, PlannedNode};
pub use spec::{Change, GraphSpec, Includes, KindSwap, NodeSpec, Override, QueuePolicy};

/// Parses and checks graph text (`name` is used in messages).
pub fn load_str(
    name: &str,
    text: &str,
    overrides: &[Override],
    registry: &Registry,
) -> Result<Graph, LoadError> {
    load_str_with(name, text, overrides, registry, Links::Verify)
}

/// [`load_str`], choosing whether links between machines are verified.
pub fn load_str_with(
    name: &str,
    text: &str,
    overrides: &[Override],
    registry: &Registry,
    links: Links,
) -> Result<Graph, LoadError> {
    let parsed = spec::parse(name, text, overrides)?;
    check::check_with(parsed, registry, links)
}

/// Reads, parses and checks a graph file (its includes within its folder).
pub fn load_file(
    path: &Path,
    overrides: &[Override],
    registry: &Registry,
    links: Links,
) -> Result<Graph, LoadError> {
    load_file_with(path, overrides, registry, links, Includes::default())
}

/// [`load_file`], choosing which files the graph may include.
pub fn load_file_with(
    path: &Path,
    overrides: &[Override],
    registry: &Registry,
    links: Links,
    includes: Includes,
) -> Result<Graph, LoadError> {
    let name = path.display().to_string();
    let text = crate::files::read_text(path).map_err(|e| LoadError {
        sources: Sources::default(),
        diagnostics: vec![
            Diagnostic::new(format!("cannot read graph file {name}: {e}"), None)
                .expected("a readable TOML file"),
        ],
    })?;
    let parsed = spec::parse_with(&name, &text, overrides, includes)?;
    check::check_with(parsed, registry, links)
}
