//! A node kind written outside the segflow crates gets the whole CLI, and the framework can be
//! embedded in another program.

use crate::support;

use std::process::Command;

use support::{output, text, workspace};

fn segflow_plus() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_segflow-plus"));
    c.current_dir(workspace());
    c
}

fn values(csv: &str) -> Vec<Vec<f64>> {
    csv.lines()
        .skip(1)
        .map(|l| l.split(',').skip(1).map(|v| v.parse().unwrap()).collect())
        .collect()
}

#[test]
fn the_third_party_kind_is_in_the_catalogue() {
    let out = output(segflow_plus().args(["nodes", "example.scale"]));
    let (stdout, _) = text(&out);
    assert!(out.status.success());
    assert!(stdout.contains("factor (number; required)"), "{stdout}");
    assert!(stdout.contains("Factor applied to every value"), "{stdout}");
    // The built-in kinds are still there.
    let (all, _) = text(&output(segflow_plus().arg("nodes")));
    assert!(
        all.contains("example.scale") && all.contains("replay.csv"),
        "{all}"
    );
}

#[test]
fn a_graph_using_it_runs_and_scales() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scaled.csv");
    let out = output(
        segflow_plus()
            .args(["run", "examples/graphs/scale.toml", "--set"])
            .arg(format!("sink.path={}", path.display())),
    );
    assert!(out.status.success(), "{:?}", text(&out));
    let scaled = std::fs::read_to_string(&path).unwrap();
    assert!(
        scaled.starts_with("t,fx[N×2],fy[N×2],fz[N×2],mx[Nm×2]"),
        "{}",
        &scaled[..80]
    );
    let original =
        std::fs::read_to_string(workspace().join("data/demo/peg_in_hole/trial01/ft.csv")).unwrap();
    let (a, b) = (values(&scaled), values(&original));
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        let doubled: Vec<f64> = y.iter().map(|v| v * 2.0).collect();
        assert_eq!(x, &doubled);
    }
    // Its parameters are checked like a built-in's.
    let out = output(segflow_plus().args([
        "check",
        "examples/graphs/scale.toml",
        "--set",
        "double.factr=3",
    ]));
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out).1.contains("did you mean `factor`?"));
}

#[test]
fn the_embedding_example_runs() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("embed.csv");
    let out = output(
        Command::new(env!("CARGO_BIN_EXE_embed"))
            .current_dir(workspace())
            .arg(&path),
    );
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}{stderr}");
    assert!(stdout.contains("graph `embedded` finished"), "{stdout}");
    assert!(
        stdout.contains(&format!(
            "half.out -> sink.input  {} samples",
            support::demo_rows()
        )),
        "{stdout}"
    );
    assert_eq!(
        std::fs::read_to_string(&path).unwrap().lines().count(),
        support::demo_rows() + 1
    );
}

#[test]
fn the_python_wire_module_reads_and_writes_what_rust_does() {
    use segflow::message::{
        Body, ChangePoint, Channel, ClusterLabel, Gap, Message, Samples, Segment,
    };
    let bodies = vec![
        Body::Samples(Samples {
            recv_time_ns: 1_765_000_000_000_000_000,
            channels: vec![Channel::new("fx", "N"), Channel::new("mz", "N·m")].into(),
            timestamps_ns: vec![0, 8_000_000, 16_000_000],
            values: vec![1.5, -2.0, 3.25, f64::INFINITY, -0.0, 1e-300],
        }),
        Body::ChangePoint(ChangePoint {
            t_ns: -5,
            index: 3,
            score: 12.0,
            probability: 0.25,
        }),
        Body::Segment(Segment {
            start_ns: 1,
            end_ns: 2,
            start_index: 3,
            end_index: 4,
            label: "contact:left+right".into(),
        }),
        Body::ClusterLabel(ClusterLabel {
            start_ns: 1,
            end_ns: 2,
            cluster: -1,
            label: "noise".into(),
        }),
        Body::Gap(Gap {
            from_ns: 10,
            to_ns: 20,
            reason: "device vanished".into(),
        }),
        Body::EndOfStream,
    ];
    let dir = tempfile::tempdir().unwrap();
    let mut files = Vec::new();
    for (i, body) in bodies.into_iter().enumerate() {
        let msg = Message {
            stream: format!("stream{i}"),
            seq: 40 + i as u64,
            body,
        };
        let path = dir.path().join(format!("{i}.bin"));
        std::fs::write(&path, segflow::wire::encode(&msg).unwrap()).unwrap();
        files.push((path, msg));
    }
    // Python decodes each file, prints what it understood, and writes its own encoding back.
    let script = r#"
import sys
sys.path.insert(0, sys.argv[1])
import segflow_wire as w
for path in sys.argv[2:]:
    msg = w.decode(open(path, "rb").read())
    print(type(msg.body).__name__, msg.stream, msg.seq)
    open(path + ".py", "wb").write(w.encode(msg))
try:
    w.decode(open(sys.argv[2], "rb").read()[:-1])
except w.WireError as e:
    print("error:", e)
"#;
    let out = output(
        support::with_python(&mut Command::new("python3"))
            .arg("-c")
            .arg(script)
            .arg(workspace().join("examples/python"))
            .args(files.iter().map(|(p, _)| p)),
    );
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    let kinds: Vec<&str> = stdout
        .lines()
        .take(6)
        .map(|l| l.split(' ').next().unwrap())
        .collect();
    assert_eq!(
        kinds,
        [
            "Samples",
            "ChangePoint",
            "Segment",
            "ClusterLabel",
            "Gap",
            "EndOfStream"
        ]
    );
    assert!(
        stdout.lines().nth(1).unwrap().ends_with("stream1 41"),
        "{stdout}"
    );
    assert!(
        stdout.contains("error: truncated message: needed 1 more bytes for values"),
        "{stdout}"
    );
    for (path, msg) in &files {
        let theirs = std::fs::read(path.with_extension("bin.py")).unwrap();
        assert_eq!(
            theirs,
            std::fs::read(path).unwrap(),
            "Python re-encoded {path:?} differently"
        );
        let back = segflow::wire::decode(&theirs).unwrap();
        assert_eq!(back.stream, msg.stream);
    }
}

/// A detector graph over the demo's pose, with `example.scale` between source and detector
/// when `factor` is given.
fn detector_graph(factor: Option<f64>) -> String {
    let (scale, input) = match factor {
        Some(f) => (
            format!(
                "[nodes.scale]\nkind = \"example.scale\"\nfactor = {f}\ninput = \"source.pose\"\n"
            ),
            "scale.out",
        ),
        None => (String::new(), "source.pose"),
    };
    format!(
        r#"[graph]
name = "scaled-zvc"

[nodes.source]
kind = "replay.trial"
path = "data/demo/peg_in_hole/trial01"
streams = ["pose"]

{scale}
[nodes.detector]
kind = "changepoint.zvc"
threshold = 0.01
cutoff_hz = 1.0
input = "{input}"

[nodes.sink]
kind = "sink.csv"
path = "out/scaled.csv"
input = "detector.out"
"#
    )
}

#[test]
fn eval_scores_graphs_with_the_programs_own_kinds() {
    let dir = tempfile::tempdir().unwrap();
    let eval = |name: &str, factor: Option<f64>| {
        let graph = dir.path().join(name);
        std::fs::write(&graph, detector_graph(factor)).unwrap();
        let out = output(segflow_plus().arg("eval").arg(&graph).args([
            "--dataset",
            "data/demo/peg_in_hole",
            "--json",
        ]));
        let (stdout, stderr) = text(&out);
        assert!(out.status.success(), "{stdout}\n{stderr}");
        let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
        report
    };
    let plain = eval("plain.toml", None);
    let identity = eval("identity.toml", Some(1.0));
    let tiny = eval("tiny.toml", Some(1e-6));
    // Scaling by 1 changes nothing; shrinking the pose below the threshold silences ZVC's
    // velocity test, so its change points (and the scores) change.
    for key in ["f_score", "detection_rate", "precision"] {
        assert_eq!(identity[key], plain[key], "{key}: {identity} vs {plain}");
    }
    assert_eq!(identity["trials"].as_array().map(Vec::len), Some(3));
    assert_ne!(tiny["trials"], plain["trials"], "{tiny}");
}
