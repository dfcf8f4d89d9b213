//! Audio nodes.

pub mod normalize;
