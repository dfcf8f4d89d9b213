//! `replay.mcap`: plays a recording of `sink.mcap` (or `segflow record`) back into a graph,
//! one output port per recorded edge, named after its topic (`ft.out`: wire it as
//! `rec.ft.out`), in the order the recorder received the messages, with the recorded batches,
//! timestamps and values bit for bit; fast or at recorded pace.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::sans_io::LinearReaderOptions;
use segflow::message::{ChangePoint, ClusterLabel, Gap, Segment};
use segflow::prelude::*;
use serde::de::{self, DeserializeSeed, Deserializer, MapAccess, Visitor};

use super::{Pace, Pacer};
use crate::sinks::json_channels::{
    BodyKind, META_BODY, META_CHANNELS, META_EDGE, META_STREAM, message_kind,
};
use crate::sinks::mcap::{EDGES_RECORD, check_magic};

/// Parameters of `replay.mcap`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// The MCAP file, as `sink.mcap` or `segflow record` wrote it. One output port per
    /// recorded topic, named as the topic (`ft.out`, wired as `rec.ft.out`); a wiring to another
    /// is refused with the list.
    #[schemars(extend("x-segflow-file" = "reads"))]
    pub path: PathBuf,
    /// `fast` or `recorded`; default `fast`.
    #[serde(default)]
    pub pace: Pace,
}

/// The recorded edges, topic and message kind, in topic order: the node's output ports.
pub fn recorded_edges(path: &Path) -> anyhow::Result<Vec<DeclaredOutput>> {
    let mut file = segflow::files::open_regular(path)
        .map_err(|e| anyhow::anyhow!("cannot open {}: {e}", path.display()))?;
    check_magic(&mut file, path)?;
    // A file whose writer was killed has no footer: its end is not one.
    let Some(summary) = read_summary(&mut file).ok().flatten() else {
        anyhow::bail!(
            "{} has no summary: its recording was cut short (the recorder was killed); `segflow recover {} --out FIXED.mcap` rewrites what it holds as a complete file",
            path.display(),
            path.display()
        );
    };
    let index = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == EDGES_RECORD)
        .ok_or_else(|| {
            anyhow::anyhow!(
                "{} is not a segflow recording: it has no `{EDGES_RECORD}` metadata record",
                path.display()
            )
        })?;
    let edges = read_metadata(&mut file, index.offset, index.length)
        .map_err(|e| anyhow::anyhow!("{}: `{EDGES_RECORD}`: {e}", path.display()))?;
    edges
        .into_iter()
        .map(|(topic, kind)| {
            let kind = message_kind(&kind).ok_or_else(|| {
                anyhow::anyhow!(
                    "{}: `{EDGES_RECORD}` gives topic `{topic}` the message kind `{kind}`, which segflow does not know",
                    path.display()
                )
            })?;
            Ok(DeclaredOutput { port: topic, kind })
        })
        .collect()
}

/// The summary section, found from the footer; `None` when the file has none.
fn read_summary(file: &mut File) -> mcap::McapResult<Option<mcap::Summary>> {
    use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
    let size = file.metadata()?.len();
    let mut reader = SummaryReader::new_with_options(
        SummaryReaderOptions::default()
            .with_file_size(size)
            .with_record_length_limit(segflow::files::READ_WHOLE_LIMIT as usize),
    );
    while let Some(event) = reader.next_event() {
        match event? {
            SummaryReadEvent::ReadRequest(need) => {
                let read = file.read(reader.insert(need))?;
                reader.notify_read(read);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let at = file.seek(to)?;
                reader.notify_seeked(at);
            }
        }
    }
    Ok(reader.finish())
}

/// The metadata record at `offset` (opcode, length, then the record).
fn read_metadata(
    file: &mut File,
    offset: u64,
    length: u64,
) -> anyhow::Result<std::collections::BTreeMap<String, String>> {
    anyhow::ensure!(
        (9..=segflow::files::READ_WHOLE_LIMIT).contains(&length),
        "its index gives it {length} bytes"
    );
    let mut bytes = vec![0; length as usize];
    file.seek(SeekFrom::Start(offset))?;
    file.read_exact(&mut bytes)?;
    match mcap::parse_record(bytes[0], &bytes[9..])? {
        mcap::records::Record::Metadata(m) => Ok(m.metadata),
        _ => anyhow::bail!("its index points at another kind of record"),
    }
}

/// How to turn one MCAP channel's messages back into messages on a port.
struct Decoder {
    port: usize,
    body: BodyKind,
    stream: String,
    channels: Arc<[Channel]>,
    /// Channel name → position in the stream.
    fields: HashMap<String, usize>,
}

impl Decoder {
    fn new(channel: &mcap::Channel<'_>, ports: &[DeclaredOutput]) -> anyhow::Result<Self> {
        let meta = |key: &str| {
            channel.metadata.get(key).ok_or_else(|| {
                anyhow::anyhow!(
                    "channel `{}` has no `{key}` metadata: not written by sink.mcap",
                    channel.topic
                )
            })
        };
        let edge = meta(META_EDGE)?;
        let port = ports.iter().position(|p| &p.port == edge).ok_or_else(|| {
            anyhow::anyhow!(
                "channel `{}` belongs to edge `{edge}`, which `{EDGES_RECORD}` does not list",
                channel.topic
            )
        })?;
        let body = BodyKind::from_name(meta(META_BODY)?).ok_or_else(|| {
            anyhow::anyhow!(
                "channel `{}` carries `{}`, which segflow does not know",
                channel.topic,
                channel.metadata[META_BODY]
            )
        })?;
        let channels: Arc<[Channel]> = match body {
            BodyKind::Samples => {
                let list: Vec<Channel> =
                    serde_json::from_str(meta(META_CHANNELS)?).map_err(|e| {
                        anyhow::anyhow!("channel `{}`: `{META_CHANNELS}`: {e}", channel.topic)
                    })?;
                list.into()
            }
            _ => Vec::new().into(),
        };
        let fields = channels
            .iter()
            .enumerate()
            .map(|(i, c)| (c.name.clone(), i))
            .collect();
        Ok(Decoder {
            port,
            body,
            stream: meta(META_STREAM)?.clone(),
            channels,
            fields,
        })
    }
}

/// A value field: a number, `null` (NaN) or `"inf"`/`"-inf"`/`"NaN"`.
struct Number(f64);

impl<'de> serde::Deserialize<'de> for Number {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = Number;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a number, null, \"inf\" or \"-inf\"")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<Number, E> {
                Ok(Number(v))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Number, E> {
                Ok(Number(v as f64))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Number, E> {
                Ok(Number(v as f64))
            }
            fn visit_unit<E: de::Error>(self) -> Result<Number, E> {
                Ok(Number(f64::NAN))
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<Number, E> {
                match v {
                    "inf" => Ok(Number(f64::INFINITY)),
                    "-inf" => Ok(Number(f64::NEG_INFINITY)),
                    "NaN" => Ok(Number(f64::NAN)),
                    _ => Err(E::invalid_value(de::Unexpected::Str(v), &self)),
                }
            }
        }
        d.deserialize_any(V)
    }
}

/// One sample message into `row` (channel order), without allocating.
struct Row<'a> {
    fields: &'a HashMap<String, usize>,
    row: &'a mut [f64],
    seen: &'a mut [bool],
}

/// A key of a sample message: the position of its channel, or `None` for `t`.
struct Key<'a>(&'a HashMap<String, usize>);

impl Visitor<'_> for Key<'_> {
    type Value = Option<usize>;
    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("`t` or a channel name")
    }
    fn visit_str<E: de::Error>(self, v: &str) -> Result<Option<usize>, E> {
        match self.0.get(v) {
            Some(&i) => Ok(Some(i)),
            None if v == "t" => Ok(None),
            None => Err(E::custom(format!("unknown channel `{v}`"))),
        }
    }
}

impl<'de> DeserializeSeed<'de> for Key<'_> {
    type Value = Option<usize>;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<Option<usize>, D::Error> {
        d.deserialize_str(self)
    }
}

impl<'de> Visitor<'de> for Row<'_> {
    type Value = ();
    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("an object of `t` and one value per channel")
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        self.seen.fill(false);
        while let Some(key) = map.next_key_seed(Key(self.fields))? {
            match key {
                Some(i) => {
                    self.row[i] = map.next_value::<Number>()?.0;
                    self.seen[i] = true;
                }
                None => {
                    map.next_value::<de::IgnoredAny>()?;
                }
            }
        }
        if let Some(missing) = self.seen.iter().position(|s| !s) {
            let name = self.fields.iter().find(|(_, i)| **i == missing);
            return Err(de::Error::custom(format!(
                "no value for channel `{}`",
                name.map_or("?", |(n, _)| n.as_str())
            )));
        }
        Ok(())
    }
}

impl<'de> DeserializeSeed<'de> for Row<'_> {
    type Value = ();
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_map(self)
    }
}

#[derive(serde::Deserialize)]
struct ChangePointJson {
    t_ns: i64,
    index: u64,
    score: Number,
    probability: Number,
}

#[derive(serde::Deserialize)]
struct SegmentJson {
    start_ns: i64,
    end_ns: i64,
    start_index: u64,
    end_index: u64,
    label: String,
}

#[derive(serde::Deserialize)]
struct ClusterLabelJson {
    start_ns: i64,
    end_ns: i64,
    cluster: i64,
    label: String,
}

#[derive(serde::Deserialize)]
struct GapJson {
    from_ns: i64,
    to_ns: i64,
    reason: String,
}

type Messages = mcap::io::MessageReader<BufReader<File>>;

/// The `replay.mcap` node.
pub struct ReplayMcapNode {
    params: Params,
    ports: Vec<DeclaredOutput>,
    messages: Option<Messages>,
    decoders: HashMap<u16, Decoder>,
    /// A record read past the end of a batch: the first of the next message.
    lookahead: Option<mcap::Message<'static>>,
    pacer: Pacer,
    /// The port of the batch the pacer holds.
    held_port: usize,
    /// The stream name of the batch the pacer holds.
    held_stream: String,
    seen: Vec<bool>,
    sent: u64,
    events: u64,
}

impl NodeKind for ReplayMcapNode {
    type Params = Params;
    const KIND: &'static str = "replay.mcap";
    const SUMMARY: &'static str = "Plays an MCAP recording of sink.mcap back, one output port per recorded edge (its topic, e.g. ft.out), fast or at recorded pace.";
    const INPUTS: &'static [InputPort] = &[];
    const OUTPUTS: &'static [OutputPort] = &[];
    const OUTPUTS_FROM_PARAMS: bool = true;

    fn outputs_for(params: &Params) -> Option<Vec<DeclaredOutput>> {
        // Unknown when the file cannot be read: `build` reports why, not the wirings.
        recorded_edges(&params.path).ok()
    }

    fn build(params: Params, _ctx: &BuildContext) -> Result<Self, ParamError> {
        if params.path.as_os_str().is_empty() {
            return Err(ParamError::field("path", "must name an MCAP file"));
        }
        let ports = recorded_edges(&params.path)
            .map_err(|e| ParamError::field("path", format!("{e:#}")))?;
        Ok(ReplayMcapNode {
            params,
            ports,
            messages: None,
            decoders: HashMap::new(),
            lookahead: None,
            pacer: Pacer::default(),
            held_port: 0,
            held_stream: String::new(),
            seen: Vec::new(),
            sent: 0,
            events: 0,
        })
    }
}

impl ReplayMcapNode {
    /// The next record of the file, if any.
    fn next_record(&mut self) -> Result<Option<mcap::Message<'static>>, NodeError> {
        if let Some(m) = self.lookahead.take() {
            return Ok(Some(m));
        }
        let messages = self.messages.as_mut().expect("started");
        messages
            .next()
            .transpose()
            .map_err(|e| anyhow::anyhow!("reading {}: {e}", self.params.path.display()))
    }

    fn decoder(&mut self, channel: &mcap::Channel<'_>) -> Result<&Decoder, NodeError> {
        if !self.decoders.contains_key(&channel.id) {
            let decoder = Decoder::new(channel, &self.ports)
                .map_err(|e| anyhow::anyhow!("{}: {e}", self.params.path.display()))?;
            self.decoders.insert(channel.id, decoder);
        }
        Ok(&self.decoders[&channel.id])
    }

    /// The next message to send and its port: a whole recorded batch of samples, or an event.
    fn next_message(&mut self) -> Result<Option<(usize, Message)>, NodeError> {
        let Some(first) = self.next_record()? else {
            return Ok(None);
        };
        let path = self.params.path.display().to_string();
        let at = |m: &mcap::Message<'_>, e: &dyn std::fmt::Display| {
            anyhow::anyhow!(
                "{path}: topic `{}`, message logged at {} ns: {e}",
                m.channel.topic,
                m.log_time
            )
        };
        let decoder = self.decoder(&first.channel)?;
        let (port, stream) = (decoder.port, decoder.stream.clone());
        let body = match decoder.body {
            BodyKind::Samples => {
                let mut batch = Samples {
                    recv_time_ns: first.publish_time.min(i64::MAX as u64) as i64,
                    channels: decoder.channels.clone(),
                    timestamps_ns: Vec::new(),
                    values: Vec::new(),
                };
                let (channel, sequence) = (first.channel.id, first.sequence);
                let mut record = Some(first);
                while let Some(m) = record {
                    if m.channel.id != channel || m.sequence != sequence {
                        self.lookahead = Some(m);
                        break;
                    }
                    let decoder = &self.decoders[&channel];
                    let Ok(t) = i64::try_from(m.log_time) else {
                        return Err(at(&m, &"the log time is beyond the ns range of segflow"));
                    };
                    let width = decoder.channels.len();
                    let start = batch.values.len();
                    batch.values.resize(start + width, f64::NAN);
                    self.seen.resize(width, false);
                    let row = Row {
                        fields: &decoder.fields,
                        row: &mut batch.values[start..],
                        seen: &mut self.seen,
                    };
                    row.deserialize(&mut serde_json::Deserializer::from_slice(&m.data))
                        .map_err(|e| at(&m, &e))?;
                    batch.timestamps_ns.push(t);
                    record = self.next_record()?;
                }
                Body::Samples(batch)
            }
            kind => {
                let parsed = match kind {
                    BodyKind::ChangePoint => serde_json::from_slice::<ChangePointJson>(&first.data)
                        .map(|c| {
                            Body::ChangePoint(ChangePoint {
                                t_ns: c.t_ns,
                                index: c.index,
                                score: c.score.0,
                                probability: c.probability.0,
                            })
                        }),
                    BodyKind::Segment => {
                        serde_json::from_slice::<SegmentJson>(&first.data).map(|s| {
                            Body::Segment(Segment {
                                start_ns: s.start_ns,
                                end_ns: s.end_ns,
                                start_index: s.start_index,
                                end_index: s.end_index,
                                label: s.label,
                            })
                        })
                    }
                    BodyKind::ClusterLabel => {
                        serde_json::from_slice::<ClusterLabelJson>(&first.data).map(|c| {
                            Body::ClusterLabel(ClusterLabel {
                                start_ns: c.start_ns,
                                end_ns: c.end_ns,
                                cluster: c.cluster,
                                label: c.label,
                            })
                        })
                    }
                    BodyKind::Gap | BodyKind::Samples => {
                        serde_json::from_slice::<GapJson>(&first.data).map(|g| {
                            Body::Gap(Gap {
                                from_ns: g.from_ns,
                                to_ns: g.to_ns,
                                reason: g.reason,
                            })
                        })
                    }
                };
                parsed.map_err(|e| at(&first, &e))?
            }
        };
        Ok(Some((port, Message::new(stream, body))))
    }
}

impl Node for ReplayMcapNode {
    fn start(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        let file = segflow::files::open_regular(&self.params.path)
            .map_err(|e| anyhow::anyhow!("cannot open {}: {e}", self.params.path.display()))?;
        self.messages = Some(mcap::io::MessageReader::new_with_options(
            BufReader::with_capacity(1 << 16, file),
            LinearReaderOptions::default()
                .with_record_length_limit(segflow::files::READ_WHOLE_LIMIT as usize),
        ));
        Ok(())
    }

    fn produce(&mut self, out: &mut Outputs) -> Result<Flow, NodeError> {
        let (port, msg) = match self.pacer.held() {
            Some(held) => {
                let stream = self.held_stream.clone();
                (self.held_port, Message::new(stream, Body::Samples(held)))
            }
            None => match self.next_message()? {
                Some(next) => next,
                None => return Ok(Flow::Finished),
            },
        };
        match msg.body {
            Body::Samples(batch) => {
                if let Some(batch) = self.pacer.due(self.params.pace, batch) {
                    self.sent += batch.len() as u64;
                    out.send(port, Message::new(msg.stream, Body::Samples(batch)));
                } else {
                    self.held_port = port;
                    self.held_stream = msg.stream;
                }
            }
            _ => {
                self.events += 1;
                out.send(port, msg);
            }
        }
        Ok(Flow::Continue)
    }

    fn finish(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        // Stopped while a batch waited for its time: what was due goes out.
        if let Some(batch) = self.pacer.due_now() {
            self.sent += batch.len() as u64;
            let stream = std::mem::take(&mut self.held_stream);
            out.send(self.held_port, Message::new(stream, Body::Samples(batch)));
        }
        Ok(())
    }

    fn summary(&self) -> Option<String> {
        Some(format!(
            "sent {} samples and {} events on {} topics from {}",
            self.sent,
            self.events,
            self.ports.len(),
            self.params.path.display()
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sinks::json_channels::META_KIND;
    use crate::sinks::mcap::write_options;
    use std::collections::BTreeMap;

    /// A file with `segflow.edges` naming `x.out`, one channel with `metadata`, and one
    /// message `data`.
    fn file_with(dir: &Path, metadata: BTreeMap<String, String>, data: &str) -> PathBuf {
        let path = dir.join("hand.mcap");
        let file = std::io::BufWriter::new(File::create(&path).unwrap());
        let mut w = write_options().create(file).unwrap();
        w.write_metadata(&mcap::records::Metadata {
            name: EDGES_RECORD.into(),
            metadata: BTreeMap::from([("x.out".into(), "samples".into())]),
        })
        .unwrap();
        let channel = w.add_channel(0, "x.out", "json", &metadata).unwrap();
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: 0,
            log_time: 8_000_000,
            publish_time: 0,
        };
        w.write_to_known_channel(&header, data.as_bytes()).unwrap();
        w.finish().unwrap();
        path
    }

    fn samples_channel() -> BTreeMap<String, String> {
        BTreeMap::from([
            (META_EDGE.into(), "x.out".into()),
            (META_KIND.into(), "samples".into()),
            (META_BODY.into(), "samples".into()),
            (META_STREAM.into(), "x".into()),
            (META_CHANNELS.into(), r#"[{"name":"a","unit":"N"}]"#.into()),
        ])
    }

    /// Plays the file; the first error.
    fn play(path: &Path) -> Result<Vec<Message>, String> {
        let params = Params {
            path: path.to_owned(),
            pace: Pace::Fast,
        };
        let ctx = BuildContext {
            node_id: "rec".into(),
            graph: "g".into(),
            inputs: Vec::new(),
            sources: Vec::new(),
            bus: None,
        };
        let mut node = ReplayMcapNode::build(params.clone(), &ctx).map_err(|e| e.message)?;
        let ports = ReplayMcapNode::outputs_for(&params).unwrap();
        let mut out = Outputs::collecting_declared(&ports);
        node.start(&mut out).map_err(|e| e.to_string())?;
        while node.produce(&mut out).map_err(|e| e.to_string())? == Flow::Continue {}
        Ok(out.take(0))
    }

    #[test]
    fn a_sample_comes_back_with_its_channels_time_and_value() {
        let dir = tempfile::tempdir().unwrap();
        let path = file_with(dir.path(), samples_channel(), r#"{"t":0.008,"a":"-inf"}"#);
        let sent = play(&path).unwrap();
        let Body::Samples(s) = &sent[0].body else {
            panic!("{sent:?}")
        };
        assert_eq!(s.channels[..], [Channel::new("a", "N")]);
        assert_eq!(s.timestamps_ns, [8_000_000]);
        assert_eq!(s.values, [f64::NEG_INFINITY]);
        assert_eq!(sent[0].stream, "x");
    }

    #[test]
    fn bad_messages_and_channels_are_refused_with_the_topic_and_time() {
        let dir = tempfile::tempdir().unwrap();
        let cases = [
            (
                samples_channel(),
                r#"{"t":0.008,"a":"lots"}"#,
                "topic `x.out`, message logged at 8000000 ns: invalid value: string \"lots\"",
            ),
            (
                samples_channel(),
                r#"{"t":0.008,"b":1.0}"#,
                "unknown channel `b`",
            ),
            (
                samples_channel(),
                r#"{"t":0.008}"#,
                "no value for channel `a`",
            ),
            (
                samples_channel(),
                "not json",
                "topic `x.out`, message logged at 8000000 ns",
            ),
            (
                BTreeMap::new(),
                "{}",
                "channel `x.out` has no `segflow.edge` metadata: not written by sink.mcap",
            ),
        ];
        for (metadata, data, says) in cases {
            let path = file_with(dir.path(), metadata, data);
            let err = play(&path).unwrap_err();
            assert!(err.contains(says), "{data}: {err}");
        }
    }
}
