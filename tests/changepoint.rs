//! The change-point graphs from the CLI: they find known changes, the nodes report what the
//! library computes (NaN samples left out but counted), the two-stage scheme of paper 001, and
//! bad parameters named.

use crate::support;

use std::path::{Path, PathBuf};

use segflow_nodes::maths::changepoint::bocpd::{Bocpd, Rule};
use segflow_nodes::maths::changepoint::normal_gamma::NormalGamma;
use support::{output, text};

/// Deterministic noise in [-1, 1) (a fixed LCG), so the inputs need no data files.
fn noise(seed: u64) -> impl FnMut() -> f64 {
    let mut s = seed;
    move || {
        s = s
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (s >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }
}

/// A 2-channel CSV at 100 Hz whose level and scale change at samples 300, 600 and 900.
fn steps_csv(dir: &Path, nan_rows: &[usize]) -> PathBuf {
    let mut rand = noise(3);
    let mut csv = String::from("t,a[V],b[V]\n");
    for i in 0..1200 {
        let (level, scale) = [(0.0, 0.3), (4.0, 0.3), (4.0, 2.0), (-2.0, 0.5)][i / 300];
        let a = level + scale * rand();
        let b = if nan_rows.contains(&i) {
            String::new()
        } else {
            format!("{}", 0.5 * level + scale * rand())
        };
        csv += &format!("{},{a},{b}\n", i as f64 * 0.01);
    }
    let path = dir.join("steps.csv");
    std::fs::write(&path, csv).unwrap();
    path
}

fn run_graph(graph: &str, input: &Path, out: &Path, sets: &[&str]) -> (Vec<(f64, u64)>, String) {
    let mut cmd = crate::segflow();
    cmd.args(["run", graph, "--set"])
        .arg(format!("source.path={}", input.display()))
        .arg("--set")
        .arg(format!("sink.path={}", out.display()));
    for s in sets {
        cmd.args(["--set", s]);
    }
    let result = output(&mut cmd);
    let (stdout, stderr) = text(&result);
    assert!(result.status.success(), "{stdout}\n{stderr}");
    let csv = std::fs::read_to_string(out).unwrap();
    assert!(csv.starts_with("t,index\n"), "{csv}");
    let rows = csv
        .lines()
        .skip(1)
        .map(|l| {
            let (t, i) = l.split_once(',').unwrap();
            (t.parse().unwrap(), i.parse().unwrap())
        })
        .collect();
    (rows, stderr)
}

fn near(found: &[(f64, u64)], truth: u64, within: u64) -> bool {
    found.iter().any(|(_, i)| i.abs_diff(truth) <= within)
}

#[test]
fn the_three_graphs_find_the_changes() {
    let dir = tempfile::tempdir().unwrap();
    let input = steps_csv(dir.path(), &[]);
    for graph in ["bocpd", "fearnhead"] {
        let (found, _) = run_graph(
            &format!("graphs/changepoint/{graph}.toml"),
            &input,
            &dir.path().join("cp.csv"),
            &[],
        );
        for truth in [300, 600, 900] {
            assert!(near(&found, truth, 5), "{graph}: {truth} not in {found:?}");
        }
        assert!(
            found.len() <= 6,
            "{graph}: {} change points: {found:?}",
            found.len()
        );
        // `t` is the timestamp of the reported sample.
        assert!(
            found
                .iter()
                .all(|(t, i)| (t - *i as f64 * 0.01).abs() < 1e-9)
        );
    }
    // ZVC on the level steps: the low-passed speed rises and falls around each step.
    let (found, _) = run_graph(
        "graphs/changepoint/zvc.toml",
        &input,
        &dir.path().join("zvc.csv"),
        &["detector.threshold=3.0"],
    );
    for truth in [300, 900] {
        assert!(near(&found, truth, 30), "zvc: {truth} not in {found:?}");
    }
}

#[test]
fn the_bocpd_node_reports_what_the_library_computes_and_skips_nan_rows() {
    let dir = tempfile::tempdir().unwrap();
    let nan_rows = [10, 11, 450, 451, 452];
    let input = steps_csv(dir.path(), &nan_rows);
    let (found, stderr) = run_graph(
        "graphs/changepoint/bocpd.toml",
        &input,
        &dir.path().join("cp.csv"),
        &["detector.standardize=false", "detector.prune_below=0"],
    );
    assert!(
        stderr.contains("5 samples with NaN or infinite values left out"),
        "{stderr}"
    );
    // The library on the finite rows, mapped back to stream indices.
    let text = std::fs::read_to_string(&input).unwrap();
    let rows: Vec<(u64, Vec<f64>)> = text
        .lines()
        .skip(1)
        .enumerate()
        .filter(|(i, _)| !nan_rows.contains(i))
        .map(|(i, l)| {
            (
                i as u64,
                l.split(',').skip(1).map(|v| v.parse().unwrap()).collect(),
            )
        })
        .collect();
    let mut b = Bocpd::new(
        NormalGamma::new(0.0, 1.0, 1.0, 1.0, 2),
        2,
        100.0,
        Rule::HalfDrop,
        None,
    );
    let expected: Vec<u64> = rows
        .iter()
        .filter_map(|(_, r)| b.step(r).change)
        .map(|k| rows[k as usize].0)
        .collect();
    let got: Vec<u64> = found.iter().map(|(_, i)| *i).collect();
    assert_eq!(got, expected);
    assert!(!got.is_empty());
}

/// Two hands' tactile sums at 100 Hz (contact = above 40) and a 1 kHz audio channel whose AR
/// character changes inside the both-hands contact.
fn bimanual(dir: &Path) -> (PathBuf, PathBuf) {
    let mut rand = noise(9);
    let mut tactile = String::from("t,left[N],right[N]\n");
    for i in 0..600 {
        let t = i as f64 * 0.01;
        // Left touches from 1 s to 5 s, right from 2 s to 4 s.
        let left = if (1.0..5.0).contains(&t) { 80.0 } else { 5.0 } + 3.0 * rand();
        let right = if (2.0..4.0).contains(&t) { 70.0 } else { 5.0 } + 3.0 * rand();
        tactile += &format!("{t},{left},{right}\n");
    }
    let mut audio = String::from("t,mic[V]\n");
    let (mut y1, mut y2) = (0.0, 0.0);
    for i in 0..6000 {
        let t = i as f64 * 0.001;
        // A smooth hum, then from 3 s a fast rattle (strong negative feedback).
        let y = if t < 3.0 {
            1.6 * y1 - 0.8 * y2
        } else {
            -0.9 * y1
        } + 0.1 * rand();
        (y2, y1) = (y1, y);
        audio += &format!("{t},{y}\n");
    }
    let (a, b) = (dir.join("tactile.csv"), dir.join("audio.csv"));
    std::fs::write(&a, tactile).unwrap();
    std::fs::write(&b, audio).unwrap();
    (a, b)
}

#[test]
fn two_stages_tactile_contact_then_audio_inside_contact() {
    let dir = tempfile::tempdir().unwrap();
    let (tactile, audio) = bimanual(dir.path());
    let graph = dir.path().join("two_stage.toml");
    std::fs::write(
        &graph,
        format!(
            r#"[graph]
name = "two-stage"
[nodes.tactile]
kind = "replay.csv"
path = "{tactile}"
[nodes.audio]
kind = "replay.csv"
path = "{audio}"
[nodes.contact]
kind = "changepoint.fearnhead"
input = "tactile.out"
model = "threshold"
gamma = 40.0
p_o = 0.1
[nodes.sub]
kind = "changepoint.fearnhead"
input = "audio.out"
within = "contact.segments"
model = ["ar1", "ar2", "ar3"]
segment_s = 100.0
skip_labels = ["lr"]
[nodes.contacts]
kind = "sink.csv"
path = "{contacts}"
input = "contact.segments"
[nodes.borders]
kind = "sink.csv"
path = "{borders}"
input = "sub.segments"
[nodes.changes]
kind = "sink.csv"
path = "{changes}"
input = "sub.out"
"#,
            tactile = tactile.display(),
            audio = audio.display(),
            contacts = dir.path().join("contacts.csv").display(),
            borders = dir.path().join("borders.csv").display(),
            changes = dir.path().join("changes.csv").display(),
        ),
    )
    .unwrap();
    let out = output(crate::segflow().arg("run").arg(&graph));
    assert!(out.status.success(), "{:?}", text(&out));
    let contacts = std::fs::read_to_string(dir.path().join("contacts.csv")).unwrap();
    let labels: Vec<&str> = contacts
        .lines()
        .skip(1)
        .map(|l| l.rsplit(',').next().unwrap())
        .collect();
    assert_eq!(labels, ["lr", "Lr", "LR", "Lr", "lr"], "{contacts}");
    let starts: Vec<u64> = contacts
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(2).unwrap().parse().unwrap())
        .collect();
    assert_eq!(starts, [0, 100, 200, 400, 500]);
    // Stage two: the three contact segments, the both-hands one split where the audio changes
    // (3 s, sample 3000); the no-contact segments are dropped.
    let borders = std::fs::read_to_string(dir.path().join("borders.csv")).unwrap();
    let rows: Vec<(u64, String)> = borders
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[2].parse().unwrap(), f[4].to_owned())
        })
        .collect();
    let parents: Vec<&str> = rows
        .iter()
        .map(|(_, l)| l.split('/').next().unwrap())
        .collect();
    assert!(!parents.contains(&"lr"), "{borders}");
    assert!(
        rows.iter()
            .any(|(s, l)| s.abs_diff(3000) <= 20 && l.starts_with("LR/")),
        "{borders}"
    );
    assert_eq!(rows.first().map(|r| r.0), Some(1000), "{borders}");
    assert!(rows.len() <= 6, "{borders}");
    // The change points: every kept segment's start, the audio change inside, and where the
    // dropped no-contact segment begins (the last contact's end, 5 s).
    let changes = std::fs::read_to_string(dir.path().join("changes.csv")).unwrap();
    let at: Vec<u64> = changes
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    for expected in [1000, 2000, 4000, 5000] {
        assert!(at.contains(&expected), "{expected} missing: {changes}");
    }
    assert!(at.iter().any(|i| i.abs_diff(3000) <= 20), "{changes}");
    assert_eq!(
        at.len(),
        rows.len() + 1,
        "kept starts and the dropped one: {changes}"
    );
}

#[test]
fn bad_detector_parameters_are_named() {
    let cases = [
        (
            "graphs/changepoint/bocpd.toml",
            "detector.model=\"threshold\"",
            "BOCPD takes one model",
        ),
        (
            "graphs/changepoint/bocpd.toml",
            "detector.segment_s=0",
            "out of range",
        ),
        (
            "graphs/changepoint/bocpd.toml",
            "detector.rule=\"sometimes\"",
            "unknown variant `sometimes`",
        ),
        (
            "graphs/changepoint/fearnhead.toml",
            "detector.model=[]",
            "the list of models is empty",
        ),
        (
            "graphs/changepoint/fearnhead.toml",
            "detector.model=\"ar4\"",
            "unknown variant `ar4`, expected one of",
        ),
        (
            "graphs/changepoint/zvc.toml",
            "detector.threshold=-1",
            "out of range",
        ),
        (
            "graphs/changepoint/fearnhead.toml",
            "detector.weights=[1.0, 2.0]",
            "2 weights for 1 models",
        ),
        (
            "graphs/changepoint/fearnhead.toml",
            "detector.segment_s=nan",
            "parameter `segment_s` holds NaN, which is not a number a node can use",
        ),
        (
            "graphs/changepoint/bocpd.toml",
            "detector.min_segment_s=-1",
            "out of range",
        ),
        (
            "graphs/changepoint/bocpd.toml",
            "detector.merge_s=inf",
            "parameter `merge_s` holds inf, which is not a number a node can use",
        ),
        (
            "graphs/changepoint/bocpd.toml",
            "detector.lag_s=0",
            "out of range",
        ),
        (
            "graphs/changepoint/pelt.toml",
            "detector.penalty=\"aic\"",
            "unknown variant `aic`, expected `bic` or `mbic`",
        ),
        (
            "graphs/changepoint/pelt.toml",
            "detector.penalty=-3",
            "-3 is not a penalty",
        ),
    ];
    for (graph, set, expected) in cases {
        let out = output(crate::segflow().args(["check", graph, "--set", set]));
        assert_eq!(out.status.code(), Some(2), "{set}");
        let (_, stderr) = text(&out);
        assert!(stderr.contains(expected), "{set}: {stderr}");
        assert!(
            stderr.contains(&format!("--set {set}")),
            "{set}: not located: {stderr}"
        );
    }
}
