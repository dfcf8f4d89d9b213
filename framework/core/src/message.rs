//! The message model every node shares. Its byte encoding is in [`crate::wire`].

use std::fmt;
use std::sync::Arc;

/// One channel of a sample stream, e.g. `fx` in `N`.
#[derive(Debug, Clone, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct Channel {
    /// Channel name, e.g. `fx`.
    pub name: String,
    /// Unit, e.g. `N`; empty when dimensionless or unknown.
    pub unit: String,
}

impl Channel {
    /// A channel with a name and a unit.
    pub fn new(name: impl Into<String>, unit: impl Into<String>) -> Self {
        Channel {
            name: name.into(),
            unit: unit.into(),
        }
    }

    /// Parses the CSV column convention `name[unit]`; a header without brackets has no unit.
    pub fn from_column_header(header: &str) -> Self {
        let header = header.trim();
        match header.strip_suffix(']').and_then(|h| h.split_once('[')) {
            Some((name, unit)) => Channel::new(name.trim(), unit.trim()),
            None => Channel::new(header, ""),
        }
    }

    /// The CSV column header `name[unit]` (or just `name` without a unit).
    pub fn column_header(&self) -> String {
        if self.unit.is_empty() {
            self.name.clone()
        } else {
            format!("{}[{}]", self.name, self.unit)
        }
    }
}

impl fmt::Display for Channel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.column_header())
    }
}

/// A batch of samples of one stream: many samples travel in one message, so kHz audio does not
/// cost one message per sample.
#[derive(Debug, Clone, PartialEq)]
pub struct Samples {
    /// Host wall-clock time (ns since the Unix epoch) at which the batch was received or read.
    pub recv_time_ns: i64,
    /// The channels; shared so that passing a batch on does not copy the names.
    pub channels: Arc<[Channel]>,
    /// The sensor's own timestamp of each sample, in ns on the stream's clock.
    pub timestamps_ns: Vec<i64>,
    /// Values, sample-major: sample `i`, channel `j` is at `i * channels.len() + j`.
    pub values: Vec<f64>,
}

impl Samples {
    /// Number of samples in the batch.
    pub fn len(&self) -> usize {
        self.timestamps_ns.len()
    }

    /// Whether the batch holds no sample.
    pub fn is_empty(&self) -> bool {
        self.timestamps_ns.is_empty()
    }

    /// The values of sample `i`, one per channel.
    pub fn row(&self, i: usize) -> &[f64] {
        let width = self.channels.len();
        &self.values[i * width..(i + 1) * width]
    }

    /// Iterates over `(timestamp_ns, values)` per sample.
    pub fn rows(&self) -> impl Iterator<Item = (i64, &[f64])> {
        let width = self.channels.len().max(1);
        self.timestamps_ns
            .iter()
            .copied()
            .zip(self.values.chunks_exact(width))
    }
}

/// A detected change point.
#[derive(Debug, Clone, PartialEq)]
pub struct ChangePoint {
    /// Time of the change on the stream's clock, ns.
    pub t_ns: i64,
    /// 0-based index of the first sample of the new segment in the stream.
    pub index: u64,
    /// Detector-specific score (BOCPD: the MAP run length after the change).
    pub score: f64,
    /// Posterior probability of the change, in [0, 1]; NaN when the detector has none.
    pub probability: f64,
}

/// A segment of a stream, `[start, end)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// Time of the first sample, ns.
    pub start_ns: i64,
    /// Time of the last sample, ns.
    pub end_ns: i64,
    /// Index of the first sample.
    pub start_index: u64,
    /// Index one past the last sample.
    pub end_index: u64,
    /// The model or label that explains the segment, e.g. `ar2` or `contact:left`.
    pub label: String,
}

/// A cluster assigned to a segment.
#[derive(Debug, Clone, PartialEq)]
pub struct ClusterLabel {
    /// Time of the segment's first sample, ns.
    pub start_ns: i64,
    /// Time of the segment's last sample, ns.
    pub end_ns: i64,
    /// Cluster number; -1 for noise (DBSCAN).
    pub cluster: i64,
    /// Optional human-readable name of the cluster.
    pub label: String,
}

/// A hole in a stream (a device vanished, a peer was lost).
#[derive(Debug, Clone, PartialEq)]
pub struct Gap {
    /// Last time before the hole, ns.
    pub from_ns: i64,
    /// First time after the hole, ns (or the time it was noticed).
    pub to_ns: i64,
    /// Why, for people reading logs.
    pub reason: String,
}

/// What a message carries.
#[derive(Debug, Clone, PartialEq)]
pub enum Body {
    /// A batch of samples.
    Samples(Samples),
    /// A change point.
    ChangePoint(ChangePoint),
    /// A segment.
    Segment(Segment),
    /// A cluster label.
    ClusterLabel(ClusterLabel),
    /// A hole in the stream.
    Gap(Gap),
    /// The producer will send nothing more on this port.
    EndOfStream,
}

/// One message on an edge.
#[derive(Debug, Clone, PartialEq)]
pub struct Message {
    /// Name of the stream (or of the stream the event refers to), e.g. `ft`.
    pub stream: String,
    /// Per-port sequence number, stamped by the runtime when the message is sent.
    pub seq: u64,
    /// The payload.
    pub body: Body,
}

impl Message {
    /// A message with sequence number 0 (the runtime stamps the real one when sending).
    pub fn new(stream: impl Into<String>, body: Body) -> Self {
        Message {
            stream: stream.into(),
            seq: 0,
            body,
        }
    }

    /// The kind of data carried, or `None` for the control messages (gap, end of stream)
    /// that every port may carry.
    pub fn kind(&self) -> Option<MessageKind> {
        match self.body {
            Body::Samples(_) => Some(MessageKind::Samples),
            Body::ChangePoint(_) => Some(MessageKind::ChangePoints),
            Body::Segment(_) => Some(MessageKind::Segments),
            Body::ClusterLabel(_) => Some(MessageKind::ClusterLabels),
            Body::Gap(_) | Body::EndOfStream => None,
        }
    }
}

/// The kind of data a port carries; the graph checker refuses wirings whose kinds disagree.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum MessageKind {
    /// Sample batches.
    Samples,
    /// Change points.
    ChangePoints,
    /// Segments.
    Segments,
    /// Cluster labels.
    ClusterLabels,
}

impl MessageKind {
    /// The name used in the catalogue and in error messages.
    pub fn name(self) -> &'static str {
        match self {
            MessageKind::Samples => "samples",
            MessageKind::ChangePoints => "change_points",
            MessageKind::Segments => "segments",
            MessageKind::ClusterLabels => "cluster_labels",
        }
    }

    /// What one counts on such an edge, in words: "samples", "change points".
    pub fn unit(self) -> &'static str {
        match self {
            MessageKind::Samples => "samples",
            MessageKind::ChangePoints => "change points",
            MessageKind::Segments => "segments",
            MessageKind::ClusterLabels => "cluster labels",
        }
    }
}

impl fmt::Display for MessageKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Host wall-clock time in ns since the Unix epoch (0 if the clock is before 1970).
pub fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

/// Seconds (as in CSV files) to ns, rounded to the nearest ns.
pub fn seconds_to_ns(t: f64) -> i64 {
    (t * 1e9).round() as i64
}

/// ns to seconds.
pub fn ns_to_seconds(t: i64) -> f64 {
    t as f64 * 1e-9
}

/// The JSON objects of one message, as `sink.jsonl` writes them and `segflow topic echo --json`
/// prints them: one per sample, or one for an event (times in seconds; none for
/// end-of-stream).
pub fn to_json(msg: &Message) -> Vec<serde_json::Value> {
    let head = |kind: &str| {
        let mut m = serde_json::Map::new();
        m.insert("type".into(), kind.into());
        m.insert("stream".into(), msg.stream.clone().into());
        m.insert("seq".into(), msg.seq.into());
        m
    };
    let with = |mut m: serde_json::Map<String, serde_json::Value>, fields: serde_json::Value| {
        if let serde_json::Value::Object(f) = fields {
            m.extend(f);
        }
        serde_json::Value::Object(m)
    };
    match &msg.body {
        Body::Samples(s) => s
            .rows()
            .map(|(t, row)| {
                let values: serde_json::Map<String, serde_json::Value> = s
                    .channels
                    .iter()
                    .zip(row)
                    .map(|(c, v)| (c.column_header(), serde_json::json!(v)))
                    .collect();
                with(
                    head("sample"),
                    serde_json::json!({ "t": ns_to_seconds(t), "values": values }),
                )
            })
            .collect(),
        Body::ChangePoint(c) => vec![with(
            head("change_point"),
            serde_json::json!({ "t": ns_to_seconds(c.t_ns), "index": c.index, "score": c.score, "probability": c.probability }),
        )],
        Body::Segment(s) => vec![with(
            head("segment"),
            serde_json::json!({ "start": ns_to_seconds(s.start_ns), "end": ns_to_seconds(s.end_ns),
                    "start_index": s.start_index, "end_index": s.end_index, "label": s.label }),
        )],
        Body::ClusterLabel(c) => vec![with(
            head("cluster_label"),
            serde_json::json!({ "start": ns_to_seconds(c.start_ns), "end": ns_to_seconds(c.end_ns), "cluster": c.cluster, "label": c.label }),
        )],
        Body::Gap(g) => vec![with(
            head("gap"),
            serde_json::json!({ "from": ns_to_seconds(g.from_ns), "to": ns_to_seconds(g.to_ns), "reason": g.reason }),
        )],
        Body::EndOfStream => Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn column_headers_round_trip() {
        let c = Channel::from_column_header("fx[N]");
        assert_eq!(c, Channel::new("fx", "N"));
        assert_eq!(c.column_header(), "fx[N]");
        let bare = Channel::from_column_header(" left_thumb ");
        assert_eq!(bare, Channel::new("left_thumb", ""));
        assert_eq!(bare.column_header(), "left_thumb");
    }

    #[test]
    fn rows_split_values_by_channel() {
        let s = Samples {
            recv_time_ns: 0,
            channels: vec![Channel::new("a", ""), Channel::new("b", "")].into(),
            timestamps_ns: vec![10, 20],
            values: vec![1.0, 2.0, 3.0, 4.0],
        };
        let rows: Vec<_> = s.rows().collect();
        assert_eq!(rows, vec![(10, &[1.0, 2.0][..]), (20, &[3.0, 4.0][..])]);
        assert_eq!(s.row(1), &[3.0, 4.0]);
    }
}
