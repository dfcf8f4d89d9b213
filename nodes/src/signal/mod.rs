//! Signal-processing nodes.

pub mod derivative;
pub mod lowpass;
pub mod normalize;
