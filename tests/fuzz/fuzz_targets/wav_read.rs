//! A WAV file played by the `replay.wav` node (it reads a path), written to a temporary file
//! per input; the start time is given so that no `trial.toml` is looked for.
#![no_main]

use std::io::Write;

use libfuzzer_sys::fuzz_target;
use segflow::prelude::*;
use segflow_nodes::replay::wav::{Params, ReplayWavNode};

fuzz_target!(|data: &[u8]| {
    let mut file = tempfile::Builder::new()
        .suffix(".wav")
        .tempfile()
        .expect("a temporary file");
    file.write_all(data).expect("written");
    let params = Params {
        path: file.path().to_owned(),
        stream: Some("audio".into()),
        start_s: Some(0.0),
        pace: Default::default(),
        batch: 64,
    };
    let ctx = BuildContext {
        node_id: "wav".into(),
        graph: "fuzz".into(),
        inputs: Vec::new(),
        sources: Vec::new(),
        bus: None,
    };
    let mut node = ReplayWavNode::build(params, &ctx).expect("valid parameters");
    let mut out = Outputs::collecting(ReplayWavNode::OUTPUTS);
    if node.start(&mut out).is_err() {
        return;
    }
    while let Ok(Flow::Continue) = node.produce(&mut out) {
        out.take(0);
    }
    let _ = node.summary();
});
