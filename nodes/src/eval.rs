//! `segflow eval GRAPH --dataset DIR`: runs a segmentation graph on every labelled trial of a
//! dataset (node `source` reads the trial folder, node `sink` writes the change points as
//! `t,index`), trials in parallel, and scores the change points by the paper protocol the
//! labels call for ([`crate::maths::evaluate`]): labelled points (paper 000) or cues (paper
//! 001).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use anyhow::Context;

use crate::dataset::Trial;
use crate::maths::evaluate::{
    CueScore, CueSummary, PointScore, PointSummary, score_cues, score_points, summarise_cues,
    summarise_points,
};

/// How to evaluate.
pub struct Options {
    /// The graph.
    pub graph: PathBuf,
    /// The dataset (a folder of trials, or one trial).
    pub dataset: PathBuf,
    /// `NODE.PARAM=VALUE` overrides passed on to every run.
    pub sets: Vec<String>,
    /// Trials run at once.
    pub jobs: usize,
}

/// One trial's outcome.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TrialResult {
    /// The trial folder's name.
    pub trial: String,
    /// The change points, s.
    pub change_points: Vec<f64>,
    /// Per labelled point: detected (paper 000 labels).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub detected: Vec<bool>,
    /// False positives (paper 000 labels).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub false_positives: Option<usize>,
    /// Per cue (paper 001 labels).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub cues: Vec<CueScore>,
}

/// The whole evaluation.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Report {
    /// The graph evaluated.
    pub graph: String,
    /// The dataset.
    pub dataset: String,
    /// Paper 000's summary, when the trials have labelled points.
    #[serde(flatten)]
    pub points: Option<PointSummary>,
    /// Paper 001's per-cue summary, when the trials have cues.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub cues: Vec<CueSummary>,
    /// Per trial.
    pub trials: Vec<TrialResult>,
}

/// Set by Ctrl-C: the runs it interrupts have partial outputs, which must not be scored.
static INTERRUPTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_interrupt(_: libc::c_int) {
    INTERRUPTED.store(true, Ordering::SeqCst);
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

/// The trial's last sample time over its CSV streams, s (the end of the last cue's windows).
fn trial_end(trial: &Trial) -> anyhow::Result<f64> {
    let mut end: f64 = 0.0;
    for name in &trial.csv_streams {
        let path = trial.dir.join(format!("{name}.csv"));
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        if let Some(t) = text
            .lines()
            .rev()
            .find_map(|l| l.split(',').next()?.trim().parse::<f64>().ok())
        {
            end = end.max(t);
        }
    }
    Ok(end)
}

/// Reads a change-point CSV (`t,index`) as written by `sink.csv`.
fn read_change_points(path: &Path) -> anyhow::Result<Vec<f64>> {
    let text = std::fs::read_to_string(path).with_context(|| {
        format!(
            "the graph wrote no change points to {} (does node `sink` write the detector's \
             output?)",
            path.display()
        )
    })?;
    let mut lines = text.lines();
    match lines.next() {
        Some(h) if h.trim() == "t,index" => {}
        Some(h) => anyhow::bail!(
            "{}: expected change points (header `t,index`), found `{h}`: wire node `sink` to a \
             change-point detector",
            path.display()
        ),
        None => return Ok(Vec::new()),
    }
    lines
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            l.split(',')
                .next()
                .and_then(|t| t.trim().parse::<f64>().ok())
                .ok_or_else(|| anyhow::anyhow!("{}:{}: not a time: `{l}`", path.display(), i + 2))
        })
        .collect()
}

/// Runs the graph on one trial and scores it.
fn evaluate_trial(options: &Options, dir: &Path, scratch: &Path) -> anyhow::Result<TrialResult> {
    let trial = Trial::load(dir)?;
    let name = dir.file_name().map_or_else(
        || dir.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    let out = scratch.join(format!("{name}.csv"));
    let exe = std::env::current_exe().context("cannot find the segflow executable")?;
    let mut cmd = Command::new(exe);
    cmd.arg("run").arg(&options.graph);
    for set in &options.sets {
        cmd.arg("--set").arg(set);
    }
    cmd.arg("--set")
        .arg(format!("source.path={}", dir.display()))
        .arg("--set")
        .arg(format!("sink.path={}", out.display()))
        .env_remove("RUST_LOG");
    let run = cmd
        .stdin(std::process::Stdio::null())
        .output()
        .context("cannot start segflow run")?;
    if !run.status.success() {
        let stderr = String::from_utf8_lossy(&run.stderr);
        anyhow::bail!(
            "the graph failed on {}:\n{}",
            dir.display(),
            stderr.trim_end()
        );
    }
    let change_points = read_change_points(&out)?;
    let mut result = TrialResult {
        trial: name,
        change_points,
        detected: Vec::new(),
        false_positives: None,
        cues: Vec::new(),
    };
    if !trial.labels.point.is_empty() {
        let s = score_points(&trial.labels.point, &result.change_points);
        result.detected = s.detected;
        result.false_positives = Some(s.false_positives);
    }
    if !trial.labels.cue.is_empty() {
        result.cues = score_cues(&trial.labels.cue, &result.change_points, trial_end(&trial)?);
    }
    Ok(result)
}

/// Evaluates every labelled trial, `options.jobs` at a time, reporting progress on stderr.
pub fn evaluate(options: &Options) -> anyhow::Result<Report> {
    let trials = labelled_trials(&options.dataset)?;
    let scratch = tempfile::tempdir().context("cannot make a scratch folder")?;
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(
            libc::SIGINT,
            on_interrupt as extern "C" fn(libc::c_int) as *const () as libc::sighandler_t,
        );
    }
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<anyhow::Result<TrialResult>>>> =
        Mutex::new((0..trials.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..options.jobs.clamp(1, trials.len()) {
            scope.spawn(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::SeqCst);
                    if k >= trials.len() || INTERRUPTED.load(Ordering::SeqCst) {
                        break;
                    }
                    let r = evaluate_trial(options, &trials[k], scratch.path());
                    let failed = r.is_err();
                    results.lock().expect("not poisoned")[k] = Some(r);
                    let n = done.fetch_add(1, Ordering::SeqCst) + 1;
                    eprint!("\revaluated {n}/{} trials", trials.len());
                    if failed {
                        // The first failure ends the evaluation; the others finish their trial.
                        next.store(trials.len(), Ordering::SeqCst);
                    }
                }
            });
        }
    });
    eprintln!();
    if INTERRUPTED.load(Ordering::SeqCst) {
        anyhow::bail!(
            "interrupted after {} of {} trials; nothing scored",
            done.load(Ordering::SeqCst),
            trials.len()
        );
    }
    let mut per_trial = Vec::new();
    for r in results
        .into_inner()
        .expect("not poisoned")
        .into_iter()
        .flatten()
    {
        per_trial.push(r?);
    }
    let point_scores: Vec<PointScore> = per_trial
        .iter()
        .filter_map(|t| {
            t.false_positives.map(|fp| PointScore {
                detected: t.detected.clone(),
                false_positives: fp,
            })
        })
        .collect();
    let cue_scores: Vec<Vec<CueScore>> = per_trial
        .iter()
        .filter(|t| !t.cues.is_empty())
        .map(|t| t.cues.clone())
        .collect();
    Ok(Report {
        graph: options.graph.display().to_string(),
        dataset: options.dataset.display().to_string(),
        points: (!point_scores.is_empty()).then(|| summarise_points(&point_scores)),
        cues: summarise_cues(&cue_scores),
        trials: per_trial,
    })
}

/// The report as the papers' tables show it.
pub fn table(report: &Report) -> String {
    let mut s = format!("{} on {}\n", report.graph, report.dataset);
    if let Some(p) = &report.points {
        let points = p.detection_rate.len();
        s.push_str(&format!("\n{:<12}", "trial"));
        for k in 1..=points {
            s.push_str(&format!("{k:>5}"));
        }
        s.push_str("   FP\n");
        for t in report.trials.iter().filter(|t| t.false_positives.is_some()) {
            s.push_str(&format!("{:<12}", t.trial));
            for d in &t.detected {
                s.push_str(&format!("{:>5}", if *d { "+" } else { "-" }));
            }
            s.push_str(&format!("{:>5}\n", t.false_positives.unwrap_or(0)));
        }
        s.push_str(&format!("{:<12}", "detected [%]"));
        for r in &p.detection_rate {
            s.push_str(&format!("{:>5.0}", r * 100.0));
        }
        s.push_str(&format!(
            "\n\nFP per point {:.2}   precision {:.2}   recall {:.2}   F-score {:.2}\n",
            p.false_positives_per_point, p.precision, p.recall, p.f_score
        ));
    }
    if !report.cues.is_empty() {
        s.push_str(&format!(
            "\n{:<20}{:>18}{:>10}{:>13}\n",
            "cue", "timing error [s]", "borders", "undetected"
        ));
        for c in &report.cues {
            let timing = c
                .mean_timing_error
                .map_or_else(|| "-".to_owned(), |e| format!("{e:.3}"));
            s.push_str(&format!(
                "{:<20}{:>18}{:>10.2}{:>12.0}%\n",
                c.name,
                timing,
                c.mean_borders,
                c.undetected * 100.0
            ));
        }
    }
    s
}
