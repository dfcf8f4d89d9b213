//! k-OMMs action classes against two baselines on the same segments and the same features.
//!
//! ```sh
//! pip install -r nodes/benches/peers/requirements.txt   # scikit-learn, hmmlearn
//! cargo bench -p segflow-cli --bench classes           # SEGFLOW_CLASSES_TRIALS=6 for a quick run
//! ```
//!
//! For each data set, its classes graph runs once (the release `segflow`, from the workspace
//! root) with two more CSV sinks: the feature stream the `cluster.omm` node clusters, and the
//! segmentation it is given. `segflow eval` scores the OMM classes officially; then
//! `nodes/benches/peers/class_baselines.py` clusters the very segments the OMM labelled, on
//! the same standardised features, with k-means on each segment's mean frame and with a
//! Gaussian HMM (each segment takes its most frequent Viterbi state; the most likely of 10
//! fits), and scores all three on
//! `eval`'s 10 ms grid against the labelled phases. Its k-OMMs numbers must equal `eval`'s: a
//! mismatch fails the bench. Whether k-OMMs is ahead is reported, not required.

#[path = "../../benches/common/mod.rs"]
mod common;
mod runs;
use runs::{copy_dir, run, segflow_binary, workspace};

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

use segflow::graph::{Graph, Links, Override};

/// A data set: its name, its classes graph, the node whose `out` the OMM node clusters.
struct DataSet {
    name: &'static str,
    graph: &'static str,
    features: &'static str,
}

const SETS: [DataSet; 2] = [
    DataSet {
        name: "simulated bimanual",
        graph: "graphs/bimanual/classes.toml",
        features: "masked",
    },
    DataSet {
        name: "peeling (real)",
        graph: "graphs/real/peeling_classes.toml",
        features: "features",
    },
];

/// The cluster node's id in every classes graph.
const CLASSES: &str = "classes";

#[derive(Debug, Clone, Copy)]
struct Scores {
    ari: f64,
    nmi: f64,
    purity: f64,
}

impl Scores {
    fn from_json(v: &serde_json::Value) -> Option<Scores> {
        Some(Scores {
            ari: v.get("ari")?.as_f64()?,
            nmi: v.get("nmi")?.as_f64()?,
            purity: v.get("purity")?.as_f64()?,
        })
    }

    fn cells(&self) -> String {
        format!("{:.3} | {:.3} | {:.3}", self.ari, self.nmi, self.purity)
    }

    fn max_difference(&self, other: &Scores) -> f64 {
        [
            self.ari - other.ari,
            self.nmi - other.nmi,
            self.purity - other.purity,
        ]
        .iter()
        .fold(0.0, |m, d| m.max(d.abs()))
    }
}

/// What the baselines script said, or why it did not run.
struct Baselines {
    /// k-OMMs on the bench run's segments, those the baselines cluster.
    omm: Scores,
    /// k-OMMs on `segflow eval`'s own run, scored by the script: must equal `eval`'s scores.
    omm_eval: Option<(Scores, u64)>,
    kmeans: Scores,
    hmm: Scores,
    /// Each segment labelled with its majority phase: the best these segments allow.
    ceiling: Option<Scores>,
    samples: u64,
    frames: u64,
    channels: u64,
    kmeans_s: f64,
    hmm_s: f64,
    hmm_note: String,
    seconds: f64,
}

/// One data set's results.
struct Row {
    name: &'static str,
    trials: usize,
    /// Segments the segmentation cut, and those the OMM node kept (long enough).
    cut: usize,
    segments: usize,
    k: i64,
    /// `segflow eval`'s scores, and its scored grid samples.
    omm: Scores,
    eval_samples: u64,
    /// Whether `eval`'s run labelled the same segments with the same classes as the bench's.
    same_run: Result<(), String>,
    run_s: f64,
    eval_s: f64,
    baselines: Result<Baselines, String>,
}

fn toml_string(path: &Path) -> String {
    toml::Value::String(path.display().to_string()).to_string()
}

/// The graph as `segflow` loads it (includes merged) for this data set.
fn load_graph(graph: &Path, dataset: &Path) -> Result<Graph, String> {
    let set = Override::parse(&format!("source.path={}", toml_string(dataset)))?;
    segflow::graph::load_file(graph, &[set], &segflow_nodes::registry(), Links::Trust)
        .map_err(|e| format!("{}: {e}", graph.display()))
}

/// The stats file `eval` gives `signal.normalize` nodes that read one, as `eval` finds it.
fn stats_file(dataset: &Path) -> PathBuf {
    if dataset.join("labels.toml").is_file() {
        dataset
            .parent()
            .unwrap_or(Path::new("."))
            .join("stats.toml")
    } else {
        dataset.join("stats.toml")
    }
}

/// The `signal.normalize` nodes with `stats`, and the source streams they normalise.
fn normalizers(graph: &Graph) -> (Vec<String>, Vec<String>) {
    let nodes: Vec<_> = graph
        .nodes
        .iter()
        .filter(|n| n.kind == "signal.normalize" && n.params.contains_key("stats"))
        .collect();
    let streams: BTreeSet<String> = nodes
        .iter()
        .flat_map(|n| &n.inputs)
        .filter(|w| w.from_node == "source")
        .map(|w| w.from_port.clone())
        .collect();
    (
        nodes.iter().map(|n| n.id.clone()).collect(),
        streams.into_iter().collect(),
    )
}

/// Makes sure the data set has the stats file its graph's normalisers need: a read-only data
/// set is copied into `scratch` first. The data set to use.
fn with_stats(
    segflow: &Path,
    graph: &Graph,
    dataset: &Path,
    scratch: &Path,
) -> Result<PathBuf, String> {
    let (nodes, mut streams) = normalizers(graph);
    if nodes.is_empty() || stats_file(dataset).is_file() {
        return Ok(dataset.to_owned());
    }
    if streams.is_empty() {
        streams = graph
            .node("source")
            .and_then(|n| n.params.get("streams"))
            .and_then(|s| s.as_array())
            .map(|a| {
                a.iter()
                    .filter_map(|v| v.as_str().map(str::to_owned))
                    .collect()
            })
            .unwrap_or_default();
    }
    let copy = scratch.join("dataset");
    copy_dir(dataset, &copy).map_err(|e| format!("cannot copy {}: {e}", dataset.display()))?;
    eprintln!(
        "{} has no stats.toml (nodes {} normalise by it): segflow stats on a copy, streams {}",
        dataset.display(),
        nodes.join(", "),
        streams.join(",")
    );
    run(
        Command::new(segflow)
            .arg("stats")
            .arg(&copy)
            .arg("--streams")
            .arg(streams.join(",")),
        "segflow stats",
    )?;
    Ok(copy)
}

/// The graph text with the two bench sinks appended, `[graph] include` made absolute (it is
/// relative to the graph's file; node paths are relative to the workspace root, where it runs).
fn bench_graph(graph: &Path, features: &str, segments: &str, out: &Path) -> Result<String, String> {
    let text = std::fs::read_to_string(graph).map_err(|e| format!("{}: {e}", graph.display()))?;
    let mut table: toml::Table = text
        .parse()
        .map_err(|e| format!("{}: {e}", graph.display()))?;
    let includes = table
        .get_mut("graph")
        .and_then(|g| g.get_mut("include"))
        .and_then(|i| i.as_array_mut());
    let mut text = match includes {
        None => text,
        Some(list) => {
            let dir = graph.parent().unwrap_or(Path::new("."));
            for v in list.iter_mut() {
                if let Some(p) = v.as_str() {
                    *v = toml::Value::String(dir.join(p).display().to_string());
                }
            }
            toml::to_string(&table).map_err(|e| format!("{e}"))?
        }
    };
    for (id, input, file) in [
        ("bench_features", features, "features.csv"),
        ("bench_segments", segments, "segments.csv"),
    ] {
        text.push_str(&format!(
            "\n[nodes.{id}]\nkind = \"sink.csv\"\npath = {}\ninput = \"{input}\"\n",
            toml_string(&out.join(file))
        ));
    }
    Ok(text)
}

/// Data rows of a CSV file (its lines less the header).
fn csv_rows(path: &Path) -> Result<usize, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(text
        .lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .count())
}

/// The baselines script on what the bench run wrote into `out` (features.csv, sink.csv,
/// trials.csv) and eval's report (eval.json).
fn baselines(
    out: &Path,
    dataset: &Path,
    k: i64,
    seed: i64,
    channels: Option<String>,
    standardize_over: &str,
) -> Result<Baselines, String> {
    let mut cmd = Command::new("python3");
    cmd.arg(workspace().join("nodes/benches/peers/class_baselines.py"))
        .arg("--features")
        .arg(out.join("features.csv"))
        .arg("--labels")
        .arg(out.join("sink.csv"))
        .arg("--trials")
        .arg(out.join("trials.csv"))
        .arg("--dataset")
        .arg(dataset)
        .args(["--k", &k.to_string(), "--seed", &seed.to_string()])
        .args(["--standardize-over", standardize_over])
        .arg("--eval-json")
        .arg(out.join("eval.json"));
    if let Some(c) = channels {
        cmd.args(["--channels", &c]);
    }
    let (out, seconds) = run(&mut cmd, "class_baselines.py")?;
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)
        .map_err(|e| format!("class_baselines.py: unreadable output: {e}"))?;
    let scores = |key: &str| {
        Scores::from_json(&v[key]).ok_or_else(|| format!("class_baselines.py: no `{key}` scores"))
    };
    let int = |key: &str| v[key].as_u64().unwrap_or(0);
    Ok(Baselines {
        omm: scores("omm")?,
        omm_eval: Scores::from_json(&v["omm_eval"])
            .map(|s| (s, v["omm_eval"]["samples"].as_u64().unwrap_or(0))),
        kmeans: scores("kmeans")?,
        hmm: scores("hmm")?,
        ceiling: Scores::from_json(&v["ceiling"]),
        samples: int("samples"),
        frames: int("frames"),
        channels: int("channels"),
        kmeans_s: v["kmeans"]["seconds"].as_f64().unwrap_or(f64::NAN),
        hmm_s: v["hmm"]["seconds"].as_f64().unwrap_or(f64::NAN),
        hmm_note: format!(
            "best of {} starts (seed {}), {} EM iterations{}",
            v["hmm"]["restarts"].as_u64().unwrap_or(1),
            v["hmm"]["best_seed"].as_u64().unwrap_or(0),
            v["hmm"]["iterations"].as_u64().unwrap_or(0),
            if v["hmm"]["converged"].as_bool() == Some(true) {
                ", converged"
            } else {
                ", not converged"
            }
        ),
        seconds,
    })
}

/// The whole comparison on one data set.
fn compare(set: &DataSet, segflow: &Path, dataset: &Path, scratch: &Path) -> Result<Row, String> {
    let root = workspace();
    let graph_path = root.join(set.graph);
    let graph = load_graph(&graph_path, dataset)?;
    let dataset = with_stats(segflow, &graph, dataset, scratch)?;
    let classes = graph
        .node(CLASSES)
        .ok_or_else(|| format!("{}: no node `{CLASSES}`", set.graph))?;
    if graph.node(set.features).is_none() {
        return Err(format!("{}: no feature node `{}`", set.graph, set.features));
    }
    let k = classes
        .params
        .get("k")
        .and_then(toml::Value::as_integer)
        .ok_or_else(|| format!("{}: `{CLASSES}.k` is not set", set.graph))?;
    let seed = classes
        .params
        .get("seed")
        .and_then(toml::Value::as_integer)
        .unwrap_or(1);
    let channels = classes
        .params
        .get("channels")
        .and_then(|c| c.as_array())
        .map(|a| {
            a.iter()
                .filter_map(|v| v.as_str())
                .collect::<Vec<_>>()
                .join(",")
        });
    // The baselines scale the features as the OMM node does.
    let standardize_over = classes
        .params
        .get("standardize_over")
        .and_then(toml::Value::as_str)
        .unwrap_or("dataset")
        .to_owned();
    let segments_wire = classes
        .inputs
        .iter()
        .find(|w| w.port == "segments")
        .map(|w| format!("{}.{}", w.from_node, w.from_port))
        .ok_or_else(|| format!("{}: `{CLASSES}.segments` is not wired", set.graph))?;

    let out = scratch.join("out");
    std::fs::create_dir_all(&out).map_err(|e| format!("{e}"))?;
    let copy = scratch.join("graph.toml");
    let text = bench_graph(
        &graph_path,
        &format!("{}.out", set.features),
        &segments_wire,
        &out,
    )?;
    std::fs::write(&copy, text).map_err(|e| format!("{}: {e}", copy.display()))?;

    // As `eval` runs it: the data set's stats for the normalisers, every written file here.
    let mut sets = vec![format!("source.path={}", toml_string(&dataset))];
    let (normalize, _) = normalizers(&graph);
    for id in normalize {
        sets.push(format!("{id}.stats={}", toml_string(&stats_file(&dataset))));
    }
    for n in &graph.nodes {
        if n.kind.starts_with("sink.") && n.params.contains_key("path") {
            sets.push(format!(
                "{}.path={}",
                n.id,
                toml_string(&out.join(format!("{}.csv", n.id)))
            ));
        }
        for (kind, param) in [("cluster.omm", "save"), ("cluster.dbscan", "subgoals")] {
            if n.kind == kind && n.params.contains_key(param) {
                sets.push(format!(
                    "{}.{param}={}",
                    n.id,
                    toml_string(&out.join(format!("{}.{param}", n.id)))
                ));
            }
        }
    }
    let mut cmd = Command::new(segflow);
    cmd.arg("run").arg(&copy);
    for s in &sets {
        cmd.arg("--set").arg(s);
    }
    let (_, run_s) = run(&mut cmd, "segflow run")?;

    let (eval, eval_s) = run(
        Command::new(segflow)
            .arg("eval")
            .arg(&graph_path)
            .arg("--dataset")
            .arg(&dataset)
            .arg("--json"),
        "segflow eval",
    )?;
    let report: serde_json::Value = serde_json::from_slice(&eval.stdout)
        .map_err(|e| format!("segflow eval: unreadable JSON: {e}"))?;
    let omm = Scores::from_json(&report["classes"])
        .ok_or("segflow eval: no class scores (are the trials' phases labelled?)")?;
    let eval_trials = report["trials"].as_array().cloned().unwrap_or_default();
    let eval_samples = eval_trials
        .iter()
        .map(|t| t["scored_samples"].as_u64().unwrap_or(0))
        .sum();
    std::fs::write(out.join("eval.json"), &eval.stdout).map_err(|e| format!("{e}"))?;

    let labels = out.join("sink.csv");
    let trials = out.join("trials.csv");
    let segments = csv_rows(&labels)?;
    let same_run = same_segments(&labels, &eval_trials)?;
    let baselines = baselines(&out, &dataset, k, seed, channels, &standardize_over);
    let trials = csv_rows(&trials)?;
    // Segments, or change points that cut each trial (one segment more than its cuts; a
    // sink sent nothing writes no file).
    let cut_text = std::fs::read_to_string(out.join("segments.csv")).unwrap_or_default();
    let cut_rows = cut_text.lines().skip(1).filter(|l| !l.trim().is_empty());
    let cut = cut_rows.count()
        + if cut_text.is_empty() || cut_text.starts_with("t,index") {
            trials
        } else {
            0
        };
    Ok(Row {
        name: set.name,
        trials,
        cut,
        segments,
        k,
        omm,
        eval_samples,
        same_run,
        run_s,
        eval_s,
        baselines,
    })
}

/// Whether `eval`'s report has the segments and classes of the bench run's labels: the graph
/// gives the same answer twice.
fn same_segments(
    labels: &Path,
    eval_trials: &[serde_json::Value],
) -> Result<Result<(), String>, String> {
    let text = std::fs::read_to_string(labels).map_err(|e| format!("{}: {e}", labels.display()))?;
    let ours: Vec<(f64, i64)> = text
        .lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let f: Vec<&str> = l.split(',').map(str::trim).collect();
            let start = f.first().and_then(|v| v.parse().ok()).unwrap_or(f64::NAN);
            (start, f.get(2).and_then(|v| v.parse().ok()).unwrap_or(-1))
        })
        .collect();
    let theirs: Vec<(f64, i64)> = eval_trials
        .iter()
        .flat_map(|t| {
            let offset = t["offset"].as_f64().unwrap_or(f64::NAN);
            t["segments"]
                .as_array()
                .cloned()
                .unwrap_or_default()
                .into_iter()
                .map(move |s| {
                    (
                        s["start"].as_f64().unwrap_or(f64::NAN) + offset,
                        s["cluster"].as_i64().unwrap_or(-1),
                    )
                })
        })
        .collect();
    if ours.len() != theirs.len() {
        return Ok(Err(format!(
            "the bench run labelled {} segments, eval's run {}",
            ours.len(),
            theirs.len()
        )));
    }
    let starts = ours
        .iter()
        .zip(&theirs)
        .filter(|(a, b)| (a.0 - b.0).abs() > 1e-6)
        .count();
    let classes = ours.iter().zip(&theirs).filter(|(a, b)| a.1 != b.1).count();
    if starts + classes > 0 {
        return Ok(Err(format!(
            "{} segments, {starts} start elsewhere and {classes} have another class in eval's run",
            ours.len()
        )));
    }
    Ok(Ok(()))
}

/// How a reason to skip a data set begins (any other error fails the bench).
const SKIP: &str = "skip: ";

/// The data set of `set`, or why it is skipped.
fn dataset_of(set: &DataSet, segflow: &Path, scratch: &Path) -> Result<PathBuf, String> {
    let root = workspace();
    if !root.join(set.graph).is_file() {
        return Err(format!("{SKIP}{} does not exist (yet)", set.graph));
    }
    if set.graph.starts_with("graphs/bimanual") {
        let trials = std::env::var("SEGFLOW_CLASSES_TRIALS")
            .ok()
            .and_then(|v| v.parse::<usize>().ok())
            .filter(|&n| n >= 1)
            .unwrap_or(20);
        let sim = scratch.join("sim");
        let (_, seconds) = run(
            Command::new(segflow)
                .args(["simulate", "bimanual_bottle", "--trials"])
                .arg(trials.to_string())
                .args(["--seed", "11", "--out"])
                .arg(&sim),
            "segflow simulate",
        )?;
        eprintln!("simulated {trials} bimanual trials in {seconds:.1} s");
        Ok(sim)
    } else {
        let peeling = root.join("../shared/data/real/peeling");
        if !peeling.is_dir() {
            return Err(format!("{SKIP}{} is absent", peeling.display()));
        }
        Ok(peeling.canonicalize().unwrap_or(peeling))
    }
}

fn main() {
    let segflow = match segflow_binary() {
        Ok(b) => b,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    println!("## Action classes: k-OMMs against k-means and a Gaussian HMM\n");
    println!(
        "Machine: {}. Each data set's classes graph runs once (release segflow); \
         the baselines cluster the same segments, on the same standardised features, with the \
         same k and seed: k-means on each segment's mean frame (best of 10 starts), a Gaussian HMM \
         with diagonal covariances on the frame sequences (best likelihood of 10 starts; each \
         segment takes its most frequent Viterbi state); k-OMMs keeps the best of its `restarts` \
         starts. Scores: every 10 ms of trial time in a segment and a labelled phase, \
         pooled over the trials, as `segflow eval`.\n",
        common::machine()
    );
    let mut rows = Vec::new();
    let mut skipped = Vec::new();
    let mut failed = false;
    for set in &SETS {
        let scratch = tempfile::tempdir().expect("temp dir");
        let result = dataset_of(set, &segflow, scratch.path())
            .and_then(|d| compare(set, &segflow, &d, scratch.path()));
        match result {
            Ok(row) => rows.push(row),
            Err(e) => match e.strip_prefix(SKIP) {
                Some(why) => skipped.push(format!("{}: skipped: {why}", set.name)),
                None => {
                    failed = true;
                    skipped.push(format!("{}: FAILED: {e}", set.name));
                }
            },
        }
    }

    println!(
        "| data set | trials | segments (cut / clustered) | k | k-OMMs ARI | NMI | purity | k-means ARI | NMI | purity | Gaussian HMM ARI | NMI | purity | k-OMMs ahead of both (ARI) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for r in &rows {
        let (kmeans, hmm, ahead) = match &r.baselines {
            Ok(b) => {
                // Against k-OMMs on the segments the baselines clustered (the bench run's).
                let omm = b.omm.ari;
                let behind = [("k-means", b.kmeans.ari), ("HMM", b.hmm.ari)];
                let ahead = if behind.iter().all(|(_, a)| omm > *a) {
                    format!("yes, by {:+.3} ARI", omm - b.kmeans.ari.max(b.hmm.ari))
                } else {
                    let lost: Vec<String> = behind
                        .iter()
                        .filter(|(_, a)| omm <= *a)
                        .map(|(n, a)| format!("{n} by {:.3}", a - omm))
                        .collect();
                    format!("no: behind {}", lost.join(", "))
                };
                (b.kmeans.cells(), b.hmm.cells(), ahead)
            }
            Err(_) => (
                "not run | | ".to_owned(),
                "not run | | ".to_owned(),
                "-".to_owned(),
            ),
        };
        println!(
            "| {} | {} | {} / {} | {} | {} | {kmeans} | {hmm} | {ahead} |",
            r.name,
            r.trials,
            r.cut,
            r.segments,
            r.k,
            r.omm.cells()
        );
    }
    for r in &rows {
        if let Ok(Baselines {
            ceiling: Some(c), ..
        }) = &r.baselines
        {
            println!(
                "\n{}: the segments allow at best ARI {:.3}, NMI {:.3}, purity {:.3} (each segment labelled with the phase most of it lies in).",
                r.name, c.ari, c.nmi, c.purity
            );
        }
    }
    for s in &skipped {
        println!("\n{s}");
    }

    if !rows.is_empty() {
        println!("\n### Timings (seconds, wall clock, one run each)\n");
        println!(
            "| data set | segflow run (segmentation, features, k-OMMs) | segflow eval (runs it again) | baselines script | k-means (n_init 10) | Gaussian HMM fit + Viterbi | HMM |"
        );
        println!("|---|---|---|---|---|---|---|");
        for r in &rows {
            match &r.baselines {
                Ok(b) => println!(
                    "| {} | {:.1} | {:.1} | {:.1} | {:.2} | {:.1} | {} |",
                    r.name, r.run_s, r.eval_s, b.seconds, b.kmeans_s, b.hmm_s, b.hmm_note
                ),
                Err(_) => println!(
                    "| {} | {:.1} | {:.1} | not run | | | |",
                    r.name, r.run_s, r.eval_s
                ),
            }
        }
        println!("\n### Check: the script's k-OMMs scores against `segflow eval`'s\n");
        for r in &rows {
            match &r.baselines {
                Ok(b) => {
                    let check = match b.omm_eval {
                        Some((s, samples)) => {
                            let d = s.max_difference(&r.omm);
                            let same = d <= 1e-9 && samples == r.eval_samples;
                            failed |= !same;
                            format!(
                                "the script scores eval's segments at {samples} grid samples (eval {}), largest difference {d:.1e}: {}",
                                r.eval_samples,
                                if same { "same" } else { "MISMATCH" }
                            )
                        }
                        None => {
                            failed = true;
                            "the script did not score eval's segments: MISMATCH".to_owned()
                        }
                    };
                    let run = match &r.same_run {
                        Ok(()) => "the bench run and eval's run gave the same segments and classes"
                            .to_owned(),
                        Err(e) => format!(
                            "NOT DETERMINISTIC: {e}; k-OMMs on the bench run's segments (those the baselines cluster): {}",
                            b.omm.cells().replace(" | ", " / ")
                        ),
                    };
                    println!(
                        "- {}: {check}; {run}. Baselines on {} segments, {} feature frames × {} channels, {} grid samples.",
                        r.name, r.segments, b.frames, b.channels, b.samples
                    );
                }
                Err(e) => println!("- {}: baselines not run: {e}", r.name),
            }
        }
    }
    if failed {
        std::process::exit(1);
    }
}
