//! `segflow eval` end to end: a graph run on every labelled trial, scored by paper 000's
//! windows or paper 001's cues, with numbers worked out by hand for signals whose change
//! points are unmistakable; and the mistakes a user makes, refused clearly.

mod support;

use std::path::Path;
use std::process::Command;

use support::{output, text};

/// A trial whose one channel `x` steps at `steps` (s) over 3 s at 125 Hz, with a small
/// deterministic ripple, and the given labels.
fn trial(dir: &Path, steps: &[f64], labels: &str) {
    std::fs::create_dir_all(dir).unwrap();
    let mut csv = String::from("t,x[N]\n");
    for k in 0..375 {
        let t = k as f64 * 0.008;
        let level = steps.iter().filter(|&&s| t >= s).count() as f64 * 5.0;
        let ripple = 0.05 * ((k * 7919 % 101) as f64 / 101.0 - 0.5);
        csv.push_str(&format!("{t:.3},{}\n", level + ripple));
    }
    std::fs::write(dir.join("x.csv"), csv).unwrap();
    std::fs::write(dir.join("labels.toml"), labels).unwrap();
}

fn points(ts: &[f64]) -> String {
    ts.iter()
        .map(|t| format!("[[point]]\nname = \"p\"\nt = {t}\nbefore = 0.04\nafter = 0.04\n"))
        .collect()
}

const GRAPH: &str = r#"
[graph]
name = "steps"

[nodes.source]
kind = "replay.trial"
path = "unset"

[nodes.detector]
kind = "changepoint.bocpd"
input = "source.x"
model = "normal_gamma"
standardize = true
lambda = 100.0

[nodes.sink]
kind = "sink.csv"
path = "unset.csv"
input = "detector.out"
"#;

fn eval(graph: &Path, dataset: &Path, extra: &[&str]) -> (bool, String, String) {
    let out = output(
        Command::new(env!("CARGO_BIN_EXE_segflow"))
            .arg("eval")
            .arg(graph)
            .arg("--dataset")
            .arg(dataset)
            .args(extra),
    );
    let (stdout, stderr) = text(&out);
    (out.status.success(), stdout, stderr)
}

#[test]
fn paper_000_scores_follow_from_the_windows() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    // Steps at 1 s and 2 s; trial02's second label is half a second off.
    trial(&data.join("trial01"), &[1.0, 2.0], &points(&[1.0, 2.0]));
    trial(&data.join("trial02"), &[1.0, 2.0], &points(&[1.0, 2.5]));
    let graph = dir.path().join("g.toml");
    std::fs::write(&graph, GRAPH).unwrap();
    let (ok, stdout, stderr) = eval(&graph, &data, &["--json"]);
    assert!(ok, "{stdout}\n{stderr}");
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(
        report["detection_rate"],
        serde_json::json!([1.0, 0.5]),
        "{report}"
    );
    // 3 of 4 points detected, 1 false positive (trial02's step at 2 s).
    for (key, want) in [
        ("precision", 0.75),
        ("recall", 0.75),
        ("f_score", 0.75),
        ("false_positives_per_point", 0.25),
    ] {
        assert!(
            (report[key].as_f64().unwrap() - want).abs() < 1e-12,
            "{key}: {report}"
        );
    }
    assert_eq!(report["trials"][1]["false_positives"], 1);
    assert!(stderr.contains("evaluated 2/2 trials"), "{stderr}");
    // The table shows the same.
    let (ok, stdout, _) = eval(&graph, &data, &["--jobs", "1"]);
    assert!(ok);
    assert!(stdout.contains("detected [%]  100   50"), "{stdout}");
    assert!(stdout.contains("F-score 0.75"), "{stdout}");
}

#[test]
fn paper_001_scores_each_cue() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    // Cue a's main beep at 0.9 s, the step 0.3 s later; cue b's at 2.4 s with no step near.
    let cues = "[[cue]]\nname = \"a\"\nbeeps = [0.0, 0.3, 0.6, 0.9]\n\n\
                [[cue]]\nname = \"b\"\nbeeps = [1.5, 1.8, 2.1, 2.4]\n";
    trial(&data.join("trial01"), &[1.2], cues);
    let graph = dir.path().join("g.toml");
    std::fs::write(&graph, GRAPH).unwrap();
    let (ok, stdout, stderr) = eval(&graph, &data, &["--json"]);
    assert!(ok, "{stdout}\n{stderr}");
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let a = &report["cues"][0];
    assert!(
        (a["mean_timing_error"].as_f64().unwrap() - 0.3).abs() < 0.02,
        "{report}"
    );
    assert_eq!(a["undetected"], 0.0);
    assert_eq!(report["cues"][1]["undetected"], 1.0, "{report}");
    let (ok, stdout, _) = eval(&graph, &data, &[]);
    assert!(ok && stdout.contains("timing error [s]"), "{stdout}");
}

#[test]
fn evaluation_mistakes_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    trial(&data.join("trial01"), &[1.0], &points(&[1.0]));
    let graph = dir.path().join("g.toml");
    std::fs::write(&graph, GRAPH).unwrap();
    // No labelled trials.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let (ok, _, stderr) = eval(&graph, &empty, &[]);
    assert!(!ok && stderr.contains("has no labelled trials"), "{stderr}");
    // A sink that writes samples, not change points.
    let samples = dir.path().join("samples.toml");
    std::fs::write(
        &samples,
        "[graph]\nname = \"raw\"\n[nodes.source]\nkind = \"replay.trial\"\npath = \"unset\"\n\
         [nodes.sink]\nkind = \"sink.csv\"\npath = \"unset.csv\"\ninput = \"source.x\"\n",
    )
    .unwrap();
    let (ok, _, stderr) = eval(&samples, &data, &[]);
    assert!(
        !ok && stderr.contains("expected change points (header `t,index`)"),
        "{stderr}"
    );
    // A graph that fails on a trial: its error, and the trial.
    let (ok, _, stderr) = eval(&graph, &data, &["--set", "detector.lambda=0.5"]);
    assert!(!ok && stderr.contains("the graph failed on"), "{stderr}");
    assert!(stderr.contains("lambda"), "{stderr}");
    let (ok, _, stderr) = eval(&graph, &data, &["--set", "detector"]);
    assert!(
        !ok && stderr.contains("expected NODE.PARAM=VALUE"),
        "{stderr}"
    );
}
