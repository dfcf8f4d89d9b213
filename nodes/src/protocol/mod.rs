//! Device protocols as plain code (bytes in, frames and values out, no I/O), which the driver
//! nodes wrap and tests check against vectors from the public drivers.

pub mod cyberglove;
pub mod fsr;
pub mod leptrino;
pub mod natnet;
pub mod ros2;
