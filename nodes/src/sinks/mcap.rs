//! `sink.mcap`: every input, of any message kind, into one MCAP file that Foxglove opens and
//! `replay.mcap` plays back: one channel per input edge, JSON messages with a JSON Schema per
//! channel, zstd-compressed chunks.
//!
//! The layout (also what `replay.mcap` reads back):
//! - a metadata record `segflow.edges` maps every input's topic to its message kind, so an
//!   edge that carried nothing is still a port of the replay;
//! - each sample is one message on the edge's topic, `{"t": seconds, "<channel>": value, ...}`,
//!   logged at its timestamp (exact ns), published at the batch's receive time, its sequence
//!   the batch's sequence number (the rows of one batch share it, so the replay sends the same
//!   batches);
//! - each event is one message on the edge's topic with its fields and its exact times in ns;
//! - gaps go on `<topic>/gaps`, `{"from", "to", "from_ns", "to_ns", "reason"}`;
//! - channel metadata: `segflow.edge` (the topic), `segflow.kind` (the edge's message kind),
//!   `segflow.body` (what the messages are), `segflow.stream` (the stream name) and, for
//!   samples, `segflow.channels` (a JSON list of `{"name", "unit"}`).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Read};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use mcap::records::MessageHeader;
use segflow::message::{Body, Channel, now_ns};
use segflow::prelude::*;
use serde_json::{Value, json};

use super::{PartialFile, seconds};

/// Parameters of `sink.mcap`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// The MCAP file to write (parent folders are created). Foxglove opens it; `replay.mcap`
    /// plays it back, one output port per topic.
    #[schemars(extend("x-segflow-file" = "writes"))]
    pub path: PathBuf,
    /// The topic of each input, in wiring order (letters, digits, `_`, `-` and `.`); default
    /// the producer's `node.port` (`input0`, `input1`, … where the producers are unknown).
    #[serde(default)]
    pub topics: Option<Vec<String>>,
    /// Metadata records to store at the start of the file: record name → (key → text).
    /// `segflow record` stores the graph (`segflow.graph`) and the settings
    /// (`segflow.settings`) here.
    #[serde(default)]
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Uncompressed size a chunk is closed at, in KiB, 1 to 65536; default 1024. Chunks are
    /// also closed once a second, so a killed run loses at most the last second or chunk.
    #[serde(default = "default_chunk_kib")]
    #[schemars(range(min = 1, max = 65536))]
    pub chunk_kib: u64,
}

fn default_chunk_kib() -> u64 {
    1024
}

/// The metadata record that lists every recorded edge: topic → message kind.
pub const EDGES_RECORD: &str = "segflow.edges";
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

/// The longest a written message waits in an open chunk: a killed run loses at most this.
const FLUSH_EVERY: Duration = Duration::from_secs(1);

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

/// An MCAP channel written already: its id, and for samples the JSON keys of its channels.
struct Written {
    input: usize,
    body: BodyKind,
    stream: String,
    channels: Option<Arc<[Channel]>>,
    id: u16,
    /// `,"fx":` for each channel, escaped once.
    keys: Vec<String>,
}

/// The open file.
struct Recording {
    target: PartialFile,
    writer: mcap::Writer<BufWriter<File>>,
    last_flush: Instant,
}

/// The `sink.mcap` node.
pub struct SinkMcapNode {
    path: PathBuf,
    topics: Vec<String>,
    kinds: Vec<MessageKind>,
    metadata: BTreeMap<String, BTreeMap<String, String>>,
    chunk_bytes: u64,
    recording: Option<Recording>,
    /// Where the file ended up, once closed.
    closed: Option<PartialFile>,
    written: Vec<Written>,
    /// The last channel used by each input, to skip the search for the next batch.
    last: Vec<Option<usize>>,
    messages: u64,
    line: String,
}

impl NodeKind for SinkMcapNode {
    type Params = Params;
    const KIND: &'static str = "sink.mcap";
    const SUMMARY: &'static str = "Records every input (any message kind) into one MCAP file, one channel per edge, JSON messages that Foxglove plots.";
    const INPUTS: &'static [InputPort] = &[InputPort::list(
        "inputs",
        &[],
        "any streams and events, one MCAP topic each",
    )];
    const OUTPUTS: &'static [OutputPort] = &[];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        if params.path.as_os_str().is_empty() {
            return Err(ParamError::field(
                "path",
                "must name the MCAP file to write",
            ));
        }
        let topics = match params.topics {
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
        if params.metadata.contains_key(EDGES_RECORD) {
            return Err(ParamError::field(
                "metadata",
                format!("`{EDGES_RECORD}` is written by the sink itself; choose another name"),
            ));
        }
        Ok(SinkMcapNode {
            path: params.path,
            last: vec![None; topics.len()],
            topics,
            kinds: ctx.inputs.clone(),
            metadata: params.metadata,
            chunk_bytes: params.chunk_kib << 10,
            recording: None,
            closed: None,
            written: Vec::new(),
            messages: 0,
            line: String::new(),
        })
    }
}

/// Whether `topic` is usable as a topic and as a `replay.mcap` port: `[A-Za-z0-9_.-]+`.
pub fn is_topic(topic: &str) -> bool {
    !topic.is_empty()
        && topic
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'))
}

/// The options every segflow MCAP file is written with: zstd chunks of about 1 MiB,
/// compressed on the sink's own thread (a recorder must not take the other cores).
pub fn write_options() -> mcap::WriteOptions {
    mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_threads(0)
        .library(concat!("segflow ", env!("CARGO_PKG_VERSION")))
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

impl SinkMcapNode {
    /// The channel for a message of `body` on `input`, added to the file on first use.
    fn channel(
        &mut self,
        input: usize,
        body: BodyKind,
        stream: &str,
        channels: Option<&Arc<[Channel]>>,
    ) -> Result<usize, NodeError> {
        let same = |w: &Written| {
            w.input == input
                && w.body == body
                && w.stream == stream
                && match (&w.channels, channels) {
                    (Some(a), Some(b)) => Arc::ptr_eq(a, b) || a == b,
                    (None, None) => true,
                    _ => false,
                }
        };
        if let Some(i) = self.last[input].filter(|&i| same(&self.written[i])) {
            return Ok(i);
        }
        if let Some(i) = self.written.iter().position(same) {
            self.last[input] = Some(i);
            return Ok(i);
        }
        let topic = &self.topics[input];
        let mut keys = Vec::new();
        if let Some(channels) = channels {
            for (j, c) in channels.iter().enumerate() {
                if c.name == "t" || channels[..j].iter().any(|o| o.name == c.name) {
                    anyhow::bail!(
                        "{}: stream `{stream}` on topic `{topic}` has {} channel named `{}`; MCAP messages need one field per channel name (rename with stream.select)",
                        self.path.display(),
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
        let schema = schema(body, stream, channels.map(|c| &c[..]));
        let recording = self.recording.as_mut().expect("started");
        let partial = recording.target.partial().display().to_string();
        let in_file = |e: mcap::McapError| anyhow::anyhow!("writing {partial}: {e}");
        let schema_id = recording
            .writer
            .add_schema(
                &format!("segflow.{}:{topic_name}", body.name()),
                "jsonschema",
                schema.to_string().as_bytes(),
            )
            .map_err(in_file)?;
        let id = recording
            .writer
            .add_channel(schema_id, &topic_name, "json", &metadata)
            .map_err(in_file)?;
        self.written.push(Written {
            input,
            body,
            stream: stream.to_owned(),
            channels: channels.cloned(),
            id,
            keys,
        });
        self.last[input] = Some(self.written.len() - 1);
        Ok(self.written.len() - 1)
    }

    fn write(&mut self, header: &MessageHeader, data: &[u8]) -> Result<(), NodeError> {
        let recording = self.recording.as_mut().expect("started");
        recording
            .writer
            .write_to_known_channel(header, data)
            .map_err(|e| {
                anyhow::anyhow!("writing {}: {e}", recording.target.partial().display())
            })?;
        self.messages += 1;
        Ok(())
    }

    /// Finishes the file (summary and footer: complete and readable) and hands it to `place`.
    fn close(
        &mut self,
        place: fn(&mut PartialFile, &File) -> Result<(), NodeError>,
    ) -> Result<(), NodeError> {
        let Some(Recording {
            mut target,
            mut writer,
            ..
        }) = self.recording.take()
        else {
            return Ok(());
        };
        let partial = target.partial().display().to_string();
        writer
            .finish()
            .map_err(|e| anyhow::anyhow!("writing {partial}: {e}"))?;
        let file = writer
            .into_inner()
            .into_inner()
            .map_err(|e| anyhow::anyhow!("writing {partial}: {}", e.error()))?;
        place(&mut target, &file)?;
        self.closed = Some(target);
        Ok(())
    }
}

impl Node for SinkMcapNode {
    fn start(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        let (target, file) = PartialFile::create(&self.path)?;
        let partial = target.partial().display().to_string();
        let in_file = |e: mcap::McapError| anyhow::anyhow!("writing {partial}: {e}");
        let mut writer = write_options()
            .chunk_size(Some(self.chunk_bytes))
            .create(BufWriter::with_capacity(1 << 16, file))
            .map_err(in_file)?;
        let edges = self
            .topics
            .iter()
            .zip(&self.kinds)
            .map(|(t, k)| (t.clone(), k.name().to_owned()))
            .collect();
        let records =
            std::iter::once((EDGES_RECORD.to_owned(), edges)).chain(self.metadata.clone());
        for (name, metadata) in records {
            writer
                .write_metadata(&mcap::records::Metadata { name, metadata })
                .map_err(in_file)?;
        }
        self.recording = Some(Recording {
            target,
            writer,
            last_flush: Instant::now(),
        });
        Ok(())
    }

    fn process(&mut self, input: usize, msg: Message, _out: &mut Outputs) -> Result<(), NodeError> {
        let Some(body) = BodyKind::of(&msg.body) else {
            return Ok(());
        };
        let sequence = msg.seq as u32;
        match &msg.body {
            Body::Samples(s) => {
                let ch = self.channel(input, body, &msg.stream, Some(&s.channels))?;
                let id = self.written[ch].id;
                let publish_time = s.recv_time_ns.max(0) as u64;
                let mut line = std::mem::take(&mut self.line);
                for (t, row) in s.rows() {
                    let Ok(log_time) = u64::try_from(t) else {
                        anyhow::bail!(
                            "{}: stream `{}` on topic `{}` has a sample at t = {} s; MCAP log times cannot be negative",
                            self.path.display(),
                            msg.stream,
                            self.topics[input],
                            seconds(t)
                        );
                    };
                    line.clear();
                    line.push_str("{\"t\":");
                    line.push_str(&seconds(t));
                    for (key, v) in self.written[ch].keys.iter().zip(row) {
                        line.push_str(key);
                        push_number(&mut line, *v);
                    }
                    line.push('}');
                    let header = MessageHeader {
                        channel_id: id,
                        sequence,
                        log_time,
                        publish_time,
                    };
                    self.write(&header, line.as_bytes())?;
                }
                self.line = line;
            }
            event => {
                let ch = self.channel(input, body, &msg.stream, None)?;
                let (json, t) = event_json(event);
                let header = MessageHeader {
                    channel_id: self.written[ch].id,
                    sequence,
                    log_time: t.max(0) as u64,
                    publish_time: now_ns().max(0) as u64,
                };
                self.write(&header, json.to_string().as_bytes())?;
            }
        }
        let recording = self.recording.as_mut().expect("started");
        if recording.last_flush.elapsed() > FLUSH_EVERY {
            // Ends the chunk: everything so far is readable even if the process is killed.
            recording.writer.flush().map_err(|e| {
                anyhow::anyhow!("writing {}: {e}", recording.target.partial().display())
            })?;
            recording.last_flush = Instant::now();
        }
        Ok(())
    }

    fn finish(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        self.close(PartialFile::commit)
    }

    fn abandon(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        self.close(PartialFile::keep_aside)
    }

    fn summary(&self) -> Option<String> {
        let place = match (&self.closed, &self.recording) {
            (Some(target), _) => target.place(),
            (None, Some(r)) => r.target.place(),
            (None, None) => self.path.display().to_string(),
        };
        Some(format!(
            "wrote {} messages on {} topics to {place}",
            self.messages,
            self.topics.len()
        ))
    }
}

/// Refuses a file that does not start as an MCAP file does; leaves it at its start.
pub fn check_magic(file: &mut File, path: &Path) -> anyhow::Result<()> {
    use std::io::{Seek, SeekFrom};
    let mut magic = [0; 8];
    let starts = file.read_exact(&mut magic).is_ok() && magic == mcap::MAGIC;
    anyhow::ensure!(starts, "{} is not an MCAP file", path.display());
    file.seek(SeekFrom::Start(0))?;
    Ok(())
}

/// What [`recover`] saved.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recovered {
    /// Messages copied.
    pub messages: u64,
    /// Metadata records copied.
    pub metadata: u64,
    /// Why reading stopped before the end of a complete file, if it did (the cut in a file
    /// whose writer was killed).
    pub stopped: Option<String>,
}

/// Copies everything readable of an MCAP file whose writer was killed (no summary, maybe half
/// a chunk at the end) into a complete file at `output`: its schemas, channels and metadata,
/// and its messages up to the last whole chunk.
pub fn recover(input: &Path, output: &Path) -> anyhow::Result<Recovered> {
    use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let mut file = segflow::files::open_regular(input)
        .map_err(|e| anyhow::anyhow!("cannot open {}: {e}", input.display()))?;
    check_magic(&mut file, input)?;
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_record_length_limit(segflow::files::READ_WHOLE_LIMIT as usize),
    );
    let (mut target, out) = PartialFile::create(output)?;
    let partial = target.partial().display().to_string();
    let in_output = |e: mcap::McapError| anyhow::anyhow!("writing {partial}: {e}");
    let mut writer = write_options()
        .create(BufWriter::new(out))
        .map_err(in_output)?;
    let mut done = Recovered {
        messages: 0,
        metadata: 0,
        stopped: None,
    };
    // Schema and channel ids in the input → ids in the output.
    let mut schemas: HashMap<u16, u16> = HashMap::new();
    let mut channels: HashMap<u16, u16> = HashMap::new();
    while let Some(event) = reader.next_event() {
        let record = match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let read = file
                    .read(reader.insert(need))
                    .map_err(|e| anyhow::anyhow!("reading {}: {e}", input.display()))?;
                reader.notify_read(read);
                continue;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => mcap::parse_record(opcode, data),
            Err(e) => Err(e),
        };
        let record = match record {
            Ok(record) => record,
            Err(e) => {
                done.stopped = Some(e.to_string());
                break;
            }
        };
        match record {
            mcap::records::Record::Schema { header, data } => {
                let id = writer
                    .add_schema(&header.name, &header.encoding, &data)
                    .map_err(in_output)?;
                schemas.insert(header.id, id);
            }
            mcap::records::Record::Channel(c) => {
                let schema = match c.schema_id {
                    0 => 0,
                    id => *schemas.get(&id).ok_or_else(|| {
                        anyhow::anyhow!(
                            "{}: channel `{}` names schema {id}, which comes nowhere before it",
                            input.display(),
                            c.topic
                        )
                    })?,
                };
                let id = writer
                    .add_channel(schema, &c.topic, &c.message_encoding, &c.metadata)
                    .map_err(in_output)?;
                channels.insert(c.id, id);
            }
            mcap::records::Record::Message { header, data } => {
                let channel_id = *channels.get(&header.channel_id).ok_or_else(|| {
                    anyhow::anyhow!(
                        "{}: a message names channel {}, which comes nowhere before it",
                        input.display(),
                        header.channel_id
                    )
                })?;
                writer
                    .write_to_known_channel(
                        &MessageHeader {
                            channel_id,
                            ..header
                        },
                        &data,
                    )
                    .map_err(in_output)?;
                done.messages += 1;
            }
            mcap::records::Record::Metadata(m) => {
                writer.write_metadata(&m).map_err(in_output)?;
                done.metadata += 1;
            }
            // The summary, indexes and footer are written anew; the end of the data section
            // is where a complete file's messages end.
            mcap::records::Record::DataEnd(_) => break,
            _ => {}
        }
    }
    writer.finish().map_err(in_output)?;
    let out = writer
        .into_inner()
        .into_inner()
        .map_err(|e| anyhow::anyhow!("writing {partial}: {}", e.error()))?;
    target.commit(&out)?;
    Ok(done)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn context(inputs: &[MessageKind]) -> BuildContext {
        BuildContext {
            node_id: "rec".into(),
            graph: "g".into(),
            inputs: inputs.to_vec(),
            sources: Vec::new(),
            bus: None,
        }
    }

    fn params(path: &Path, topics: Option<&[&str]>) -> Params {
        Params {
            path: path.to_owned(),
            topics: topics.map(|t| t.iter().map(|s| s.to_string()).collect()),
            metadata: BTreeMap::new(),
            chunk_kib: default_chunk_kib(),
        }
    }

    #[test]
    fn topics_are_checked_against_the_inputs() {
        let ctx = context(&[MessageKind::Samples, MessageKind::ChangePoints]);
        let path = Path::new("x.mcap");
        let err = |topics: &[&str]| {
            SinkMcapNode::build(params(path, Some(topics)), &ctx)
                .err()
                .map(|e| (e.field.unwrap_or_default(), e.message))
                .expect("refused")
        };
        let (field, message) = err(&["ft.out"]);
        assert_eq!(field, "topics");
        assert!(message.contains("1 topics for 2 wired inputs"), "{message}");
        assert!(err(&["ft.out", "ft.out"]).1.contains("given twice"));
        assert!(err(&["ft.out", "a b"]).1.contains("is not one"));
        let node = SinkMcapNode::build(params(path, None), &ctx).unwrap();
        assert_eq!(node.topics, ["input0", "input1"]);
        let wired = BuildContext {
            sources: vec!["ft.out".into(), "det.out".into()],
            ..ctx
        };
        let node = SinkMcapNode::build(params(path, None), &wired).unwrap();
        assert_eq!(
            node.topics,
            ["ft.out", "det.out"],
            "named after their producers"
        );
    }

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

    /// The error of a started sink given one sample on `channels` at `t_ns`.
    fn refusal(channels: &[Channel], t_ns: i64) -> String {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        let ctx = context(&[MessageKind::Samples]);
        let mut sink = SinkMcapNode::build(params(&path, Some(&["s.out"])), &ctx).unwrap();
        let mut out = Outputs::collecting(SinkMcapNode::OUTPUTS);
        sink.start(&mut out).unwrap();
        let samples = Samples {
            recv_time_ns: 0,
            channels: channels.to_vec().into(),
            timestamps_ns: vec![t_ns],
            values: vec![1.0; channels.len()],
        };
        sink.process(0, Message::new("s", Body::Samples(samples)), &mut out)
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn a_channel_named_t_or_twice_is_refused_with_its_name() {
        let err = refusal(&[Channel::new("t", "s")], 0);
        assert!(err.contains("a channel named `t`"), "{err}");
        let err = refusal(&[Channel::new("x", "N"), Channel::new("x", "m")], 0);
        assert!(err.contains("a second channel named `x`"), "{err}");
    }

    #[test]
    fn a_negative_sample_time_is_refused() {
        let err = refusal(&[Channel::new("x", "")], -1_500_000_000);
        assert!(
            err.contains("a sample at t = -1.5 s; MCAP log times cannot be negative"),
            "{err}"
        );
    }

    #[test]
    fn recover_refuses_a_file_that_is_not_mcap_and_writes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let (input, output) = (dir.path().join("x.csv"), dir.path().join("x.mcap"));
        std::fs::write(&input, "t,x\n0,1\n").unwrap();
        let err = recover(&input, &output).unwrap_err();
        assert!(
            err.to_string().ends_with("x.csv is not an MCAP file"),
            "{err}"
        );
        assert!(!output.exists() && !super::super::partial_path(&output).exists());
    }
}
