//! Embedding segflow: build a graph from text in code, run it, and read the report.
//!
//! `cargo run -p segflow-examples --bin embed -- OUT.csv` low-passes the demo recording, scales
//! it with the third-party node and writes OUT.csv.

use segflow::graph::{load_str, plan::plan};
use segflow_runtime::runtime::{RunOptions, run};

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "out/embed.csv".into());
    let graph = format!(
        r#"
[graph]
name = "embedded"

[nodes.ft]
kind = "replay.csv"
path = "data/demo/peg_in_hole/trial01/ft.csv"

[nodes.lpf]
kind = "signal.lowpass"
cutoff_hz = 8.0
input = "ft.out"

[nodes.half]
kind = "example.scale"
factor = 0.5
input = "lpf.out"

[nodes.sink]
kind = "sink.csv"
path = "{out}"
input = "half.out"
"#
    );
    let registry = segflow_examples::registry();
    // A LoadError prints every problem with its line and column.
    let checked = load_str("embedded.toml", &graph, &[], &registry)?;
    let report = run(&plan(&checked), &registry, RunOptions::default()).await?;
    print!("{report}");
    Ok(())
}
