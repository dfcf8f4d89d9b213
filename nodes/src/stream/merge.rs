//! `stream.merge`: the channels of several streams on the same clock side by side, sample by
//! sample (e.g. both hands' sensors, or position and posture). Streams at different rates or
//! on different clocks need `stream.align`.

use std::collections::VecDeque;
use std::sync::Arc;

use segflow::prelude::*;

use super::{Seen, joined};
use crate::batch::Rows;

/// Parameters of `stream.merge`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Name of the merged stream; default `merged`.
    #[serde(default = "default_stream")]
    pub stream: String,
}

fn default_stream() -> String {
    "merged".to_owned()
}

/// One input's samples waiting for the others.
#[derive(Default)]
struct Queue {
    seen: Seen,
    times: VecDeque<i64>,
    values: VecDeque<f64>,
    ended: bool,
}

/// The `stream.merge` node.
pub struct MergeNode {
    id: String,
    stream: String,
    queues: Vec<Queue>,
    channels: Option<Arc<[Channel]>>,
    unmatched: u64,
    rows: Rows,
    row: Vec<f64>,
}

const OUT: usize = 0;

impl NodeKind for MergeNode {
    type Params = Params;
    const KIND: &'static str = "stream.merge";
    const SUMMARY: &'static str = "Puts the channels of streams on the same clock side by side, sample by sample (same timestamps).";
    const INPUTS: &'static [InputPort] = &[InputPort {
        name: "inputs",
        accepts: &[MessageKind::Samples],
        multiple: true,
        required: true,
        doc: "the streams, in output channel order",
    }];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "one sample per timestamp that every input has; samples whose timestamp some input lacks are dropped and counted",
    }];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        Ok(MergeNode {
            id: ctx.node_id.clone(),
            stream: params.stream,
            queues: (0..ctx.inputs.len()).map(|_| Queue::default()).collect(),
            channels: None,
            unmatched: 0,
            rows: Rows::default(),
            row: Vec::new(),
        })
    }
}

impl MergeNode {
    /// Emits every timestamp at the head of all queues; drops heads no other queue can match.
    fn drain(&mut self) {
        loop {
            let heads: Option<Vec<i64>> = self
                .queues
                .iter()
                .map(|q| q.times.front().copied())
                .collect();
            let Some(heads) = heads else {
                // Some input has nothing queued: if it has ended, nothing will match again.
                if self.queues.iter().any(|q| q.ended && q.times.is_empty()) {
                    for q in &mut self.queues {
                        self.unmatched += q.times.len() as u64;
                        q.times.clear();
                        q.values.clear();
                    }
                }
                return;
            };
            let latest = heads.iter().copied().max().unwrap_or(0);
            if heads.iter().all(|&h| h == latest) {
                self.row.clear();
                for q in &mut self.queues {
                    let w = q.seen.width.unwrap_or(0);
                    q.times.pop_front();
                    self.row.extend(q.values.drain(..w));
                }
                self.rows.push(latest, &self.row);
                continue;
            }
            // Heads before the latest head can never be matched by it.
            for q in &mut self.queues {
                while q.times.front().is_some_and(|&t| t < latest) {
                    let w = q.seen.width.unwrap_or(0);
                    q.times.pop_front();
                    q.values.drain(..w);
                    self.unmatched += 1;
                }
            }
        }
    }

    fn send(&mut self, out: &mut Outputs, recv_time_ns: i64) -> Result<(), NodeError> {
        if self.channels.is_none() {
            self.channels = joined(&self.id, self.queues.iter().map(|q| &q.seen))?;
        }
        if let Some(channels) = self.channels.clone() {
            self.drain();
            self.rows
                .send(out, OUT, &self.stream, &channels, recv_time_ns);
        }
        Ok(())
    }
}

impl Node for MergeNode {
    fn process(&mut self, input: usize, msg: Message, out: &mut Outputs) -> Result<(), NodeError> {
        let Body::Samples(s) = &msg.body else {
            match msg.body {
                Body::Gap(_) => self.rows.hold_gap(msg),
                _ => out.send(OUT, msg),
            }
            return Ok(());
        };
        let q = &mut self.queues[input];
        q.seen.note(&self.id, &msg.stream, s)?;
        for (t, row) in s.rows() {
            if q.times.back().is_some_and(|&last| t <= last) {
                self.unmatched += 1;
                continue;
            }
            q.times.push_back(t);
            q.values.extend(row);
        }
        self.send(out, s.recv_time_ns)
    }

    fn finish(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        for q in &mut self.queues {
            q.ended = true;
        }
        self.send(out, segflow::message::now_ns())?;
        self.drain();
        self.rows.send_gaps(out, OUT);
        Ok(())
    }

    fn summary(&self) -> Option<String> {
        let note = if self.unmatched > 0 {
            format!(
                "; {} samples dropped (no match in every input, or out of order)",
                self.unmatched
            )
        } else {
            String::new()
        };
        Some(format!("{} samples{note}", self.rows.sent))
    }
}
