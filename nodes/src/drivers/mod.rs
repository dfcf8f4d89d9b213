//! Driver nodes: sources that read the sensors of the two papers' setups. The protocols are
//! plain code in [`crate::protocol`]; these files add the I/O.

pub mod cyberglove;
pub mod fsr;
pub mod leptrino;
mod serial;
