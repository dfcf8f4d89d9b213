//! The maths behind the nodes, free of any runtime type so tests and benchmarks call it
//! directly.

pub mod align;
pub mod changepoint;
pub mod cluster;
pub mod decimate;
pub mod derivative;
pub mod dft;
pub mod evaluate;
pub mod lowpass;
pub mod parallel;
pub mod scurve;
pub mod simulate;
pub mod tcpd_metrics;
