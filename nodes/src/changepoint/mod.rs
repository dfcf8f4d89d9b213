//! Change-point detector nodes: thin adapters over [`crate::maths::changepoint`].

pub mod bocpd;
pub mod fearnhead;
pub mod zvc;

use segflow::message::{Body, ChangePoint, Samples};
use segflow::{Message, NodeError};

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
}

impl Recorded {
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

/// The channel count of the first batch, checked against every later one.
pub(crate) fn check_width(
    known: &mut Option<usize>,
    node: &str,
    width: usize,
) -> Result<(), NodeError> {
    match *known {
        None if width == 0 => anyhow::bail!("node `{node}`: a sample batch with no channels"),
        None => {
            *known = Some(width);
            Ok(())
        }
        Some(w) if w != width => anyhow::bail!(
            "node `{node}`: the stream changed from {w} to {width} channels; a detector needs a fixed set"
        ),
        Some(_) => Ok(()),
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
