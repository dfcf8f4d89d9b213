//! `segflow eval` of a dataset graph: a graph whose node `source` is a `replay.dataset` runs
//! once over the whole dataset (clustering needs every demonstration at once). Its node
//! `sink` writes cluster labels and its node `trials` the trials' spans (`source.trials`);
//! every sample of a trial then takes the class of its segment and of its labelled
//! `[[phase]]`, and the two labellings are compared by the adjusted Rand index, normalised
//! mutual information and purity, per trial and over the dataset.

use std::path::{Path, PathBuf};

use anyhow::Context;
use segflow::graph::{Includes, Links, Override};

use super::{
    Setup, StageCluster, StageOutput, StageSegment, dataset_stats_sets, read_stage, run_graph,
    toml_string,
};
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
    pub graph: String,
    /// The graph's `[graph] name`.
    pub method: String,
    /// The settings files it ran with.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub settings: Vec<String>,
    pub dataset: String,
    /// The class scores over every trial, when the trials have labelled phases.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub classes: Option<ClassScores>,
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
pub fn is_dataset_graph(graph: &Path, includes: Includes) -> bool {
    let Ok(text) = segflow::files::read_text(graph) else {
        return false;
    };
    let name = graph.display().to_string();
    segflow::graph::spec::parse_with(&name, &text, &[], includes).is_ok_and(|parsed| {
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
        let loaded = segflow::graph::load_file_with(
            graph,
            &with_source,
            &setup.registry,
            Links::Trust,
            setup.includes,
        )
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
        let files = ScratchFiles { dir: scratch, tag };
        run_graph(
            &self.graph,
            &self.set_files,
            setup,
            &self.sets(setup, dataset, &files),
            dataset,
        )?;
        let outputs = self.read_outputs(&files)?;
        let scored = score_trials(dataset, &outputs)?;
        Ok(DatasetReport {
            graph: self.graph.display().to_string(),
            method: self.name.clone(),
            settings: super::displayed(&self.set_files),
            dataset: dataset.display().to_string(),
            classes: scored.classes,
            trials: scored.trials,
            subgoals: outputs.subgoals,
            relative: self.relative,
            stages: outputs.stages,
        })
    }

    /// The run's `--set`s: the dataset's statistics, the user's, then every file the graph
    /// writes pointed into the scratch folder.
    fn sets(&self, setup: &Setup, dataset: &Path, files: &ScratchFiles) -> Vec<String> {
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
            sets.push(format!(
                "{node}.path={}",
                toml_string(&files.path(node, "csv"))
            ));
        }
        for (node, param) in &self.muted {
            sets.push(format!(
                "{node}.{param}={}",
                toml_string(&files.path(node, "out"))
            ));
        }
        if let Some(node) = &self.subgoals {
            sets.push(format!(
                "{node}.subgoals={}",
                toml_string(&files.path(node, "toml"))
            ));
        }
        sets
    }

    fn read_outputs(&self, files: &ScratchFiles) -> anyhow::Result<GraphOutputs> {
        let sink = files.path("sink", "csv");
        let labels = match read_stage(&sink)? {
            StageOutput::ClusterLabels(rows) => rows,
            other => anyhow::bail!(
                "{}: expected cluster labels (header `start,end,cluster,label`), found {}: wire \
                 node `sink` to a cluster node's `out`",
                sink.display(),
                other.what()
            ),
        };
        let trials = files.path("trials", "csv");
        let spans = match read_stage(&trials)? {
            StageOutput::Segments(rows) => rows,
            other => anyhow::bail!(
                "{}: expected the trials' spans, found {}",
                trials.display(),
                other.what()
            ),
        };
        let mut stages = Vec::new();
        for node in &self.stages {
            stages.push((node.clone(), read_stage(&files.path(node, "csv"))?));
        }
        let subgoals = match &self.subgoals {
            Some(node) => {
                let path = files.path(node, "toml");
                let text = segflow::files::read_text(&path).with_context(|| {
                    format!("node `{node}` wrote no subgoals to {}", path.display())
                })?;
                Some(
                    Subgoals::from_toml_str(&text)
                        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?,
                )
            }
            None => None,
        };
        Ok(GraphOutputs {
            labels,
            spans,
            stages,
            subgoals,
        })
    }
}

/// Where one run's outputs go: `DIR/TAG-NODE.EXT`.
struct ScratchFiles<'a> {
    dir: &'a Path,
    tag: &'a str,
}

impl ScratchFiles<'_> {
    fn path(&self, node: &str, ext: &str) -> PathBuf {
        self.dir.join(format!("{}-{node}.{ext}", self.tag))
    }
}

/// What a dataset graph's run wrote.
struct GraphOutputs {
    /// Node `sink`'s, on the dataset clock.
    labels: Vec<StageCluster>,
    /// Node `trials`': each trial's span on the dataset clock, labelled with its folder.
    spans: Vec<StageSegment>,
    stages: Vec<(String, StageOutput)>,
    subgoals: Option<Subgoals>,
}

/// The trials with their segments and class scores, and the scores over all of them.
struct ScoredTrials {
    trials: Vec<DatasetTrial>,
    classes: Option<ClassScores>,
}

fn score_trials(dataset: &Path, outputs: &GraphOutputs) -> anyhow::Result<ScoredTrials> {
    let mut trials = Vec::new();
    let mut all = GridClasses::default();
    for span in &outputs.spans {
        let dir = dataset.join(&span.label);
        let trial = Trial::load(&dir)?;
        let segments: Vec<ClassSegment> = outputs
            .labels
            .iter()
            .filter(|l| l.start >= span.start - 1e-9 && l.start <= span.end + 1e-9)
            .map(|l| ClassSegment {
                start: l.start - span.start,
                end: l.end - span.start,
                cluster: l.cluster,
            })
            .collect();
        let pairs = grid_classes(&segments, &trial, span.end - span.start);
        trials.push(DatasetTrial {
            trial: span.label.clone(),
            dir,
            offset: span.start,
            segments,
            classes: pairs.scores()?,
            scored_samples: pairs.predicted.len(),
        });
        all.predicted.extend_from_slice(&pairs.predicted);
        all.truth.extend(pairs.truth);
    }
    Ok(ScoredTrials {
        classes: all.scores()?,
        trials,
    })
}

/// Grid samples' two labellings: the cluster of their segment and their labelled phase.
#[derive(Default)]
struct GridClasses {
    predicted: Vec<i64>,
    truth: Vec<String>,
}

impl GridClasses {
    /// None without a sample to score.
    fn scores(&self) -> anyhow::Result<Option<ClassScores>> {
        if self.predicted.is_empty() {
            Ok(None)
        } else {
            ClassScores::compute(&self.predicted, &self.truth).map(Some)
        }
    }
}

/// The classes of every grid sample of a trial that lies in a segment and in a labelled phase.
fn grid_classes(segments: &[ClassSegment], trial: &Trial, duration: f64) -> GridClasses {
    let mut classes = GridClasses::default();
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
            classes.predicted.push(segment.cluster);
            classes.truth.push(phase.to_owned());
        }
    }
    classes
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
