//! Feature nodes.

pub mod dft;
