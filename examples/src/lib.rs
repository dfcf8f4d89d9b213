//! The programs of the examples: `segflow-plus` (the whole `segflow` command with one more
//! kind) and `embed` (a graph built and run from code).

pub use segflow_example_scale::ScaleNode;

/// The built-in kinds plus the example's `example.scale`.
pub fn registry() -> segflow::Registry {
    let mut r = segflow_nodes::registry();
    r.register::<ScaleNode>();
    r
}
