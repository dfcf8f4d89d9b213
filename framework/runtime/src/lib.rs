//! segflow's runtime: runs a deployment of `segflow-core`'s graph model over Zenoh.
//!
//! The Zenoh transport and session settings, the peers of a distributed run, the runtime that
//! turns nodes into tasks and edges into keys, external programs run as nodes, `segflow
//! status`, and the CLI plumbing (`run`, `check`, `nodes`, `graph`, `status`) any program with
//! its own registry reuses.

mod bus;
pub mod cli;
pub mod external;
pub mod local;
pub mod peers;
mod progress;
pub mod runtime;
pub mod status;
pub mod topic;
pub mod transport;

/// The core crate, so that a program built on the runtime needs one dependency.
pub use segflow as core;

/// A mutex's guard even after a thread panicked holding it: the state it guards (sets of node
/// names) stays meaningful, and a run must still report and end.
pub(crate) fn lock<T>(mutex: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(|e| e.into_inner())
}
