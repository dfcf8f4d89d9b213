//! The JSON layout that `sink.mcap` records and `sink.foxglove` serves, so that a recording and
//! the live view show the same channels: one channel per input edge and message body, each
//! message a JSON object, each channel with a JSON Schema.
//!
//! - each sample is one message on the edge's topic, `{"t": seconds, "<channel>": value, ...}`,
//!   at its timestamp (exact ns); the rows of one batch share the batch's sequence number;
//! - each event is one message on the edge's topic with its fields and its exact times in ns;
//! - gaps go on `<topic>/gaps`, `{"from", "to", "from_ns", "to_ns", "reason"}`;
//! - channel metadata: `segflow.edge` (the topic), `segflow.kind` (the edge's message kind),
//!   `segflow.body` (what the messages are), `segflow.stream` (the stream name) and, for
//!   samples, `segflow.channels` (a JSON list of `{"name", "unit"}`).

use std::collections::BTreeMap;
use std::sync::Arc;

use segflow::message::{Body, Channel, now_ns};
use segflow::prelude::*;
use serde_json::{Value, json};

use super::seconds;

/// Channel metadata: the edge's topic.
pub const META_EDGE: &str = "segflow.edge";
/// Channel metadata: the edge's message kind (`samples`, `change_points`, …).
pub const META_KIND: &str = "segflow.kind";
/// Channel metadata: what each message is (`samples`, `change_point`, `segment`,
/// `cluster_label`, `gap`).
pub const META_BODY: &str = "segflow.body";
/// Channel metadata: the stream name of the messages.
pub const META_STREAM: &str = "segflow.stream";
/// Channel metadata of sample channels: a JSON list of `{"name", "unit"}`, in stream order.
pub const META_CHANNELS: &str = "segflow.channels";
/// The topic suffix of an edge's gaps.
pub const GAPS_SUFFIX: &str = "/gaps";

/// What one MCAP channel carries, as `replay.mcap` needs to know it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BodyKind {
    /// One sample per message.
    Samples,
    /// Change points.
    ChangePoint,
    /// Segments.
    Segment,
    /// Cluster labels.
    ClusterLabel,
    /// Gaps.
    Gap,
}

impl BodyKind {
    /// The name in channel metadata.
    pub fn name(self) -> &'static str {
        match self {
            BodyKind::Samples => "samples",
            BodyKind::ChangePoint => "change_point",
            BodyKind::Segment => "segment",
            BodyKind::ClusterLabel => "cluster_label",
            BodyKind::Gap => "gap",
        }
    }

    /// The kind named `name` in channel metadata.
    pub fn from_name(name: &str) -> Option<Self> {
        [
            BodyKind::Samples,
            BodyKind::ChangePoint,
            BodyKind::Segment,
            BodyKind::ClusterLabel,
            BodyKind::Gap,
        ]
        .into_iter()
        .find(|k| k.name() == name)
    }

    fn of(body: &Body) -> Option<Self> {
        Some(match body {
            Body::Samples(_) => BodyKind::Samples,
            Body::ChangePoint(_) => BodyKind::ChangePoint,
            Body::Segment(_) => BodyKind::Segment,
            Body::ClusterLabel(_) => BodyKind::ClusterLabel,
            Body::Gap(_) => BodyKind::Gap,
            Body::EndOfStream => return None,
        })
    }
}

/// The message kind named `name` (as `segflow.edges` and `segflow.kind` write it).
pub fn message_kind(name: &str) -> Option<MessageKind> {
    [
        MessageKind::Samples,
        MessageKind::ChangePoints,
        MessageKind::Segments,
        MessageKind::ClusterLabels,
    ]
    .into_iter()
    .find(|k| k.name() == name)
}

/// Whether `topic` is usable as a topic and as a `replay.mcap` port: `[A-Za-z0-9_.-]+`.
pub fn is_topic(topic: &str) -> bool {
    !topic.is_empty()
        && topic
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'))
}

/// A value as JSON: a number, `null` for NaN, `"inf"` or `"-inf"` for infinities.
fn push_number(out: &mut String, v: f64) {
    use std::fmt::Write as _;
    if v.is_nan() {
        out.push_str("null");
    } else if v.is_infinite() {
        out.push_str(if v > 0.0 { "\"inf\"" } else { "\"-inf\"" });
    } else {
        // Debug is the shortest text that reads back to the same bits, with an exponent
        // for very large or small values: valid JSON either way.
        let _ = write!(out, "{v:?}");
    }
}

fn number(v: f64) -> Value {
    let mut text = String::new();
    push_number(&mut text, v);
    serde_json::from_str(&text).unwrap_or(Value::Null)
}

/// Seconds as a JSON number, exact to the ns.
fn secs(t_ns: i64) -> Value {
    serde_json::from_str(&seconds(t_ns)).unwrap_or(Value::Null)
}

/// The description of a value field in a schema.
fn value_doc(what: &str) -> Value {
    json!({
        "type": ["number", "string", "null"],
        "description": format!("{what}; null when missing (NaN), \"inf\" or \"-inf\" when infinite"),
    })
}

/// The JSON Schema of one channel's messages.
fn schema(body: BodyKind, stream: &str, channels: Option<&[Channel]>) -> Value {
    let typed = |ty: &str, doc: &str| json!({ "type": ty, "description": doc });
    let time = |doc: &str| typed("number", &format!("{doc}, seconds"));
    // A span's two times, in seconds and exactly in ns: `start`, `end`, `start_ns`, `end_ns`.
    let span = |(from, to): (&str, &str), (first, last): (&str, &str)| {
        vec![
            (from.to_owned(), time(first)),
            (to.to_owned(), time(last)),
            (
                format!("{from}_ns"),
                typed("integer", &format!("{first}, exact ns")),
            ),
            (
                format!("{to}_ns"),
                typed("integer", &format!("{last}, exact ns")),
            ),
        ]
    };
    let (title, mut properties): (&str, Vec<(String, Value)>) = match body {
        BodyKind::Samples => (
            "samples",
            vec![(
                "t".to_owned(),
                time("time of the sample on the stream's clock (also the log time)"),
            )],
        ),
        BodyKind::ChangePoint => (
            "change points",
            vec![
                ("t".to_owned(), time("time of the change")),
                (
                    "t_ns".to_owned(),
                    typed("integer", "time of the change, exact ns"),
                ),
            ],
        ),
        BodyKind::Segment => (
            "segments",
            span(
                ("start", "end"),
                ("time of the first sample", "time of the last sample"),
            ),
        ),
        BodyKind::ClusterLabel => (
            "cluster labels",
            span(
                ("start", "end"),
                (
                    "time of the segment's first sample",
                    "time of the segment's last sample",
                ),
            ),
        ),
        BodyKind::Gap => (
            "gaps",
            span(
                ("from", "to"),
                ("last time before the hole", "first time after the hole"),
            ),
        ),
    };
    let fields: Vec<(&str, Value)> = match body {
        BodyKind::Samples => Vec::new(),
        BodyKind::ChangePoint => vec![
            (
                "index",
                typed("integer", "index of the first sample of the new segment"),
            ),
            ("score", value_doc("detector score")),
            ("probability", value_doc("posterior probability")),
        ],
        BodyKind::Segment => vec![
            ("start_index", typed("integer", "index of the first sample")),
            (
                "end_index",
                typed("integer", "index one past the last sample"),
            ),
            ("label", typed("string", "model or label")),
        ],
        BodyKind::ClusterLabel => vec![
            ("cluster", typed("integer", "cluster number, -1 for noise")),
            ("label", typed("string", "the cluster's name")),
        ],
        BodyKind::Gap => vec![("reason", typed("string", "why"))],
    };
    properties.extend(fields.into_iter().map(|(k, v)| (k.to_owned(), v)));
    for c in channels.unwrap_or_default() {
        let what = match c.unit.is_empty() {
            true => c.name.clone(),
            false => format!("{} in {}", c.name, c.unit),
        };
        properties.push((c.name.clone(), value_doc(&what)));
    }
    let required: Vec<&String> = properties.iter().map(|(k, _)| k).collect();
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": format!("{title} of stream `{stream}`"),
        "type": "object",
        "properties": properties.iter().cloned().collect::<serde_json::Map<_, _>>(),
        "required": required,
    })
}

/// The JSON of one event, and the time it is logged at.
fn event_json(body: &Body) -> (Value, i64) {
    match body {
        Body::ChangePoint(c) => (
            json!({ "t": secs(c.t_ns), "t_ns": c.t_ns, "index": c.index,
                    "score": number(c.score), "probability": number(c.probability) }),
            c.t_ns,
        ),
        Body::Segment(s) => (
            json!({ "start": secs(s.start_ns), "end": secs(s.end_ns),
                    "start_ns": s.start_ns, "end_ns": s.end_ns,
                    "start_index": s.start_index, "end_index": s.end_index, "label": s.label }),
            s.start_ns,
        ),
        Body::ClusterLabel(c) => (
            json!({ "start": secs(c.start_ns), "end": secs(c.end_ns),
                    "start_ns": c.start_ns, "end_ns": c.end_ns,
                    "cluster": c.cluster, "label": c.label }),
            c.start_ns,
        ),
        Body::Gap(g) => (
            json!({ "from": secs(g.from_ns), "to": secs(g.to_ns),
                    "from_ns": g.from_ns, "to_ns": g.to_ns, "reason": g.reason }),
            g.from_ns,
        ),
        Body::Samples(_) | Body::EndOfStream => (Value::Null, 0),
    }
}

/// The topics of a sink's inputs: `topics` if given (checked: one per input, each usable,
/// none twice), else the producers' `node.port` (`input0`, `input1`, … where unknown).
pub fn input_topics(
    topics: Option<Vec<String>>,
    ctx: &BuildContext,
) -> Result<Vec<String>, ParamError> {
    let topics = match topics {
        Some(topics) => {
            if topics.len() != ctx.inputs.len() {
                return Err(ParamError::field(
                    "topics",
                    format!(
                        "names {} topics for {} wired inputs; give one per input, in wiring order",
                        topics.len(),
                        ctx.inputs.len()
                    ),
                ));
            }
            topics
        }
        None if ctx.sources.len() == ctx.inputs.len() => ctx.sources.clone(),
        None => (0..ctx.inputs.len()).map(|i| format!("input{i}")).collect(),
    };
    for (i, topic) in topics.iter().enumerate() {
        if !is_topic(topic) {
            return Err(ParamError::field(
                "topics",
                format!(
                    "topic `{topic}` is not one: use letters, digits, `_`, `-` and `.` (e.g. `ft.out`)"
                ),
            ));
        }
        if topics[..i].contains(topic) {
            return Err(ParamError::field(
                "topics",
                format!("topic `{topic}` is given twice; each input needs its own"),
            ));
        }
    }
    Ok(topics)
}

/// A channel to open: its topic, schema and metadata.
#[derive(Debug, Clone)]
pub struct ChannelSpec {
    /// What its messages are.
    pub body: BodyKind,
    /// The channel's topic: the edge's, with [`GAPS_SUFFIX`] for gaps.
    pub topic: String,
    /// The schema's name, `segflow.<body>:<topic>`.
    pub schema_name: String,
    /// The JSON Schema, as text.
    pub schema: String,
    /// The channel's metadata (`segflow.edge`, `segflow.kind`, …).
    pub metadata: BTreeMap<String, String>,
}

/// One JSON message, ready to write.
#[derive(Debug)]
pub struct JsonMessage<'a> {
    /// The edge's topic.
    pub topic: &'a str,
    /// The stream the message belongs to.
    pub stream: &'a str,
    /// The sample's or event's time, ns on the stream's clock (may be negative).
    pub time_ns: i64,
    /// When the batch was received (samples) or the event encoded, ns since the Unix epoch.
    pub publish_ns: i64,
    /// The message's batch sequence number (the rows of one batch share it).
    pub sequence: u32,
    /// The JSON object.
    pub json: &'a [u8],
}

/// Where a sink's JSON channels go: an MCAP file, a WebSocket server.
pub trait ChannelSink {
    /// A channel as the sink knows it once opened.
    type Channel;
    /// Opens a channel, on its first message.
    fn open(&mut self, spec: &ChannelSpec) -> Result<Self::Channel, NodeError>;
    /// Whether messages of `channel` are wanted now (a viewer nobody watches skips encoding).
    fn wants(&self, _channel: &Self::Channel) -> bool {
        true
    }
    /// Writes one message.
    fn write(&mut self, channel: &Self::Channel, message: &JsonMessage) -> Result<(), NodeError>;
}

/// A channel opened already: what it carries, and for samples the JSON keys of its channels.
struct Opened<C> {
    input: usize,
    body: BodyKind,
    stream: String,
    channels: Option<Arc<[Channel]>>,
    channel: C,
    /// `,"fx":` for each channel, escaped once.
    keys: Vec<String>,
}

/// Turns a sink's input messages into JSON messages on channels, opened on first use.
pub struct JsonChannels<C> {
    topics: Vec<String>,
    kinds: Vec<MessageKind>,
    /// What errors name: the sink's file or address.
    target: String,
    opened: Vec<Opened<C>>,
    /// The last channel used by each input, to skip the search for the next batch.
    last: Vec<Option<usize>>,
    line: String,
}

impl<C> JsonChannels<C> {
    /// Channels for inputs on `topics` carrying `kinds`; errors name `target`.
    pub fn new(topics: Vec<String>, kinds: Vec<MessageKind>, target: String) -> Self {
        JsonChannels {
            last: vec![None; topics.len()],
            topics,
            kinds,
            target,
            opened: Vec::new(),
            line: String::new(),
        }
    }

    /// The inputs' topics, in wiring order.
    pub fn topics(&self) -> &[String] {
        &self.topics
    }

    /// The inputs' message kinds, in wiring order.
    pub fn kinds(&self) -> &[MessageKind] {
        &self.kinds
    }

    /// Writes `msg` of `input` to `sink` as JSON messages; end-of-stream writes nothing.
    pub fn encode<S: ChannelSink<Channel = C>>(
        &mut self,
        sink: &mut S,
        input: usize,
        msg: &Message,
    ) -> Result<(), NodeError> {
        let Some(body) = BodyKind::of(&msg.body) else {
            return Ok(());
        };
        let sequence = msg.seq as u32;
        match &msg.body {
            Body::Samples(s) => {
                let ch = self.channel(sink, input, body, &msg.stream, Some(&s.channels))?;
                let (opened, topic) = (&self.opened[ch], &self.topics[input]);
                if !sink.wants(&opened.channel) {
                    return Ok(());
                }
                let line = &mut self.line;
                for (t, row) in s.rows() {
                    line.clear();
                    line.push_str("{\"t\":");
                    line.push_str(&seconds(t));
                    for (key, v) in opened.keys.iter().zip(row) {
                        line.push_str(key);
                        push_number(line, *v);
                    }
                    line.push('}');
                    let message = JsonMessage {
                        topic,
                        stream: &msg.stream,
                        time_ns: t,
                        publish_ns: s.recv_time_ns,
                        sequence,
                        json: line.as_bytes(),
                    };
                    sink.write(&opened.channel, &message)?;
                }
            }
            event => {
                let ch = self.channel(sink, input, body, &msg.stream, None)?;
                let (opened, topic) = (&self.opened[ch], &self.topics[input]);
                if !sink.wants(&opened.channel) {
                    return Ok(());
                }
                let (json, t) = event_json(event);
                let json = json.to_string();
                let message = JsonMessage {
                    topic,
                    stream: &msg.stream,
                    time_ns: t,
                    publish_ns: now_ns(),
                    sequence,
                    json: json.as_bytes(),
                };
                sink.write(&opened.channel, &message)?;
            }
        }
        Ok(())
    }

    /// The channel for a message of `body` on `input`, opened in `sink` on first use.
    fn channel<S: ChannelSink<Channel = C>>(
        &mut self,
        sink: &mut S,
        input: usize,
        body: BodyKind,
        stream: &str,
        channels: Option<&Arc<[Channel]>>,
    ) -> Result<usize, NodeError> {
        let same = |o: &Opened<C>| {
            o.input == input
                && o.body == body
                && o.stream == stream
                && match (&o.channels, channels) {
                    (Some(a), Some(b)) => Arc::ptr_eq(a, b) || a == b,
                    (None, None) => true,
                    _ => false,
                }
        };
        if let Some(i) = self.last[input].filter(|&i| same(&self.opened[i])) {
            return Ok(i);
        }
        if let Some(i) = self.opened.iter().position(same) {
            self.last[input] = Some(i);
            return Ok(i);
        }
        let topic = &self.topics[input];
        let mut keys = Vec::new();
        if let Some(channels) = channels {
            for (j, c) in channels.iter().enumerate() {
                if c.name == "t" || channels[..j].iter().any(|o| o.name == c.name) {
                    anyhow::bail!(
                        "{}: stream `{stream}` on topic `{topic}` has {} channel named `{}`; JSON messages need one field per channel name (rename with stream.select)",
                        self.target,
                        if c.name == "t" { "a" } else { "a second" },
                        c.name
                    );
                }
                keys.push(format!(",{}:", Value::from(c.name.clone())));
            }
        }
        let topic_name = match body {
            BodyKind::Gap => format!("{topic}{GAPS_SUFFIX}"),
            _ => topic.clone(),
        };
        let mut metadata = BTreeMap::from([
            (META_EDGE.to_owned(), topic.clone()),
            (META_KIND.to_owned(), self.kinds[input].name().to_owned()),
            (META_BODY.to_owned(), body.name().to_owned()),
            (META_STREAM.to_owned(), stream.to_owned()),
        ]);
        if let Some(channels) = channels {
            let list: Vec<Value> = channels
                .iter()
                .map(|c| json!({ "name": c.name, "unit": c.unit }))
                .collect();
            metadata.insert(META_CHANNELS.to_owned(), Value::from(list).to_string());
        }
        let spec = ChannelSpec {
            body,
            schema_name: format!("segflow.{}:{topic_name}", body.name()),
            schema: schema(body, stream, channels.map(|c| &c[..])).to_string(),
            topic: topic_name,
            metadata,
        };
        let channel = sink.open(&spec)?;
        self.opened.push(Opened {
            input,
            body,
            stream: stream.to_owned(),
            channels: channels.cloned(),
            channel,
            keys,
        });
        self.last[input] = Some(self.opened.len() - 1);
        Ok(self.opened.len() - 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_json_and_read_back_to_the_same_bits() {
        for v in [
            0.1,
            -0.0,
            1e-300,
            1e300,
            1.0 / 3.0,
            f64::MIN_POSITIVE,
            123456789.0,
        ] {
            let mut text = String::new();
            push_number(&mut text, v);
            let back: f64 = serde_json::from_str(&text).unwrap();
            assert_eq!(back.to_bits(), v.to_bits(), "{text}");
        }
        let mut text = String::new();
        for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            push_number(&mut text, v);
            text.push(' ');
        }
        assert_eq!(text, "null \"inf\" \"-inf\" ");
    }
}
