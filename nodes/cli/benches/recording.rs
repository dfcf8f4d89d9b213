//! Recording cost: `sink.mcap` against `sink.csv` and the raw `mcap` writer, side by side in
//! one run, then the replay speed of the file, then the CPU a recording adds to a live graph.
//!
//! `cargo bench -p segflow-cli --bench recording` (about 3 minutes; `-- --seconds N` for
//! another length of data, `-- --live-seconds N` for the live part).
//!
//! The data, generated here: a 6-channel stream at 1 kHz (batches of 64) and a 1-channel audio
//! stream at 16 kHz (batches of 1024), interleaved in time. Each writer gets the same messages;
//! times are wall clock from the first message to a finished file (median of 3 runs). The raw
//! writer gets the JSON payloads sink.mcap would write, made beforehand: its time is the floor
//! (MCAP records, zstd, the disk), the difference is sink.mcap's encoding.
//!
//! The live part runs `segflow run` of two paced sources (the same streams, from a CSV and a
//! WAV file, at recorded pace) into sink.csv and sink.wav, and `segflow record` of the same
//! graph, and compares the processes' CPU time (user + system, from getrusage). Then `segflow
//! view` of the same graph, once with nobody watching and once with a WebSocket client (this
//! bench's own thread, not counted) subscribed to every channel as the Foxglove app would.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use segflow::message::Body;
use segflow::{
    BuildContext, Channel, Flow, Message, MessageKind, Node, NodeKind, Outputs, Samples,
};
use segflow_nodes::replay::mcap::ReplayMcapNode;
use segflow_nodes::sinks::csv::SinkCsvNode;
use segflow_nodes::sinks::mcap::SinkMcapNode;
use segflow_nodes::sinks::wav::SinkWavNode;

const FT_HZ: i64 = 1000;
const AUDIO_HZ: i64 = 16000;

fn batch(channels: &Arc<[Channel]>, hz: i64, start: i64, len: i64) -> Samples {
    let width = channels.len();
    let timestamps_ns: Vec<i64> = (start..start + len)
        .map(|i| i * 1_000_000_000 / hz)
        .collect();
    let values = timestamps_ns
        .iter()
        .flat_map(|t| {
            let s = *t as f64 * 1e-9;
            (0..width).map(move |c| (s * (c as f64 + 1.0) * 7.0).sin() * 10.0 + 0.01 * c as f64)
        })
        .collect();
    Samples {
        recv_time_ns: segflow::message::now_ns(),
        channels: channels.clone(),
        timestamps_ns,
        values,
    }
}

/// `seconds` of both streams as (input, message), in time order.
fn data(seconds: i64) -> Vec<(usize, Message)> {
    let ft: Arc<[Channel]> = ["fx", "fy", "fz", "mx", "my", "mz"]
        .iter()
        .enumerate()
        .map(|(i, n)| Channel::new(*n, if i < 3 { "N" } else { "Nm" }))
        .collect::<Vec<_>>()
        .into();
    let audio: Arc<[Channel]> = vec![Channel::new("ch1", "")].into();
    let mut messages = Vec::new();
    let (mut f, mut a) = (0, 0);
    while f < seconds * FT_HZ || a < seconds * AUDIO_HZ {
        // The stream whose next batch starts first.
        if a >= seconds * AUDIO_HZ || (f < seconds * FT_HZ && f * AUDIO_HZ <= a * FT_HZ) {
            let n = 64.min(seconds * FT_HZ - f);
            messages.push((
                0,
                Message::new("ft", Body::Samples(batch(&ft, FT_HZ, f, n))),
            ));
            f += n;
        } else {
            let n = 1024.min(seconds * AUDIO_HZ - a);
            messages.push((
                1,
                Message::new("audio", Body::Samples(batch(&audio, AUDIO_HZ, a, n))),
            ));
            a += n;
        }
    }
    for (seq, (_, m)) in messages.iter_mut().enumerate() {
        m.seq = seq as u64;
    }
    messages
}

fn ctx(inputs: usize) -> BuildContext {
    BuildContext {
        node_id: "bench".into(),
        graph: "bench".into(),
        inputs: vec![MessageKind::Samples; inputs],
        sources: Vec::new(),
        bus: None,
    }
}

fn median(mut times: Vec<Duration>) -> Duration {
    times.sort();
    times[times.len() / 2]
}

fn time3(mut run: impl FnMut()) -> Duration {
    median(
        (0..3)
            .map(|_| {
                let started = Instant::now();
                run();
                started.elapsed()
            })
            .collect(),
    )
}

fn sink_mcap(path: &Path, messages: &[(usize, Message)]) {
    let params = segflow_nodes::sinks::mcap::Params {
        path: path.to_owned(),
        topics: Some(vec!["ft.out".into(), "audio.out".into()]),
        metadata: BTreeMap::new(),
        chunk_kib: 1024,
    };
    let mut node = SinkMcapNode::build(params, &ctx(2)).unwrap();
    let mut out = Outputs::collecting(&[]);
    node.start(&mut out).unwrap();
    for (input, m) in messages {
        node.process(*input, m.clone(), &mut out).unwrap();
    }
    node.finish(&mut out).unwrap();
}

fn sink_csv(dir: &Path, messages: &[(usize, Message)]) -> u64 {
    let mut nodes: Vec<SinkCsvNode> = ["ft.csv", "audio.csv"]
        .iter()
        .map(|name| {
            let params = segflow_nodes::sinks::csv::Params {
                path: dir.join(name),
                gaps: Default::default(),
            };
            SinkCsvNode::build(params, &ctx(1)).unwrap()
        })
        .collect();
    let mut out = Outputs::collecting(&[]);
    for node in &mut nodes {
        node.start(&mut out).unwrap();
    }
    for (input, m) in messages {
        nodes[*input].process(0, m.clone(), &mut out).unwrap();
    }
    for node in &mut nodes {
        node.finish(&mut out).unwrap();
    }
    ["ft.csv", "audio.csv"]
        .iter()
        .map(|n| std::fs::metadata(dir.join(n)).unwrap().len())
        .sum()
}

/// Every message of an MCAP file as (channel id, header, payload), to hand to a raw writer.
type Raw = Vec<(u16, mcap::records::MessageHeader, Vec<u8>)>;
/// Each channel's topic, metadata and schema, in channel id order.
type Channels = Vec<(String, BTreeMap<String, String>, Vec<u8>)>;

fn payloads(path: &Path) -> (Channels, Raw) {
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let mut channels = BTreeMap::new();
    let mut raw = Vec::new();
    for m in mcap::io::MessageReader::new(file) {
        let m = m.unwrap();
        channels.entry(m.channel.id).or_insert_with(|| {
            (
                m.channel.topic.clone(),
                m.channel.metadata.clone(),
                m.channel.schema.as_ref().unwrap().data.to_vec(),
            )
        });
        raw.push((
            m.channel.id,
            mcap::records::MessageHeader {
                channel_id: m.channel.id,
                sequence: m.sequence,
                log_time: m.log_time,
                publish_time: m.publish_time,
            },
            m.data.into_owned(),
        ));
    }
    (channels.into_values().collect(), raw)
}

fn raw_mcap(path: &Path, channels: &Channels, raw: &Raw) {
    let file = std::io::BufWriter::with_capacity(1 << 16, std::fs::File::create(path).unwrap());
    let mut writer = segflow_nodes::sinks::mcap::write_options()
        .create(file)
        .unwrap();
    let mut ids = BTreeMap::new();
    for (i, (topic, metadata, schema)) in channels.iter().enumerate() {
        let schema = writer.add_schema(topic, "jsonschema", schema).unwrap();
        ids.insert(
            i as u16 + 1,
            writer.add_channel(schema, topic, "json", metadata).unwrap(),
        );
    }
    for (channel, header, data) in raw {
        let header = mcap::records::MessageHeader {
            channel_id: ids[channel],
            ..*header
        };
        writer.write_to_known_channel(&header, data).unwrap();
    }
    writer.finish().unwrap();
}

fn replay(path: &Path) -> u64 {
    let params = segflow_nodes::replay::mcap::Params {
        path: path.to_owned(),
        pace: Default::default(),
    };
    let mut node = ReplayMcapNode::build(params.clone(), &ctx(0)).unwrap();
    let ports = <ReplayMcapNode as NodeKind>::outputs_for(&params).unwrap();
    let mut out = Outputs::collecting_declared(&ports);
    node.start(&mut out).unwrap();
    let mut samples = 0;
    while node.produce(&mut out).unwrap() == Flow::Continue {
        for port in 0..ports.len() {
            for m in out.take(port) {
                if let Body::Samples(s) = m.body {
                    samples += s.len() as u64;
                }
            }
        }
    }
    samples
}

/// CPU seconds (user + system) of the children waited for so far.
fn children_cpu() -> f64 {
    // SAFETY: getrusage fills the struct it is given.
    let usage = unsafe {
        let mut usage = std::mem::zeroed::<libc::rusage>();
        libc::getrusage(libc::RUSAGE_CHILDREN, &mut usage);
        usage
    };
    let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    secs(usage.ru_utime) + secs(usage.ru_stime)
}

/// Runs `segflow ARGS`; its wall time and CPU time.
fn segflow(args: &[&str]) -> (f64, f64) {
    let (cpu, started) = (children_cpu(), Instant::now());
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_segflow"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    (started.elapsed().as_secs_f64(), children_cpu() - cpu)
}

/// Runs `segflow view GRAPH --port 0`, with a client subscribed to every channel if `watch`;
/// its wall time, CPU time and the messages the client got.
fn view(graph: &str, watch: bool) -> (f64, f64, u64) {
    use std::io::BufRead;
    use tungstenite::client::IntoClientRequest;
    let (cpu, started) = (children_cpu(), Instant::now());
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_segflow"))
        .args(["view", graph, "--port", "0"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(child.stderr.take().unwrap()).lines();
    let address = lines
        .by_ref()
        .map_while(Result::ok)
        .find_map(|l| {
            l.strip_prefix("Foxglove view on ")
                .map(|r| r.split_whitespace().next().unwrap().to_owned())
        })
        .expect("the view prints its address");
    // The rest of stderr, drained so that the child never blocks on it.
    let drain = std::thread::spawn(move || lines.map_while(Result::ok).collect::<Vec<_>>());
    let mut received = 0;
    if watch {
        let mut request = address.into_client_request().unwrap();
        request
            .headers_mut()
            .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
        let (mut ws, _) = tungstenite::connect(request).unwrap();
        let mut next_id = 0;
        loop {
            match ws.read() {
                Ok(tungstenite::Message::Binary(_)) => received += 1,
                Ok(tungstenite::Message::Text(text)) => {
                    let msg: serde_json::Value = serde_json::from_str(&text).unwrap();
                    for c in msg["channels"].as_array().into_iter().flatten() {
                        next_id += 1;
                        let subscribe = serde_json::json!({
                            "op": "subscribe",
                            "subscriptions": [{ "id": next_id, "channelId": c["id"] }],
                        });
                        ws.send(tungstenite::Message::text(subscribe.to_string()))
                            .unwrap();
                    }
                }
                Ok(tungstenite::Message::Close(_)) | Err(_) => break,
                Ok(_) => {}
            }
        }
    }
    let status = child.wait().unwrap();
    let stderr = drain.join().unwrap();
    assert!(status.success(), "{}", stderr.join("\n"));
    (
        started.elapsed().as_secs_f64(),
        children_cpu() - cpu,
        received,
    )
}

fn live(dir: &Path, seconds: i64) {
    // The streams as files: the ft CSV through sink.csv, the audio WAV through sink.wav.
    let messages = data(seconds);
    sink_csv(dir, &messages);
    let wav = dir.join("audio.wav");
    let params = segflow_nodes::sinks::wav::Params {
        path: wav.clone(),
        format: Default::default(),
    };
    let mut node = SinkWavNode::build(params, &ctx(1)).unwrap();
    let mut out = Outputs::collecting(&[]);
    for (_, m) in messages.iter().filter(|(i, _)| *i == 1) {
        node.process(0, m.clone(), &mut out).unwrap();
    }
    node.finish(&mut out).unwrap();
    let graph = dir.join("live.toml");
    std::fs::write(
        &graph,
        format!(
            r#"[nodes.ft]
kind = "replay.csv"
path = "{ft}"
pace = "recorded"
batch = 8

[nodes.audio]
kind = "replay.wav"
path = "{wav}"
start_s = 0.0
pace = "recorded"
batch = 256

[nodes.ft_sink]
kind = "sink.csv"
path = "{ft_out}"
input = "ft.out"

[nodes.audio_sink]
kind = "sink.wav"
path = "{wav_out}"
input = "audio.out"
"#,
            ft = dir.join("ft.csv").display(),
            wav = wav.display(),
            ft_out = dir.join("ft-live.csv").display(),
            wav_out = dir.join("audio-live.wav").display(),
        ),
    )
    .unwrap();
    let graph = graph.to_str().unwrap();
    let rec = dir.join("live.mcap");
    let (plain_wall, plain_cpu) = segflow(&["run", graph]);
    let (rec_wall, rec_cpu) = segflow(&["record", graph, "--out", rec.to_str().unwrap()]);
    println!(
        "\nlive, {seconds} s at recorded pace (8-sample ft batches at 1 kHz, 256-sample audio batches at 16 kHz):"
    );
    println!("| run | wall s | CPU s (user + system) | CPU share of one core |");
    println!("|---|---|---|---|");
    println!(
        "| `segflow run` | {plain_wall:.2} | {plain_cpu:.3} | {:.2} % |",
        100.0 * plain_cpu / plain_wall
    );
    println!(
        "| `segflow record` (both edges) | {rec_wall:.2} | {rec_cpu:.3} | {:.2} % |",
        100.0 * rec_cpu / rec_wall
    );
    println!(
        "| added by the recording | | {:.3} | {:.2} % |",
        rec_cpu - plain_cpu,
        100.0 * (rec_cpu - plain_cpu) / rec_wall
    );
    let (idle_wall, idle_cpu, _) = view(graph, false);
    let (watched_wall, watched_cpu, received) = view(graph, true);
    for (what, wall, cpu) in [
        ("`segflow view`, nobody watching", idle_wall, idle_cpu),
        (
            "`segflow view`, one client subscribed to everything",
            watched_wall,
            watched_cpu,
        ),
    ] {
        println!(
            "| {what} | {wall:.2} | {cpu:.3} | {:.2} % (+{:.2} % over `run`) |",
            100.0 * cpu / wall,
            100.0 * cpu / wall - 100.0 * plain_cpu / plain_wall
        );
    }
    let sent = (FT_HZ + AUDIO_HZ) * seconds;
    println!(
        "the client got {received} of {sent} samples ({:.1} %; the rest came before it had subscribed, or were dropped while it lagged)",
        100.0 * received as f64 / sent as f64
    );
    println!(
        "recording: {} bytes ({:.0} bytes/s of data)",
        std::fs::metadata(&rec).unwrap().len(),
        std::fs::metadata(&rec).unwrap().len() as f64 / seconds as f64
    );
}

fn option(name: &str, default: i64) -> i64 {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .map_or(default, |v| v.parse().expect("a whole number of seconds"))
}

fn main() {
    let seconds = option("--seconds", 60);
    let live_seconds = option("--live-seconds", 20);
    let dir = tempfile::tempdir().unwrap();
    let messages = data(seconds);
    let samples = (FT_HZ + AUDIO_HZ) * seconds;
    let values = (6 * FT_HZ + AUDIO_HZ) * seconds;
    println!(
        "{seconds} s of data: {samples} samples ({values} values) in {} messages",
        messages.len()
    );
    let mcap_path = dir.path().join("sink.mcap");
    let t_mcap = time3(|| sink_mcap(&mcap_path, &messages));
    let mcap_bytes = std::fs::metadata(&mcap_path).unwrap().len();
    let csv_dir = dir.path().join("csv");
    let mut csv_bytes = 0;
    let t_csv = time3(|| csv_bytes = sink_csv(&csv_dir, &messages));
    let (channels, raw) = payloads(&mcap_path);
    let raw_path = dir.path().join("raw.mcap");
    let t_raw = time3(|| raw_mcap(&raw_path, &channels, &raw));
    let raw_bytes = std::fs::metadata(&raw_path).unwrap().len();
    let mut replayed = 0;
    let t_replay = time3(|| replayed = replay(&mcap_path));
    assert_eq!(replayed, samples as u64, "the replay sends every sample");
    let row = |what: &str, t: Duration, bytes: u64| {
        println!(
            "| {what} | {:.3} | {:.3e} | {:.0} | {} | {:.0} |",
            t.as_secs_f64(),
            samples as f64 / t.as_secs_f64(),
            seconds as f64 / t.as_secs_f64(),
            bytes,
            bytes as f64 / seconds as f64
        )
    };
    println!(
        "| writer | s (median of 3) | samples/s | × real time | file bytes | bytes per second of data |"
    );
    println!("|---|---|---|---|---|---|");
    row("sink.mcap (zstd chunks)", t_mcap, mcap_bytes);
    row("sink.csv (two files)", t_csv, csv_bytes);
    row(
        "raw mcap writer, payloads made beforehand",
        t_raw,
        raw_bytes,
    );
    println!(
        "sink.mcap / raw writer time: {:.2}; sink.mcap / sink.csv time: {:.2}",
        t_mcap.as_secs_f64() / t_raw.as_secs_f64(),
        t_mcap.as_secs_f64() / t_csv.as_secs_f64()
    );
    println!(
        "replay.mcap, fast: {:.3} s, {:.3e} samples/s, {:.0} × real time",
        t_replay.as_secs_f64(),
        samples as f64 / t_replay.as_secs_f64(),
        seconds as f64 / t_replay.as_secs_f64()
    );
    live(dir.path(), live_seconds);
}
