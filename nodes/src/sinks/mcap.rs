//! `sink.mcap`: every input, of any message kind, into one MCAP file that Foxglove opens and
//! `replay.mcap` plays back: one channel per input edge, JSON messages with a JSON Schema per
//! channel, zstd-compressed chunks.
//!
//! The layout (also what `replay.mcap` reads back) is the JSON layout of
//! [`super::json_channels`], plus:
//! - a metadata record `segflow.edges` maps every input's topic to its message kind, so an
//!   edge that carried nothing is still a port of the replay;
//! - a sample is logged at its timestamp (exact ns) and published at its batch's receive time;
//!   the rows of one batch share its sequence number, so the replay sends the same batches.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Read};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use mcap::records::MessageHeader;
use segflow::prelude::*;

use super::json_channels::{ChannelSink, ChannelSpec, JsonChannels, JsonMessage, input_topics};
use super::{PartialFile, seconds};

/// The metadata record that lists every recorded edge: topic → message kind.
pub const EDGES_RECORD: &str = "segflow.edges";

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

/// The longest a written message waits in an open chunk: a killed run loses at most this.
const FLUSH_EVERY: Duration = Duration::from_secs(1);

/// The open file.
struct Recording {
    target: PartialFile,
    writer: mcap::Writer<BufWriter<File>>,
    last_flush: Instant,
    messages: u64,
}

/// The `sink.mcap` node.
pub struct SinkMcapNode {
    path: PathBuf,
    channels: JsonChannels<u16>,
    metadata: BTreeMap<String, BTreeMap<String, String>>,
    chunk_bytes: u64,
    recording: Option<Recording>,
    /// Where the file ended up, once closed.
    closed: Option<PartialFile>,
    /// Messages in the closed file.
    messages: u64,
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
        let topics = input_topics(params.topics, ctx)?;
        if params.metadata.contains_key(EDGES_RECORD) {
            return Err(ParamError::field(
                "metadata",
                format!("`{EDGES_RECORD}` is written by the sink itself; choose another name"),
            ));
        }
        Ok(SinkMcapNode {
            channels: JsonChannels::new(
                topics,
                ctx.inputs.clone(),
                params.path.display().to_string(),
            ),
            path: params.path,
            metadata: params.metadata,
            chunk_bytes: params.chunk_kib << 10,
            recording: None,
            closed: None,
            messages: 0,
        })
    }
}

/// The options every segflow MCAP file is written with: zstd chunks of about 1 MiB,
/// compressed on the sink's own thread (a recorder must not take the other cores).
pub fn write_options() -> mcap::WriteOptions {
    mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_threads(0)
        .library(concat!("segflow ", env!("CARGO_PKG_VERSION")))
}

impl ChannelSink for Recording {
    type Channel = u16;

    fn open(&mut self, spec: &ChannelSpec) -> Result<u16, NodeError> {
        let partial = self.target.partial().display().to_string();
        let in_file = |e: mcap::McapError| anyhow::anyhow!("writing {partial}: {e}");
        let schema_id = self
            .writer
            .add_schema(&spec.schema_name, "jsonschema", spec.schema.as_bytes())
            .map_err(in_file)?;
        self.writer
            .add_channel(schema_id, &spec.topic, "json", &spec.metadata)
            .map_err(in_file)
    }

    fn write(&mut self, &channel_id: &u16, message: &JsonMessage) -> Result<(), NodeError> {
        let Ok(log_time) = u64::try_from(message.time_ns) else {
            anyhow::bail!(
                "{}: stream `{}` on topic `{}` has a message at t = {} s; MCAP log times cannot be negative",
                self.target.partial().display(),
                message.stream,
                message.topic,
                seconds(message.time_ns)
            );
        };
        let header = MessageHeader {
            channel_id,
            sequence: message.sequence,
            log_time,
            publish_time: message.publish_ns.max(0) as u64,
        };
        self.writer
            .write_to_known_channel(&header, message.json)
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", self.target.partial().display()))?;
        self.messages += 1;
        Ok(())
    }
}

impl SinkMcapNode {
    /// Finishes the file (summary and footer: complete and readable) and hands it to `place`.
    fn close(
        &mut self,
        place: fn(&mut PartialFile, &File) -> Result<(), NodeError>,
    ) -> Result<(), NodeError> {
        let Some(Recording {
            mut target,
            mut writer,
            messages,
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
        self.messages = messages;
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
            .channels
            .topics()
            .iter()
            .zip(self.channels.kinds())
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
            messages: 0,
        });
        Ok(())
    }

    fn process(&mut self, input: usize, msg: Message, _out: &mut Outputs) -> Result<(), NodeError> {
        let recording = self.recording.as_mut().expect("started");
        self.channels.encode(recording, input, &msg)?;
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
        let (place, messages) = match (&self.closed, &self.recording) {
            (Some(target), _) => (target.place(), self.messages),
            (None, Some(r)) => (r.target.place(), r.messages),
            (None, None) => (self.path.display().to_string(), 0),
        };
        Some(format!(
            "wrote {messages} messages on {} topics to {place}",
            self.channels.topics().len()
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
        assert_eq!(node.channels.topics(), ["input0", "input1"]);
        let wired = BuildContext {
            sources: vec!["ft.out".into(), "det.out".into()],
            ..ctx
        };
        let node = SinkMcapNode::build(params(path, None), &wired).unwrap();
        assert_eq!(
            node.channels.topics(),
            ["ft.out", "det.out"],
            "named after their producers"
        );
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
            err.contains("a message at t = -1.5 s; MCAP log times cannot be negative"),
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
