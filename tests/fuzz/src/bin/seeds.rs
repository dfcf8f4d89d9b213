//! Writes the seed corpora to `tests/fuzz/seeds/<target>/` from what the tests use: the shipped
//! graphs, the first lines of the demo CSVs, WAV files as the `replay.wav` tests write them,
//! wire payloads of every message kind, and device frames from the protocol encoders the
//! emulators use. Run from the repository root:
//! `cargo +nightly run --manifest-path tests/fuzz/Cargo.toml --bin seeds`.

use std::fs;
use std::path::{Path, PathBuf};

use natnet::generate::{PlannedBody, SyntheticServer};
use segflow::message::{ChangePoint, ClusterLabel, Gap, Segment};
use segflow::{Body, Channel, Message, Samples};
use segflow_nodes::protocol::{cyberglove, fsr, leptrino};

/// Lines of a demo CSV kept as a seed (the header and a few rows cover the format).
const CSV_LINES: usize = 6;

fn main() -> std::io::Result<()> {
    let root = PathBuf::from("tests/fuzz/seeds");
    graphs(&root.join("graph_load"), Path::new("graphs"))?;
    csv(&root.join("csv_read"), Path::new("data/demo"))?;
    wav(&root.join("wav_read"))?;
    let wire = wire_seeds();
    write(&root.join("wire_decode"), &wire)?;
    write(&root.join("leptrino"), &leptrino_seeds())?;
    write(&root.join("cyberglove"), &cyberglove_seeds())?;
    write(&root.join("fsr"), &fsr_seeds())?;
    write(&root.join("natnet"), &natnet_seeds())?;
    Ok(())
}

/// Writes `seeds` as `dir/<name>`, replacing what was there.
fn write(dir: &Path, seeds: &[(String, Vec<u8>)]) -> std::io::Result<()> {
    if dir.exists() {
        fs::remove_dir_all(dir)?;
    }
    fs::create_dir_all(dir)?;
    for (name, bytes) in seeds {
        fs::write(dir.join(name), bytes)?;
    }
    Ok(())
}

/// Every `.toml` under `from`, named by its path.
fn graphs(dir: &Path, from: &Path) -> std::io::Result<()> {
    let mut seeds = Vec::new();
    collect(from, "toml", &mut |path| {
        let name = path.to_string_lossy().replace('/', "_");
        seeds.push((name, fs::read(path)?));
        Ok(())
    })?;
    write(dir, &seeds)
}

/// The first lines of every `.csv` under `from`.
fn csv(dir: &Path, from: &Path) -> std::io::Result<()> {
    let mut seeds = Vec::new();
    collect(from, "csv", &mut |path| {
        let text = fs::read_to_string(path)?;
        let head: String = text.split_inclusive('\n').take(CSV_LINES).collect();
        let name = path.to_string_lossy().replace('/', "_");
        seeds.push((name, head.into_bytes()));
        Ok(())
    })?;
    // A row with an empty cell (NaN) and one too short.
    seeds.push(("gaps.csv".into(), b"t,a[m],b\n0,1,\n0.5,,2\n1,3\n".to_vec()));
    write(dir, &seeds)
}

fn collect(
    dir: &Path,
    ext: &str,
    f: &mut impl FnMut(&Path) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let mut entries: Vec<_> = fs::read_dir(dir)?.collect::<Result<_, _>>()?;
    entries.sort_by_key(|e| e.path());
    for entry in entries {
        let path = entry.path();
        if path.is_dir() {
            collect(&path, ext, f)?;
        } else if path.extension().is_some_and(|e| e == ext) {
            f(&path)?;
        }
    }
    Ok(())
}

/// Short WAV files in the formats `replay.wav` reads: 8/16/24/32-bit integer and float.
fn wav(dir: &Path) -> std::io::Result<()> {
    write(dir, &[])?;
    let formats = [
        (8, hound::SampleFormat::Int),
        (16, hound::SampleFormat::Int),
        (24, hound::SampleFormat::Int),
        (32, hound::SampleFormat::Int),
        (32, hound::SampleFormat::Float),
    ];
    for (channels, (bits, format)) in [1u16, 2, 1, 2, 1].into_iter().zip(formats) {
        let spec = hound::WavSpec {
            channels,
            sample_rate: 4000,
            bits_per_sample: bits,
            sample_format: format,
        };
        let path = dir.join(format!("{bits}bit_{format:?}_{channels}ch.wav").to_lowercase());
        let mut w = hound::WavWriter::create(&path, spec).map_err(std::io::Error::other)?;
        for k in 0..16i32 {
            let r = match format {
                hound::SampleFormat::Float => w.write_sample(k as f32 / 16.0),
                hound::SampleFormat::Int => w.write_sample((k - 8) * 15),
            };
            r.map_err(std::io::Error::other)?;
        }
        w.finalize().map_err(std::io::Error::other)?;
    }
    Ok(())
}

/// One payload per message kind, as the wire tests encode them.
fn wire_seeds() -> Vec<(String, Vec<u8>)> {
    let bodies = [
        (
            "samples",
            Body::Samples(Samples {
                recv_time_ns: 123,
                channels: vec![Channel::new("fx", "N"), Channel::new("mz", "Nm")].into(),
                timestamps_ns: vec![0, 8_000_000],
                values: vec![1.5, -2.0, f64::NAN, 4.0],
            }),
        ),
        (
            "change_point",
            Body::ChangePoint(ChangePoint {
                t_ns: 5,
                index: 3,
                score: 12.0,
                probability: 0.25,
            }),
        ),
        (
            "segment",
            Body::Segment(Segment {
                start_ns: 1,
                end_ns: 2,
                start_index: 3,
                end_index: 4,
                label: "ar2".into(),
            }),
        ),
        (
            "cluster_label",
            Body::ClusterLabel(ClusterLabel {
                start_ns: 1,
                end_ns: 2,
                cluster: -1,
                label: "noise".into(),
            }),
        ),
        (
            "gap",
            Body::Gap(Gap {
                from_ns: 10,
                to_ns: 20,
                reason: "device vanished".into(),
            }),
        ),
        ("end_of_stream", Body::EndOfStream),
    ];
    bodies
        .into_iter()
        .map(|(name, body)| {
            let msg = Message {
                stream: "ft".into(),
                seq: 7,
                body,
            };
            (name.into(), segflow::wire::encode(&msg).expect("encodes"))
        })
        .collect()
}

/// Frames a Leptrino sensor sends (as the emulator builds them), each seed led by the piece
/// size byte the target reads first.
fn leptrino_seeds() -> Vec<(String, Vec<u8>)> {
    let m = leptrino::Measurement {
        counts: [100, -200, 0x1010, 10_000, -10_000, 7],
        status: leptrino::Status(0),
    };
    let stream = [
        leptrino::limits_frame(&[200.0, 200.0, 400.0, 4.0, 4.0, 4.0]),
        m.frame(leptrino::Command::StartContinuous),
        m.frame(leptrino::Command::GetOne),
        leptrino::ack_frame(leptrino::Command::StopContinuous as u8, 0),
        leptrino::ack_frame(leptrino::Command::GetOne as u8, 3),
        vec![leptrino::DLE, leptrino::NAK],
    ]
    .concat();
    vec![
        ("stream".into(), [&[255][..], &stream].concat()),
        ("pieces_of_3".into(), [&[3][..], &stream].concat()),
        (
            "limits".into(),
            [
                &[255][..],
                &leptrino::limits_frame(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
            ]
            .concat(),
        ),
    ]
}

/// Records a CyberGlove sends, led by the sensor count and mode bytes the target reads first.
fn cyberglove_seeds() -> Vec<(String, Vec<u8>)> {
    let a: Vec<u8> = (1..=22).collect();
    let mut short = cyberglove::record(cyberglove::STREAM, &a);
    short.remove(5);
    let stream = [
        cyberglove::record(cyberglove::STREAM, &a),
        short,
        [&[cyberglove::STREAM][..], &a, b"es", &[0]].concat(),
        b"\x00?S\x16\x00U\x00".to_vec(),
    ]
    .concat();
    let polled = cyberglove::record(cyberglove::POLL, &[1, 254, 128, 7, 9]);
    vec![
        ("stream_22".into(), [&[22, 0][..], &stream].concat()),
        (
            "stream_22_pieces_of_7".into(),
            [&[22, 14][..], &stream].concat(),
        ),
        ("poll_5".into(), [&[5, 1][..], &polled].concat()),
    ]
}

/// Lines an FSR board sends, led by the piece size byte the target reads first.
fn fsr_seeds() -> Vec<(String, Vec<u8>)> {
    let mut stream = String::new();
    for seq in [0u32, 1, 3, u32::MAX] {
        stream.push_str(&fsr::format_line(
            seq,
            1000 * u64::from(seq),
            &[0, 512, 1023, 4095],
        ));
    }
    stream.push_str("$FSR,5,6,7*00\r\n");
    vec![
        ("lines".into(), [&[255][..], stream.as_bytes()].concat()),
        (
            "lines_pieces_of_5".into(),
            [&[5][..], stream.as_bytes()].concat(),
        ),
    ]
}

/// Frame datagrams of the synthetic Motive server the emulator tests use, one seed per
/// protocol layout (led by the mode byte that selects it), two frames each.
fn natnet_seeds() -> Vec<(String, Vec<u8>)> {
    let bodies = [
        PlannedBody::tracked(1, [0.1, 0.2, 0.3], [0.0, 0.0, 0.0, 1.0]),
        PlannedBody {
            tracking_valid: false,
            ..PlannedBody::tracked(2, [1.0, 2.0, 3.0], [0.5, 0.5, 0.5, 0.5])
        },
    ];
    let versions = [(3, 0), (3, 1), (4, 0), (4, 1)];
    versions
        .into_iter()
        .enumerate()
        .map(|(mode, (major, minor))| {
            let server = SyntheticServer::new(natnet::Version::new(major, minor, 0, 0), 1_000_000);
            let first = server.datagram(1, 10.0, &bodies).expect("a frame");
            let second = server.datagram(2, 10.01, &bodies[..1]).expect("a frame");
            let bytes = [&[mode as u8 | 4][..], &first, b"||", &second].concat();
            (format!("natnet_{major}_{minor}"), bytes)
        })
        .collect()
}
