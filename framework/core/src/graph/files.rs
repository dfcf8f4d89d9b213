//! The files a graph's nodes read and write, from the parameters their kinds mark as files
//! (`x-segflow-file` in the parameter schema): no two nodes write one file, and no node writes
//! a file that a node of the graph reads, or into a folder it reads. Paths are compared after
//! making them absolute against the working folder, lexically (nothing need exist yet).

use std::collections::HashMap;
use std::path::{Component, Path, PathBuf};

use super::check::CheckedNode;
use super::spec::SpanMap;
use crate::diagnostic::Diagnostic;
use crate::params::FileUse;
use crate::registry::Registry;

/// One file parameter of one node.
struct FileParam<'a> {
    node: &'a CheckedNode,
    param: &'a str,
    /// As written in the graph.
    written: &'a str,
    /// Absolute, without `.` and `..`.
    path: PathBuf,
}

impl FileParam<'_> {
    fn describe(&self) -> String {
        format!("node `{}` ({})", self.node.id, self.node.kind)
    }
}

/// Refuses a file written twice, and a file written where the graph reads.
pub(crate) fn check_files(
    nodes: &[CheckedNode],
    registry: &Registry,
    spans: &SpanMap,
    diags: &mut Vec<Diagnostic>,
) {
    let mut reads: HashMap<PathBuf, FileParam> = HashMap::new();
    let mut writes: Vec<FileParam> = Vec::new();
    for node in nodes {
        let Some(info) = registry.get(&node.kind) else {
            continue;
        };
        for doc in &info.params.params {
            let (Some(usage), Some(toml::Value::String(written))) =
                (doc.file, node.params.get(&doc.name))
            else {
                continue;
            };
            let file = FileParam {
                node,
                param: &doc.name,
                written,
                path: absolute(written),
            };
            match usage {
                FileUse::Reads => {
                    reads.entry(file.path.clone()).or_insert(file);
                }
                FileUse::Writes => writes.push(file),
            }
        }
    }
    let mut writers: HashMap<&Path, &FileParam> = HashMap::new();
    for file in &writes {
        let span = spans.value(&format!("nodes.{}.{}", file.node.id, file.param));
        let head = format!(
            "node `{}`: `{}` = \"{}\"",
            file.node.id, file.param, file.written
        );
        if let Some(first) = writers.get(file.path.as_path()) {
            diags.push(
                Diagnostic::new(
                    format!("{head} is written by {} too", first.describe()),
                    span,
                )
                .expected("a file that no other node of the graph writes")
                .help("give each sink its own file"),
            );
            continue;
        }
        writers.insert(&file.path, file);
        let Some((reader, inside)) = file
            .path
            .ancestors()
            .find_map(|a| reads.get(a).map(|r| (r, a != file.path)))
        else {
            continue;
        };
        let what = if inside {
            format!("is in the folder `{}` that", reader.written)
        } else {
            "is the file that".to_owned()
        };
        diags.push(
            Diagnostic::new(format!("{head} {what} {} reads", reader.describe()), span)
                .expected("an output file outside the graph's inputs")
                .help("write the output elsewhere, e.g. under out/"),
        );
    }
}

/// `path` made absolute against the working folder, `.` and `..` resolved lexically.
fn absolute(path: &str) -> PathBuf {
    let path = Path::new(path);
    let joined = if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir().unwrap_or_default().join(path)
    };
    let mut clean = PathBuf::new();
    for part in joined.components() {
        match part {
            Component::CurDir => {}
            Component::ParentDir => {
                clean.pop();
            }
            other => clean.push(other),
        }
    }
    clean
}
