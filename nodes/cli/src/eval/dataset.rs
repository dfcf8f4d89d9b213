//! `segflow eval` of a dataset graph: a graph whose node `source` is a `replay.dataset` runs
//! once over the whole dataset (clustering needs every demonstration at once). Its node
//! `sink` writes cluster labels and its node `trials` the trials' spans (`source.trials`);
//! every sample of a trial then takes the class of its segment and of its labelled
//! `[[phase]]`, and the two labellings are compared by the adjusted Rand index, normalised
//! mutual information and purity, per trial and over the dataset.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::Context;
use segflow::graph::{Links, Override};

use super::{Setup, StageOutput, dataset_stats_sets, read_stage, toml_string};
use segflow_nodes::dataset::Trial;
use segflow_nodes::maths::cluster::score::Contingency;
use segflow_nodes::maths::cluster::subgoals::Subgoals;

/// Scoring grid: one sample every 10 ms of trial time.
const GRID_S: f64 = 0.01;

/// Node kinds whose parameters name files they write, and those parameters: `eval` points
/// them into its scratch folder so that an evaluation never overwrites the user's files.
const WRITTEN_FILES: &[(&str, &str)] = &[("cluster.dbscan", "subgoals"), ("cluster.omm", "save")];

/// A dataset graph made ready for one dataset.
#[derive(Debug, Clone)]
pub struct DatasetMethod {
    /// The graph file.
    pub graph: PathBuf,
    /// Its `[graph] name`.
    pub name: String,
    /// CSV sinks besides `sink` and `trials`, read as the report's stages.
    stages: Vec<String>,
    /// Other file outputs, `(node, parameter)`, redirected and not read.
    muted: Vec<(String, String)>,
    /// The `cluster.dbscan` node that writes subgoals, if any.
    subgoals: Option<String>,
    /// Whether its features are relative to each demonstration's start.
    relative: bool,
    dataset_sets: Vec<String>,
    set_files: Vec<PathBuf>,
}

/// How well cluster labels match the labelled phases, sample by sample.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ClassScores {
    /// Adjusted Rand index: 1 for the same partition, about 0 for a random one.
    pub ari: f64,
    /// Normalised mutual information (arithmetic mean normalisation), 0 to 1.
    pub nmi: f64,
    /// Fraction of samples in their cluster's majority class.
    pub purity: f64,
}

impl ClassScores {
    /// Scores predicted clusters against true classes.
    pub fn compute(predicted: &[i64], truth: &[String]) -> anyhow::Result<Self> {
        let table = Contingency::new(predicted, truth)?;
        Ok(ClassScores {
            ari: table.adjusted_rand_index(),
            nmi: table.normalized_mutual_info(),
            purity: table.purity(),
        })
    }
}

/// One segment's class, on the trial's clock.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ClassSegment {
    /// First sample's trial time, s.
    pub start: f64,
    /// Last sample's trial time, s.
    pub end: f64,
    /// The cluster; -1 is DBSCAN's noise.
    pub cluster: i64,
}

/// One trial of a dataset evaluation.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DatasetTrial {
    /// The trial folder's name.
    pub trial: String,
    /// The trial folder.
    #[serde(skip)]
    pub dir: PathBuf,
    /// Where the trial's time 0 sits on the dataset clock, s.
    pub offset: f64,
    /// Its segments' classes.
    pub segments: Vec<ClassSegment>,
    /// Its class scores, when it has labelled phases.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub classes: Option<ClassScores>,
    /// Grid samples that had both a class and a labelled phase.
    pub scored_samples: usize,
}

/// One dataset graph evaluated.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DatasetReport {
    /// The graph evaluated.
    pub graph: String,
    /// Its name.
    pub method: String,
    /// The settings files it ran with.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub settings: Vec<String>,
    /// The dataset.
    pub dataset: String,
    /// The class scores over every trial, when the trials have labelled phases.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub classes: Option<ClassScores>,
    /// Per trial.
    pub trials: Vec<DatasetTrial>,
    /// The subgoals the graph's `cluster.dbscan` wrote.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub subgoals: Option<Subgoals>,
    /// Whether the subgoals are relative to each demonstration's start.
    #[serde(skip)]
    pub relative: bool,
    /// The other CSV sinks' outputs, on the dataset clock, by node id.
    #[serde(skip)]
    pub stages: Vec<(String, StageOutput)>,
}

/// Whether `graph`'s node `source` is a `replay.dataset` (read, not checked: the checks come
/// with the evaluation that follows, and report their own mistakes).
pub fn is_dataset_graph(graph: &Path) -> bool {
    let Ok(text) = std::fs::read_to_string(graph) else {
        return false;
    };
    segflow::graph::spec::parse(&graph.display().to_string(), &text, &[]).is_ok_and(|parsed| {
        parsed
            .spec
            .nodes
            .iter()
            .any(|n| n.id == "source" && n.kind == "replay.dataset")
    })
}

impl DatasetMethod {
    /// Checks that `graph` can be evaluated on a dataset: `source` a `replay.dataset`, `sink`
    /// a CSV sink of cluster labels, `trials` a CSV sink of `source.trials`.
    pub fn prepare(graph: &Path, dataset: &Path, setup: &Setup) -> anyhow::Result<Self> {
        let (overrides, set_files) = super::overrides(graph, setup)?;
        let mut with_source = overrides.clone();
        with_source.push(
            Override::parse(&format!("source.path={}", toml_string(dataset)))
                .map_err(anyhow::Error::msg)?,
        );
        let loaded = segflow::graph::load_file(graph, &with_source, &setup.registry, Links::Trust)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let name = graph.display();
        let node = |id: &str| loaded.nodes.iter().find(|n| n.id == id);
        match node("sink") {
            Some(n) if n.kind == "sink.csv" => {}
            _ => anyhow::bail!(
                "{name}: `eval` of a dataset graph needs a node `sink` of kind sink.csv, wired \
                 to the cluster labels (a cluster node's `out`)"
            ),
        }
        match node("trials") {
            Some(n)
                if n.kind == "sink.csv"
                    && n.inputs
                        .iter()
                        .any(|w| w.from_node == "source" && w.from_port == "trials") => {}
            _ => anyhow::bail!(
                "{name}: `eval` of a dataset graph needs a node `trials` of kind sink.csv wired \
                 to `source.trials`, so that the labels can be told apart by trial"
            ),
        }
        let sinks = loaded.nodes.iter().filter(|n| {
            !["sink", "trials"].contains(&n.id.as_str())
                && n.kind.starts_with("sink.")
                && n.params.contains_key("path")
        });
        let (stages, mut muted): (Vec<_>, Vec<_>) = sinks.partition(|n| n.kind == "sink.csv");
        let mut muted: Vec<(String, String)> = muted
            .drain(..)
            .map(|n| (n.id.clone(), "path".to_owned()))
            .collect();
        let (mut subgoals, mut relative) = (None, true);
        for n in &loaded.nodes {
            for (kind, param) in WRITTEN_FILES {
                if n.kind == *kind && n.params.contains_key(*param) {
                    if *kind == "cluster.dbscan" && subgoals.is_none() {
                        subgoals = Some(n.id.clone());
                        relative = n
                            .params
                            .get("relative")
                            .and_then(toml::Value::as_bool)
                            .unwrap_or(true);
                    } else {
                        muted.push((n.id.clone(), (*param).to_owned()));
                    }
                }
            }
        }
        Ok(DatasetMethod {
            graph: graph.to_owned(),
            name: loaded.name.clone(),
            stages: stages.iter().map(|n| n.id.clone()).collect(),
            muted,
            subgoals,
            relative,
            dataset_sets: dataset_stats_sets(&loaded, &overrides, dataset)?,
            set_files,
        })
    }

    /// Runs the graph once over the dataset, outputs in `scratch`, and scores the classes.
    pub fn run(
        &self,
        setup: &Setup,
        dataset: &Path,
        scratch: &Path,
        tag: &str,
    ) -> anyhow::Result<DatasetReport> {
        let out = |node: &str, ext: &str| scratch.join(format!("{tag}-{node}.{ext}"));
        let exe = std::env::current_exe().context("cannot find the segflow executable")?;
        let mut cmd = Command::new(exe);
        cmd.arg("run").arg(&self.graph);
        for file in &self.set_files {
            cmd.arg("--set-file").arg(file);
        }
        let mut sets: Vec<String> = self
            .dataset_sets
            .iter()
            .chain(&setup.sets)
            .cloned()
            .collect();
        sets.push(format!("source.path={}", toml_string(dataset)));
        for node in ["sink", "trials"]
            .iter()
            .copied()
            .chain(self.stages.iter().map(String::as_str))
        {
            sets.push(format!("{node}.path={}", toml_string(&out(node, "csv"))));
        }
        for (node, param) in &self.muted {
            sets.push(format!("{node}.{param}={}", toml_string(&out(node, "out"))));
        }
        if let Some(node) = &self.subgoals {
            sets.push(format!(
                "{node}.subgoals={}",
                toml_string(&out(node, "toml"))
            ));
        }
        for set in &sets {
            cmd.arg("--set").arg(set);
        }
        let run = cmd
            .env_remove("RUST_LOG")
            .stdin(std::process::Stdio::null())
            .output()
            .context("cannot start segflow run")?;
        if !run.status.success() {
            anyhow::bail!(
                "the graph failed on {}:\n{}",
                dataset.display(),
                String::from_utf8_lossy(&run.stderr).trim_end()
            );
        }
        let labels = match read_stage(&out("sink", "csv"))? {
            StageOutput::ClusterLabels(rows) => rows,
            other => anyhow::bail!(
                "{}: expected cluster labels (header `start,end,cluster,label`), found {}: wire \
                 node `sink` to a cluster node's `out`",
                out("sink", "csv").display(),
                other.what()
            ),
        };
        let spans = match read_stage(&out("trials", "csv"))? {
            StageOutput::Segments(rows) => rows,
            other => anyhow::bail!(
                "{}: expected the trials' spans, found {}",
                out("trials", "csv").display(),
                other.what()
            ),
        };
        let mut stages = Vec::new();
        for node in &self.stages {
            stages.push((node.clone(), read_stage(&out(node, "csv"))?));
        }
        let subgoals = match &self.subgoals {
            Some(node) => {
                let path = out(node, "toml");
                let text = std::fs::read_to_string(&path).with_context(|| {
                    format!("node `{node}` wrote no subgoals to {}", path.display())
                })?;
                Some(
                    Subgoals::from_toml_str(&text)
                        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?,
                )
            }
            None => None,
        };
        let mut trials = Vec::new();
        let (mut all_pred, mut all_truth) = (Vec::new(), Vec::new());
        for span in &spans {
            let dir = dataset.join(&span.label);
            let trial = Trial::load(&dir)?;
            let segments: Vec<ClassSegment> = labels
                .iter()
                .filter(|l| l.start >= span.start - 1e-9 && l.start <= span.end + 1e-9)
                .map(|l| ClassSegment {
                    start: l.start - span.start,
                    end: l.end - span.start,
                    cluster: l.cluster,
                })
                .collect();
            let (pred, truth) = grid_pairs(&segments, &trial, span.end - span.start);
            let classes = if pred.is_empty() {
                None
            } else {
                Some(ClassScores::compute(&pred, &truth)?)
            };
            all_pred.extend_from_slice(&pred);
            all_truth.extend(truth);
            trials.push(DatasetTrial {
                trial: span.label.clone(),
                dir,
                offset: span.start,
                segments,
                classes,
                scored_samples: pred.len(),
            });
        }
        let classes = if all_pred.is_empty() {
            None
        } else {
            Some(ClassScores::compute(&all_pred, &all_truth)?)
        };
        Ok(DatasetReport {
            graph: self.graph.display().to_string(),
            method: self.name.clone(),
            settings: self
                .set_files
                .iter()
                .map(|f| f.display().to_string())
                .collect(),
            dataset: dataset.display().to_string(),
            classes,
            trials,
            subgoals,
            relative: self.relative,
            stages,
        })
    }
}

/// The class of every grid sample of a trial that lies in a segment and in a labelled phase.
fn grid_pairs(segments: &[ClassSegment], trial: &Trial, duration: f64) -> (Vec<i64>, Vec<String>) {
    let (mut pred, mut truth) = (Vec::new(), Vec::new());
    let steps = (duration / GRID_S).floor().max(0.0) as usize;
    for k in 0..=steps {
        let t = k as f64 * GRID_S;
        let after = segments.partition_point(|s| s.start <= t + 1e-9);
        let Some(segment) = after.checked_sub(1).map(|i| &segments[i]) else {
            continue;
        };
        if t > segment.end + 1e-9 {
            continue;
        }
        if let Some(phase) = trial.labels.phase_at(t) {
            pred.push(segment.cluster);
            truth.push(phase.to_owned());
        }
    }
    (pred, truth)
}

/// Evaluates each dataset graph on the dataset, one run each, `setup.jobs` at a time.
pub fn evaluate(
    graphs: &[PathBuf],
    dataset: &Path,
    setup: &Setup,
) -> anyhow::Result<Vec<DatasetReport>> {
    let methods = graphs
        .iter()
        .map(|g| DatasetMethod::prepare(g, dataset, setup))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let scratch = tempfile::tempdir().context("cannot make a scratch folder")?;
    super::run_jobs(setup.jobs, methods.len(), "dataset runs", |k| {
        methods[k].run(setup, dataset, scratch.path(), &format!("m{k}"))
    })
}

/// One dataset report as a table: the class scores per trial and over the dataset.
pub fn table(report: &DatasetReport) -> String {
    let mut s = format!("{} on {}\n", report.graph, report.dataset);
    for file in &report.settings {
        s.push_str(&format!("settings from {file}\n"));
    }
    let clusters = |t: &DatasetTrial| {
        let mut c: Vec<i64> = t.segments.iter().map(|s| s.cluster).collect();
        c.sort_unstable();
        c.dedup();
        c.len()
    };
    s.push_str(&format!(
        "\n{:<14}{:>10}{:>10}{:>8}{:>8}{:>9}\n",
        "trial", "segments", "clusters", "ARI", "NMI", "purity"
    ));
    let score = |c: &Option<ClassScores>| match c {
        Some(c) => format!("{:>8.3}{:>8.3}{:>9.3}", c.ari, c.nmi, c.purity),
        None => format!("{:>8}{:>8}{:>9}", "-", "-", "-"),
    };
    for t in &report.trials {
        s.push_str(&format!(
            "{:<14}{:>10}{:>10}{}\n",
            t.trial,
            t.segments.len(),
            clusters(t),
            score(&t.classes)
        ));
    }
    s.push_str(&format!(
        "{:<14}{:>10}{:>10}{}\n",
        "dataset",
        report
            .trials
            .iter()
            .map(|t| t.segments.len())
            .sum::<usize>(),
        "",
        score(&report.classes)
    ));
    if report.classes.is_none() {
        s.push_str("\n(no labelled phases: nothing to score the classes against)\n");
    }
    if let Some(goals) = &report.subgoals {
        s.push_str(&format!(
            "\n{} subgoals over {}, in the most probable order: {:?}\n",
            goals.subgoals.len(),
            goals.axes.join(", "),
            goals.transitions.sequence
        ));
    }
    s
}
