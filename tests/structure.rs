//! From segments to task structure end to end: a dataset of demonstrations whose position
//! steps between known places, segmented by BOCPD, clustered into subgoals by `cluster.dbscan`,
//! joined by `plan.scurve` within its limits at every sample; `segflow eval` scoring cluster
//! labels against labelled phases with numbers worked out by hand; and each user mistake.

use crate::support;

use std::path::{Path, PathBuf};
use std::process::Command;

use support::{output, text};

fn segflow(args: &[&std::ffi::OsStr]) -> (bool, String, String) {
    let out = output(Command::new(env!("CARGO_BIN_EXE_segflow")).args(args));
    let (stdout, stderr) = text(&out);
    (out.status.success(), stdout, stderr)
}

fn args<'a>(words: &'a [&'a str]) -> Vec<&'a std::ffi::OsStr> {
    words.iter().map(std::ffi::OsStr::new).collect()
}

/// A demonstration: position `x` starts at `start` and steps by +1 m at 1 s and 2 s (3 s at
/// 125 Hz, a small deterministic ripple); its labelled phases are `phases`.
fn demonstration(dir: &Path, start: f64, phases: &str) {
    std::fs::create_dir_all(dir).unwrap();
    let mut csv = String::from("t,x[m]\n");
    for k in 0..375 {
        let t = k as f64 * 0.008;
        let level = [1.0, 2.0].iter().filter(|&&s| t >= s).count() as f64;
        let ripple = 0.005 * ((k * 7919 % 101) as f64 / 101.0 - 0.5);
        csv.push_str(&format!("{t:.3},{}\n", start + level + ripple));
    }
    std::fs::write(dir.join("pose.csv"), csv).unwrap();
    std::fs::write(dir.join("labels.toml"), phases).unwrap();
}

/// Phases that match the plateaus: `a` until 1 s, `b` until 2 s, `c` to the end.
const PLATEAUS: &str = "[[phase]]\nstart = 0.0\nend = 1.0\nname = \"a\"\n\n\
                        [[phase]]\nstart = 1.0\nend = 2.0\nname = \"b\"\n\n\
                        [[phase]]\nstart = 2.0\nend = 3.0\nname = \"c\"\n";

/// Three demonstrations started 10, 20 and 30 m apart.
fn dataset(root: &Path, phases: &str) -> PathBuf {
    let data = root.join("data");
    for (k, start) in [10.0, 20.0, 30.0].iter().enumerate() {
        demonstration(&data.join(format!("demo{k}")), *start, phases);
    }
    data
}

/// Every demonstration of a dataset, cut by BOCPD at its steps: nodes `source` and `detector`.
const SEGMENTED: &str = r#"
[nodes.source]
kind = "replay.dataset"
path = "unset"

[nodes.detector]
kind = "changepoint.bocpd"
input = "source.pose"
model = "normal_gamma"
mu0 = 0.0
k0 = 0.0001
a0 = 1.0
b0 = 0.0001
segment_s = 0.8
"#;

fn graph(root: &Path, out: &Path) -> PathBuf {
    let text = format!(
        r#"
[graph]
name = "structure"

{SEGMENTED}

[nodes.goals]
kind = "cluster.dbscan"
eps = 0.2
min_samples = 2
subgoals = {subgoals:?}
input = "source.pose"
segments = "detector.out"
trials = "source.trials"

[nodes.command]
kind = "plan.scurve"
velocity = 0.5
acceleration = 1.0
jerk = 4.0
period_s = 0.005
subgoals = "goals.subgoals"

[nodes.sink]
kind = "sink.csv"
path = {labels:?}
input = "goals.out"

[nodes.trials]
kind = "sink.csv"
path = {trials:?}
input = "source.trials"

[nodes.trajectory]
kind = "sink.csv"
path = {trajectory:?}
input = "command.out"
"#,
        subgoals = out.join("subgoals.toml").display().to_string(),
        labels = out.join("labels.csv").display().to_string(),
        trials = out.join("trials.csv").display().to_string(),
        trajectory = out.join("trajectory.csv").display().to_string(),
    );
    let path = root.join("structure.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn rows(path: &Path) -> Vec<Vec<f64>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|f| f.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect()
}

#[test]
fn demonstrations_become_ordered_subgoals_and_a_trajectory_within_its_limits() {
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path(), PLATEAUS);
    let out = dir.path().join("out");
    let graph = graph(dir.path(), &out);
    let (ok, stdout, stderr) = segflow(&args(&[
        "run",
        graph.to_str().unwrap(),
        "--set",
        &format!("source.path={:?}", data.display().to_string()),
    ]));
    assert!(ok, "{stdout}\n{stderr}");
    assert!(
        stderr.contains("9 segments of 3 demonstrations: 3 subgoals, 0 noise"),
        "{stderr}"
    );
    // Each demonstration's segments end (relative to its start) at 0, 1 and 2 m.
    let goals: toml::Table =
        toml::from_str(&std::fs::read_to_string(out.join("subgoals.toml")).unwrap()).unwrap();
    let centres: Vec<f64> = goals["subgoal"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| g["centre"][0].as_float().unwrap())
        .collect();
    for (c, want) in centres.iter().zip([0.0, 1.0, 2.0]) {
        assert!((c - want).abs() < 0.01, "{centres:?}");
    }
    assert_eq!(
        goals["transitions"]["sequence"].as_array().unwrap().len(),
        3
    );
    let start: Vec<f64> = goals["transitions"]["start"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_float().unwrap())
        .collect();
    assert_eq!(start, vec![1.0, 0.0, 0.0]);
    assert_eq!(
        goals["transitions"]["matrix"].to_string(),
        "[[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]]"
    );
    // One label per segment, three per demonstration, on the dataset clock.
    let labels = rows(&out.join("labels.csv"));
    assert_eq!(
        labels.iter().map(|r| r[2] as i64).collect::<Vec<_>>(),
        vec![0, 1, 2, 0, 1, 2, 0, 1, 2]
    );
    // The command: from the origin through 0, 1 and 2 m, never beyond its limits.
    let trajectory = rows(&out.join("trajectory.csv"));
    let (p, v, a) = (1, 2, 3);
    for r in &trajectory {
        assert!(
            r[v].abs() <= 0.5 + 1e-9 && r[a].abs() <= 1.0 + 1e-9,
            "{r:?}"
        );
    }
    for w in trajectory.windows(2) {
        let jerk = (w[1][a] - w[0][a]) / (w[1][0] - w[0][0]);
        assert!(jerk.abs() <= 4.0 * (1.0 + 1e-6), "{w:?}");
    }
    let last = trajectory.last().unwrap();
    assert!(
        (last[p] - centres[2]).abs() < 1e-9 && last[v] == 0.0,
        "{last:?}"
    );
    // Rest to rest: it comes to a stop at the 1 m subgoal on the way (between two samples;
    // within one period of rest the speed is below J·dt²/2 = 5e-5 m/s).
    assert!(
        trajectory
            .iter()
            .any(|r| (r[p] - centres[1]).abs() < 1e-6 && r[v].abs() < 5e-5)
    );
    // The same command from the subgoals file.
    let from_file = dir.path().join("from_file.toml");
    std::fs::write(
        &from_file,
        format!(
            "[nodes.command]\nkind = \"plan.scurve\"\nfile = {:?}\nvelocity = 0.5\nacceleration = 1.0\njerk = 4.0\nperiod_s = 0.005\n\
             [nodes.sink]\nkind = \"sink.csv\"\npath = {:?}\ninput = \"command.out\"\n",
            out.join("subgoals.toml").display().to_string(),
            out.join("again.csv").display().to_string()
        ),
    )
    .unwrap();
    let (ok, _, stderr) = segflow(&args(&["run", from_file.to_str().unwrap()]));
    assert!(ok, "{stderr}");
    assert_eq!(rows(&out.join("again.csv")), trajectory);
}

#[test]
fn eval_scores_cluster_labels_against_the_labelled_phases() {
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path(), PLATEAUS);
    let out = dir.path().join("out");
    let graph = graph(dir.path(), &out);
    let eval = |extra: &[&str]| {
        let mut words = vec![
            "eval",
            graph.to_str().unwrap(),
            "--dataset",
            data.to_str().unwrap(),
            "--json",
        ];
        words.extend(extra);
        let (ok, stdout, stderr) = segflow(&args(&words));
        assert!(ok, "{stdout}\n{stderr}");
        serde_json::from_str::<serde_json::Value>(&stdout).unwrap()
    };
    // Clusters are the phases: every score is 1.
    let report = eval(&[]);
    for key in ["ari", "nmi", "purity"] {
        assert_eq!(report["classes"][key], 1.0, "{key}: {report}");
    }
    assert_eq!(report["trials"].as_array().unwrap().len(), 3);
    // The trial's 3 s span, scored every 10 ms: samples 0 to 299.
    assert_eq!(report["trials"][0]["scored_samples"], 300, "{report}");
    // One cluster for everything (a radius wider than the demonstrations): the partition
    // says nothing, ARI and NMI are 0, and purity is the largest phase's share, 100 of 300.
    let report = eval(&["--set", "goals.eps=5.0"]);
    assert_eq!(report["classes"]["ari"], 0.0, "{report}");
    assert_eq!(report["classes"]["nmi"], 0.0, "{report}");
    let purity = report["classes"]["purity"].as_f64().unwrap();
    assert!((purity - 100.0 / 300.0).abs() < 1e-12, "{report}");
    // The table and the report.
    let html = dir.path().join("r.html");
    let (ok, stdout, stderr) = segflow(&args(&[
        "eval",
        graph.to_str().unwrap(),
        "--dataset",
        data.to_str().unwrap(),
        "--report",
        html.to_str().unwrap(),
    ]));
    assert!(ok, "{stderr}");
    assert!(stdout.contains("dataset"), "{stdout}");
    assert!(
        stdout.contains("3 subgoals over x[m], in the most probable order"),
        "{stdout}"
    );
    let page = std::fs::read_to_string(&html).unwrap();
    assert!(page.contains("Subgoals: structure") && page.contains("labelled phases"));
    // The user's own output files were not touched by the evaluation.
    assert!(!out.exists(), "eval wrote into the graph's own paths");
}

#[test]
fn structure_mistakes_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path(), PLATEAUS);
    let out = dir.path().join("out");
    let graph = graph(dir.path(), &out);
    let run = |extra: &[&str]| {
        let mut words = vec![
            "run".to_owned(),
            graph.display().to_string(),
            "--set".into(),
            format!("source.path={:?}", data.display().to_string()),
        ];
        for e in extra {
            words.push("--set".into());
            words.push((*e).to_owned());
        }
        let words: Vec<&str> = words.iter().map(String::as_str).collect();
        segflow(&args(&words))
    };
    for (set, expected) in [
        ("goals.eps=-1.0", "eps"),
        ("goals.min_samples=0", "min_samples"),
        (
            "goals.channels=[\"y\"]",
            "node `goals`: parameter `channels`: the stream has no channel `y`; it has: x",
        ),
        (
            "command.file=\"x.toml\"",
            "give the subgoals either as a file or through input `subgoals`, not both",
        ),
        (
            "command.velocity=[1.0, 2.0]",
            "node `command`: parameter `velocity` gives 2 limits for the 1 axes x",
        ),
        ("command.jerk=0.0", "0 is not a positive limit"),
        (
            "command.origin=[0.0, 1.0]",
            "parameter `origin` has 2 coordinates for the 1 axes x",
        ),
    ] {
        let (ok, _, stderr) = run(&[set]);
        assert!(!ok && stderr.contains(expected), "{set}: {stderr}");
    }
    // A subgoals file that is not one.
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "axes = []\n").unwrap();
    let alone = dir.path().join("alone.toml");
    std::fs::write(
        &alone,
        format!(
            "[nodes.command]\nkind = \"plan.scurve\"\nfile = {:?}\nvelocity = 1.0\nacceleration = 1.0\njerk = 1.0\n\
             [nodes.sink]\nkind = \"sink.csv\"\npath = {:?}\ninput = \"command.out\"\n",
            bad.display().to_string(),
            dir.path().join("x.csv").display().to_string()
        ),
    )
    .unwrap();
    let (ok, _, stderr) = segflow(&args(&["run", alone.to_str().unwrap()]));
    assert!(
        !ok && stderr.contains("node `command`") && stderr.contains("bad.toml"),
        "{stderr}"
    );
    // eval of a dataset graph without the trials sink, and tune of one.
    let untrialled = dir.path().join("untrialled.toml");
    std::fs::write(
        &untrialled,
        std::fs::read_to_string(&graph)
            .unwrap()
            .replace("[nodes.trials]", "[nodes.spans]"),
    )
    .unwrap();
    let (ok, _, stderr) = segflow(&args(&[
        "eval",
        untrialled.to_str().unwrap(),
        "--dataset",
        data.to_str().unwrap(),
    ]));
    assert!(
        !ok && stderr.contains("needs a node `trials` of kind sink.csv wired to `source.trials`"),
        "{stderr}"
    );
    let grid = dir.path().join("grid.toml");
    std::fs::write(&grid, "[goals]\neps = [0.1, 0.2]\n").unwrap();
    let (ok, _, stderr) = segflow(&args(&[
        "tune",
        graph.to_str().unwrap(),
        "--dataset",
        data.to_str().unwrap(),
        "--grid",
        grid.to_str().unwrap(),
    ]));
    assert!(
        !ok && stderr.contains("a dataset graph is scored by `segflow eval`"),
        "{stderr}"
    );
}

/// A graph that segments each demonstration by BOCPD and classes the segments with k-OMMs,
/// `classes` holding the node's own settings (`k = …` to fit, `model = …` to classify).
fn omm_graph(root: &Path, name: &str, classes: &str, labels: &Path) -> PathBuf {
    let text = format!(
        r#"
[graph]
name = "omm"

{SEGMENTED}

[nodes.classes]
kind = "cluster.omm"
{classes}
states = 5
variance = 0.5
input = "source.pose"
segments = "detector.out"
trials = "source.trials"

[nodes.sink]
kind = "sink.csv"
path = {labels:?}
input = "classes.out"

[nodes.trials]
kind = "sink.csv"
path = "unused.csv"
input = "source.trials"
"#,
        labels = labels.display().to_string()
    );
    let path = root.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// `segflow eval GRAPH --dataset DATA --json`, which must succeed.
fn eval_json(graph: &Path, data: &Path) -> serde_json::Value {
    let (ok, stdout, stderr) = segflow(&args(&[
        "eval",
        graph.to_str().unwrap(),
        "--dataset",
        data.to_str().unwrap(),
        "--json",
    ]));
    assert!(ok, "{stdout}\n{stderr}");
    serde_json::from_str(&stdout).unwrap()
}

#[test]
fn k_omms_fits_classes_that_match_the_phases_and_classifies_with_the_saved_models() {
    let dir = tempfile::tempdir().unwrap();
    // Demonstrations that all start at 0 m: the plateaus 0, 1, 2 m are the three classes.
    let data = dir.path().join("data");
    for k in 0..3 {
        demonstration(&data.join(format!("demo{k}")), 0.0, PLATEAUS);
    }
    let models = dir.path().join("models.toml");
    let fitted = dir.path().join("fitted.csv");
    let fit = omm_graph(
        dir.path(),
        "fit.toml",
        &format!("k = 3\nsave = {:?}", models.display().to_string()),
        &fitted,
    );
    let data_set = format!("source.path={:?}", data.display().to_string());
    let trials_set = format!(
        "trials.path={:?}",
        dir.path().join("trials.csv").display().to_string()
    );
    let report = eval_json(&fit, &data);
    for key in ["ari", "nmi", "purity"] {
        assert_eq!(report["classes"][key], 1.0, "{key}: {report}");
    }
    // Run for real: the models are saved, and classifying the same data with them gives the
    // labels the fit gave, each sent as its segment closes.
    let (ok, _, stderr) = segflow(&args(&[
        "run",
        fit.to_str().unwrap(),
        "--set",
        &data_set,
        "--set",
        &trials_set,
    ]));
    assert!(ok, "{stderr}");
    assert!(
        stderr.contains("9 segments of 3 demonstrations in 3 classes"),
        "{stderr}"
    );
    let saved = std::fs::read_to_string(&models).unwrap();
    assert!(
        saved.contains("channels = [\"x\"]") && saved.contains("segflow-omm"),
        "{saved}"
    );
    let classified = dir.path().join("classified.csv");
    let classify = omm_graph(
        dir.path(),
        "classify.toml",
        &format!("model = {:?}", models.display().to_string()),
        &classified,
    );
    let (ok, _, stderr) = segflow(&args(&[
        "run",
        classify.to_str().unwrap(),
        "--set",
        &data_set,
        "--set",
        &trials_set,
    ]));
    assert!(ok, "{stderr}");
    assert!(stderr.contains("9 segments classified"), "{stderr}");
    let labels = |path: &Path| -> Vec<Vec<f64>> {
        rows(path).into_iter().map(|r| r[..3].to_vec()).collect()
    };
    assert_eq!(labels(&classified), labels(&fitted));
    // Mistakes: both modes or neither, a file that is no model, a stream without the
    // models' channels, more classes than segments.
    let run = |graph: &Path, extra: &str| {
        segflow(&args(&[
            "run",
            graph.to_str().unwrap(),
            "--set",
            &data_set,
            "--set",
            &trials_set,
            "--set",
            extra,
        ]))
    };
    let (ok, _, stderr) = run(&classify, "classes.k=2");
    assert!(
        !ok && stderr.contains("give `k` to fit models, or `model` to classify"),
        "{stderr}"
    );
    std::fs::write(dir.path().join("junk.toml"), "channels = 3\n").unwrap();
    let (ok, _, stderr) = run(
        &classify,
        &format!(
            "classes.model={:?}",
            dir.path().join("junk.toml").display().to_string()
        ),
    );
    assert!(!ok && stderr.contains("junk.toml"), "{stderr}");
    let (ok, _, stderr) = run(&fit, "classes.k=20");
    assert!(
        !ok && stderr.contains("9 segments with at least 3 samples, fewer than the k = 20 classes"),
        "{stderr}"
    );
    let renamed = saved.replace("channels = [\"x\"]", "channels = [\"y\"]");
    std::fs::write(&models, renamed).unwrap();
    let (ok, _, stderr) = run(&classify, "classes.min_frames=3");
    assert!(
        !ok && stderr.contains("no channel `y`; it has: x"),
        "{stderr}"
    );
    let (ok, _, stderr) = run(&fit, "classes.variance=0.0");
    assert!(!ok && stderr.contains("variance"), "{stderr}");
}

#[test]
fn per_trial_standardisation_takes_out_each_demonstrations_offset_and_is_refused_live() {
    let dir = tempfile::tempdir().unwrap();
    // The same three plateaus, each demonstration 10 m above the last: over the dataset the
    // offsets dominate and the classes form by trial; each trial standardised on its own,
    // the plateaus are the classes.
    let data = dataset(dir.path(), PLATEAUS);
    let models = dir.path().join("models.toml");
    let scores = |over: &str| {
        let graph = omm_graph(
            dir.path(),
            &format!("{over}.toml"),
            &format!(
                "k = 3\nstandardize_over = \"{over}\"\nshort_segments = \"merge\"\nsave = {:?}",
                models.display().to_string()
            ),
            &dir.path().join(format!("{over}.csv")),
        );
        eval_json(&graph, &data)["classes"]["ari"].as_f64().unwrap()
    };
    let over_dataset = scores("dataset");
    let over_trial = scores("trial");
    assert!(over_dataset < 0.5, "over the dataset: ARI {over_dataset}");
    assert_eq!(over_trial, 1.0);
    // Live classification cannot scale a trial it has not seen whole: both the option and a
    // model file fitted with it are refused, saying why.
    let saved_models = dir.path().join("trial_models.toml");
    let fit = omm_graph(
        dir.path(),
        "fit.toml",
        &format!(
            "k = 3\nstandardize_over = \"trial\"\nsave = {:?}",
            saved_models.display().to_string()
        ),
        &dir.path().join("fit.csv"),
    );
    let data_set = format!("source.path={:?}", data.display().to_string());
    let trials_set = format!(
        "trials.path={:?}",
        dir.path().join("trials.csv").display().to_string()
    );
    let fit_over = |over: &str| {
        let set = format!("classes.standardize_over={over}");
        let run = [
            "run",
            fit.to_str().unwrap(),
            "--set",
            &data_set,
            "--set",
            &trials_set,
            "--set",
            &set,
        ];
        let (ok, _, stderr) = segflow(&args(&run));
        assert!(ok, "{stderr}");
        std::fs::read_to_string(&saved_models).unwrap()
    };
    let classify = |extra: &str| {
        let graph = omm_graph(
            dir.path(),
            "classify.toml",
            &format!("model = {:?}{extra}", saved_models.display().to_string()),
            &dir.path().join("classified.csv"),
        );
        segflow(&args(&[
            "check",
            graph.to_str().unwrap(),
            "--set",
            &data_set,
        ]))
    };
    fit_over("dataset");
    let (ok, _, stderr) = classify("\nshort_segments = \"merge\"");
    assert!(!ok && stderr.contains("short_segments"), "{stderr}");
    let (ok, _, stderr) = classify("\nstandardize_over = \"trial\"");
    assert!(!ok && stderr.contains("standardize_over"), "{stderr}");
    let saved = fit_over("trial");
    assert!(saved.contains("standardize_over = \"trial\""), "{saved}");
    let (ok, _, stderr) = classify("");
    assert!(
        !ok && stderr.contains("fitted with `standardize_over = \"trial\"`"),
        "{stderr}"
    );
}

/// `segflow eval GRAPH --dataset DIR --json`, run in the workspace root.
fn eval_shipped(graph: &str, dataset: &Path) -> serde_json::Value {
    let out = output(
        Command::new(env!("CARGO_BIN_EXE_segflow"))
            .current_dir(support::workspace())
            .args(["eval", graph, "--dataset"])
            .arg(dataset)
            .arg("--json"),
    );
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{graph}: {stdout}\n{stderr}");
    serde_json::from_str(&stdout).unwrap()
}

#[test]
fn the_shipped_structure_graphs_run_on_the_demo_data() {
    let demo = support::workspace().join("data/demo");
    let report = eval_shipped(
        "graphs/subgoals/peg_in_hole.toml",
        &demo.join("peg_in_hole"),
    );
    let goals = &report["subgoals"];
    assert!(!goals["subgoal"].as_array().unwrap().is_empty(), "{report}");
    assert_eq!(goals["demonstrations"], 3);
    let report = eval_shipped(
        "graphs/bimanual/classes.toml",
        &demo.join("bimanual_bottle"),
    );
    let ari = report["classes"]["ari"].as_f64().unwrap();
    assert!(ari > 0.0 && ari <= 1.0, "{report}");
    assert_eq!(report["trials"].as_array().unwrap().len(), 2);
}

/// The real peeling demonstrations beside the repository (their licence keeps them out of it):
/// the classes graph runs on them. Skipped, and said so, where they are absent.
#[test]
fn the_peeling_classes_graph_runs_on_the_real_demonstrations() {
    let real = support::workspace().join("../shared/data/real/peeling");
    if !real.is_dir() {
        eprintln!(
            "skipped: {} is absent (the real datasets are not in the repository)",
            real.display()
        );
        return;
    }
    let report = eval_shipped("graphs/real/peeling_classes.toml", &real);
    assert_eq!(report["trials"].as_array().unwrap().len(), 2, "{report}");
    assert!(
        report["classes"]["purity"].as_f64().unwrap() > 0.0,
        "{report}"
    );
}
