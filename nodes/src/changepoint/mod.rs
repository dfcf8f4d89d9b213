//! Change-point detector nodes: thin adapters over [`crate::maths::changepoint`].

pub mod bocpd;
pub mod fearnhead;
pub mod zvc;

use segflow::message::{Body, ChangePoint, Samples};
use segflow::prelude::*;

pub(crate) use crate::batch::check_width;

/// The samples of a stream kept for offline work. Samples with a non-finite value are left
/// out and counted (a model cannot score them); indices still count them, so reported change
/// points point into the stream as it was sent.
#[derive(Debug, Default)]
pub(crate) struct Recorded {
    pub channels: Option<usize>,
    pub stream: String,
    /// Row-major finite samples.
    pub values: Vec<f64>,
    pub timestamps_ns: Vec<i64>,
    /// Stream index of each kept sample.
    pub indices: Vec<u64>,
    pub seen: u64,
    pub skipped: u64,
    /// Kept-sample positions where the stream had a gap: a run ends there, and nothing is
    /// segmented across it.
    pub breaks: Vec<usize>,
}

impl Recorded {
    /// A gap arrived: the samples after it start a new run.
    pub fn mark_gap(&mut self) {
        let at = self.len();
        if at > 0 && self.breaks.last() != Some(&at) {
            self.breaks.push(at);
        }
    }

    /// The kept samples between gaps, in order; empty runs left out.
    pub fn runs(&self) -> Vec<std::ops::Range<usize>> {
        let mut starts = vec![0];
        starts.extend(&self.breaks);
        starts.push(self.len());
        starts
            .windows(2)
            .filter(|w| w[0] < w[1])
            .map(|w| w[0]..w[1])
            .collect()
    }

    /// Keeps the finite rows of a batch; refuses a change of channel count.
    pub fn push(&mut self, node: &str, stream: &str, s: &Samples) -> Result<(), NodeError> {
        let width = s.channels.len();
        check_width(&mut self.channels, node, width)?;
        if self.stream.is_empty() {
            self.stream = stream.to_owned();
        }
        for (t, row) in s.rows() {
            if row.iter().all(|v| v.is_finite()) {
                self.values.extend_from_slice(row);
                self.timestamps_ns.push(t);
                self.indices.push(self.seen);
            } else {
                self.skipped += 1;
            }
            self.seen += 1;
        }
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.timestamps_ns.len()
    }
}

/// A change-point message.
pub(crate) fn change(stream: &str, t_ns: i64, index: u64, score: f64, probability: f64) -> Message {
    Message::new(
        stream,
        Body::ChangePoint(ChangePoint {
            t_ns,
            index,
            score,
            probability,
        }),
    )
}

/// The summary's note on left-out samples.
pub(crate) fn skipped_note(skipped: u64) -> String {
    if skipped == 0 {
        String::new()
    } else {
        format!("; {skipped} samples with NaN or infinite values left out")
    }
}

#[cfg(test)]
mod tests {
    use segflow::message::{Body, Samples};
    use segflow::{BuildContext, Channel, Message, MessageKind, Outputs};

    fn batch(width: usize, rows: usize) -> Message {
        let channels: Vec<Channel> = (0..width)
            .map(|c| Channel::new(format!("c{c}"), ""))
            .collect();
        Message::new(
            "s",
            Body::Samples(Samples {
                recv_time_ns: 0,
                channels: channels.into(),
                timestamps_ns: (0..rows as i64).collect(),
                values: (0..rows * width).map(|i| (i % 7) as f64).collect(),
            }),
        )
    }

    #[test]
    fn every_detector_refuses_a_stream_that_changes_its_channels() {
        let registry = crate::registry();
        for (kind, params) in [
            ("changepoint.bocpd", ""),
            ("changepoint.fearnhead", ""),
            ("changepoint.zvc", "threshold = 1.0"),
        ] {
            let info = registry.get(kind).unwrap();
            let ctx = BuildContext {
                node_id: "det".into(),
                graph: "g".into(),
                inputs: vec![MessageKind::Samples],
            };
            let mut node = info.build(toml::from_str(params).unwrap(), &ctx).unwrap();
            let mut out = Outputs::collecting(info.outputs);
            node.process(0, batch(2, 10), &mut out).unwrap();
            let err = node.process(0, batch(3, 10), &mut out).unwrap_err();
            let text = format!("{err:#}");
            assert!(
                text.contains("node `det`") && text.contains("from 2 to 3 channels"),
                "{kind}: {text}"
            );
        }
    }
}
