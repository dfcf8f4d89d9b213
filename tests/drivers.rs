//! The driver nodes against emulated devices (pseudo-terminals, UDP on loopback): normal
//! streaming with values converted, a corrupted frame counted and skipped, the device
//! vanishing mid-stream (reconnection and a gap event, the rest of the graph running on), and
//! a device that never answers (an error naming the port).

use crate::emulators;
use crate::support;

use std::process::Command;
use std::time::{Duration, Instant};

use emulators::{Device, Emulator, Script};
use segflow::message::Body;
use segflow::{Flow, Message};
use segflow_nodes::protocol::leptrino::{self, Command as Lep, Decoder, Measurement, Status};
use segflow_nodes::protocol::{cyberglove, fsr};

/// Runs a source node until it finishes (or fails the test after `limit`); its messages and
/// summary.
fn run_source(kind: &str, params: &str, limit: Duration) -> Result<(Vec<Message>, String), String> {
    let (mut node, mut out) = support::started_node(kind, params, &[])?;
    let deadline = Instant::now() + limit;
    while node.produce(&mut out).map_err(|e| format!("{e:#}"))? == Flow::Continue {
        assert!(
            Instant::now() < deadline,
            "{kind} did not finish within {limit:?}: {}",
            node.summary().unwrap_or_default()
        );
    }
    assert!(out.take_error().is_none());
    Ok((out.take(0), node.summary().unwrap_or_default()))
}

/// Every sample row, and the gap events, in order of arrival.
fn rows_and_gaps(messages: &[Message]) -> (Vec<(i64, Vec<f64>)>, Vec<String>) {
    let mut rows = Vec::new();
    let mut gaps = Vec::new();
    for m in messages {
        match &m.body {
            Body::Samples(s) => rows.extend(s.rows().map(|(t, r)| (t, r.to_vec()))),
            Body::Gap(g) => {
                assert!(g.from_ns <= g.to_ns, "{g:?}");
                gaps.push(g.reason.clone());
            }
            _ => {}
        }
    }
    for w in rows.windows(2) {
        assert!(
            w[0].0 < w[1].0,
            "stamps must increase: {} then {}",
            w[0].0,
            w[1].0
        );
    }
    (rows, gaps)
}

fn toml_path(p: &std::path::Path) -> String {
    format!("{:?}", p.display().to_string())
}

// ---------------------------------------------------------------------------------------------
// Leptrino

const LIMITS: [f32; 6] = [200.0, 200.0, 400.0, 4.0, 4.0, 4.0];

fn counts(k: usize) -> [i16; 6] {
    let k = k as i16;
    [k, -k, 2 * k, k % 100, -(k % 100), 7]
}

fn leptrino_values(k: usize) -> Vec<f64> {
    counts(k)
        .iter()
        .zip(LIMITS)
        .map(|(&c, l)| f64::from(c) * f64::from(l) / 10_000.0)
        .collect()
}

/// A Leptrino sensor: answers stop, rated limits, start and get-one; streams when started.
#[derive(Default)]
struct LeptrinoSensor {
    decoder: Decoder,
    streaming: bool,
    asked: usize,
}

impl Device for LeptrinoSensor {
    fn request(&mut self, bytes: &[u8]) -> Vec<u8> {
        let mut commands = Vec::new();
        self.decoder.feed(bytes, &mut |b| commands.push(b[2]));
        let mut reply = Vec::new();
        for c in commands {
            match c {
                0x33 => {
                    self.streaming = false;
                    reply.extend(leptrino::ack_frame(c, 0));
                }
                0x32 => {
                    self.streaming = true;
                    reply.extend(leptrino::ack_frame(c, 0));
                }
                0x2B => reply.extend(leptrino::limits_frame(&LIMITS)),
                0x30 => self.asked += 1,
                _ => reply.extend(leptrino::ack_frame(c, 2)),
            }
        }
        reply
    }

    fn sample(&mut self, k: usize) -> Option<Vec<u8>> {
        let command = if self.streaming {
            Lep::StartContinuous
        } else if self.asked > 0 {
            self.asked -= 1;
            Lep::GetOne
        } else {
            return None;
        };
        let status = Status(if k == 10 { 0x04 } else { 0 });
        Some(
            Measurement {
                counts: counts(k),
                status,
            }
            .frame(command),
        )
    }

    fn reset(&mut self) {
        *self = LeptrinoSensor::default();
    }
}

// ---------------------------------------------------------------------------------------------
// The scenarios every serial driver must pass

fn params(emulator: &Emulator, extra: &str) -> String {
    format!(
        "port = {}\ntimeout_s = 1.0\nmax_backoff_s = 0.2\n{extra}",
        toml_path(&emulator.link)
    )
}

/// 200 samples with number 50 damaged: every other sample arrives, converted, in order;
/// the damaged one is counted. Returns the messages and the summary.
fn streams_and_skips_a_corrupt_frame(
    kind: &str,
    device: impl Device,
    extra: &str,
    expected: impl Fn(usize) -> Vec<f64>,
) -> (Vec<Message>, String) {
    let dir = tempfile::tempdir().unwrap();
    let script = Script {
        samples: 200,
        period: Duration::from_millis(2),
        corrupt: Some(50),
        ..Script::default()
    };
    let emulator = Emulator::start(dir.path(), device, script);
    let params = params(&emulator, &format!("samples = 199\n{extra}"));
    let (messages, summary) = run_source(kind, &params, Duration::from_secs(20)).unwrap();
    let (rows, gaps) = rows_and_gaps(&messages);
    let got: Vec<Vec<f64>> = rows.into_iter().map(|(_, r)| r).collect();
    let want: Vec<Vec<f64>> = (0..200).filter(|&k| k != 50).map(expected).collect();
    assert_eq!(got, want, "{kind}");
    assert!(gaps.is_empty(), "{kind}: {gaps:?}");
    assert!(summary.contains("199 samples"), "{summary}");
    assert!(summary.contains("1 corrupt frame(s)"), "{summary}");
    (messages, summary)
}

/// The device vanishes after 60 of 150 samples for half a second: all 150 arrive, with one
/// gap event between samples 59 and 60 spanning the time away.
fn reconnects_with_a_gap(
    kind: &str,
    device: impl Device,
    extra: &str,
    expected: impl Fn(usize) -> Vec<f64>,
) {
    let dir = tempfile::tempdir().unwrap();
    let script = Script {
        samples: 150,
        period: Duration::from_millis(2),
        vanish_after: Some(60),
        away: Duration::from_millis(500),
        ..Script::default()
    };
    let emulator = Emulator::start(dir.path(), device, script);
    let params = params(&emulator, &format!("samples = 150\n{extra}"));
    let (messages, summary) = run_source(kind, &params, Duration::from_secs(20)).unwrap();
    let (rows, gaps) = rows_and_gaps(&messages);
    let got: Vec<Vec<f64>> = rows.iter().map(|(_, r)| r.clone()).collect();
    assert_eq!(got, (0..150).map(expected).collect::<Vec<_>>(), "{kind}");
    assert_eq!(gaps.len(), 1, "{kind}: {gaps:?}");
    assert!(gaps[0].contains("was lost"), "{}", gaps[0]);
    assert!(summary.contains("reconnected 1 time(s)"), "{summary}");
    let at = messages
        .iter()
        .position(|m| matches!(m.body, Body::Gap(_)))
        .unwrap();
    let before: usize = messages[..at]
        .iter()
        .map(|m| match &m.body {
            Body::Samples(s) => s.len(),
            _ => 0,
        })
        .sum();
    assert_eq!(before, 60, "{kind}");
    assert!(rows[60].0 - rows[59].0 >= 400_000_000, "{kind}");
}

/// A device that never answers: `start` fails within the timeout, naming the port and what
/// went unanswered. A port that does not exist is named too.
fn never_answering_names_the_port(kind: &str, device: impl Device, unanswered: &str) {
    let dir = tempfile::tempdir().unwrap();
    let script = Script {
        mute: true,
        ..Script::default()
    };
    let emulator = Emulator::start(dir.path(), device, script);
    let params = format!("port = {}\ntimeout_s = 0.3", toml_path(&emulator.link));
    let e = run_source(kind, &params, Duration::from_secs(5)).unwrap_err();
    let link = emulator.link.display().to_string();
    assert!(
        e.contains(&format!(
            "no answer to {unanswered} from {link} within 0.3 s"
        )),
        "{kind}: {e}"
    );
    let e = run_source(
        kind,
        "port = \"/dev/segflow-no-such-port\"",
        Duration::from_secs(5),
    )
    .unwrap_err();
    assert!(
        e.contains("cannot open serial port /dev/segflow-no-such-port"),
        "{kind}: {e}"
    );
}

#[test]
fn leptrino_streams_newtons_and_skips_a_corrupt_frame() {
    let (messages, summary) = streams_and_skips_a_corrupt_frame(
        "driver.leptrino",
        LeptrinoSensor::default(),
        "",
        leptrino_values,
    );
    assert!(
        summary.contains("1 sample(s) over the rated load"),
        "{summary}"
    );
    let Body::Samples(first) = &messages[0].body else {
        panic!("samples first");
    };
    let headers: Vec<String> = first.channels.iter().map(|c| c.column_header()).collect();
    assert_eq!(
        headers,
        ["fx[N]", "fy[N]", "fz[N]", "mx[Nm]", "my[Nm]", "mz[Nm]"]
    );
}

#[test]
fn leptrino_vanishing_mid_stream_reconnects_with_a_gap() {
    reconnects_with_a_gap(
        "driver.leptrino",
        LeptrinoSensor::default(),
        "",
        leptrino_values,
    );
}

#[test]
fn leptrino_that_never_answers_is_an_error_naming_the_port() {
    never_answering_names_the_port("driver.leptrino", LeptrinoSensor::default(), "stop (0x33)");
}

#[test]
fn leptrino_handshake_mode_asks_for_each_sample() {
    let dir = tempfile::tempdir().unwrap();
    let script = Script {
        samples: 60,
        period: Duration::from_millis(1),
        ..Script::default()
    };
    let emulator = Emulator::start(dir.path(), LeptrinoSensor::default(), script);
    let params = params(
        &emulator,
        "samples = 60\nmode = \"handshake\"\nrate_hz = 400\nstatus_channel = true",
    );
    let (messages, _) = run_source("driver.leptrino", &params, Duration::from_secs(20)).unwrap();
    let (rows, _) = rows_and_gaps(&messages);
    assert_eq!(rows.len(), 60);
    for (k, (_, row)) in rows.iter().enumerate() {
        let mut expected = leptrino_values(k);
        expected.push(if k == 10 { 4.0 } else { 0.0 });
        assert_eq!(row, &expected, "sample {k}");
    }
    // At 400 requests per second, 60 samples take at least 147.5 ms.
    let span = rows[59].0 - rows[0].0;
    assert!(span >= 140_000_000, "polled too fast: {span} ns");
}

// ---------------------------------------------------------------------------------------------
// CyberGlove

/// A 22-sensor CyberGlove II: answers `?S`, `?N`, the setters, `S`, `G` and `^C`.
#[derive(Default)]
struct Glove {
    pending: Vec<u8>,
    streaming: bool,
    asked: usize,
}

fn glove_bytes(k: usize) -> Vec<u8> {
    (0..22)
        .map(|i| ((k * 3 + i * 11) % 254 + 1) as u8)
        .collect()
}

impl Device for Glove {
    fn request(&mut self, bytes: &[u8]) -> Vec<u8> {
        self.pending.extend_from_slice(bytes);
        let mut reply = Vec::new();
        loop {
            let used = match self.pending.as_slice() {
                [0x03, ..] => {
                    self.streaming = false;
                    1
                }
                [b'S', ..] => {
                    self.streaming = true;
                    1
                }
                [b'G', ..] => {
                    self.asked += 1;
                    1
                }
                [b'?', q @ (b'S' | b'N'), ..] => {
                    reply.extend([b'?', *q, 22, 0]);
                    2
                }
                [l @ (b'U' | b'D'), _, ..] => {
                    reply.extend([*l, 0]);
                    2
                }
                [b'?'] | [b'U'] | [b'D'] | [] => break,
                [_, ..] => 1,
            };
            self.pending.drain(..used);
        }
        reply
    }

    fn sample(&mut self, k: usize) -> Option<Vec<u8>> {
        let header = if self.streaming {
            b'S'
        } else if self.asked > 0 {
            self.asked -= 1;
            b'G'
        } else {
            return None;
        };
        Some(cyberglove::record(header, &glove_bytes(k)))
    }

    fn reset(&mut self) {
        *self = Glove::default();
    }

    /// A glove record has no checksum: damage that can be noticed is a lost byte.
    fn corrupt(&self, frame: &mut Vec<u8>) {
        frame.remove(5);
    }
}

fn glove_values(k: usize) -> Vec<f64> {
    glove_bytes(k)
        .into_iter()
        .map(cyberglove::fraction)
        .collect()
}

#[test]
fn cyberglove_streams_joint_values_and_skips_a_cut_record() {
    let (messages, summary) =
        streams_and_skips_a_corrupt_frame("driver.cyberglove", Glove::default(), "", glove_values);
    assert!(summary.contains("22 sensors"), "{summary}");
    let Body::Samples(first) = &messages[0].body else {
        panic!("samples first");
    };
    assert_eq!(first.channels[0].name, "thumb_rotate");
    assert_eq!(first.channels[21].name, "wrist_yaw");
}

#[test]
fn cyberglove_polled_and_raw() {
    let raw = |k: usize| glove_bytes(k).into_iter().map(f64::from).collect();
    streams_and_skips_a_corrupt_frame(
        "driver.cyberglove",
        Glove::default(),
        "mode = \"poll\"\nrate_hz = 150\nraw = true",
        raw,
    );
}

#[test]
fn cyberglove_vanishing_mid_stream_reconnects_with_a_gap() {
    reconnects_with_a_gap("driver.cyberglove", Glove::default(), "", glove_values);
}

#[test]
fn cyberglove_that_never_answers_is_an_error_naming_the_port() {
    never_answering_names_the_port(
        "driver.cyberglove",
        Glove::default(),
        "the sensor-count query ?S",
    );
}

// ---------------------------------------------------------------------------------------------
// FSR microcontroller

/// A microcontroller sending `$FSR` lines for five sensors from power-up.
#[derive(Default)]
struct FsrBoard;

fn fsr_counts(k: usize) -> Vec<u32> {
    (0..5).map(|i| ((k * 7 + i * 100) % 1024) as u32).collect()
}

impl Device for FsrBoard {
    fn request(&mut self, _bytes: &[u8]) -> Vec<u8> {
        Vec::new()
    }

    fn sample(&mut self, k: usize) -> Option<Vec<u8>> {
        Some(fsr::format_line(k as u32, k as u64 * 8000, &fsr_counts(k)).into_bytes())
    }

    fn reset(&mut self) {}
}

const FSR_LINEAR: &str = "calibration = { model = \"linear\", gain = [0.01, 0.02, 0.03, 0.04, 0.05], offset = [1.0, 2.0, 3.0, 4.0, 5.0] }";

fn fsr_newtons(k: usize) -> Vec<f64> {
    fsr_counts(k)
        .into_iter()
        .enumerate()
        .map(|(i, c)| 0.01 * (i + 1) as f64 * (f64::from(c) - (i + 1) as f64))
        .collect()
}

#[test]
fn fsr_lines_become_newtons_and_a_bad_checksum_is_skipped() {
    let (messages, summary) = streams_and_skips_a_corrupt_frame(
        "driver.fsr",
        FsrBoard,
        &format!("names = [\"thumb\", \"index\", \"middle\", \"ring\", \"little\"]\n{FSR_LINEAR}"),
        fsr_newtons,
    );
    // The damaged line's number is missing from the sequence too.
    assert!(summary.contains("1 line(s) missing"), "{summary}");
    let Body::Samples(first) = &messages[0].body else {
        panic!("samples first");
    };
    assert_eq!(first.channels[4].column_header(), "little[N]");
}

#[test]
fn fsr_vanishing_mid_stream_reconnects_with_a_gap() {
    reconnects_with_a_gap("driver.fsr", FsrBoard, FSR_LINEAR, fsr_newtons);
}

#[test]
fn fsr_board_that_never_answers_is_an_error_naming_the_port() {
    never_answering_names_the_port("driver.fsr", FsrBoard, "the first FSR line");
}

#[test]
fn bad_driver_parameters_name_the_field() {
    for (kind, params, field) in [
        ("driver.leptrino", "port = \"\"", "port"),
        (
            "driver.leptrino",
            "port = \"/dev/x\"\ntimeout_s = -1.0",
            "timeout_s",
        ),
        (
            "driver.leptrino",
            "port = \"/dev/x\"\nrate_hz = 5000.0",
            "rate_hz",
        ),
        ("driver.leptrino", "port = \"/dev/x\"\nbaud = 0", "baud"),
        (
            "driver.cyberglove",
            "port = \"/dev/x\"\nrate_hz = 0.0",
            "rate_hz",
        ),
        ("driver.fsr", "port = \"/dev/x\"\nsensors = 0", "sensors"),
        ("driver.natnet", "bodies = []", "bodies"),
        ("driver.natnet", "timeout_s = 0.0", "timeout_s"),
        ("driver.fsr", "port = \"/dev/x\"\nnames = [\"a\"]", "names"),
        (
            "driver.fsr",
            "port = \"/dev/x\"\ncalibration = { model = \"linear\", gain = [1.0], offset = [0.0] }",
            "calibration",
        ),
    ] {
        let e = match support::started_node(kind, params, &[]) {
            Ok(_) => panic!("{kind} accepted {params}"),
            Err(e) => e,
        };
        assert!(e.starts_with(&format!("{field}:")), "{kind} {params}: {e}");
    }
}

/// The whole graph keeps running while the sensor is away: a filter and a sink downstream
/// of the driver see every sample and the gap, and the run ends normally.
#[test]
fn a_graph_runs_on_through_a_lost_sensor() {
    let dir = tempfile::tempdir().unwrap();
    let script = Script {
        samples: 120,
        period: Duration::from_millis(4),
        vanish_after: Some(40),
        away: Duration::from_millis(600),
        ..Script::default()
    };
    let emulator = Emulator::start(dir.path(), LeptrinoSensor::default(), script);
    let out = dir.path().join("out.jsonl");
    let graph = dir.path().join("graph.toml");
    std::fs::write(
        &graph,
        format!(
            r#"
[graph]
name = "ft-live"

[nodes.sensor]
kind = "driver.leptrino"
port = {port}
samples = 120
timeout_s = 1.0
max_backoff_s = 0.2

[nodes.filter]
kind = "signal.lowpass"
cutoff_hz = 8.0
input = "sensor.out"

[nodes.sink]
kind = "sink.jsonl"
path = {out}
inputs = ["filter.out"]
"#,
            port = toml_path(&emulator.link),
            out = toml_path(&out),
        ),
    )
    .unwrap();
    let child = support::ChildGuard::spawn(
        Command::new(env!("CARGO_BIN_EXE_segflow"))
            .arg("run")
            .arg(&graph),
    );
    let result = child.wait();
    let (stdout, stderr) = support::text(&result);
    assert!(result.status.success(), "{stdout}\n{stderr}");
    assert!(stderr.contains("lost"), "{stderr}");
    let lines = std::fs::read_to_string(&out).unwrap();
    let samples = lines.lines().filter(|l| l.contains("\"sample\"")).count();
    let gaps = lines.lines().filter(|l| l.contains("\"gap\"")).count();
    assert_eq!((samples, gaps), (120, 1), "{lines}");
    assert_eq!(emulator.sent(), 120);
}

// ---------------------------------------------------------------------------------------------
// NatNet (OptiTrack Motive)

/// Frame k's pose of body 1: position (k mm, 0.5 m, -0.25 m), a yaw of 0.01·k rad.
fn body_pose(k: usize) -> ([f32; 3], [f32; 4]) {
    let yaw = 0.01 * k as f32;
    (
        [0.001 * k as f32, 0.5, -0.25],
        [0.0, 0.0, (yaw / 2.0).sin(), (yaw / 2.0).cos()],
    )
}

fn frame_time(k: usize) -> f64 {
    10.0 + 0.008 * k as f64
}

/// A NatNet 3.0 frame of data written out field by field from the layout in
/// ../shared/reference/sensors.md §1b (not by the crate the driver decodes with).
fn frame_v3(k: usize) -> Vec<u8> {
    let (position, orientation) = body_pose(k);
    let mut p = Vec::new();
    p.extend((k as i32).to_le_bytes()); // frame number
    p.extend(0u32.to_le_bytes()); // marker sets
    p.extend(0u32.to_le_bytes()); // other markers
    p.extend(1u32.to_le_bytes()); // rigid bodies
    p.extend(1i32.to_le_bytes()); // id
    for v in position.iter().chain(&orientation) {
        p.extend(v.to_le_bytes());
    }
    p.extend(0.0002f32.to_le_bytes()); // mean marker error
    p.extend(1i16.to_le_bytes()); // params: tracking valid
    for _ in 0..4 {
        p.extend(0u32.to_le_bytes()); // skeletons, labelled markers, force plates, devices
    }
    p.extend(0u32.to_le_bytes()); // timecode
    p.extend(0u32.to_le_bytes()); // timecode subframe
    p.extend(frame_time(k).to_le_bytes());
    for _ in 0..3 {
        p.extend(0u64.to_le_bytes()); // mid-exposure, data received, transmit
    }
    p.extend(0i16.to_le_bytes()); // params
    p.extend(0i32.to_le_bytes()); // end of data
    let mut d = Vec::new();
    d.extend(7u16.to_le_bytes());
    d.extend((p.len() as u16).to_le_bytes());
    d.extend(p);
    d
}

/// A NatNet 4.1 frame with body 1 tracked and body 2 present but untracked, from the
/// crate's synthetic server.
fn frame_v41(k: usize) -> Vec<u8> {
    let (position, orientation) = body_pose(k);
    natnet::SyntheticServer::new(natnet::Version::V4_1, 1_000_000)
        .datagram(
            k as i32,
            frame_time(k),
            &[
                natnet::PlannedBody::tracked(1, position, orientation),
                natnet::PlannedBody::dropout(2),
            ],
        )
        .unwrap()
}

fn assert_pose(k: usize, row: &[f64]) {
    let expected = [0.001 * k as f64, 0.5, -0.25, 0.0, 0.0, 0.01 * k as f64];
    for (got, want) in row.iter().zip(expected) {
        assert!((got - want).abs() < 1e-5, "frame {k}: {row:?}");
    }
}

/// `timeout_s` both bounds the handshake and declares the server lost.
fn natnet_params(motive: &emulators::Motive, timeout_s: f64, extra: &str) -> String {
    format!(
        "server = \"127.0.0.1\"\ncommand_port = {}\ninterface = \"127.0.0.1\"\ntimeout_s = {timeout_s}\nmax_backoff_s = 0.2\n{extra}",
        motive.address.port()
    )
}

#[test]
fn natnet_3_frames_become_poses_on_the_frame_clock_and_a_cut_datagram_is_skipped() {
    let script = Script {
        samples: 100,
        period: Duration::from_millis(2),
        corrupt: Some(30),
        ..Script::default()
    };
    let motive =
        emulators::Motive::start(natnet::Version::new(3, 0, 0, 0), false, script, frame_v3);
    let params = natnet_params(&motive, 0.5, "samples = 99");
    let (messages, summary) =
        run_source("driver.natnet", &params, Duration::from_secs(20)).unwrap();
    let (rows, gaps) = rows_and_gaps(&messages);
    assert!(gaps.is_empty());
    let frames: Vec<usize> = (0..100).filter(|&k| k != 30).collect();
    assert_eq!(rows.len(), frames.len());
    for (&k, (t, row)) in frames.iter().zip(&rows) {
        assert_eq!(*t, (frame_time(k) * 1e9).round() as i64, "frame {k}");
        assert_pose(k, row);
    }
    assert!(summary.contains("1 malformed datagram(s)"), "{summary}");
    let Body::Samples(first) = &messages[0].body else {
        panic!("samples first");
    };
    let headers: Vec<String> = first.channels.iter().map(|c| c.column_header()).collect();
    assert_eq!(
        headers,
        [
            "px[m]",
            "py[m]",
            "pz[m]",
            "roll[rad]",
            "pitch[rad]",
            "yaw[rad]"
        ]
    );
}

#[test]
fn natnet_4_1_untracked_bodies_are_nan_and_a_lost_server_is_reconnected() {
    let script = Script {
        samples: 120,
        period: Duration::from_millis(2),
        vanish_after: Some(50),
        away: Duration::from_millis(3000),
        ..Script::default()
    };
    let motive = emulators::Motive::start(natnet::Version::V4_1, false, script, frame_v41);
    // A loss is declared after 2 s without frames: long enough that a test thread or the
    // emulator starved by the other tests running beside it is not taken for a lost server
    // (a false loss moves the stream to a new socket and drops the frames in flight).
    let params = natnet_params(&motive, 2.0, "samples = 120\nbodies = [1, 2]");
    let (messages, summary) =
        run_source("driver.natnet", &params, Duration::from_secs(20)).unwrap();
    let (rows, gaps) = rows_and_gaps(&messages);
    assert_eq!(rows.len(), 120, "{summary}");
    for (k, (_, row)) in rows.iter().enumerate() {
        assert_pose(k, &row[..6]);
        assert!(row[6..].iter().all(|v| v.is_nan()), "frame {k}: {row:?}");
    }
    assert_eq!(gaps.len(), 1, "{gaps:?}; {summary}");
    // Lost by silence, or (rarely, on a loaded machine) by a receive error first: either way
    // one loss and one reconnection.
    assert!(
        gaps[0].contains("was lost (") && gaps[0].ends_with("then reconnected"),
        "{gaps:?}; {summary}"
    );
    assert!(summary.contains("reconnected 1 time(s)"), "{summary}");
    assert!(summary.contains("120 body pose(s) untracked"), "{summary}");
    let Body::Samples(first) = &messages[0].body else {
        panic!("samples first");
    };
    assert_eq!(first.channels[6].column_header(), "b2_px[m]");
}

#[test]
fn natnet_multicast_frames_arrive_on_the_group() {
    let script = Script {
        samples: 80,
        period: Duration::from_millis(2),
        ..Script::default()
    };
    let motive = emulators::Motive::start(natnet::Version::V4_1, true, script, frame_v41);
    let params = natnet_params(&motive, 0.5, "samples = 80");
    let (messages, summary) =
        run_source("driver.natnet", &params, Duration::from_secs(20)).unwrap();
    let (rows, _) = rows_and_gaps(&messages);
    assert_eq!(rows.len(), 80, "{summary}");
    for (t, row) in &rows {
        let k = ((*t as f64 / 1e9 - 10.0) / 0.008).round() as usize;
        assert_pose(k, row);
    }
}

#[test]
fn natnet_server_that_never_answers_is_an_error_naming_it() {
    let script = Script {
        mute: true,
        ..Script::default()
    };
    let motive = emulators::Motive::start(natnet::Version::V4_1, false, script, frame_v41);
    let params = format!(
        "command_port = {}\ninterface = \"127.0.0.1\"\ntimeout_s = 0.3",
        motive.address.port()
    );
    let e = run_source("driver.natnet", &params, Duration::from_secs(5)).unwrap_err();
    assert!(
        e.contains(&format!(
            "no answer to NAT_CONNECT from Motive at 127.0.0.1:{} within 0.3 s",
            motive.address.port()
        )),
        "{e}"
    );
}

// ---------------------------------------------------------------------------------------------
// Audio

fn write_tone(path: &std::path::Path, rate: u32, frames: usize) -> Vec<f64> {
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: rate,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(path, spec).unwrap();
    let mut values = Vec::new();
    for k in 0..frames {
        let v = ((k as f64 * 0.3).sin() * 16000.0).round() as i16;
        w.write_sample(v).unwrap();
        values.push(f64::from(v) / 32768.0);
    }
    w.finalize().unwrap();
    values
}

#[test]
fn audio_from_a_file_plays_like_a_live_microphone() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("mic.wav");
    let expected = write_tone(&path, 8000, 2400);
    let started = Instant::now();
    let (messages, _) = run_source(
        "driver.audio",
        &format!("file = {}\nbatch = 256", toml_path(&path)),
        Duration::from_secs(20),
    )
    .unwrap();
    // 0.3 s of audio at its recorded pace.
    assert!(started.elapsed() >= Duration::from_millis(250));
    let (rows, _) = rows_and_gaps(&messages);
    assert_eq!(rows.iter().map(|(_, r)| r[0]).collect::<Vec<_>>(), expected);
    assert_eq!(rows[2399].0, 2399 * 125_000);
    assert_eq!(messages[0].stream, "audio");
    for (params, field) in [
        ("", "device"),
        ("device = \"default\"\nfile = \"x.wav\"", "file"),
    ] {
        let e = match support::started_node("driver.audio", params, &[]) {
            Ok(_) => panic!("accepted {params:?}"),
            Err(e) => e,
        };
        assert!(e.starts_with(&format!("{field}:")), "{e}");
    }
}

#[cfg(not(feature = "audio-device"))]
#[test]
fn audio_device_without_the_feature_says_how_to_get_it() {
    let e = match support::started_node("driver.audio", "device = \"default\"", &[]) {
        Ok(_) => panic!("a device without the feature"),
        Err(e) => e,
    };
    assert!(e.contains("--features segflow-cli/audio-device"), "{e}");
}

/// A microphone emulated by ALSA's `file` plugin: capture reads the samples of a raw file
/// (over the `null` PCM, so as fast as the driver takes them). Built with
/// `--features audio-device`; `.ci/run` runs it.
#[cfg(feature = "audio-device")]
#[test]
fn audio_device_captures_what_the_sound_card_delivers() {
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("mic.raw");
    let expected: Vec<f64> = (0..8000)
        .map(|k| f64::from((k as f32 * 0.05).sin() * 0.5))
        .collect();
    let bytes: Vec<u8> = expected
        .iter()
        .flat_map(|&v| (v as f32).to_le_bytes())
        .collect();
    std::fs::write(&raw, bytes).unwrap();
    let config = dir.path().join("asound.conf");
    std::fs::write(
        &config,
        format!(
            "</usr/share/alsa/alsa.conf>\npcm.segflow_mic {{\n  type file\n  slave.pcm \"null\"\n  \
             file \"/dev/null\"\n  infile {:?}\n  format \"raw\"\n}}\n",
            raw.display().to_string()
        ),
    )
    .unwrap();
    let graph = dir.path().join("mic.toml");
    let out = dir.path().join("mic.csv");
    std::fs::write(
        &graph,
        format!(
            "[graph]\nname = \"mic\"\n\n[nodes.mic]\nkind = \"driver.audio\"\ndevice = \
             \"alsa:segflow_mic\"\nsample_rate = 8000\nchannels = 1\nsamples = 6000\n\n\
             [nodes.sink]\nkind = \"sink.csv\"\npath = {}\ninput = \"mic.out\"\n",
            toml_path(&out)
        ),
    )
    .unwrap();
    let run = |graph: &std::path::Path| {
        support::output(
            Command::new(env!("CARGO_BIN_EXE_segflow"))
                .arg("run")
                .arg(graph)
                .env("ALSA_CONFIG_PATH", &config),
        )
    };
    let result = run(&graph);
    let (stdout, stderr) = support::text(&result);
    assert!(result.status.success(), "{stdout}\n{stderr}");
    let csv = std::fs::read_to_string(&out).unwrap();
    let rows: Vec<(f64, f64)> = csv
        .lines()
        .skip(1)
        .map(|l| {
            let (t, v) = l.split_once(',').unwrap();
            (t.parse().unwrap(), v.parse().unwrap())
        })
        .collect();
    assert_eq!(rows.len(), 6000);
    for (k, ((_, got), want)) in rows.iter().zip(&expected).enumerate() {
        assert!((got - want).abs() < 1e-7, "frame {k}: {got} vs {want}");
    }
    // On the sample clock: 125 µs apart.
    assert!((rows[5999].0 - rows[0].0 - 5999.0 / 8000.0).abs() < 1e-6);
    // A device that is not there: named, with the inputs that are.
    std::fs::write(
        &graph,
        std::fs::read_to_string(&graph)
            .unwrap()
            .replace("alsa:segflow_mic", "alsa:segflow_no_such_mic"),
    )
    .unwrap();
    let result = run(&graph);
    let (_, stderr) = support::text(&result);
    assert!(!result.status.success());
    assert!(stderr.contains("alsa:segflow_no_such_mic"), "{stderr}");
}

// ---------------------------------------------------------------------------------------------
// The shipped live graphs, against the emulated devices

/// `graphs/live/ft_mocap.toml` as a lab runs it, with only its device settings and output
/// paths changed on the command line: an emulated Leptrino sensor and an emulated Motive
/// server feed paper 000's chain, and the change points and the recording are written.
#[test]
fn the_live_ft_and_mocap_graph_runs_against_the_emulated_devices() {
    let dir = tempfile::tempdir().unwrap();
    let script = Script {
        samples: 500,
        period: Duration::from_millis(4),
        ..Script::default()
    };
    let sensor = Emulator::start(dir.path(), LeptrinoSensor::default(), script);
    let frames = Script {
        samples: 200,
        period: Duration::from_millis(8),
        ..Script::default()
    };
    let motive =
        emulators::Motive::start(natnet::Version::new(3, 0, 0, 0), false, frames, frame_v3);
    let (csv, mcap) = (dir.path().join("cp.csv"), dir.path().join("run.mcap"));
    let sets = [
        format!("ft.port={}", toml_path(&sensor.link)),
        "ft.samples=500".into(),
        "mocap.server=\"127.0.0.1\"".into(),
        format!("mocap.command_port={}", motive.address.port()),
        "mocap.interface=\"127.0.0.1\"".into(),
        "mocap.samples=199".into(),
        format!("sink.path={}", toml_path(&csv)),
        format!("record.path={}", toml_path(&mcap)),
    ];
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_segflow"));
    cmd.current_dir(support::workspace())
        .args(["run", "graphs/live/ft_mocap.toml"]);
    for set in &sets {
        cmd.arg("--set").arg(set);
    }
    let done = support::ChildGuard::spawn(&mut cmd).wait();
    let (stdout, stderr) = support::text(&done);
    assert!(done.status.success(), "{stdout}\n{stderr}");
    let carried = |edge: &str| {
        stderr
            .lines()
            .find(|l| l.trim_start().starts_with(edge))
            .map(|l| {
                l[l.find(edge).unwrap() + edge.len()..]
                    .trim_start()
                    .to_owned()
            })
            .unwrap_or_else(|| panic!("no line for {edge}: {stderr}"))
    };
    // Every sample reached the detector and the recording; nothing was dropped.
    assert!(
        carried("ft.out -> record.inputs").starts_with("500 samples"),
        "{stderr}"
    );
    assert!(
        carried("mocap.out -> record.inputs").starts_with("199 samples"),
        "{stderr}"
    );
    assert!(
        carried("ft.out -> ft_normalize.input").starts_with("500 samples"),
        "{stderr}"
    );
    assert!(
        carried("ft.out -> ft_normalize.input").ends_with(", 0 dropped"),
        "{stderr}"
    );
    let events = carried("detector.out -> sink.input");
    assert!(stderr.contains("record: wrote"), "{stderr}");
    let points = std::fs::read_to_string(&csv).unwrap();
    assert!(points.starts_with("t,index\n"), "{points}");
    let written = points.lines().count() - 1;
    assert!(
        events.starts_with(&format!("{written} change points")),
        "{events} vs {points}"
    );
    assert!(std::fs::metadata(&mcap).unwrap().len() > 1000);
    assert_eq!(sensor.sent(), 500);
}

/// An FSR board of both hands: ten sensors.
struct TwoHandBoard;

impl Device for TwoHandBoard {
    fn request(&mut self, _bytes: &[u8]) -> Vec<u8> {
        Vec::new()
    }

    fn sample(&mut self, k: usize) -> Option<Vec<u8>> {
        // The left hand presses for the first half, then the right.
        let counts: Vec<u32> = (0..10)
            .map(|i| match (i < 5, k < 100) {
                (true, true) | (false, false) => 600 + i as u32,
                _ => 2,
            })
            .collect();
        Some(fsr::format_line(k as u32, k as u64 * 10_000, &counts).into_bytes())
    }

    fn reset(&mut self) {}
}

/// `graphs/live/tactile_audio.toml` with its device settings changed on the command line: an
/// emulated FSR board, two emulated CyberGloves and a contact microphone played from a file
/// (the sound card needs the `audio-device` build) feed paper 001's two stages; the segments,
/// change points and the recording are written.
#[test]
fn the_live_tactile_and_audio_graph_runs_against_the_emulated_devices() {
    let dir = tempfile::tempdir().unwrap();
    let place = |name: &str| {
        let d = dir.path().join(name);
        std::fs::create_dir(&d).unwrap();
        d
    };
    let script = |samples| Script {
        samples,
        period: Duration::from_millis(10),
        ..Script::default()
    };
    let board = Emulator::start(&place("fsr"), TwoHandBoard, script(200));
    let left = Emulator::start(&place("left"), Glove::default(), script(150));
    let right = Emulator::start(&place("right"), Glove::default(), script(150));
    let wav = dir.path().join("mic.wav");
    write_tone(&wav, 8000, 16_000);
    let out = |name: &str| dir.path().join(name);
    let sets = [
        format!("fsr.port={}", toml_path(&board.link)),
        "fsr.samples=200".into(),
        format!("left_glove.port={}", toml_path(&left.link)),
        "left_glove.samples=150".into(),
        format!("right_glove.port={}", toml_path(&right.link)),
        "right_glove.samples=150".into(),
        format!("mic.file={}", toml_path(&wav)),
        // Stamped as a live microphone is, so that it lines up with the live sensors.
        "mic.clock=host".into(),
        format!("sink.path={}", toml_path(&out("cp.csv"))),
        format!("segments.path={}", toml_path(&out("segments.csv"))),
        format!("record.path={}", toml_path(&out("run.mcap"))),
    ];
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_segflow"));
    cmd.current_dir(support::workspace()).args([
        "run",
        "graphs/live/tactile_audio.toml",
        "--unset",
        "mic.device",
    ]);
    for set in &sets {
        cmd.arg("--set").arg(set);
    }
    let done = support::ChildGuard::spawn(&mut cmd).wait();
    let (stdout, stderr) = support::text(&done);
    assert!(done.status.success(), "{stdout}\n{stderr}");
    assert!(stderr.contains("record: wrote"), "{stderr}");
    assert!(stderr.contains(" on 6 topics to "), "{stderr}");
    // The two hands pressed one after the other: the first stage finds both contacts, and
    // the second segments the audio inside them.
    let segments = std::fs::read_to_string(out("segments.csv")).unwrap();
    assert!(
        segments.contains(",Lr/") && segments.contains(",lR/"),
        "{segments}"
    );
    assert!(
        std::fs::read_to_string(out("cp.csv"))
            .unwrap()
            .starts_with("t,index\n")
    );
    assert_eq!((board.sent(), left.sent(), right.sent()), (200, 150, 150));
}
