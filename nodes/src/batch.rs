//! What the streaming nodes share: a fixed channel set per stream, and the rows a step emits
//! gathered into the next outgoing batch.

use std::sync::Arc;

use segflow::prelude::*;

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

/// Rows emitted by a streaming step, sent as one batch; and the gaps of a node that joins
/// several inputs, each sent once, in time order among the rows.
#[derive(Debug, Default)]
pub(crate) struct Rows {
    timestamps_ns: Vec<i64>,
    values: Vec<f64>,
    /// Gaps held until the rows before them have been sent, by start.
    gaps: Vec<Message>,
    /// The end of the latest gap sent: a gap within it (another input's view of the same
    /// hole) is not sent again.
    gaps_until: Option<i64>,
    /// Rows sent so far.
    pub sent: u64,
}

impl Rows {
    pub fn push(&mut self, t_ns: i64, row: &[f64]) {
        self.timestamps_ns.push(t_ns);
        self.values.extend_from_slice(row);
    }

    /// Holds a gap message until [`Rows::send`] has sent every row from before it: passed
    /// on at once, it could overtake rows still being joined and land in a different place
    /// from run to run.
    pub fn hold_gap(&mut self, msg: Message) {
        if let Body::Gap(_) = msg.body {
            self.gaps.push(msg);
            self.gaps.sort_by_key(gap_start);
        }
    }

    /// Sends the gathered rows on `port`, each held gap that begins before a row just before
    /// that row; nothing when there are none.
    pub fn send(
        &mut self,
        out: &mut Outputs,
        port: usize,
        stream: &str,
        channels: &Arc<[Channel]>,
        recv_time_ns: i64,
    ) {
        let width = channels.len();
        let mut from = 0;
        while let Some(gap) = self.gaps.first() {
            let start = gap_start(gap);
            let cut = from + self.timestamps_ns[from..].partition_point(|&t| t <= start);
            if cut == self.timestamps_ns.len() {
                break;
            }
            self.send_range(out, port, stream, channels, recv_time_ns, from..cut, width);
            from = cut;
            self.send_gap(out, port);
        }
        let all = from..self.timestamps_ns.len();
        self.send_range(out, port, stream, channels, recv_time_ns, all, width);
        self.timestamps_ns.clear();
        self.values.clear();
    }

    /// Sends every gap still held (the inputs have ended).
    pub fn send_gaps(&mut self, out: &mut Outputs, port: usize) {
        while !self.gaps.is_empty() {
            self.send_gap(out, port);
        }
    }

    fn send_gap(&mut self, out: &mut Outputs, port: usize) {
        let msg = self.gaps.remove(0);
        let Body::Gap(gap) = &msg.body else {
            return;
        };
        if self.gaps_until.is_some_and(|until| gap.to_ns <= until) {
            return;
        }
        self.gaps_until = Some(self.gaps_until.map_or(gap.to_ns, |u| u.max(gap.to_ns)));
        out.send(port, msg);
    }

    #[allow(clippy::too_many_arguments)]
    fn send_range(
        &mut self,
        out: &mut Outputs,
        port: usize,
        stream: &str,
        channels: &Arc<[Channel]>,
        recv_time_ns: i64,
        range: std::ops::Range<usize>,
        width: usize,
    ) {
        if range.is_empty() {
            return;
        }
        self.sent += range.len() as u64;
        let samples = Samples {
            recv_time_ns,
            channels: channels.clone(),
            timestamps_ns: self.timestamps_ns[range.clone()].to_vec(),
            values: self.values[range.start * width..range.end * width].to_vec(),
        };
        out.send_samples(port, stream, samples);
    }
}

fn gap_start(msg: &Message) -> i64 {
    match &msg.body {
        Body::Gap(g) => g.from_ns,
        _ => i64::MIN,
    }
}
