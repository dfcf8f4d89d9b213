//! The `segflow` command: the runtime's commands (`run`, `check`, `nodes`, `graph`, `status`)
//! over a registry of node kinds, plus the commands that work on datasets (`stats`,
//! `simulate`, `eval`, `tune`) and their reports, `record` and `recover` for MCAP recordings, `view` for Foxglove,
//! and `certs` for mutual TLS between machines.
//!
//! A program that adds its own kinds gets the whole command with [`main`]: its `eval` and
//! `tune` check and run graphs with that program's kinds, as child processes of itself.

pub mod certs;
pub mod commands;
pub mod eval;
mod progress;
pub mod record;
pub mod report;
pub mod tcpd;
pub mod tune;

use std::process::ExitCode;

use segflow::Registry;

/// `main` of a `segflow` command over `registry`: every command, its own kinds included.
pub fn main(registry: Registry) -> ExitCode {
    segflow_runtime::cli::main_with(
        registry,
        vec![
            commands::stats(),
            commands::simulate(),
            commands::eval(),
            commands::tune(),
            record::record(),
            record::view(),
            record::recover(),
            certs::certs(),
        ],
    )
}
