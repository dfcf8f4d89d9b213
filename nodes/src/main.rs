//! The `segflow` command: the framework's commands over the built-in node kinds.

use std::process::ExitCode;

fn main() -> ExitCode {
    segflow::cli::main_with(
        segflow_nodes::registry(),
        vec![
            segflow_nodes::commands::stats(),
            segflow_nodes::commands::simulate(),
            segflow_nodes::commands::eval(),
            segflow_nodes::commands::tune(),
        ],
    )
}
