//! The live view: `segflow view` serves a running graph to Foxglove over a WebSocket. A client
//! speaks the Foxglove WebSocket protocol as the app does: it reads the advertised channels,
//! subscribes to one and checks the messages against what the graph wrote to a file.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde_json::Value;
use tungstenite::client::IntoClientRequest;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

use crate::support::{self, ChildGuard, text};

/// The subprotocol the Foxglove app asks for.
const SUBPROTOCOL: &str = "foxglove.sdk.v1";

/// The shipped demo trial at recorded pace through a low-pass filter (also written to
/// `lpf.csv`), a derivative and BOCPD (to `changes.jsonl`).
fn paced_graph(dir: &Path) -> PathBuf {
    let path = dir.join("view.toml");
    let text = format!(
        r#"
[graph]
name = "view-test"

[nodes.ft]
kind = "replay.csv"
path = "{ft}"
pace = "recorded"

[nodes.lpf]
kind = "signal.lowpass"
cutoff_hz = 8.0
input = "ft.out"

[nodes.derivative]
kind = "signal.derivative"
input = "lpf.out"

[nodes.detector]
kind = "changepoint.bocpd"
input = "derivative.out"
model = "normal_gamma"
segment_s = 0.8
standardize = true

[nodes.written]
kind = "sink.csv"
path = "{csv}"
input = "lpf.out"

[nodes.changes]
kind = "sink.jsonl"
path = "{jsonl}"
inputs = ["detector.out"]
"#,
        ft = support::workspace()
            .join("data/demo/peg_in_hole/trial01/ft.csv")
            .display(),
        csv = dir.join("lpf.csv").display(),
        jsonl = dir.join("changes.jsonl").display(),
    );
    std::fs::write(&path, text).unwrap();
    path
}

/// `segflow ARGS` started; its stderr lines as they come.
fn start_segflow(args: &[&str]) -> (ChildGuard, mpsc::Receiver<String>) {
    let mut child = ChildGuard::spawn(crate::segflow().args(args));
    let stderr = child.take_stderr().expect("piped");
    let (lines, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if lines.send(line).is_err() {
                break;
            }
        }
    });
    (child, rx)
}

/// The address the view printed.
fn served_address(lines: &mpsc::Receiver<String>) -> String {
    let mut seen = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    while let Some(left) = deadline.checked_duration_since(Instant::now()) {
        let Ok(line) = lines.recv_timeout(left) else {
            break;
        };
        if let Some(rest) = line.strip_prefix("Foxglove view on ") {
            let address = rest.split_whitespace().next().unwrap_or_default();
            return address.to_owned();
        }
        seen.push(line);
    }
    panic!("the view printed no address:\n{}", seen.join("\n"));
}

/// A client speaking the Foxglove WebSocket protocol.
struct Viewer {
    ws: WebSocket<MaybeTlsStream<TcpStream>>,
    /// Subscription id of each channel subscribed to.
    subscriptions: BTreeMap<u64, u32>,
}

impl Viewer {
    /// Connects as the Foxglove app connects.
    fn connect(address: &str) -> Viewer {
        let mut request = address.into_client_request().unwrap();
        request
            .headers_mut()
            .insert("Sec-WebSocket-Protocol", SUBPROTOCOL.parse().unwrap());
        let (ws, response) = tungstenite::connect(request).expect("the view accepts a client");
        assert_eq!(
            response.headers().get("Sec-WebSocket-Protocol").unwrap(),
            SUBPROTOCOL
        );
        if let MaybeTlsStream::Plain(stream) = ws.get_ref() {
            stream
                .set_read_timeout(Some(Duration::from_secs(20)))
                .unwrap();
        }
        Viewer {
            ws,
            subscriptions: BTreeMap::new(),
        }
    }

    fn subscribe(&mut self, channel: &Value, subscription: u32) {
        let id = channel["id"].as_u64().unwrap();
        self.subscriptions.insert(id, subscription);
        self.send_subscribe(id, subscription);
    }

    fn send_subscribe(&mut self, channel: u64, subscription: u32) {
        let request = serde_json::json!({
            "op": "subscribe",
            "subscriptions": [{ "id": subscription, "channelId": channel }],
        });
        self.ws.send(Message::text(request.to_string())).unwrap();
    }

    /// The next message; `None` once the view has closed the connection. The Foxglove SDK
    /// sends an advertisement a moment before it takes subscriptions to the channel, and
    /// answers one that comes in between with "Unknown channel ID": subscribed again.
    fn read(&mut self) -> Option<Message> {
        loop {
            match self.ws.read() {
                Ok(Message::Close(_)) | Err(tungstenite::Error::ConnectionClosed) => return None,
                Ok(Message::Text(text)) => {
                    let msg: Value = serde_json::from_str(&text).unwrap();
                    let early = (msg["op"] == "status")
                        .then(|| msg["message"].as_str())
                        .flatten()
                        .and_then(|m| m.strip_prefix("Unknown channel ID: "))
                        .and_then(|id| id.parse::<u64>().ok())
                        .and_then(|id| Some((id, *self.subscriptions.get(&id)?)));
                    match early {
                        Some((channel, subscription)) => self.send_subscribe(channel, subscription),
                        None => return Some(Message::Text(text)),
                    }
                }
                Ok(m) => return Some(m),
                Err(e) => panic!("the view's connection broke: {e}"),
            }
        }
    }
}

/// A message the view sent on a subscription: its id, log time and JSON.
struct Data {
    subscription: u32,
    log_time: u64,
    json: Value,
}

/// Parses a binary `messageData` frame: opcode 1, subscription id, log time, payload.
fn message_data(bytes: &[u8]) -> Data {
    assert_eq!(bytes[0], 1, "a messageData frame");
    Data {
        subscription: u32::from_le_bytes(bytes[1..5].try_into().unwrap()),
        log_time: u64::from_le_bytes(bytes[5..13].try_into().unwrap()),
        json: serde_json::from_slice(&bytes[13..]).expect("the payload is JSON"),
    }
}

/// The rows of a CSV file written by sink.csv, by the bits of their `t`.
fn rows_by_time(path: &Path) -> BTreeMap<u64, Vec<f64>> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines()
        .skip(1)
        .map(|line| {
            let mut cells = line.split(',').map(|c| c.parse::<f64>().unwrap());
            let t = cells.next().unwrap().to_bits();
            (t, cells.collect())
        })
        .collect()
}

#[test]
fn a_foxglove_client_sees_every_edge_advertised_and_the_filtered_forces_as_written() {
    let dir = tempfile::tempdir().unwrap();
    let graph = paced_graph(dir.path());
    let (child, lines) = start_segflow(&["view", graph.to_str().unwrap(), "--port", "0"]);
    let address = served_address(&lines);
    assert!(address.starts_with("ws://127.0.0.1:"), "{address}");
    let mut viewer = Viewer::connect(&address);

    // Channels are advertised as their first messages come: wait for the three streams.
    let mut info = None;
    let mut channels: BTreeMap<String, Value> = BTreeMap::new();
    let streams = ["ft.out", "lpf.out", "derivative.out"];
    while !streams.iter().all(|s| channels.contains_key(*s)) {
        let Message::Text(text) = viewer.read().expect("the view keeps talking") else {
            continue;
        };
        let msg: Value = serde_json::from_str(&text).unwrap();
        match msg["op"].as_str() {
            Some("serverInfo") => info = Some(msg),
            Some("advertise") => {
                for c in msg["channels"].as_array().unwrap() {
                    channels.insert(c["topic"].as_str().unwrap().to_owned(), c.clone());
                }
            }
            _ => {}
        }
    }
    let info = info.expect("serverInfo comes first");
    assert_eq!(info["name"], "segflow view-test");

    let lpf = &channels["lpf.out"];
    assert_eq!(lpf["encoding"], "json");
    assert_eq!(lpf["schemaEncoding"], "jsonschema");
    assert_eq!(lpf["schemaName"], "segflow.samples:lpf.out");
    let schema: Value = serde_json::from_str(lpf["schema"].as_str().unwrap()).unwrap();
    let properties = schema["properties"].as_object().unwrap();
    let keys: Vec<&str> = properties.keys().map(String::as_str).collect();
    for key in ["t", "fx", "fy", "fz", "mx", "my", "mz"] {
        assert!(keys.contains(&key), "{key} in {keys:?}");
    }
    assert!(
        properties["fx"]["description"]
            .as_str()
            .unwrap()
            .contains("in N"),
        "{schema}"
    );

    viewer.subscribe(lpf, 7);
    let detector = "detector.out";
    let change_schema = "segflow.change_point:detector.out";
    if let Some(c) = channels.get(detector) {
        assert_eq!(c["schemaName"], change_schema);
        viewer.subscribe(c, 8);
    }
    // The filtered forces on 7; the change points on 8, once their channel is advertised;
    // until the view closes.
    let (mut received, mut changes) = (Vec::new(), Vec::new());
    while let Some(message) = viewer.read() {
        match message {
            Message::Binary(bytes) => match message_data(&bytes) {
                data if data.subscription == 7 => received.push(data),
                data => changes.push(data),
            },
            Message::Text(text) => {
                let msg: Value = serde_json::from_str(&text).unwrap();
                let advertised = msg["channels"].as_array().into_iter().flatten();
                for c in advertised.filter(|c| c["topic"] == detector) {
                    assert_eq!(c["schemaName"], change_schema);
                    viewer.subscribe(c, 8);
                }
            }
            _ => {}
        }
    }
    assert!(
        received.len() >= 50,
        "only {} samples before the view closed",
        received.len()
    );
    drop(viewer);

    let out = child.wait();
    // The rest of stderr, read by the thread until the process closed it.
    let stderr = lines.iter().collect::<Vec<_>>().join("\n");
    assert!(out.status.success(), "{stderr}");
    let served: u64 = stderr
        .split("served ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("the summary names what was served:\n{stderr}"));
    assert!(served >= received.len() as u64, "{served}: {stderr}");

    // Every message is a row the graph wrote, value for value, in order of time.
    let written = rows_by_time(&dir.path().join("lpf.csv"));
    let names = ["fx", "fy", "fz", "mx", "my", "mz"];
    let mut last_t = f64::NEG_INFINITY;
    let mut last_log = 0;
    for data in &received {
        assert_eq!(data.subscription, 7);
        let t = data.json["t"].as_f64().unwrap();
        let row = written
            .get(&t.to_bits())
            .unwrap_or_else(|| panic!("t = {t} was not written"));
        for (name, value) in names.iter().zip(row) {
            assert_eq!(data.json[name].as_f64().unwrap(), *value, "{name} at {t}");
        }
        assert!(t > last_t && data.log_time > last_log, "in order");
        (last_t, last_log) = (t, data.log_time);
    }
    // Log times keep the samples' spacing: 8 ms at 125 Hz.
    let (first, last) = (&received[0], &received[received.len() - 1]);
    let span_t = last.json["t"].as_f64().unwrap() - first.json["t"].as_f64().unwrap();
    let span_log = (last.log_time - first.log_time) as f64 * 1e-9;
    assert!(
        (span_t - span_log).abs() < 1e-6,
        "{span_t} s vs {span_log} s"
    );

    // Change points are latched: the viewer got every one the graph wrote, whenever it
    // subscribed, each once and in order, logged at its time on the forces' clock.
    let written: Vec<Value> = std::fs::read_to_string(dir.path().join("changes.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(changes.len(), written.len(), "every change point, once");
    for (change, w) in changes.iter().zip(&written) {
        assert_eq!(change.subscription, 8);
        let c = &change.json;
        let t_ns = c["t_ns"].as_i64().unwrap();
        // sink.jsonl writes seconds as a float; the view has the exact ns as well.
        assert_eq!((w["t"].as_f64().unwrap() * 1e9).round() as i64, t_ns);
        assert_eq!(w["index"], c["index"]);
        assert_eq!(w["score"].as_f64(), c["score"].as_f64());
        assert_eq!(w["probability"].as_f64(), c["probability"].as_f64());
        let shift =
            first.log_time as i64 - (first.json["t"].as_f64().unwrap() * 1e9).round() as i64;
        assert_eq!(change.log_time as i64, t_ns + shift, "{c}");
    }
}

#[test]
fn a_port_in_use_is_refused_with_the_address() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port().to_string();
    let dir = tempfile::tempdir().unwrap();
    let graph = paced_graph(dir.path());
    let out =
        support::output(crate::segflow().args(["view", graph.to_str().unwrap(), "--port", &port]));
    let (_, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(
        stderr.contains(&format!(
            "cannot serve the Foxglove view on 127.0.0.1:{port}"
        )),
        "{stderr}"
    );
}

/// The first `n` messages of `topic`, subscribed to as soon as it is advertised.
fn first_messages(viewer: &mut Viewer, topic: &str, n: usize) -> Vec<Data> {
    let mut got = Vec::new();
    while got.len() < n {
        match viewer.read() {
            Some(Message::Text(text)) => {
                let msg: Value = serde_json::from_str(&text).unwrap();
                let advertised = msg["channels"].as_array().into_iter().flatten();
                for c in advertised.filter(|c| c["topic"] == topic) {
                    viewer.subscribe(c, 1);
                }
            }
            Some(Message::Binary(bytes)) => got.push(message_data(&bytes)),
            Some(_) => {}
            None => break,
        }
    }
    got
}

#[test]
fn record_with_view_serves_what_it_records() {
    let dir = tempfile::tempdir().unwrap();
    let graph = paced_graph(dir.path());
    let recording = dir.path().join("run.mcap");
    let (child, lines) = start_segflow(&[
        "record",
        graph.to_str().unwrap(),
        "--out",
        recording.to_str().unwrap(),
        "--edges",
        "lpf.out",
        "--view=127.0.0.1:0",
    ]);
    let address = served_address(&lines);
    let mut viewer = Viewer::connect(&address);
    let got = first_messages(&mut viewer, "lpf.out", 10);
    drop(viewer);
    let out = child.wait();
    let stderr = lines.iter().collect::<Vec<_>>().join("\n");
    assert!(out.status.success(), "{stderr}");
    assert_eq!(got.len(), 10, "the view closed early:\n{stderr}");
    let rows = support::demo_rows();
    assert!(
        stderr.contains(&format!(
            "record: wrote {rows} messages on 1 topics to {}",
            recording.display()
        )),
        "{stderr}"
    );
    assert!(stderr.contains("view: served "), "{stderr}");
    // What the view sent are samples the graph wrote.
    let written = rows_by_time(&dir.path().join("lpf.csv"));
    for data in &got {
        let t = data.json["t"].as_f64().unwrap();
        assert!(written.contains_key(&t.to_bits()), "{t}");
    }
}

#[test]
fn a_view_address_without_a_port_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let graph = paced_graph(dir.path());
    let out = support::output(
        crate::segflow()
            .args(["record", graph.to_str().unwrap(), "--out"])
            .arg(dir.path().join("x.mcap"))
            .arg("--view=8765"),
    );
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("--view takes HOST:PORT (e.g. --view=127.0.0.1:8765"),
        "{stderr}"
    );
    assert!(stderr.contains("found `8765`"), "{stderr}");
}
