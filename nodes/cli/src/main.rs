//! The `segflow` command over the built-in node kinds.

use std::process::ExitCode;

fn main() -> ExitCode {
    segflow_cli::main(segflow_nodes::registry())
}
