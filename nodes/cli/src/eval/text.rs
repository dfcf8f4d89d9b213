//! The text tables `segflow eval` prints. Paper 000's tables have a column per labelled point;
//! they are printed as they are when every line fits the output's width (the terminal's when
//! stdout is one, else [`DEFAULT_COLUMNS`]), and summarised beyond it: points found per trial,
//! the median timing error, the points missed and the least detected. `--json` and `--report`
//! keep every point.

use std::io::IsTerminal;

use segflow_nodes::maths::evaluate::PointSummary;

use super::{Metric, Report, TrialResult};

/// The width of the tables when stdout is not a terminal (or its width is unknown).
const DEFAULT_COLUMNS: usize = 100;

/// How wide the tables may be, and why, for the note that says so.
#[derive(Debug, Clone, Copy)]
struct Width {
    columns: usize,
    /// "of the terminal", "of this output (stdout is not a terminal)".
    why: &'static str,
}

/// The width of stdout: the terminal's, else [`DEFAULT_COLUMNS`].
fn output_width() -> Width {
    if !std::io::stdout().is_terminal() {
        return Width {
            columns: DEFAULT_COLUMNS,
            why: "of this output (stdout is not a terminal)",
        };
    }
    match terminal_columns() {
        Some(columns) => Width {
            columns,
            why: "of the terminal",
        },
        None => Width {
            columns: DEFAULT_COLUMNS,
            why: "assumed for a terminal of unknown width",
        },
    }
}

/// The columns of the terminal on stdout, when it tells.
fn terminal_columns() -> Option<usize> {
    let (_, columns) = console::Term::stdout().size_checked()?;
    (columns > 0).then_some(usize::from(columns))
}

/// The longest line of `text`, in characters.
fn widest(text: &str) -> usize {
    text.lines().map(|l| l.chars().count()).max().unwrap_or(0)
}

/// `text` broken between words into lines of at most `columns` characters (a longer word
/// stays whole), each ending in a newline.
fn wrap(text: &str, columns: usize) -> String {
    let mut out = String::new();
    let mut line = String::new();
    for word in text.split_whitespace() {
        if !line.is_empty() && line.chars().count() + 1 + word.chars().count() > columns {
            out.push_str(&line);
            out.push('\n');
            line.clear();
        }
        if !line.is_empty() {
            line.push(' ');
        }
        line.push_str(word);
    }
    out.push_str(&line);
    out.push('\n');
    out
}

/// As many of `items` as fit in `room` characters, joined by ", ", then how many were left
/// out; "-" when there are none.
fn fitted_list(items: &[String], room: usize) -> String {
    if items.is_empty() {
        return "-".to_owned();
    }
    let shown = |k: usize| match items.len() - k {
        0 => items.join(", "),
        hidden if k == 0 => format!("{hidden} points"),
        hidden => format!("{}, … ({hidden} more)", items[..k].join(", ")),
    };
    (1..=items.len())
        .rev()
        .map(shown)
        .find(|s| s.chars().count() <= room)
        .unwrap_or_else(|| shown(0))
}

/// The median of `values`; `None` for none.
fn median(mut values: Vec<f64>) -> Option<f64> {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(values[n / 2]),
        _ => Some((values[n / 2 - 1] + values[n / 2]) / 2.0),
    }
}

/// The median |timing error| over the detected points of `trials`, s.
fn median_error<'a>(trials: impl IntoIterator<Item = &'a TrialResult>) -> Option<f64> {
    median(
        trials
            .into_iter()
            .flat_map(|t| t.timing_errors.iter().flatten().map(|e| e.abs()))
            .collect(),
    )
}

/// A number of seconds, or "-" for none.
fn seconds(value: Option<f64>) -> String {
    value.map_or_else(|| "-".to_owned(), |v| format!("{v:.3}"))
}

/// One method's report as the papers' tables show it.
pub fn table(report: &Report) -> String {
    let mut s = format!("{} on {}\n", report.graph, report.dataset);
    for file in &report.settings {
        s.push_str(&format!("settings from {file}\n"));
    }
    if let Some(p) = &report.points {
        s.push_str(&points_table(report, p, output_width()));
        s.push_str(&format!(
            "\n\nFP per point {:.2}   precision {:.2}   recall {:.2}   F-score {:.2}\n",
            p.false_positives_per_point, p.precision, p.recall, p.f_score
        ));
    }
    if !report.cues.is_empty() {
        s.push_str(&cue_table(report));
    }
    s
}

/// Paper 000's columns per point when they fit in `width`, else their summary.
fn points_table(report: &Report, p: &PointSummary, width: Width) -> String {
    let wide = per_point_table(report, p);
    let needed = widest(&wide);
    if needed <= width.columns {
        return wide;
    }
    let note = format!(
        "{} labelled points per trial: a column each would take {needed} columns, more than \
         the {} {}, so they are summarised; --json and --report have every point.",
        p.detection_rate.len(),
        width.columns,
        width.why
    );
    format!(
        "\n{}{}\n{}",
        wrap(&note, width.columns),
        trial_summary(report, width.columns),
        rate_summary(p, width.columns).trim_end()
    )
}

/// A `+` or `-` per labelled point and trial, the false positives, the detection rates.
fn per_point_table(report: &Report, p: &PointSummary) -> String {
    let points = p.detection_rate.len();
    let mut s = format!("\n{:<12}", "trial");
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
    s
}

/// Per trial: points found, false positives, median |timing error|, the points missed
/// (numbered as in the per-point table); then the same over all trials.
fn trial_summary(report: &Report, columns: usize) -> String {
    let scored: Vec<&TrialResult> = report
        .trials
        .iter()
        .filter(|t| t.false_positives.is_some())
        .collect();
    let name = scored
        .iter()
        .map(|t| t.trial.chars().count())
        .chain([12])
        .max()
        .unwrap_or(12)
        + 2;
    let row = |trial: &str, found: usize, of: usize, fp: usize, error: Option<f64>| {
        format!(
            "{trial:<name$}{:>9}{fp:>6}{:>20}",
            format!("{found}/{of}"),
            seconds(error)
        )
    };
    let mut s = format!(
        "\n{:<name$}{:>9}{:>6}{:>20}  missed points\n",
        "trial", "found", "FP", "median |error| [s]"
    );
    for t in &scored {
        let line = row(
            &t.trial,
            found(t),
            t.detected.len(),
            t.false_positives.unwrap_or(0),
            median_error([*t]),
        );
        let room = columns.saturating_sub(line.chars().count() + 2);
        s.push_str(&format!("{line}  {}\n", fitted_list(&missed(t), room)));
    }
    let sum = |f: fn(&TrialResult) -> usize| scored.iter().map(|t| f(t)).sum::<usize>();
    s.push_str(&row(
        "all",
        sum(found),
        sum(|t| t.detected.len()),
        sum(|t| t.false_positives.unwrap_or(0)),
        median_error(scored.iter().copied()),
    ));
    s.push('\n');
    s
}

/// The labelled points a trial detected.
fn found(t: &TrialResult) -> usize {
    t.detected.iter().filter(|d| **d).count()
}

/// The numbers (from 1) of the labelled points a trial missed.
fn missed(t: &TrialResult) -> Vec<String> {
    let numbers = (1..).zip(&t.detected);
    numbers
        .filter(|(_, d)| !**d)
        .map(|(k, _)| k.to_string())
        .collect()
}

/// How many points every trial detected, then the least detected ones with their rates.
fn rate_summary(p: &PointSummary, columns: usize) -> String {
    let mut weak: Vec<(usize, f64)> = p
        .detection_rate
        .iter()
        .enumerate()
        .filter(|(_, r)| **r < 1.0)
        .map(|(k, r)| (k + 1, *r))
        .collect();
    weak.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
    let mut s = format!(
        "detected in every trial: {} of {} points\n",
        p.detection_rate.len() - weak.len(),
        p.detection_rate.len()
    );
    if !weak.is_empty() {
        let head = "least detected: ";
        let items: Vec<String> = weak
            .iter()
            .map(|(k, r)| format!("{k} ({:.0}%)", r * 100.0))
            .collect();
        let room = columns.saturating_sub(head.len());
        s.push_str(&format!("{head}{}\n", fitted_list(&items, room)));
    }
    s
}

/// Paper 001's timing error, borders and undetected fraction per cue.
fn cue_table(report: &Report) -> String {
    let mut s = format!(
        "\n{:<20}{:>18}{:>10}{:>13}\n",
        "cue", "timing error [s]", "borders", "undetected"
    );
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
    s
}

/// Several methods side by side, as paper 000's Tables II-V and Figs. 10-11 compare them.
pub fn comparison(reports: &[Report]) -> String {
    let width = reports
        .iter()
        .map(|r| r.method.len())
        .max()
        .unwrap_or(6)
        .max(6)
        + 2;
    let mut s = points_comparison(reports, width, output_width());
    if reports.iter().any(|r| !r.cues.is_empty()) {
        s.push_str(&format!(
            "{:<width$}{:>18}{:>10}{:>13}\n",
            "method", "timing error [s]", "borders", "undetected"
        ));
        for r in reports.iter().filter(|r| !r.cues.is_empty()) {
            let metric = |m: Metric| m.of(r).unwrap_or(f64::NAN);
            s.push_str(&format!(
                "{:<width$}{:>18.3}{:>10.2}{:>12.0}%\n",
                r.method,
                metric(Metric::TimingError),
                metric(Metric::Borders),
                metric(Metric::Undetected) * 100.0
            ));
        }
    }
    s
}

/// The methods' detection rates per point when they fit in `columns`, else their summary;
/// `name` is the width of the method column.
fn points_comparison(reports: &[Report], name: usize, width: Width) -> String {
    let scored: Vec<(&Report, &PointSummary)> = reports
        .iter()
        .filter_map(|r| r.points.as_ref().map(|p| (r, p)))
        .collect();
    if scored.is_empty() {
        return String::new();
    }
    let wide = per_point_comparison(&scored, name);
    if widest(&wide) <= width.columns {
        return wide;
    }
    let mut s = format!(
        "{:<name$}{:>7}{:>8}{:>13}{:>9}{:>11}{:>8}{:>9}\n",
        "method", "points", "always", "|error| [s]", "FP/pt", "precision", "recall", "F-score"
    );
    for (r, p) in &scored {
        let always = p.detection_rate.iter().filter(|d| **d >= 1.0).count();
        s.push_str(&format!(
            "{:<name$}{:>7}{always:>8}{:>13}{:>9.2}{:>11.2}{:>8.2}{:>9.2}\n",
            r.method,
            p.detection_rate.len(),
            seconds(median_error(&r.trials)),
            p.false_positives_per_point,
            p.precision,
            p.recall,
            p.f_score
        ));
    }
    s.push_str(&wrap(
        "(always: points detected in every trial; |error|: median over the detected points; \
         the rate of every point is in --json and --report)",
        width.columns,
    ));
    s
}

/// A column per labelled point: the rate at which each method detected it.
fn per_point_comparison(scored: &[(&Report, &PointSummary)], name: usize) -> String {
    let points = scored
        .iter()
        .map(|(_, p)| p.detection_rate.len())
        .max()
        .unwrap_or(0);
    let mut s = format!("{:<name$}", "method");
    for k in 1..=points {
        s.push_str(&format!("{:>6}", format!("{k} [%]")));
    }
    s.push_str(&format!(
        "{:>9}{:>11}{:>8}{:>9}\n",
        "FP/pt", "precision", "recall", "F-score"
    ));
    for (r, p) in scored {
        s.push_str(&format!("{:<name$}", r.method));
        for d in &p.detection_rate {
            s.push_str(&format!("{:>6.0}", d * 100.0));
        }
        s.push_str(&format!(
            "{:>9.2}{:>11.2}{:>8.2}{:>9.2}\n",
            p.false_positives_per_point, p.precision, p.recall, p.f_score
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lists_are_cut_to_their_room_and_say_how_many_are_left_out() {
        let items: Vec<String> = (1..=12).map(|k| k.to_string()).collect();
        assert_eq!(
            fitted_list(&items, 100),
            "1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12"
        );
        assert_eq!(fitted_list(&items, 20), "1, 2, 3, … (9 more)");
        assert_eq!(fitted_list(&items, 5), "12 points");
        assert_eq!(fitted_list(&[], 5), "-");
    }

    #[test]
    fn notes_wrap_between_words() {
        assert_eq!(wrap("one two three", 8), "one two\nthree\n");
        assert_eq!(wrap("unbreakable word", 4), "unbreakable\nword\n");
    }
}
