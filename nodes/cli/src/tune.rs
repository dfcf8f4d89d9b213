//! `segflow tune GRAPH --dataset DIR --grid GRID.toml`: every combination of the grid's
//! candidate values run on the training trials (`--jobs` at a time), ranked by a metric; the best
//! setting is written as a settings file that `run`, `eval` and `tune` take with `--set-file`,
//! and scored on held-out trials when there are some (paper 000 tuned its baselines on
//! separate data).
//!
//! A grid file is a settings file whose values are lists of candidates:
//!
//! ```toml
//! [detector]
//! sigma_sq = [0.01, 0.05, 0.1, 0.5, 1.0, 5.0]
//! sigma0_sq = [0.1, 0.5, 1.0, 5.0, 10.0]
//! ```

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::eval::{
    Method, Metric, Report, Setup, labelled_trials, run_jobs, summarise, trial_name,
};
use crate::report::{Page, Series};

/// One parameter of a tuning grid and its candidate values.
#[derive(Debug, Clone, PartialEq)]
pub struct GridAxis {
    pub node: String,
    pub param: String,
    /// Candidate values, in the file's order.
    pub values: Vec<toml::Value>,
}

impl GridAxis {
    /// `NODE.PARAM`.
    pub fn name(&self) -> String {
        format!("{}.{}", self.node, self.param)
    }

    fn set(&self, value: &toml::Value) -> String {
        format!("{}={value}", self.name())
    }
}

/// Reads a grid file: `[NODE]` tables whose every value is a non-empty list of candidates.
pub fn read_grid(path: &Path) -> anyhow::Result<Vec<GridAxis>> {
    let name = path.display();
    let text =
        segflow::files::read_text(path).with_context(|| format!("cannot read the grid {name}"))?;
    let table: toml::Table = toml::from_str(&text)
        .map_err(|e| anyhow::anyhow!("grid {name}: {}", e.to_string().trim_end()))?;
    let mut axes = Vec::new();
    for (node, params) in table {
        let toml::Value::Table(params) = params else {
            anyhow::bail!(
                "grid {name}: `{node}` must be a `[{node}]` table of PARAM = [candidates…]"
            );
        };
        for (param, values) in params {
            match values {
                toml::Value::Array(values) if !values.is_empty() => axes.push(GridAxis {
                    node: node.clone(),
                    param,
                    values,
                }),
                other => anyhow::bail!(
                    "grid {name}: `{node}.{param}` must be a non-empty list of candidate \
                     values, found {other}"
                ),
            }
        }
    }
    if axes.is_empty() {
        anyhow::bail!(
            "grid {name} has no parameters: add e.g. `[detector]` `segment_s = [1.0, 2.0]`"
        );
    }
    Ok(axes)
}

/// Every combination, the last axis varying fastest: one value index per axis.
pub fn combinations(axes: &[GridAxis]) -> Vec<Vec<usize>> {
    let mut all = vec![Vec::new()];
    for axis in axes {
        all = all
            .into_iter()
            .flat_map(|c| {
                (0..axis.values.len()).map(move |i| {
                    let mut c = c.clone();
                    c.push(i);
                    c
                })
            })
            .collect();
    }
    all
}

/// Indices of the trials held out for testing: `fraction` of `n`, spread evenly.
pub fn holdout(n: usize, fraction: f64) -> Vec<usize> {
    (0..n)
        .filter(|&i| ((i + 1) as f64 * fraction).floor() > (i as f64 * fraction).floor())
        .collect()
}

/// How to tune.
#[derive(Debug, Clone)]
pub struct Options {
    pub graph: PathBuf,
    /// The dataset tuned on (all of it, or what `holdout` leaves).
    pub dataset: PathBuf,
    pub grid: PathBuf,
    /// What to maximise or minimise; default by the labels.
    pub metric: Option<Metric>,
    /// A separate dataset to test the best setting on.
    pub test_dataset: Option<PathBuf>,
    /// Or: the fraction of `dataset`'s trials held out for testing.
    pub holdout: Option<f64>,
}

/// One setting's result on the training trials.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Ranked {
    /// `NODE.PARAM` → value.
    pub setting: Vec<(String, toml::Value)>,
    /// The metric (NaN when the labels do not give it).
    pub score: f64,
    #[serde(skip)]
    pub report: Report,
}

/// What `tune` found.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Tuning {
    /// The metric ranked by.
    pub metric: Metric,
    /// The grid's axes, as `NODE.PARAM`.
    pub parameters: Vec<String>,
    /// The training trials' names.
    pub train: Vec<String>,
    /// The test trials' names (none without a split).
    pub test: Vec<String>,
    /// Every setting, best first.
    pub ranking: Vec<Ranked>,
    /// The best setting scored on the test trials.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub test_report: Option<Report>,
    /// Its metric there.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub test_score: Option<f64>,
    /// Per axis, the candidate values (for the sweep plot).
    #[serde(skip)]
    pub axes: Vec<GridAxis>,
}

fn names(trials: &[PathBuf]) -> Vec<String> {
    trials.iter().map(|t| trial_name(t)).collect()
}

/// Runs the grid on the training trials and the best setting on the test trials.
pub fn tune(options: &Options, setup: &Setup) -> anyhow::Result<Tuning> {
    let grid = Grid::new(read_grid(&options.grid)?);
    let split = split_trials(options)?;
    let metric = Metric::for_trials(options.metric, &split.train)?;
    let method = Method::prepare(&options.graph, &options.dataset, setup)?;
    grid.check(options, setup)?;
    let scratch = tempfile::tempdir().context("cannot make a scratch folder")?;
    let run = TuningRun {
        options,
        setup,
        metric,
        scratch: scratch.path(),
    };
    let ranking = run.rank(&grid, &method, &split.train)?;
    let test_report = run.test(&ranking[0], &split.test)?;
    Ok(Tuning {
        metric,
        parameters: grid.axes.iter().map(GridAxis::name).collect(),
        train: names(&split.train),
        test: names(&split.test),
        ranking,
        test_score: test_report.as_ref().and_then(|r| metric.of(r)),
        test_report,
        axes: grid.axes,
    })
}

/// The trials tuned on, and those the best setting is tested on (none without a split).
struct TrialSplit {
    train: Vec<PathBuf>,
    test: Vec<PathBuf>,
}

fn split_trials(options: &Options) -> anyhow::Result<TrialSplit> {
    let all = labelled_trials(&options.dataset)?;
    match (&options.test_dataset, options.holdout) {
        (Some(_), Some(_)) => anyhow::bail!("give --test-dataset or --holdout, not both"),
        (Some(dir), None) => Ok(TrialSplit {
            train: all,
            test: labelled_trials(dir)?,
        }),
        (None, Some(fraction)) => hold_out(all, fraction),
        (None, None) => Ok(TrialSplit {
            train: all,
            test: Vec::new(),
        }),
    }
}

/// `--holdout`: the trials `holdout` picks are tested on, the others tuned on.
fn hold_out(all: Vec<PathBuf>, fraction: f64) -> anyhow::Result<TrialSplit> {
    if !(fraction > 0.0 && fraction < 1.0) {
        anyhow::bail!("--holdout must be a fraction between 0 and 1, found {fraction}");
    }
    let held = holdout(all.len(), fraction);
    if held.is_empty() || held.len() == all.len() {
        anyhow::bail!(
            "--holdout {fraction} of {} trials leaves no training or no test trial",
            all.len()
        );
    }
    let (test, train): (Vec<_>, Vec<_>) = all
        .into_iter()
        .enumerate()
        .partition(|(i, _)| held.contains(i));
    Ok(TrialSplit {
        train: train.into_iter().map(|(_, t)| t).collect(),
        test: test.into_iter().map(|(_, t)| t).collect(),
    })
}

/// The grid's axes and every combination of their candidates.
struct Grid {
    axes: Vec<GridAxis>,
    combinations: Vec<Vec<usize>>,
}

impl Grid {
    fn new(axes: Vec<GridAxis>) -> Self {
        Grid {
            combinations: combinations(&axes),
            axes,
        }
    }

    /// Combination `c` as `--set` arguments.
    fn sets(&self, c: usize) -> Vec<String> {
        self.axes
            .iter()
            .zip(&self.combinations[c])
            .map(|(a, &i)| a.set(&a.values[i]))
            .collect()
    }

    /// Combination `c` as `NODE.PARAM` → value.
    fn setting(&self, c: usize) -> Vec<(String, toml::Value)> {
        self.axes
            .iter()
            .zip(&self.combinations[c])
            .map(|(a, &i)| (a.name(), a.values[i].clone()))
            .collect()
    }

    /// Every candidate must make a valid graph before anything runs.
    fn check(&self, options: &Options, setup: &Setup) -> anyhow::Result<()> {
        for c in 0..self.combinations.len() {
            let mut with = setup.clone();
            with.sets.extend(self.sets(c));
            Method::prepare(&options.graph, &options.dataset, &with).with_context(|| {
                format!(
                    "grid {}: the setting {} is refused",
                    options.grid.display(),
                    self.sets(c).join(" ")
                )
            })?;
        }
        Ok(())
    }
}

/// What every run of one tuning shares.
struct TuningRun<'a> {
    options: &'a Options,
    setup: &'a Setup,
    metric: Metric,
    scratch: &'a Path,
}

impl TuningRun<'_> {
    /// Every combination on every training trial, the settings best first (those the
    /// metric cannot score last).
    fn rank(&self, grid: &Grid, method: &Method, train: &[PathBuf]) -> anyhow::Result<Vec<Ranked>> {
        let n = train.len();
        let count = grid.combinations.len();
        let mut runs = run_jobs(self.setup.jobs, count * n, "runs", |k| {
            method.run(
                self.setup,
                &grid.sets(k / n),
                &train[k % n],
                self.scratch,
                &format!("c{}", k / n),
            )
        })?
        .into_iter();
        let mut ranking: Vec<Ranked> = (0..count)
            .map(|c| {
                let report = summarise(
                    method,
                    &self.options.dataset,
                    runs.by_ref().take(n).collect(),
                );
                Ranked {
                    setting: grid.setting(c),
                    score: self.metric.of(&report).unwrap_or(f64::NAN),
                    report,
                }
            })
            .collect();
        let key = |r: &Ranked| {
            if r.score.is_nan() {
                f64::INFINITY
            } else if self.metric.higher_is_better() {
                -r.score
            } else {
                r.score
            }
        };
        ranking.sort_by(|a, b| key(a).total_cmp(&key(b)));
        Ok(ranking)
    }

    /// The best setting on the test trials; none without test trials.
    fn test(&self, best: &Ranked, test: &[PathBuf]) -> anyhow::Result<Option<Report>> {
        if test.is_empty() {
            return Ok(None);
        }
        let best: Vec<String> = best
            .setting
            .iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect();
        let options = self.options;
        // A separate test dataset is normalised by its own statistics, as `eval` would.
        let dataset = options.test_dataset.as_deref().unwrap_or(&options.dataset);
        let tester = Method::prepare(&options.graph, dataset, self.setup)?;
        let results = run_jobs(self.setup.jobs, test.len(), "test trials", |k| {
            tester.run(self.setup, &best, &test[k], self.scratch, "test")
        })?;
        Ok(Some(summarise(&tester, dataset, results)))
    }
}

/// The best setting as a settings file (`--set-file`), with how it was found on top.
pub fn best_file(tuning: &Tuning, command: &str) -> anyhow::Result<String> {
    let best = &tuning.ranking[0];
    let mut table = toml::Table::new();
    for (key, value) in &best.setting {
        let (node, param) = key.split_once('.').expect("NODE.PARAM");
        table
            .entry(node.to_owned())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .expect("a table")
            .insert(param.to_owned(), value.clone());
    }
    let mut head = format!(
        "# The best of {} settings by {}: {} on {} training trials",
        tuning.ranking.len(),
        tuning.metric.name(),
        score_text(best.score),
        tuning.train.len()
    );
    if let Some(score) = tuning.test_score {
        head.push_str(&format!(
            ", {} on {} test trials",
            score_text(score),
            tuning.test.len()
        ));
    }
    Ok(format!(
        "{head}.\n# {command}\n# Use with: segflow run|eval GRAPH --set-file THIS_FILE\n{}",
        toml::to_string(&table)?
    ))
}

/// A metric as the ranking shows it: four places, `none` when the labels do not give it.
fn score_text(v: f64) -> String {
    if v.is_nan() {
        "none".into()
    } else {
        format!("{v:.4}")
    }
}

/// Whether the settings were scored on labelled points (paper 000), else on cues.
fn scored_on_points(tuning: &Tuning) -> bool {
    tuning
        .ranking
        .first()
        .is_some_and(|r| r.report.points.is_some())
}

/// The ranking as a table: rank, metric, the other metrics of the labels, the setting.
pub fn ranking_rows(tuning: &Tuning, top: usize) -> Vec<Vec<String>> {
    let others: &[Metric] = if scored_on_points(tuning) {
        &[
            Metric::FScore,
            Metric::Precision,
            Metric::Recall,
            Metric::FalsePositivesPerPoint,
        ]
    } else {
        &[Metric::TimingError, Metric::Borders, Metric::Undetected]
    };
    let mut header = vec!["rank".to_owned()];
    header.extend(others.iter().map(|m| m.name().to_owned()));
    header.extend(tuning.parameters.iter().cloned());
    let mut rows = vec![header];
    for (i, r) in tuning.ranking.iter().take(top).enumerate() {
        let mut row = vec![(i + 1).to_string()];
        row.extend(
            others
                .iter()
                .map(|m| score_text(m.of(&r.report).unwrap_or(f64::NAN))),
        );
        row.extend(r.setting.iter().map(|(_, v)| v.to_string()));
        rows.push(row);
    }
    rows
}

/// Rows as aligned text.
pub fn text_table(rows: &[Vec<String>]) -> String {
    let columns = rows.iter().map(Vec::len).max().unwrap_or(0);
    let widths: Vec<usize> = (0..columns)
        .map(|c| {
            rows.iter()
                .filter_map(|r| r.get(c))
                .map(|s| s.chars().count())
                .max()
                .unwrap_or(0)
        })
        .collect();
    let mut s = String::new();
    for row in rows {
        let cells: Vec<String> = row
            .iter()
            .zip(&widths)
            .map(|(cell, w)| format!("{cell:>w$}"))
            .collect();
        s.push_str(cells.join("  ").trim_end());
        s.push('\n');
    }
    s
}

/// The report page: the sweep (one parameter: each metric over its values, as paper 000
/// Fig. 12; several: the metric sorted over the settings, as paper 001 Fig. 4), the
/// ranking, then the best setting's evaluation on the test trials (or the training ones).
pub fn page(tuning: &Tuning) -> Page {
    let mut page = Page::new(&format!("segflow tune: {}", tuning.parameters.join(", ")));
    page.section(
        "Sweep",
        &format!(
            "{} settings on {} training trials, ranked by {}.",
            tuning.ranking.len(),
            tuning.train.len(),
            tuning.metric.name()
        ),
    );
    let shown: &[Metric] = if scored_on_points(tuning) {
        &[
            Metric::FScore,
            Metric::FalsePositivesPerPoint,
            Metric::Recall,
        ]
    } else {
        &[Metric::TimingError, Metric::Borders, Metric::Undetected]
    };
    if let [axis] = tuning.axes.as_slice() {
        add_axis_sweep(&mut page, tuning, axis, shown);
    } else {
        add_ranked_sweep(&mut page, tuning, shown);
    }
    page.section("Ranking", "Every setting, best first.");
    page.add_table(&ranking_rows(tuning, usize::MAX));
    match &tuning.test_report {
        Some(test) => {
            page.section(
                "The best setting on the test trials",
                &format!("{} held-out trials.", tuning.test.len()),
            );
            page.add_evaluation(std::slice::from_ref(test));
        }
        None => {
            page.section(
                "The best setting on the training trials",
                "No test trials (--holdout or --test-dataset): these are the trials it was tuned on.",
            );
            page.add_evaluation(std::slice::from_ref(&tuning.ranking[0].report));
        }
    }
    page
}

/// One parameter: each metric over its numeric values, log-scaled when they span a hundred
/// times or more; one chart per metric, as counts and rates do not share a scale.
fn add_axis_sweep(page: &mut Page, tuning: &Tuning, axis: &GridAxis, shown: &[Metric]) {
    let x_of = |r: &Ranked| {
        let value = &r.setting[0].1;
        value.as_float().or(value.as_integer().map(|i| i as f64))
    };
    let mut ranked: Vec<&Ranked> = tuning
        .ranking
        .iter()
        .filter(|r| x_of(r).is_some())
        .collect();
    ranked.sort_by(|a, b| x_of(a).unwrap_or(0.0).total_cmp(&x_of(b).unwrap_or(0.0)));
    let (lo, hi) = ranked
        .iter()
        .filter_map(|r| x_of(r))
        .fold((f64::INFINITY, 0.0f64), |(l, h), v| (l.min(v), h.max(v)));
    for s in &sweep_series(shown, &ranked, |_, r| x_of(r)) {
        page.add_sweep(
            &format!("{} over {}", s.name, axis.name()),
            &axis.name(),
            lo > 0.0 && hi / lo >= 100.0,
            std::slice::from_ref(s),
        );
    }
}

/// Several parameters: each metric over the settings in rank order.
fn add_ranked_sweep(page: &mut Page, tuning: &Tuning, shown: &[Metric]) {
    let ranked: Vec<&Ranked> = tuning.ranking.iter().collect();
    for s in &sweep_series(shown, &ranked, |i, _| Some((i + 1) as f64)) {
        page.add_sweep(
            &format!(
                "{} over the settings, ranked by {}",
                s.name,
                tuning.metric.name()
            ),
            "rank of the setting",
            false,
            std::slice::from_ref(s),
        );
    }
}

/// A series per metric: a point per setting that has an `x` (given its place and itself).
fn sweep_series(
    shown: &[Metric],
    ranked: &[&Ranked],
    x: impl Fn(usize, &Ranked) -> Option<f64>,
) -> Vec<Series> {
    shown
        .iter()
        .map(|&m| Series {
            // Paper 000 Fig. 12 plots the false negatives: recall's complement.
            name: match m {
                Metric::Recall => "false negatives per labelled point (1 − recall)".to_owned(),
                m => m.name().to_owned(),
            },
            points: ranked
                .iter()
                .enumerate()
                .filter_map(|(i, r)| {
                    let v = m.of(&r.report).unwrap_or(f64::NAN);
                    Some((x(i, r)?, if m == Metric::Recall { 1.0 - v } else { v }))
                })
                .collect(),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn combinations_cover_the_grid_last_axis_fastest() {
        let axis = |n: usize| GridAxis {
            node: "d".into(),
            param: format!("p{n}"),
            values: (0..n as i64).map(toml::Value::Integer).collect(),
        };
        let c = combinations(&[axis(2), axis(3)]);
        assert_eq!(c, [[0, 0], [0, 1], [0, 2], [1, 0], [1, 1], [1, 2]]);
    }

    #[test]
    fn holdout_spreads_the_test_trials() {
        assert_eq!(holdout(10, 0.5), [1, 3, 5, 7, 9]);
        assert_eq!(holdout(10, 0.3), [3, 6, 9]);
        assert_eq!(holdout(4, 0.25), [3]);
    }
}
