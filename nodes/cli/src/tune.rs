//! `segflow tune GRAPH --dataset DIR --grid GRID.toml`: every combination of the grid's
//! candidate values run on the training trials (both cores busy), ranked by a metric; the best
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

use crate::eval::{Method, Metric, Report, Setup, labelled_trials, run_jobs, summarise};

/// One parameter of the grid and its candidate values.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// Node id.
    pub node: String,
    /// Parameter name.
    pub param: String,
    /// Candidate values, in the file's order.
    pub values: Vec<toml::Value>,
}

impl Axis {
    fn set(&self, value: &toml::Value) -> String {
        format!("{}.{}={value}", self.node, self.param)
    }
}

/// Reads a grid file: `[NODE]` tables whose every value is a non-empty list of candidates.
pub fn read_grid(path: &Path) -> anyhow::Result<Vec<Axis>> {
    let name = path.display();
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read the grid {name}"))?;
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
                toml::Value::Array(values) if !values.is_empty() => axes.push(Axis {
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
        anyhow::bail!("grid {name} has no parameters: add e.g. `[detector]` `lambda = [100, 200]`");
    }
    Ok(axes)
}

/// Every combination, the last axis varying fastest: one value index per axis.
pub fn combinations(axes: &[Axis]) -> Vec<Vec<usize>> {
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
    /// The graph.
    pub graph: PathBuf,
    /// The dataset tuned on (all of it, or what `holdout` leaves).
    pub dataset: PathBuf,
    /// The grid file.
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
    /// The full evaluation.
    #[serde(skip)]
    pub report: Report,
}

/// The outcome.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Tuning {
    /// The metric ranked by.
    pub metric: Metric,
    /// The grid's axes, as `NODE.PARAM`.
    pub parameters: Vec<String>,
    /// Training trials.
    pub train: Vec<String>,
    /// Test trials (empty without a split).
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
    pub axes: Vec<Axis>,
}

fn names(trials: &[PathBuf]) -> Vec<String> {
    trials
        .iter()
        .map(|t| {
            t.file_name()
                .map_or_else(|| t.display().to_string(), |n| n.to_string_lossy().into())
        })
        .collect()
}

/// Runs the grid on the training trials and the best setting on the test trials.
pub fn tune(options: &Options, setup: &Setup) -> anyhow::Result<Tuning> {
    let axes = read_grid(&options.grid)?;
    let all = labelled_trials(&options.dataset)?;
    let (train, test): (Vec<PathBuf>, Vec<PathBuf>) = match (&options.test_dataset, options.holdout)
    {
        (Some(_), Some(_)) => anyhow::bail!("give --test-dataset or --holdout, not both"),
        (Some(dir), None) => (all, labelled_trials(dir)?),
        (None, Some(f)) => {
            if !(f > 0.0 && f < 1.0) {
                anyhow::bail!("--holdout must be a fraction between 0 and 1, found {f}");
            }
            let held = holdout(all.len(), f);
            if held.is_empty() || held.len() == all.len() {
                anyhow::bail!(
                    "--holdout {f} of {} trials leaves no training or no test trial",
                    all.len()
                );
            }
            let (test, train): (Vec<_>, Vec<_>) = all
                .into_iter()
                .enumerate()
                .partition(|(i, _)| held.contains(i));
            (
                train.into_iter().map(|(_, t)| t).collect(),
                test.into_iter().map(|(_, t)| t).collect(),
            )
        }
        (None, None) => (all, Vec::new()),
    };
    let metric = Metric::for_trials(options.metric, &train)?;
    let method = Method::prepare(&options.graph, &options.dataset, setup)?;
    let combos = combinations(&axes);
    let sets_of = |combo: &[usize]| -> Vec<String> {
        axes.iter()
            .zip(combo)
            .map(|(a, &i)| a.set(&a.values[i]))
            .collect()
    };
    // Every candidate must make a valid graph before anything runs.
    for combo in &combos {
        let mut with = setup.clone();
        with.sets.extend(sets_of(combo));
        Method::prepare(&options.graph, &options.dataset, &with).with_context(|| {
            format!(
                "grid {}: the setting {} is refused",
                options.grid.display(),
                sets_of(combo).join(" ")
            )
        })?;
    }
    let scratch = tempfile::tempdir().context("cannot make a scratch folder")?;
    let n = train.len();
    let mut runs = run_jobs(setup.jobs, combos.len() * n, "runs", |k| {
        method.run(
            setup,
            &sets_of(&combos[k / n]),
            &train[k % n],
            scratch.path(),
            &format!("c{}", k / n),
        )
    })?
    .into_iter();
    let mut ranking: Vec<Ranked> = combos
        .iter()
        .map(|combo| {
            let report = summarise(&method, &options.dataset, runs.by_ref().take(n).collect());
            Ranked {
                setting: axes
                    .iter()
                    .zip(combo)
                    .map(|(a, &i)| (format!("{}.{}", a.node, a.param), a.values[i].clone()))
                    .collect(),
                score: metric.of(&report).unwrap_or(f64::NAN),
                report,
            }
        })
        .collect();
    let key = |r: &Ranked| {
        if r.score.is_nan() {
            f64::INFINITY
        } else if metric.higher_is_better() {
            -r.score
        } else {
            r.score
        }
    };
    ranking.sort_by(|a, b| key(a).total_cmp(&key(b)));
    let (test_report, test_score) = if test.is_empty() {
        (None, None)
    } else {
        let best: Vec<String> = ranking[0]
            .setting
            .iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect();
        // A separate test dataset is normalised by its own statistics, as `eval` would.
        let dataset = options.test_dataset.as_deref().unwrap_or(&options.dataset);
        let tester = Method::prepare(&options.graph, dataset, setup)?;
        let results = run_jobs(setup.jobs, test.len(), "test trials", |k| {
            tester.run(setup, &best, &test[k], scratch.path(), "test")
        })?;
        let report = summarise(&tester, dataset, results);
        let score = metric.of(&report);
        (Some(report), score)
    };
    Ok(Tuning {
        metric,
        parameters: axes
            .iter()
            .map(|a| format!("{}.{}", a.node, a.param))
            .collect(),
        train: names(&train),
        test: names(&test),
        ranking,
        test_report,
        test_score,
        axes,
    })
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
        number(best.score),
        tuning.train.len()
    );
    if let Some(score) = tuning.test_score {
        head.push_str(&format!(
            ", {} on {} test trials",
            number(score),
            tuning.test.len()
        ));
    }
    Ok(format!(
        "{head}.\n# {command}\n# Use with: segflow run|eval GRAPH --set-file THIS_FILE\n{}",
        toml::to_string(&table)?
    ))
}

fn number(v: f64) -> String {
    if v.is_nan() {
        "none".into()
    } else {
        format!("{v:.4}")
    }
}

/// The ranking as a table: rank, metric, the other metrics of the labels, the setting.
pub fn ranking_rows(tuning: &Tuning, top: usize) -> Vec<Vec<String>> {
    let points = tuning
        .ranking
        .first()
        .is_some_and(|r| r.report.points.is_some());
    let others: &[Metric] = if points {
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
                .map(|m| number(m.of(&r.report).unwrap_or(f64::NAN))),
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
pub fn page(tuning: &Tuning) -> crate::report::Page {
    use crate::report::{Page, Series};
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
    let points = tuning
        .ranking
        .first()
        .is_some_and(|r| r.report.points.is_some());
    let shown: Vec<Metric> = if points {
        vec![
            Metric::FScore,
            Metric::FalsePositivesPerPoint,
            Metric::Recall,
        ]
    } else {
        vec![Metric::TimingError, Metric::Borders, Metric::Undetected]
    };
    // Paper 000 Fig. 12 plots the false negatives: recall's complement.
    let series_name = |m: Metric| match m {
        Metric::Recall => "false negatives per labelled point (1 − recall)".to_owned(),
        m => m.name().to_owned(),
    };
    let value = |m: Metric, r: &Report| {
        let v = m.of(r).unwrap_or(f64::NAN);
        if m == Metric::Recall { 1.0 - v } else { v }
    };
    if let [axis] = tuning.axes.as_slice() {
        let x_of = |r: &Ranked| {
            r.setting[0]
                .1
                .as_float()
                .or(r.setting[0].1.as_integer().map(|i| i as f64))
        };
        let mut ranked: Vec<&Ranked> = tuning
            .ranking
            .iter()
            .filter(|r| x_of(r).is_some())
            .collect();
        ranked.sort_by(|a, b| x_of(a).unwrap_or(0.0).total_cmp(&x_of(b).unwrap_or(0.0)));
        let xs: Vec<f64> = ranked.iter().filter_map(|r| x_of(r)).collect();
        let (lo, hi) = xs
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(l, h), v| (l.min(*v), h.max(*v)));
        let series: Vec<Series> = shown
            .iter()
            .map(|&m| Series {
                name: series_name(m),
                points: ranked
                    .iter()
                    .filter_map(|r| Some((x_of(r)?, value(m, &r.report))))
                    .collect(),
            })
            .collect();
        // One chart per metric: counts and rates do not share a scale.
        for s in &series {
            page.add_sweep(
                &format!("{} over {}.{}", s.name, axis.node, axis.param),
                &format!("{}.{}", axis.node, axis.param),
                lo > 0.0 && hi / lo >= 100.0,
                std::slice::from_ref(s),
            );
        }
    } else {
        let series: Vec<Series> = shown
            .iter()
            .map(|&m| Series {
                name: series_name(m),
                points: tuning
                    .ranking
                    .iter()
                    .enumerate()
                    .map(|(i, r)| ((i + 1) as f64, value(m, &r.report)))
                    .collect(),
            })
            .collect();
        for s in &series {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn combinations_cover_the_grid_last_axis_fastest() {
        let axis = |n: usize| Axis {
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
