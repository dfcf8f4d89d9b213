//! `segflow eval` end to end: a graph run on every labelled trial, scored by paper 000's
//! windows or paper 001's cues, with numbers worked out by hand for signals whose change
//! points are unmistakable; and the mistakes a user makes, refused clearly.

use crate::support;

use std::path::{Path, PathBuf};
use std::process::Command;

use support::{output, text};

/// A trial whose one channel `x` steps at `steps` (s) over 3 s at 125 Hz, with a small
/// deterministic ripple, and the given labels.
fn trial(dir: &Path, steps: &[f64], labels: &str) {
    recording(dir, steps, labels, 375, |passed| passed as f64 * 5.0);
}

/// A trial of `samples` samples whose `x` steps between 0 and 5 at `steps` (s): a staircase
/// of many steps would dwarf each one once standardised.
fn long_trial(dir: &Path, steps: &[f64], labels: &str, samples: usize) {
    recording(dir, steps, labels, samples, |passed| {
        (passed % 2) as f64 * 5.0
    });
}

/// `samples` samples of `x` at 125 Hz, `level(steps passed)` plus a ripple, and `labels`.
fn recording(
    dir: &Path,
    steps: &[f64],
    labels: &str,
    samples: usize,
    level: impl Fn(usize) -> f64,
) {
    std::fs::create_dir_all(dir).unwrap();
    let mut csv = String::from("t,x[N]\n");
    for k in 0..samples {
        let t = k as f64 * 0.008;
        let passed = steps.iter().filter(|&&s| t >= s).count();
        let ripple = 0.05 * ((k * 7919 % 101) as f64 / 101.0 - 0.5);
        csv.push_str(&format!("{t:.3},{}\n", level(passed) + ripple));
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
segment_s = 0.8

[nodes.sink]
kind = "sink.csv"
path = "unset.csv"
input = "detector.out"
"#;

/// `segflow COMMAND ARGS...`: success, stdout, stderr.
fn segflow(command: &str, args: &[&std::ffi::OsStr]) -> (bool, String, String) {
    let out = output(
        Command::new(env!("CARGO_BIN_EXE_segflow"))
            .arg(command)
            .args(args),
    );
    let (stdout, stderr) = text(&out);
    (out.status.success(), stdout, stderr)
}

fn eval(graph: &Path, dataset: &Path, extra: &[&str]) -> (bool, String, String) {
    let mut args = vec![graph.as_os_str(), "--dataset".as_ref(), dataset.as_os_str()];
    args.extend(extra.iter().map(std::ffi::OsStr::new));
    segflow("eval", &args)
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
    // A parameter the graph refuses: located before anything runs.
    let (ok, _, stderr) = eval(&graph, &data, &["--set", "detector.segment_s=0"]);
    assert!(
        !ok && stderr.contains("--set detector.segment_s=0"),
        "{stderr}"
    );
    assert!(stderr.contains("out of range"), "{stderr}");
    // No node `sink`, or no `source` with a path: what eval needs.
    let unsunk = dir.path().join("unsunk.toml");
    std::fs::write(&unsunk, GRAPH.replace("nodes.sink", "nodes.out")).unwrap();
    let (ok, _, stderr) = eval(&unsunk, &data, &[]);
    assert!(
        !ok && stderr.contains("needs a node `sink` of kind sink.csv"),
        "{stderr}"
    );
    // Normalising by a dataset's statistics that the dataset lacks.
    let normalising = dir.path().join("normalising.toml");
    std::fs::write(
        &normalising,
        GRAPH.replace("input = \"source.x\"", "input = \"scale.out\"")
            + "[nodes.scale]\nkind = \"signal.normalize\"\nstats = \"x.toml\"\ninput = \"source.x\"\n",
    )
    .unwrap();
    let (ok, _, stderr) = eval(&normalising, &data, &[]);
    assert!(!ok && stderr.contains("node `scale`"), "{stderr}");
    assert!(
        stderr.contains("stats.toml does not exist: run `segflow stats"),
        "{stderr}"
    );
    assert!(
        stderr.contains("--streams x` (the streams it normalises)"),
        "{stderr}"
    );
    // A graph that fails on a trial: its error, and the trial.
    std::fs::create_dir_all(data.join("trial02")).unwrap();
    std::fs::write(data.join("trial02/x.csv"), "t,x[N]\n0.0,1\nlater,2\n").unwrap();
    std::fs::write(data.join("trial02/labels.toml"), points(&[1.0])).unwrap();
    let (ok, _, stderr) = eval(&graph, &data, &[]);
    assert!(!ok && stderr.contains("the graph failed on"), "{stderr}");
    assert!(stderr.contains("trial02"), "{stderr}");
    let (ok, _, stderr) = eval(&graph, &data, &["--set", "detector"]);
    assert!(
        !ok && stderr.contains("expected NODE.PARAM=VALUE"),
        "{stderr}"
    );
}

/// Two step trials and a labelled dataset of four trials for the tuning tests.
fn step_dataset(data: &Path, trials: usize) {
    for k in 1..=trials {
        trial(
            &data.join(format!("trial{k:02}")),
            &[1.0, 2.0],
            &points(&[1.0, 2.0]),
        );
    }
}

#[test]
fn several_methods_side_by_side_with_a_report_and_tuned_settings() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    step_dataset(&data, 2);
    let (good, noisy) = (dir.path().join("good.toml"), dir.path().join("noisy.toml"));
    std::fs::write(&good, GRAPH).unwrap();
    std::fs::write(
        &noisy,
        GRAPH.replace("name = \"steps\"", "name = \"noisy\""),
    )
    .unwrap();
    // noisy.toml gets a tuned file with λ = 1.5: the MAP run length stays near zero, so it
    // never halves and nothing is found.
    let tuned = dir.path().join("tuned");
    std::fs::create_dir_all(&tuned).unwrap();
    std::fs::write(tuned.join("noisy.toml"), "[detector]\nsegment_s = 0.012\n").unwrap();
    let report = dir.path().join("report/eval.html");
    let both = |extra: &[&std::ffi::OsStr]| {
        let mut args = vec![
            good.as_os_str(),
            noisy.as_os_str(),
            "--dataset".as_ref(),
            data.as_os_str(),
            "--tuned".as_ref(),
            tuned.as_os_str(),
        ];
        args.extend(extra);
        segflow("eval", &args)
    };
    let (ok, stdout, stderr) = both(&["--report".as_ref(), report.as_os_str(), "--json".as_ref()]);
    assert!(ok, "{stdout}\n{stderr}");
    let json: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let methods = json["methods"].as_array().expect("one report per graph");
    assert_eq!(methods.len(), 2);
    assert_eq!(methods[0]["method"], "steps");
    assert_eq!(methods[0]["f_score"], 1.0, "{json}");
    assert!(methods[0].get("settings").is_none());
    assert_eq!(
        methods[1]["settings"][0],
        tuned.join("noisy.toml").display().to_string()
    );
    assert_eq!(
        methods[1]["f_score"], 0.0,
        "λ = 1.5 applied to noisy.toml only: {json}"
    );
    // The page: both methods, the table, charts and one figure per trial.
    let html = std::fs::read_to_string(&report).unwrap();
    assert!(html.contains("<td>steps</td>") && html.contains("<td>noisy</td>"));
    assert!(html.contains("F-score") && html.contains("trial02"));
    assert_eq!(
        html.matches("<svg").count(),
        2 + 2,
        "2 bar charts, 2 trials"
    );
    assert!(stderr.contains(&format!("wrote the report to {}", report.display())));
    // The text output compares them.
    let (_, stdout, _) = both(&[]);
    assert!(stdout.contains("method"), "{stdout}");
    assert!(stdout.contains("settings from"), "{stdout}");
}

/// `step_dataset`'s graph under another name, for a comparison of two methods.
fn two_graphs(dir: &Path) -> (PathBuf, PathBuf) {
    let (one, two) = (dir.join("one.toml"), dir.join("two.toml"));
    std::fs::write(&one, GRAPH).unwrap();
    std::fs::write(&two, GRAPH.replace("name = \"steps\"", "name = \"again\"")).unwrap();
    (one, two)
}

/// `segflow eval` of both graphs on `data`, with `extra`.
fn eval_both(graphs: &(PathBuf, PathBuf), data: &Path, extra: &[&str]) -> (bool, String, String) {
    let mut args = vec![
        graphs.0.as_os_str(),
        graphs.1.as_os_str(),
        "--dataset".as_ref(),
        data.as_os_str(),
    ];
    args.extend(extra.iter().map(std::ffi::OsStr::new));
    segflow("eval", &args)
}

#[test]
fn few_points_keep_a_column_each() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    step_dataset(&data, 2);
    let (ok, stdout, stderr) = eval_both(&two_graphs(dir.path()), &data, &[]);
    assert!(ok, "{stdout}\n{stderr}");
    assert!(
        stdout.contains("\ntrial           1    2   FP\n"),
        "{stdout}"
    );
    assert!(
        stdout.contains("\ntrial01         +    +    0\n"),
        "{stdout}"
    );
    assert!(stdout.contains("detected [%]  100  100"), "{stdout}");
    assert!(stdout.contains("1 [%] 2 [%]"), "the comparison: {stdout}");
    assert!(!stdout.contains("summarised"), "{stdout}");
}

#[test]
fn many_points_are_summarised_to_fit_and_kept_whole_in_json_and_the_report() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    // 44 steps, one every half second; trial02's labels 5 and 17 are a quarter second late.
    let steps: Vec<f64> = (1..=44).map(|k| k as f64 * 0.5).collect();
    let mut late = steps.clone();
    late[4] += 0.25;
    late[16] += 0.25;
    long_trial(&data.join("trial01"), &steps, &points(&steps), 2875);
    long_trial(&data.join("trial02"), &steps, &points(&late), 2875);
    let graphs = two_graphs(dir.path());
    let report = dir.path().join("eval.html");
    let (ok, stdout, stderr) = eval_both(
        &graphs,
        &data,
        &["--json", "--report", report.to_str().unwrap()],
    );
    assert!(ok, "{stdout}\n{stderr}");
    let json: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    for method in json["methods"].as_array().unwrap() {
        assert_eq!(method["detection_rate"].as_array().unwrap().len(), 44);
        assert_eq!(method["detection_rate"][4], 0.5, "{method}");
        for trial in method["trials"].as_array().unwrap() {
            assert_eq!(trial["detected"].as_array().unwrap().len(), 44, "{trial}");
            assert_eq!(
                trial["timing_errors"].as_array().unwrap().len(),
                44,
                "{trial}"
            );
        }
        let trial02 = &method["trials"][1];
        assert_eq!(trial02["detected"][16], false);
        assert!(trial02["timing_errors"][16].is_null(), "{trial02}");
        assert!(
            trial02["timing_errors"][17].as_f64().unwrap().abs() < 0.04,
            "{trial02}"
        );
    }
    let html = std::fs::read_to_string(&report).unwrap();
    assert!(
        html.contains("<th>point 44 [%]</th>"),
        "every point in the report"
    );
    // The text: no column per point, every line within 100 columns (stdout is a pipe).
    let (ok, stdout, _) = eval_both(&graphs, &data, &[]);
    assert!(ok);
    for line in stdout
        .lines()
        .filter(|l| !l.contains(data.to_str().unwrap()))
    {
        assert!(
            line.chars().count() <= 100,
            "{} columns: {line}\n{stdout}",
            line.chars().count()
        );
    }
    assert!(
        !stdout.contains("detected [%]") && !stdout.contains("44 [%]"),
        "{stdout}"
    );
    let words = stdout.split_whitespace().collect::<Vec<_>>().join(" ");
    assert!(
        words.contains(
            "44 labelled points per trial: a column each would take 237 columns, more than the \
             100 of this output (stdout is not a terminal), so they are summarised; --json and \
             --report have every point."
        ),
        "{stdout}"
    );
    assert!(
        stdout.contains("trial             found    FP  median |error| [s]  missed points\n"),
        "{stdout}"
    );
    assert!(
        stdout.contains("\ntrial01           44/44     0"),
        "{stdout}"
    );
    let trial02 = stdout.lines().find(|l| l.starts_with("trial02 ")).unwrap();
    assert!(
        trial02.contains("42/44     2") && trial02.ends_with("  5, 17"),
        "{stdout}"
    );
    assert!(
        stdout.contains("\nall               86/88     2"),
        "{stdout}"
    );
    assert!(
        stdout.contains(
            "detected in every trial: 42 of 44 points\nleast detected: 5 (50%), 17 (50%)\n"
        ),
        "{stdout}"
    );
    assert!(stdout.contains("F-score 0.98"), "{stdout}");
    assert!(
        stdout.contains("method   points  always  |error| [s]"),
        "the comparison: {stdout}"
    );
    assert!(stdout.contains("\nsteps        44      42"), "{stdout}");
}

/// A trial of `trial`'s steps whose one stream is `stream.csv`.
fn stream_trial(dir: &Path, stream: &str) {
    trial(dir, &[1.0, 2.0], &points(&[1.0, 2.0]));
    std::fs::rename(dir.join("x.csv"), dir.join(format!("{stream}.csv"))).unwrap();
}

#[test]
fn a_graph_asking_for_streams_the_trials_lack_is_refused_with_the_set_that_fixes_it() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    stream_trial(&data.join("trial01"), "pose");
    stream_trial(&data.join("trial02"), "pose");
    // trial03 also has ft: the streams that count are those of every trial.
    stream_trial(&data.join("trial03"), "pose");
    std::fs::copy(data.join("trial03/pose.csv"), data.join("trial03/ft.csv")).unwrap();
    let graph = dir.path().join("pose.toml");
    let text = GRAPH
        .replace(
            "path = \"unset\"",
            "path = \"unset\"\nstreams = [\"pose\", \"ft\"]",
        )
        .replace("source.x", "source.pose");
    std::fs::write(&graph, &text).unwrap();
    let (ok, _, stderr) = eval(&graph, &data, &[]);
    assert!(!ok, "{stderr}");
    for fragment in [
        format!(
            "{}: node `source` (replay.trial) plays the streams pose, ft, and not every trial of {} has them",
            graph.display(),
            data.display()
        ),
        "  ft: missing from 2 of the 3 trials (trial01, trial02)\n".to_owned(),
        "the streams every trial has (file names without .csv or .wav): pose\n".to_owned(),
        "to play only those of its streams that every trial has: --set 'source.streams=[\"pose\"]'"
            .to_owned(),
    ] {
        assert!(
            stderr.contains(&fragment),
            "`{fragment}` missing from:\n{stderr}"
        );
    }
    assert!(
        !stderr.contains("evaluated"),
        "refused before any run: {stderr}"
    );
    // The hint, as the shell passes it, makes the graph run.
    let hint = stderr
        .split("--set '")
        .nth(1)
        .unwrap()
        .split('\'')
        .next()
        .unwrap();
    let (ok, stdout, stderr) = eval(&graph, &data, &["--set", hint]);
    assert!(ok && stdout.contains("F-score 1.00"), "{stdout}\n{stderr}");
    // No trial has ft: said so. A node that reads ft: no `--set` can help.
    std::fs::remove_file(data.join("trial03/ft.csv")).unwrap();
    std::fs::write(&graph, text.replace("source.pose", "source.ft")).unwrap();
    let (ok, _, stderr) = eval(&graph, &data, &[]);
    assert!(!ok, "{stderr}");
    assert!(
        stderr.contains(
            "  ft: no trial has it (no ft.csv or ft.wav in any of the 3 trial folders)\n"
        ),
        "{stderr}"
    );
    assert!(
        stderr.contains("node `detector` reads source.ft, so the graph cannot run without it"),
        "{stderr}"
    );
    assert!(!stderr.contains("--set '"), "{stderr}");
}

fn tune(args: &[&std::ffi::OsStr]) -> (bool, String, String) {
    segflow("tune", args)
}

/// A folder with `trials` step trials, the step graph, and where the grid goes.
fn tuning_fixture(trials: usize) -> (tempfile::TempDir, PathBuf, PathBuf, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    step_dataset(&data, trials);
    let graph = dir.path().join("g.toml");
    std::fs::write(&graph, GRAPH).unwrap();
    let grid = dir.path().join("grid.toml");
    (dir, data, graph, grid)
}

#[test]
fn tune_ranks_the_grid_splits_the_trials_and_writes_a_usable_best_setting() {
    let (dir, data, graph, grid) = tuning_fixture(4);
    // λ = 1.5 finds nothing (the MAP run length never grows to halve); 100 finds the steps.
    std::fs::write(&grid, "[detector]\nsegment_s = [0.012, 0.8]\n").unwrap();
    let best = dir.path().join("best.toml");
    let report = dir.path().join("tune.html");
    let (ok, stdout, stderr) = tune(&[
        graph.as_os_str(),
        "--dataset".as_ref(),
        data.as_os_str(),
        "--grid".as_ref(),
        grid.as_os_str(),
        "--holdout".as_ref(),
        "0.5".as_ref(),
        "--out".as_ref(),
        best.as_os_str(),
        "--report".as_ref(),
        report.as_os_str(),
        "--json".as_ref(),
    ]);
    assert!(ok, "{stdout}\n{stderr}");
    let json: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(json["metric"], "f_score");
    assert_eq!(json["train"], serde_json::json!(["trial01", "trial03"]));
    assert_eq!(json["test"], serde_json::json!(["trial02", "trial04"]));
    let ranking = json["ranking"].as_array().unwrap();
    assert_eq!(ranking.len(), 2);
    assert_eq!(
        ranking[0]["setting"][0],
        serde_json::json!(["detector.segment_s", 0.8])
    );
    assert_eq!(ranking[0]["score"], 1.0);
    assert!(ranking[1]["score"].as_f64().unwrap() < 0.2, "{json}");
    assert_eq!(json["test_score"], 1.0);
    assert!(
        stderr.contains("evaluated 4/4 runs"),
        "2 settings × 2 training trials: {stderr}"
    );
    // The best setting runs as it is, through eval and run.
    let file = std::fs::read_to_string(&best).unwrap();
    assert!(file.contains("[detector]\nsegment_s = 0.8"), "{file}");
    let (ok, stdout, stderr) = eval(
        &graph,
        &data,
        &["--set-file", best.to_str().unwrap(), "--json"],
    );
    assert!(ok, "{stderr}");
    let scored: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(scored["f_score"], 1.0);
    let html = std::fs::read_to_string(&report).unwrap();
    assert!(
        html.contains("f_score over detector.segment_s"),
        "the sweep is drawn"
    );
    assert!(html.contains("The best setting on the test trials"));
    // The text ranking, tested on a separate dataset.
    let other = dir.path().join("other");
    step_dataset(&other, 3);
    let (ok, stdout, stderr) = tune(&[
        graph.as_os_str(),
        "--dataset".as_ref(),
        data.as_os_str(),
        "--test-dataset".as_ref(),
        other.as_os_str(),
        "--grid".as_ref(),
        grid.as_os_str(),
        "--out".as_ref(),
        best.as_os_str(),
    ]);
    assert!(ok, "{stderr}");
    assert!(
        stdout.contains("2 settings of detector.segment_s on 4 training trials, by f_score"),
        "{stdout}"
    );
    assert!(
        stdout.contains("the best setting on 3 test trials"),
        "{stdout}"
    );
    assert!(
        stdout.contains(&format!("on {}", other.display())),
        "{stdout}"
    );
}

#[test]
fn tuning_mistakes_are_named() {
    let (_dir, data, graph, grid) = tuning_fixture(2);
    let refused = |grid_text: &str, extra: &[&str], fragments: &[&str]| {
        std::fs::write(&grid, grid_text).unwrap();
        let mut args: Vec<&std::ffi::OsStr> = vec![
            graph.as_os_str(),
            "--dataset".as_ref(),
            data.as_os_str(),
            "--grid".as_ref(),
            grid.as_os_str(),
        ];
        args.extend(extra.iter().map(|a| std::ffi::OsStr::new(*a)));
        let (ok, _, stderr) = tune(&args);
        assert!(!ok, "{grid_text} {extra:?} was accepted");
        for f in fragments {
            assert!(stderr.contains(f), "`{f}` missing from:\n{stderr}");
        }
    };
    refused(
        "[detector]\nsegment_s = 0.8\n",
        &[],
        &["`detector.segment_s` must be a non-empty list"],
    );
    refused("[detector]\nsegment_s = []\n", &[], &["non-empty list"]);
    refused(
        "segment_s = [1, 2]\n",
        &[],
        &["`segment_s` must be a `[segment_s]` table"],
    );
    refused("[detector\n", &[], &["grid", "grid.toml"]);
    refused("", &[], &["has no parameters"]);
    refused(
        "[detecter]\nsegment_s = [0.8]\n",
        &[],
        &[
            "the setting detecter.segment_s=0.8 is refused",
            "did you mean `detector`?",
        ],
    );
    refused(
        "[detector]\nsegment_s = [0.0, 0.8]\n",
        &[],
        &[
            "the setting detector.segment_s=0.0 is refused",
            "out of range",
        ],
    );
    let ok_grid = "[detector]\nsegment_s = [0.8]\n";
    refused(
        ok_grid,
        &["--holdout", "1.5"],
        &["--holdout must be a fraction between 0 and 1"],
    );
    refused(
        ok_grid,
        &["--holdout", "0.1"],
        &["leaves no training or no test trial"],
    );
    refused(
        ok_grid,
        &["--metric", "timing_error"],
        &[
            "--metric timing_error scores cues (paper 001)",
            "has labelled points",
        ],
    );
}

#[test]
fn segflows_own_graphs_run_on_a_dataset_with_ft_and_pose() {
    let out = output(
        Command::new(env!("CARGO_BIN_EXE_segflow"))
            .current_dir(support::workspace())
            .args([
                "eval",
                "graphs/segflow/ft_pose.toml",
                "graphs/segflow/pose.toml",
            ])
            .args(["--dataset", "data/demo/bottle_lid", "--json"]),
    );
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    let json: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let methods = json["methods"].as_array().unwrap();
    let names: Vec<&str> = methods
        .iter()
        .map(|m| m["method"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["segflow-ft-pose", "segflow-pose"]);
    for m in methods {
        assert_eq!(m["trials"].as_array().unwrap().len(), 3, "{m}");
        let f = m["f_score"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&f), "{m}");
    }
}

#[test]
fn the_shipped_paper_000_graphs_run_on_both_demo_tasks() {
    let graphs: Vec<std::path::PathBuf> =
        std::fs::read_dir(support::workspace().join("graphs/sugawara"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|e| e == "toml"))
            .collect();
    assert_eq!(graphs.len(), 8, "one graph per row of Table I: {graphs:?}");
    for task in ["peg_in_hole", "bottle_lid"] {
        let out = output(
            Command::new(env!("CARGO_BIN_EXE_segflow"))
                .current_dir(support::workspace())
                .arg("eval")
                .args(&graphs)
                .args(["--dataset", &format!("data/demo/{task}"), "--json"]),
        );
        let (stdout, stderr) = text(&out);
        assert!(out.status.success(), "{task}: {stderr}");
        let json: serde_json::Value = serde_json::from_str(&stdout).unwrap();
        let methods = json["methods"].as_array().unwrap();
        let mut names: Vec<&str> = methods
            .iter()
            .map(|m| m["method"].as_str().unwrap())
            .collect();
        names.sort();
        assert_eq!(
            names,
            [
                "bocpd-all",
                "bocpd-ft",
                "bocpd-pos",
                "bocpd-pos-ft",
                "bocpd-vel",
                "proposed",
                "zvc-ft",
                "zvc-pos"
            ]
        );
        for m in methods {
            assert_eq!(
                m["detection_rate"].as_array().unwrap().len(),
                4,
                "{task}: {m}"
            );
            assert_eq!(m["trials"].as_array().unwrap().len(), 3, "{task}: {m}");
        }
        // As measured on the demo trials (see BENCHMARKS.md for 20 trials per task).
        let proposed = methods.iter().find(|m| m["method"] == "proposed").unwrap();
        assert_eq!(
            proposed["detection_rate"],
            serde_json::json!([1.0, 1.0, 1.0, 1.0]),
            "{task}"
        );
    }
}

#[test]
fn unset_reaches_every_run_so_a_kind_swap_evaluates() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    trial(&data.join("trial01"), &[1.0, 2.0], &points(&[1.0, 2.0]));
    let graph = dir.path().join("g.toml");
    let with_rule = GRAPH.replace("segment_s = 0.8", "segment_s = 0.8\nrule = \"half_drop\"");
    std::fs::write(&graph, with_rule).unwrap();
    let swap = ["--set", "detector.kind=changepoint.fearnhead"];
    let (ok, _, stderr) = eval(&graph, &data, &swap);
    assert!(!ok);
    assert!(
        stderr.contains("leaves parameter `rule` of changepoint.bocpd")
            && stderr.contains("add --unset detector.rule"),
        "{stderr}"
    );
    let (ok, stdout, stderr) = eval(
        &graph,
        &data,
        &[&swap[..], &["--unset", "detector.rule", "--json"]].concat(),
    );
    assert!(ok, "{stdout}\n{stderr}");
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    // Two unmistakable steps, each found by the exact segmentation.
    assert_eq!(
        report["trials"][0]["detected"],
        serde_json::json!([true, true]),
        "{report}"
    );
}

/// `eval` and `tune` read a graph's includes outside its folder only when told, as `run` does,
/// and pass the permission on to every run.
#[test]
fn eval_and_tune_take_an_outside_include_only_when_allowed() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    step_dataset(&data, 2);
    // The detector lives beside the graphs' folder, shared by the graphs in it.
    let (head, detector) = GRAPH.split_at(GRAPH.find("[nodes.detector]").unwrap());
    std::fs::write(dir.path().join("detector.toml"), detector).unwrap();
    std::fs::create_dir(dir.path().join("graphs")).unwrap();
    let graph = dir.path().join("graphs/g.toml");
    let head = head.replace("[graph]\n", "[graph]\ninclude = [\"../detector.toml\"]\n");
    std::fs::write(&graph, head).unwrap();
    let (ok, stdout, stderr) = eval(&graph, &data, &[]);
    assert!(!ok, "{stdout}");
    assert!(
        stderr.contains("is outside the graph's folder")
            && stderr.contains("--allow-outside-includes"),
        "{stderr}"
    );
    let (ok, stdout, stderr) = eval(&graph, &data, &["--allow-outside-includes", "--json"]);
    assert!(ok, "{stdout}\n{stderr}");
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(
        report["detection_rate"],
        serde_json::json!([1.0, 1.0]),
        "{report}"
    );
    let grid = dir.path().join("grid.toml");
    std::fs::write(&grid, "[detector]\nsegment_s = [0.012, 0.8]\n").unwrap();
    let out = dir.path().join("best.toml");
    let tuned = |extra: &[&str]| {
        let mut args: Vec<&std::ffi::OsStr> = vec![
            graph.as_os_str(),
            "--dataset".as_ref(),
            data.as_os_str(),
            "--grid".as_ref(),
            grid.as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
        ];
        args.extend(extra.iter().map(std::ffi::OsStr::new));
        tune(&args)
    };
    let (ok, _, stderr) = tuned(&[]);
    assert!(
        !ok && stderr.contains("is outside the graph's folder"),
        "{stderr}"
    );
    let (ok, stdout, stderr) = tuned(&["--allow-outside-includes"]);
    assert!(ok, "{stdout}\n{stderr}");
    assert!(out.is_file(), "{stdout}\n{stderr}");
}
