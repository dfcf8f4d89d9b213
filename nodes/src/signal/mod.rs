//! Signal-processing nodes.

pub mod lowpass;
