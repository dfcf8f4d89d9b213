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
