//! The maths behind the nodes, free of any runtime type so tests and benchmarks call it
//! directly.

pub mod changepoint;
pub mod lowpass;
pub mod tcpd;
