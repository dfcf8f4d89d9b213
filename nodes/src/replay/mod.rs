//! Sources that play recordings.

pub mod csv;
