//! The `segflow` command: the framework's commands over the built-in node kinds.

use std::process::ExitCode;

fn main() -> ExitCode {
    segflow::cli::main(segflow_nodes::registry())
}
