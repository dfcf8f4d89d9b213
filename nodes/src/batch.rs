//! What the streaming nodes share: a fixed channel set per stream, and the rows a step emits
//! gathered into the next outgoing batch.

use std::sync::Arc;

use segflow::{Channel, NodeError, Outputs, Samples};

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
            "node `{node}`: the stream changed from {w} to {width} channels; this node needs a fixed set"
        ),
        Some(_) => Ok(()),
    }
}

/// The columns that `patterns` name among `names`, in pattern order: an exact name, or
/// `prefix*` for every name that starts with `prefix`. A pattern that matches nothing is an
/// error (the text after "the stream has ") that lists the names there are.
pub(crate) fn pick_channels(names: &[&str], patterns: &[String]) -> Result<Vec<usize>, String> {
    let mut columns = Vec::new();
    for pattern in patterns {
        let matching: Vec<usize> = match pattern.strip_suffix('*') {
            Some(prefix) => (0..names.len())
                .filter(|&i| names[i].starts_with(prefix))
                .collect(),
            None => names
                .iter()
                .position(|n| n == pattern)
                .into_iter()
                .collect(),
        };
        if matching.is_empty() {
            return Err(format!(
                "no channel {}`{pattern}`; it has: {}",
                if pattern.ends_with('*') {
                    "matching "
                } else {
                    ""
                },
                names.join(", ")
            ));
        }
        columns.extend(matching);
    }
    Ok(columns)
}

/// Rows emitted by a streaming step, sent as one batch.
#[derive(Debug, Default)]
pub(crate) struct Rows {
    timestamps_ns: Vec<i64>,
    values: Vec<f64>,
    /// Rows sent so far.
    pub sent: u64,
}

impl Rows {
    pub fn push(&mut self, t_ns: i64, row: &[f64]) {
        self.timestamps_ns.push(t_ns);
        self.values.extend_from_slice(row);
    }

    /// Sends the gathered rows as one batch on `port`; nothing when there are none.
    pub fn send(
        &mut self,
        out: &mut Outputs,
        port: usize,
        stream: &str,
        channels: &Arc<[Channel]>,
        recv_time_ns: i64,
    ) {
        if self.timestamps_ns.is_empty() {
            return;
        }
        self.sent += self.timestamps_ns.len() as u64;
        let samples = Samples {
            recv_time_ns,
            channels: channels.clone(),
            timestamps_ns: std::mem::take(&mut self.timestamps_ns),
            values: std::mem::take(&mut self.values),
        };
        out.send_samples(port, stream, samples);
    }
}
