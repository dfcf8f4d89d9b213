//! The end-to-end tests of the examples: a third-party kind in its own `segflow-plus`, the
//! framework embedded in a program, and programs in other languages run as nodes.

mod external;
#[path = "../support.rs"]
mod support;
mod third_party;
