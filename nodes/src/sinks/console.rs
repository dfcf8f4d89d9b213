//! `sink.console`: prints what arrives, for a quick look at a graph.

use std::io::Write;

use segflow::message::{Body, ns_to_seconds};
use segflow::prelude::*;

/// Parameters of `sink.console`.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Params {
    /// Print every sample instead of one line per batch; default false.
    pub every_sample: bool,
}

/// The `sink.console` node.
pub struct SinkConsoleNode {
    every_sample: bool,
    lines: u64,
}

impl NodeKind for SinkConsoleNode {
    type Params = Params;
    const KIND: &'static str = "sink.console";
    const SUMMARY: &'static str =
        "Prints events, and one line per sample batch, on standard output.";
    const INPUTS: &'static [InputPort] = &[InputPort::list("inputs", &[], "any streams")];
    const OUTPUTS: &'static [OutputPort] = &[];

    fn build(params: Params, _ctx: &BuildContext) -> Result<Self, ParamError> {
        Ok(SinkConsoleNode {
            every_sample: params.every_sample,
            lines: 0,
        })
    }
}

/// The lines printed for one message.
pub fn describe(msg: &Message, every_sample: bool) -> Vec<String> {
    let s = &msg.stream;
    match &msg.body {
        Body::Samples(b) if every_sample => b
            .rows()
            .map(|(t, row)| {
                let values: Vec<String> = b
                    .channels
                    .iter()
                    .zip(row)
                    .map(|(c, v)| format!("{c}={v:.6}"))
                    .collect();
                format!("{s} t={:.6} {}", ns_to_seconds(t), values.join(" "))
            })
            .collect(),
        Body::Samples(b) => {
            let (first, last) = (
                b.timestamps_ns.first().copied().unwrap_or(0),
                b.timestamps_ns.last().copied().unwrap_or(0),
            );
            let names: Vec<String> = b.channels.iter().map(|c| c.column_header()).collect();
            vec![format!(
                "{s} #{}: {} samples, t={:.6}..{:.6} s, channels {}",
                msg.seq,
                b.len(),
                ns_to_seconds(first),
                ns_to_seconds(last),
                names.join(",")
            )]
        }
        Body::ChangePoint(c) => vec![format!(
            "{s} change point at t={:.6} s (sample {}), score {:.3}, probability {:.3}",
            ns_to_seconds(c.t_ns),
            c.index,
            c.score,
            c.probability
        )],
        Body::Segment(g) => vec![format!(
            "{s} segment {:.6}..{:.6} s (samples {}..{}) {}",
            ns_to_seconds(g.start_ns),
            ns_to_seconds(g.end_ns),
            g.start_index,
            g.end_index,
            g.label
        )],
        Body::ClusterLabel(c) => vec![format!(
            "{s} cluster {} for {:.6}..{:.6} s {}",
            c.cluster,
            ns_to_seconds(c.start_ns),
            ns_to_seconds(c.end_ns),
            c.label
        )],
        Body::Gap(g) => vec![format!(
            "{s} gap {:.6}..{:.6} s: {}",
            ns_to_seconds(g.from_ns),
            ns_to_seconds(g.to_ns),
            g.reason
        )],
        Body::EndOfStream => Vec::new(),
    }
}

impl Node for SinkConsoleNode {
    fn process(
        &mut self,
        _input: usize,
        msg: Message,
        _out: &mut Outputs,
    ) -> Result<(), NodeError> {
        let mut stdout = std::io::stdout().lock();
        for line in describe(&msg, self.every_sample) {
            // A closed pipe (`segflow run ... | head`) is not an error of the graph.
            if writeln!(stdout, "{line}").is_err() {
                return Ok(());
            }
            self.lines += 1;
        }
        Ok(())
    }

    fn finish(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        let _ = std::io::stdout().flush();
        Ok(())
    }
}
