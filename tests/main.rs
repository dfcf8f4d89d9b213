//! The end-to-end tests of the `segflow` command and the runtime, one test binary (so a build
//! links it once). Each module is one area; `cargo test --workspace --test segflow MODULE` runs one.

mod changepoint;
mod cli;
mod datasets;
mod drivers;
mod emulators;
mod eval;
mod graph_errors;
mod machines;
mod recording;
mod report;
mod ros2;
mod runtime;
mod schema;
mod signal;
mod structure;
mod support;
mod topics;
mod view;

/// The `segflow` binary of this build, run in the workspace root (where the shipped graphs
/// and data are), without the caller's `RUST_LOG`. (Not in `support`, which the examples'
/// test binary shares without this binary.)
fn segflow() -> std::process::Command {
    let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_segflow"));
    c.current_dir(support::workspace()).env_remove("RUST_LOG");
    c
}
