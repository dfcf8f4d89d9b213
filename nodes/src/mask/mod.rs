//! Nodes that overwrite parts of a stream.

pub mod inactive;
