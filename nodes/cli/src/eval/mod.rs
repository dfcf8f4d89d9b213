//! `segflow eval GRAPH… --dataset DIR`: runs segmentation graphs on every labelled trial of a
//! dataset (node `source` reads the trial folder, node `sink` writes the change points as
//! `t,index`), runs in parallel, and scores the change points by the paper protocol the
//! labels call for ([`segflow_nodes::maths::evaluate`]): labelled points (paper 000) or cues (paper
//! 001). `segflow tune` ([`crate::tune`]) runs the same jobs over a grid of settings. A graph
//! whose `source` asks for streams the trials lack is refused before anything runs; the text
//! tables ([`table`], [`comparison`]) summarise the labelled points when a column each would
//! not fit the output's width.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use anyhow::Context;
use segflow::Registry;
use segflow::graph::{Includes, Links, Override};

pub mod dataset;
mod streams;
mod text;

pub use text::{comparison, table};

use segflow_nodes::dataset::{Point, StreamCsv, Trial};
use segflow_nodes::maths::evaluate::{
    CueScore, CueSummary, PointScore, PointSummary, score_cues, score_points, summarise_cues,
    summarise_points,
};

/// What every run of an evaluation shares.
#[derive(Debug, Clone)]
pub struct Setup {
    /// `NODE.PARAM=VALUE` overrides for every run.
    pub sets: Vec<String>,
    /// `NODE.PARAM` fields removed in every run, after `set_files` and before `sets`.
    pub unsets: Vec<String>,
    /// Settings files (`--set-file`) for every run, applied before `unsets` and `sets`.
    pub set_files: Vec<PathBuf>,
    /// Runs at once.
    pub jobs: usize,
    /// A folder of per-graph settings files (`segflow tune --out`): `DIR/<graph file name>`
    /// applies to that graph only, before `set_files`.
    pub tuned: Option<PathBuf>,
    /// Where the graphs' includes may be.
    pub includes: Includes,
    /// The kinds of the program that evaluates: every run is a child process of that same
    /// program, so a graph is checked against the kinds it will run with.
    pub registry: Registry,
}

/// A graph made ready for one dataset: which outputs to redirect, which statistics to use.
#[derive(Debug, Clone)]
pub struct Method {
    pub graph: PathBuf,
    /// Its `[graph] name`.
    pub name: String,
    /// CSV sinks besides `sink`: their outputs are kept as the report's extra stages.
    pub stages: Vec<String>,
    /// Other sinks with a `path`: redirected into the scratch folder and not read.
    pub muted: Vec<String>,
    /// `--set` arguments that point `signal.normalize` nodes at the dataset's statistics.
    pub dataset_sets: Vec<String>,
    /// Settings files for every run: its own tuned one, then the shared ones.
    pub set_files: Vec<PathBuf>,
}

/// Paths as the reports show them.
fn displayed(paths: &[PathBuf]) -> Vec<String> {
    paths.iter().map(|p| p.display().to_string()).collect()
}

/// What a stage sink wrote.
#[derive(Debug, Clone, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StageOutput {
    /// Change points, s.
    ChangePoints(Vec<f64>),
    Segments(Vec<StageSegment>),
    ClusterLabels(Vec<StageCluster>),
    /// Samples: the channel headers, then one row per sample, time first (s).
    Samples(Vec<String>, Vec<Vec<f64>>),
}

impl StageOutput {
    /// What it holds, for error messages.
    pub fn what(&self) -> &'static str {
        match self {
            StageOutput::ChangePoints(_) => "change points",
            StageOutput::Segments(_) => "segments",
            StageOutput::ClusterLabels(_) => "cluster labels",
            StageOutput::Samples(..) => "samples",
        }
    }
}

/// One cluster label a stage sink wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct StageCluster {
    /// The segment's first sample's time, s.
    pub start: f64,
    /// Its last sample's time, s.
    pub end: f64,
    pub cluster: i64,
}

/// One segment a stage sink wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct StageSegment {
    /// First sample's time, s.
    pub start: f64,
    /// Last sample's time, s.
    pub end: f64,
    /// Its label (a contact pattern, a model).
    pub label: String,
}

/// One trial's outcome.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TrialResult {
    /// The trial folder's name.
    pub trial: String,
    #[serde(skip)]
    pub dir: PathBuf,
    /// The change points, s.
    pub change_points: Vec<f64>,
    /// Per labelled point: detected (paper 000 labels).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub detected: Vec<bool>,
    /// Per labelled point: the nearest change point in its window minus its time, s; `None`
    /// (null) when it was not detected (paper 000 labels).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub timing_errors: Vec<Option<f64>>,
    /// False positives (paper 000 labels).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub false_positives: Option<usize>,
    /// Per cue (paper 001 labels).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub cues: Vec<CueScore>,
    /// The other CSV sinks' outputs, by node id.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub stages: Vec<(String, StageOutput)>,
}

/// One graph evaluated on a dataset.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Report {
    pub graph: String,
    /// The graph's `[graph] name`.
    pub method: String,
    /// The settings files it ran with.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub settings: Vec<String>,
    pub dataset: String,
    /// Paper 000's summary, when the trials have labelled points.
    #[serde(flatten)]
    pub points: Option<PointSummary>,
    /// Paper 001's per-cue summary, when the trials have cues.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub cues: Vec<CueSummary>,
    pub trials: Vec<TrialResult>,
}

/// A number to rank settings by; which way is better is part of it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum Metric {
    /// Paper 000: F-score (higher is better).
    FScore,
    /// Paper 000: precision (higher is better).
    Precision,
    /// Paper 000: recall (higher is better).
    Recall,
    /// Paper 000: false positives per labelled point (lower is better).
    FalsePositivesPerPoint,
    /// Paper 001: mean timing error over the cues, s (lower is better; Fig. 4 left).
    TimingError,
    /// Paper 001: mean borders per cue window (lower is better; Fig. 4 right).
    Borders,
    /// Paper 001: fraction of cues undetected (lower is better; Fig. 5 right).
    Undetected,
}

impl Metric {
    /// The metric's name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Metric::FScore => "f_score",
            Metric::Precision => "precision",
            Metric::Recall => "recall",
            Metric::FalsePositivesPerPoint => "false_positives_per_point",
            Metric::TimingError => "timing_error",
            Metric::Borders => "borders",
            Metric::Undetected => "undetected",
        }
    }

    pub fn higher_is_better(self) -> bool {
        matches!(self, Metric::FScore | Metric::Precision | Metric::Recall)
    }

    /// The metric of a report; `None` when the labels do not give it (or nothing was found).
    pub fn of(self, report: &Report) -> Option<f64> {
        let points = report.points.as_ref();
        let mean = |values: Vec<f64>| {
            (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
        };
        match self {
            Metric::FScore => points.map(|p| p.f_score),
            Metric::Precision => points.map(|p| p.precision),
            Metric::Recall => points.map(|p| p.recall),
            Metric::FalsePositivesPerPoint => points.map(|p| p.false_positives_per_point),
            Metric::TimingError => mean(
                report
                    .cues
                    .iter()
                    .filter_map(|c| c.mean_timing_error)
                    .collect(),
            ),
            Metric::Borders => mean(report.cues.iter().map(|c| c.mean_borders).collect()),
            Metric::Undetected => mean(report.cues.iter().map(|c| c.undetected).collect()),
        }
    }

    /// Whether it scores paper 001's cues (else paper 000's labelled points).
    pub fn of_cues(self) -> bool {
        matches!(
            self,
            Metric::TimingError | Metric::Borders | Metric::Undetected
        )
    }

    /// `chosen`, or the default for the dataset (F-score for labelled points, timing error
    /// for cues); refused when the labels cannot give it.
    pub fn for_trials(chosen: Option<Metric>, trials: &[PathBuf]) -> anyhow::Result<Metric> {
        let first = Trial::load(&trials[0])?;
        let cues = first.labels.point.is_empty();
        let metric = chosen.unwrap_or(if cues {
            Metric::TimingError
        } else {
            Metric::FScore
        });
        if metric.of_cues() != cues {
            anyhow::bail!(
                "--metric {} scores {}, and {} has {}",
                metric.name(),
                if metric.of_cues() {
                    "cues (paper 001)"
                } else {
                    "labelled points (paper 000)"
                },
                trials[0].display(),
                if cues { "cues" } else { "labelled points" }
            );
        }
        Ok(metric)
    }
}

/// Set by Ctrl-C: the runs it interrupts have partial outputs, which must not be scored.
static INTERRUPTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_interrupt(_: libc::c_int) {
    INTERRUPTED.store(true, Ordering::SeqCst);
}

/// A trial folder's name (the whole path when it has none, as `.`).
pub fn trial_name(dir: &Path) -> String {
    dir.file_name().map_or_else(
        || dir.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

/// The labelled trials of a dataset, in name order.
pub fn labelled_trials(dataset: &Path) -> anyhow::Result<Vec<PathBuf>> {
    if dataset.join("labels.toml").is_file() {
        return Ok(vec![dataset.to_owned()]);
    }
    let entries = std::fs::read_dir(dataset)
        .with_context(|| format!("cannot read the dataset folder {}", dataset.display()))?;
    let mut trials: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("labels.toml").is_file())
        .collect();
    trials.sort();
    if trials.is_empty() {
        anyhow::bail!(
            "{} has no labelled trials (folders with a labels.toml); `segflow simulate` writes \
             some",
            dataset.display()
        );
    }
    Ok(trials)
}

impl Method {
    /// Checks that `graph` can be evaluated (a `source` with a `path` and, when it is a
    /// `replay.trial` that names its `streams`, streams every trial has; a CSV `sink`), finds
    /// its other sinks, and points every `signal.normalize` that reads a statistics file at
    /// the dataset's own `stats.toml` (paper 000 normalises by the deviations over all
    /// trials), unless the user set that node's `stats` themselves.
    pub fn prepare(graph: &Path, dataset: &Path, setup: &Setup) -> anyhow::Result<Method> {
        let (mut overrides, set_files) = overrides(graph, setup)?;
        let trials = labelled_trials(dataset)?;
        streams::check(graph, dataset, &overrides, &trials, setup.includes)?;
        // Checked as it will run: on a trial of the dataset (its streams name the ports).
        let first = &trials[0];
        overrides.push(
            Override::parse(&format!("source.path={}", toml_string(first)))
                .map_err(anyhow::Error::msg)?,
        );
        let loaded = segflow::graph::load_file_with(
            graph,
            &overrides,
            &setup.registry,
            Links::Trust,
            setup.includes,
        )
        .map_err(|e| anyhow::anyhow!("{e}"))?;
        let name = graph.display();
        let node = |id: &str| loaded.nodes.iter().find(|n| n.id == id);
        match node("source") {
            Some(n) if n.params.contains_key("path") => {}
            _ => anyhow::bail!(
                "{name}: `eval` needs a node `source` with a `path` parameter (a replay.trial \
                 reading the trial folder)"
            ),
        }
        match node("sink") {
            Some(n) if n.kind == "sink.csv" => {}
            _ => anyhow::bail!(
                "{name}: `eval` needs a node `sink` of kind sink.csv, wired to the change points"
            ),
        }
        let sinks = loaded.nodes.iter().filter(|n| {
            n.id != "sink" && n.kind.starts_with("sink.") && n.params.contains_key("path")
        });
        let (stages, muted): (Vec<_>, Vec<_>) = sinks.partition(|n| n.kind == "sink.csv");
        let dataset_sets = dataset_stats_sets(&loaded, &overrides, dataset)?;
        Ok(Method {
            graph: graph.to_owned(),
            name: loaded.name.clone(),
            stages: stages.iter().map(|n| n.id.clone()).collect(),
            muted: muted.iter().map(|n| n.id.clone()).collect(),
            dataset_sets,
            set_files,
        })
    }

    /// Runs the graph on one trial with `extra` overrides and scores it; outputs go to
    /// `scratch` under names starting with `tag`.
    pub fn run(
        &self,
        setup: &Setup,
        extra: &[String],
        dir: &Path,
        scratch: &Path,
        tag: &str,
    ) -> anyhow::Result<TrialResult> {
        let trial = Trial::load(dir)?;
        let name = trial_name(dir);
        let out = |node: &str| scratch.join(format!("{tag}-{name}-{node}.csv"));
        let mut sets: Vec<String> = self
            .dataset_sets
            .iter()
            .chain(&setup.sets)
            .chain(extra)
            .cloned()
            .collect();
        sets.push(format!("source.path={}", toml_string(dir)));
        for node in std::iter::once(&"sink".to_owned())
            .chain(&self.stages)
            .chain(&self.muted)
        {
            sets.push(format!("{node}.path={}", toml_string(&out(node))));
        }
        run_graph(&self.graph, &self.set_files, setup, &sets, dir)?;
        let change_points = match read_stage(&out("sink"))? {
            StageOutput::ChangePoints(c) => c,
            other => anyhow::bail!(
                "{}: expected change points (header `t,index`), found {}: wire node `sink` \
                 to a detector's `out`",
                out("sink").display(),
                other.what()
            ),
        };
        let mut stages = Vec::new();
        for node in &self.stages {
            stages.push((node.clone(), read_stage(&out(node))?));
        }
        let mut result = TrialResult {
            trial: name,
            dir: dir.to_owned(),
            change_points,
            detected: Vec::new(),
            timing_errors: Vec::new(),
            false_positives: None,
            cues: Vec::new(),
            stages,
        };
        if !trial.labels.point.is_empty() {
            let s = score_points(&trial.labels.point, &result.change_points);
            result.timing_errors =
                timing_errors(&trial.labels.point, &s.detected, &result.change_points);
            result.detected = s.detected;
            result.false_positives = Some(s.false_positives);
        }
        if !trial.labels.cue.is_empty() {
            result.cues = score_cues(&trial.labels.cue, &result.change_points, trial_end(&trial)?);
        }
        Ok(result)
    }
}

/// Per labelled point: the nearest change point in its window minus its time, for the points
/// `detected`.
fn timing_errors(points: &[Point], detected: &[bool], change_points: &[f64]) -> Vec<Option<f64>> {
    points
        .iter()
        .zip(detected)
        .map(|(p, &found)| {
            let in_window = change_points
                .iter()
                .filter(|&&t| t >= p.t - p.before && t <= p.t + p.after);
            let nearest = in_window.min_by(|a, b| (*a - p.t).abs().total_cmp(&(*b - p.t).abs()));
            nearest.filter(|_| found).map(|t| t - p.t)
        })
        .collect()
}

/// `segflow run GRAPH` with the settings files, the setup's `--unset`s and the `--set`s, as a
/// child of this same program (so with its kinds); fails with the graph's stderr, naming what
/// it ran `on`.
fn run_graph(
    graph: &Path,
    set_files: &[PathBuf],
    setup: &Setup,
    sets: &[String],
    on: &Path,
) -> anyhow::Result<()> {
    let exe = std::env::current_exe().context("cannot find the segflow executable")?;
    let mut cmd = Command::new(exe);
    cmd.arg("run").arg(graph);
    if setup.includes == Includes::Anywhere {
        cmd.arg("--allow-outside-includes");
    }
    for file in set_files {
        cmd.arg("--set-file").arg(file);
    }
    for unset in &setup.unsets {
        cmd.arg("--unset").arg(unset);
    }
    for set in sets {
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
            on.display(),
            String::from_utf8_lossy(&run.stderr).trim_end()
        );
    }
    Ok(())
}

/// The overrides every run of `graph` takes: its tuned settings file, the shared settings
/// files, then `--unset`, then `--set`; and the settings files themselves.
fn overrides(graph: &Path, setup: &Setup) -> anyhow::Result<(Vec<Override>, Vec<PathBuf>)> {
    let tuned = setup
        .tuned
        .as_ref()
        .and_then(|dir| Some(dir.join(graph.file_name()?)))
        .filter(|f| f.is_file());
    let set_files: Vec<PathBuf> = tuned.into_iter().chain(setup.set_files.clone()).collect();
    let overrides =
        Override::from_args(&set_files, &setup.unsets, &setup.sets).map_err(anyhow::Error::msg)?;
    Ok((overrides, set_files))
}

/// `--set` arguments that point every `signal.normalize` reading a statistics file at the
/// dataset's own `stats.toml` (paper 000 normalises by the deviations over all trials),
/// unless the user set that node's `stats` themselves.
fn dataset_stats_sets(
    loaded: &segflow::graph::Graph,
    overrides: &[Override],
    dataset: &Path,
) -> anyhow::Result<Vec<String>> {
    let user_set = |id: &str| overrides.iter().any(|o| o.node == id && o.field == "stats");
    let stats_file = if dataset.join("labels.toml").is_file() {
        dataset
            .parent()
            .unwrap_or(Path::new("."))
            .join("stats.toml")
    } else {
        dataset.join("stats.toml")
    };
    let normalising: Vec<_> = loaded
        .nodes
        .iter()
        .filter(|n| {
            n.kind == "signal.normalize" && n.params.contains_key("stats") && !user_set(&n.id)
        })
        .collect();
    if let Some(n) = normalising.first().filter(|_| !stats_file.is_file()) {
        anyhow::bail!(
            "node `{}` of graph `{}` normalises by a dataset's statistics, and {} does not \
             exist: run `segflow stats {} --streams {}` (the streams it normalises), or give \
             the file with --set {}.stats=FILE",
            n.id,
            loaded.name,
            stats_file.display(),
            dataset.display(),
            normalised_streams(&normalising),
            n.id
        );
    }
    Ok(normalising
        .iter()
        .map(|n| format!("{}.stats={}", n.id, toml_string(&stats_file)))
        .collect())
}

/// The streams of node `source` that `nodes` read, comma-separated; `ft,pose` (paper 000's)
/// when they read none directly.
fn normalised_streams(nodes: &[&segflow::graph::CheckedNode]) -> String {
    let mut streams: Vec<&str> = nodes
        .iter()
        .flat_map(|n| &n.inputs)
        .filter(|w| w.from_node == "source")
        .map(|w| w.from_port.as_str())
        .collect();
    streams.sort_unstable();
    streams.dedup();
    if streams.is_empty() {
        "ft,pose".to_owned()
    } else {
        streams.join(",")
    }
}

/// A path as a TOML string, so that `--set` never reads it as something else.
fn toml_string(path: &Path) -> String {
    toml::Value::String(path.display().to_string()).to_string()
}

/// The trial's last sample time over its CSV streams, s (the end of the last cue's windows).
fn trial_end(trial: &Trial) -> anyhow::Result<f64> {
    let mut end: f64 = 0.0;
    for name in &trial.csv_streams {
        let (_, times, _) = StreamCsv::read_all(&trial.dir.join(format!("{name}.csv")))?;
        end = times.iter().copied().fold(end, f64::max);
    }
    Ok(end)
}

/// Reads what a CSV sink wrote for change points (`t,index`) or segments
/// (`start,end,start_index,end_index,label`).
fn read_stage(path: &Path) -> anyhow::Result<StageOutput> {
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .flexible(true)
        .from_reader(segflow::files::open_lines(path).with_context(|| {
            format!(
                "the graph wrote nothing to {} (is the sink wired to a detector?)",
                path.display()
            )
        })?);
    let names: Vec<String> = reader
        .headers()
        .with_context(|| format!("cannot read {}", path.display()))?
        .iter()
        .map(str::to_owned)
        .collect();
    let header = if names.is_empty() {
        "t,index".to_owned()
    } else {
        names.join(",")
    };
    let records: Vec<(usize, csv::StringRecord)> = reader
        .records()
        .map(|r| {
            let r = r.with_context(|| format!("cannot read {}", path.display()))?;
            Ok((r.position().map_or(0, |p| p.line() as usize), r))
        })
        .collect::<anyhow::Result<_>>()?;
    let rows = records
        .iter()
        .map(|(line, r)| (*line, r.iter().collect::<Vec<&str>>()));
    let bad = |line: usize, what: &str| {
        anyhow::anyhow!("{}:{line}: {what} is not a time", path.display())
    };
    let time = |line: usize, field: Option<&&str>| {
        field
            .and_then(|f| f.parse::<f64>().ok())
            .ok_or_else(|| bad(line, "the first field"))
    };
    match header.as_str() {
        "t,index" => Ok(StageOutput::ChangePoints(
            rows.map(|(line, f)| time(line, f.first()))
                .collect::<anyhow::Result<_>>()?,
        )),
        "start,end,start_index,end_index,label" => Ok(StageOutput::Segments(
            rows.map(|(line, f)| {
                let end = f.get(1).and_then(|v| v.parse().ok());
                let end = end.ok_or_else(|| bad(line, "the second field"))?;
                Ok(StageSegment {
                    start: time(line, f.first())?,
                    end,
                    label: f.get(4).unwrap_or(&"").to_string(),
                })
            })
            .collect::<anyhow::Result<_>>()?,
        )),
        "start,end,cluster,label" => Ok(StageOutput::ClusterLabels(
            rows.map(|(line, f)| {
                let end = f.get(1).and_then(|v| v.parse().ok());
                let cluster = f.get(2).and_then(|v| v.parse().ok());
                Ok(StageCluster {
                    start: time(line, f.first())?,
                    end: end.ok_or_else(|| bad(line, "the second field"))?,
                    cluster: cluster.ok_or_else(|| {
                        anyhow::anyhow!(
                            "{}:{line}: the cluster is not a whole number",
                            path.display()
                        )
                    })?,
                })
            })
            .collect::<anyhow::Result<_>>()?,
        )),
        samples if samples.starts_with("t,") || samples.starts_with("t[s],") => {
            let columns: Vec<String> = names[1..].to_vec();
            let rows = rows
                .map(|(line, f)| {
                    f.iter()
                        .map(|v| v.parse::<f64>().map_err(|_| bad(line, "a field")))
                        .collect::<anyhow::Result<Vec<f64>>>()
                })
                .collect::<anyhow::Result<_>>()?;
            Ok(StageOutput::Samples(columns, rows))
        }
        other => anyhow::bail!(
            "{}: expected change points (header `t,index`) or segments, found `{other}`: wire \
             node `sink` to a change-point detector",
            path.display()
        ),
    }
}

/// Runs `count` jobs, `jobs` at a time, with a progress bar (a line at the end when stderr is
/// not a terminal). The first failure stops the rest; Ctrl-C stops everything and returns an
/// error, so that nothing partial is scored.
pub fn run_jobs<T: Send>(
    jobs: usize,
    count: usize,
    what: &str,
    work: impl Fn(usize) -> anyhow::Result<T> + Sync,
) -> anyhow::Result<Vec<T>> {
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(
            libc::SIGINT,
            on_interrupt as extern "C" fn(libc::c_int) as *const () as libc::sighandler_t,
        );
    }
    let started = std::time::Instant::now();
    let bar = crate::progress::bar(count as u64, what);
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<anyhow::Result<T>>>> =
        Mutex::new((0..count).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..jobs.clamp(1, count.max(1)) {
            scope.spawn(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::SeqCst);
                    if k >= count || INTERRUPTED.load(Ordering::SeqCst) {
                        break;
                    }
                    let r = work(k);
                    let failed = r.is_err();
                    results.lock().expect("not poisoned")[k] = Some(r);
                    done.fetch_add(1, Ordering::SeqCst);
                    bar.inc(1);
                    if failed {
                        // The first failure ends the work; the others finish their job.
                        next.store(count, Ordering::SeqCst);
                    }
                }
            });
        }
    });
    bar.finish_and_clear();
    let done = done.load(Ordering::SeqCst);
    if INTERRUPTED.load(Ordering::SeqCst) {
        anyhow::bail!("interrupted after {done} of {count} {what}; nothing scored");
    }
    eprintln!(
        "evaluated {done}/{count} {what} in {:.1} s",
        started.elapsed().as_secs_f64()
    );
    let mut out = Vec::with_capacity(count);
    for r in results
        .into_inner()
        .expect("not poisoned")
        .into_iter()
        .flatten()
    {
        out.push(r?);
    }
    Ok(out)
}

/// Pools the trials of one method.
pub fn summarise(method: &Method, dataset: &Path, trials: Vec<TrialResult>) -> Report {
    let point_scores: Vec<PointScore> = trials
        .iter()
        .filter_map(|t| {
            t.false_positives.map(|fp| PointScore {
                detected: t.detected.clone(),
                false_positives: fp,
            })
        })
        .collect();
    let cue_scores: Vec<Vec<CueScore>> = trials
        .iter()
        .filter(|t| !t.cues.is_empty())
        .map(|t| t.cues.clone())
        .collect();
    Report {
        graph: method.graph.display().to_string(),
        method: method.name.clone(),
        settings: displayed(&method.set_files),
        dataset: dataset.display().to_string(),
        points: (!point_scores.is_empty()).then(|| summarise_points(&point_scores)),
        cues: summarise_cues(&cue_scores),
        trials,
    }
}

/// Evaluates each graph on every labelled trial, all runs sharing `setup.jobs` workers.
pub fn evaluate(graphs: &[PathBuf], dataset: &Path, setup: &Setup) -> anyhow::Result<Vec<Report>> {
    let trials = labelled_trials(dataset)?;
    let methods = graphs
        .iter()
        .map(|g| Method::prepare(g, dataset, setup))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let scratch = tempfile::tempdir().context("cannot make a scratch folder")?;
    let n = trials.len();
    let mut results = run_jobs(setup.jobs, methods.len() * n, "trials", |k| {
        methods[k / n].run(
            setup,
            &[],
            &trials[k % n],
            scratch.path(),
            &format!("m{}", k / n),
        )
    })?
    .into_iter();
    Ok(methods
        .iter()
        .map(|m| summarise(m, dataset, results.by_ref().take(n).collect()))
        .collect())
}
