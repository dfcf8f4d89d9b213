//! The report of a dataset graph, from segments to task structure: the class scores, paper
//! 000 Fig. 16 (the demonstrations, where their segments end, the subgoals and the command
//! trajectory through them) and paper 001 Fig. 6 (each trial's streams with its segments
//! coloured by class, the labelled phases beneath).

use anyhow::Context;
use std::fmt::Write as _;

use super::{
    Axis, COLOURS, Page, WIDTH, axis_line, escape, number, panel_lines, panels, path_data, range,
    svg_open, time_labels,
};
use crate::eval::StageOutput;
use crate::eval::dataset::{DatasetReport, DatasetTrial};
use segflow_nodes::dataset::Trial;
use segflow_nodes::maths::cluster::subgoals::Subgoals;

/// Grey for DBSCAN's noise.
const NOISE: &str = "#999999";

fn cluster_colour(cluster: i64) -> &'static str {
    if cluster < 0 {
        NOISE
    } else {
        COLOURS[cluster as usize % COLOURS.len()]
    }
}

impl Page {
    /// The page for `segflow eval` of dataset graphs.
    pub fn dataset_evaluation(reports: &[DatasetReport]) -> anyhow::Result<Page> {
        let dataset = reports.first().map_or("", |r| r.dataset.as_str());
        let mut page = Page::new(&format!("segflow eval: {dataset}"));
        if reports.iter().any(|r| r.classes.is_some()) {
            page.section(
                "Classes",
                "Every 10 ms of a trial takes the class of its segment and of its labelled \
                 phase; the two labellings are compared by the adjusted Rand index, the \
                 normalised mutual information and purity.",
            );
            let mut rows = vec![vec![
                "method".to_owned(),
                "trial".into(),
                "segments".into(),
                "ARI".into(),
                "NMI".into(),
                "purity".into(),
            ]];
            for r in reports {
                let cells = |c: Option<&crate::eval::dataset::ClassScores>| match c {
                    Some(c) => vec![
                        format!("{:.3}", c.ari),
                        format!("{:.3}", c.nmi),
                        format!("{:.3}", c.purity),
                    ],
                    None => vec!["-".into(); 3],
                };
                for t in &r.trials {
                    let mut row = vec![
                        r.method.clone(),
                        t.trial.clone(),
                        t.segments.len().to_string(),
                    ];
                    row.extend(cells(t.classes.as_ref()));
                    rows.push(row);
                }
                let mut row = vec![
                    r.method.clone(),
                    "dataset".into(),
                    r.trials
                        .iter()
                        .map(|t| t.segments.len())
                        .sum::<usize>()
                        .to_string(),
                ];
                row.extend(cells(r.classes.as_ref()));
                rows.push(row);
            }
            page.add_table(&rows);
        }
        for r in reports {
            if let Some(goals) = &r.subgoals {
                page.section(
                    &format!("Subgoals: {}", r.method),
                    "As paper 000 Fig. 16: left, the demonstrations (thin), where each segment \
                     ends (dots coloured by cluster, grey for noise), the subgoals (numbered in \
                     their most probable order) and the command trajectory through them \
                     (thick); right, the command over time.",
                );
                match subgoal_figure(r, goals) {
                    Ok(svg) => page.push(svg),
                    Err(e) => page.push(format!(
                        "<p class=\"error\">{}</p>",
                        escape(&format!("{e:#}"))
                    )),
                }
            }
            page.section(
                &format!("Trials: {}", r.method),
                "As paper 001 Fig. 6: each trial's streams, its segments coloured by class \
                 beneath, and the labelled phases (one colour per phase name) under them.",
            );
            for t in &r.trials {
                match class_figure(t) {
                    Ok(svg) => page.push(svg),
                    Err(e) => page.push(format!(
                        "<p class=\"error\">{}: {}</p>",
                        escape(&t.trial),
                        escape(&format!("{e:#}"))
                    )),
                }
            }
        }
        Ok(page)
    }
}

/// A trial's CSV stream that holds every one of `headers`: its rows, times first, with the
/// columns in `headers` order.
fn stream_columns(trial: &Trial, headers: &[String]) -> anyhow::Result<Vec<(f64, Vec<f64>)>> {
    for name in &trial.csv_streams {
        let path = trial.dir.join(format!("{name}.csv"));
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let mut lines = text.lines();
        let header: Vec<&str> = lines
            .next()
            .unwrap_or("")
            .split(',')
            .map(str::trim)
            .collect();
        let Some(columns) = headers
            .iter()
            .map(|h| header.iter().position(|c| c == h))
            .collect::<Option<Vec<usize>>>()
        else {
            continue;
        };
        let rows = lines
            .filter(|l| !l.trim().is_empty())
            .filter_map(|l| {
                let fields: Vec<f64> = l
                    .split(',')
                    .map(|f| f.trim().parse().unwrap_or(f64::NAN))
                    .collect();
                Some((
                    *fields.first()?,
                    columns
                        .iter()
                        .map(|&c| fields.get(c).copied().unwrap_or(f64::NAN))
                        .collect(),
                ))
            })
            .collect();
        return Ok(rows);
    }
    anyhow::bail!(
        "{} has no stream with the columns {}",
        trial.dir.display(),
        headers.join(", ")
    )
}

/// Paper 000 Fig. 16: the two axes along which the subgoals spread most, then the command.
fn subgoal_figure(report: &DatasetReport, goals: &Subgoals) -> anyhow::Result<String> {
    let relative = report.relative;
    let dims = goals.axes.len();
    let spread = |a: usize| {
        let (lo, hi) = range(goals.subgoals.iter().map(|s| s.centre[a]));
        hi - lo
    };
    let mut order: Vec<usize> = (0..dims).collect();
    order.sort_by(|&a, &b| spread(b).total_cmp(&spread(a)));
    let (ax, ay) = match order.as_slice() {
        [a, b, ..] => (*a.min(b), *a.max(b)),
        [a] => (*a, *a),
        [] => anyhow::bail!("the subgoals have no axes"),
    };
    // The demonstrations, thinned to at most 1500 points each, and their segments' ends.
    let mut demos: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut ends: Vec<(f64, f64, i64)> = Vec::new();
    for t in &report.trials {
        let trial = Trial::load(&t.dir)?;
        let rows = stream_columns(&trial, &goals.axes)?;
        let Some(first) = rows.first().map(|r| r.1.clone()) else {
            continue;
        };
        let base = |v: &[f64], a: usize| v[a] - if relative { first[a] } else { 0.0 };
        let step = (rows.len() / 1500).max(1);
        demos.push(
            rows.iter()
                .step_by(step)
                .map(|(_, v)| (base(v, ax), base(v, ay)))
                .collect(),
        );
        for s in &t.segments {
            let at = rows.partition_point(|(time, _)| *time <= s.end + 1e-9);
            if let Some((_, v)) = rows.get(at.saturating_sub(1)) {
                ends.push((base(v, ax), base(v, ay), s.cluster));
            }
        }
    }
    let command: Option<(Vec<f64>, Vec<Vec<f64>>)> =
        report.stages.iter().find_map(|(_, s)| match s {
            StageOutput::Samples(headers, rows) => {
                let columns: Option<Vec<usize>> = goals
                    .axes
                    .iter()
                    .map(|a| headers.iter().position(|h| h == a))
                    .collect();
                let columns = columns?;
                Some((
                    rows.iter().map(|r| r[0]).collect(),
                    rows.iter()
                        .map(|r| columns.iter().map(|&c| r[c + 1]).collect())
                        .collect(),
                ))
            }
            _ => None,
        });
    let centres = goals.ordered_centres();
    let all_x = demos
        .iter()
        .flatten()
        .map(|p| p.0)
        .chain(centres.iter().map(|c| c[ax]));
    let all_y = demos
        .iter()
        .flatten()
        .map(|p| p.1)
        .chain(centres.iter().map(|c| c[ay]));
    let (x0, x1) = range(all_x);
    let (y0, y1) = range(all_y);
    let (height, side, margin) = (420.0, 400.0, 50.0);
    let x = Axis::new(x0, x1, (margin, side - 10.0), false);
    let y = Axis::new(y0, y1, (height - margin, 30.0), false);
    let mut svg = svg_open(
        WIDTH,
        height,
        &format!("{}: subgoals and command", report.method),
    );
    axis_line(&mut svg, margin, height - margin, 30.0);
    let _ = write!(
        svg,
        "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{} ({}…{})</text>\
         <text transform=\"translate(14,{:.1}) rotate(-90)\" text-anchor=\"middle\">{} ({}…{})</text>",
        (margin + side) / 2.0,
        height - 14.0,
        escape(&goals.axes[ax]),
        number(x0),
        number(x1),
        height / 2.0,
        escape(&goals.axes[ay]),
        number(y0),
        number(y1)
    );
    for demo in &demos {
        let _ = write!(
            svg,
            "<path d=\"{}\" fill=\"none\" stroke=\"#777\" stroke-width=\"0.7\"/>",
            points_path(demo, &x, &y)
        );
    }
    for &(px, py, cluster) in &ends {
        let _ = write!(
            svg,
            "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"3\" fill=\"{}\" fill-opacity=\"0.8\"/>",
            x.px(px),
            y.px(py),
            cluster_colour(cluster)
        );
    }
    if let Some((_, positions)) = &command {
        let line: Vec<(f64, f64)> = positions.iter().map(|p| (p[ax], p[ay])).collect();
        let _ = write!(
            svg,
            "<path d=\"{}\" fill=\"none\" stroke=\"#E69F00\" stroke-width=\"2.5\"/>",
            points_path(&line, &x, &y)
        );
    }
    for (rank, (c, cluster)) in centres.iter().zip(&goals.transitions.sequence).enumerate() {
        let _ = write!(
            svg,
            "<circle cx=\"{cx:.1}\" cy=\"{cy:.1}\" r=\"7\" fill=\"none\" stroke=\"{}\" stroke-width=\"2.5\"/>\
             <text x=\"{cx:.1}\" y=\"{cy:.1}\" dx=\"9\" dy=\"-6\" font-weight=\"bold\">{}</text>",
            cluster_colour(*cluster as i64),
            rank + 1,
            cx = x.px(c[ax]),
            cy = y.px(c[ay]),
        );
    }
    if let Some((time, positions)) = &command {
        let left = side + margin + 20.0;
        let t = Axis::new(
            time[0],
            *time.last().unwrap_or(&1.0),
            (left, WIDTH - 20.0),
            false,
        );
        let (v0, v1) = range(positions.iter().flatten().copied());
        let v = Axis::new(v0, v1, (height - margin, 30.0), false);
        axis_line(&mut svg, left, height - margin, 30.0);
        for a in 0..dims {
            let series: Vec<(f64, f64)> = time
                .iter()
                .zip(positions)
                .map(|(t, p)| (*t, p[a]))
                .collect();
            let colour = COLOURS[a % COLOURS.len()];
            let _ = write!(
                svg,
                "<path d=\"{}\" fill=\"none\" stroke=\"{colour}\" stroke-width=\"1.5\"/>\
                 <text x=\"{:.1}\" y=\"{:.1}\" fill=\"{colour}\">{}</text>",
                path_data(&series, &t, &v),
                left + 8.0,
                44.0 + 14.0 * a as f64,
                escape(&format!("{} command", goals.axes[a]))
            );
        }
        let _ = write!(
            svg,
            "<text x=\"{left}\" y=\"{:.1}\">0 s</text><text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{} s</text>\
             <text x=\"{left}\" y=\"30\" text-anchor=\"end\" dx=\"-4\">{}</text>\
             <text x=\"{left}\" y=\"{:.1}\" text-anchor=\"end\" dx=\"-4\">{}</text>",
            height - margin + 16.0,
            WIDTH - 20.0,
            height - margin + 16.0,
            number(*time.last().unwrap_or(&0.0)),
            number(v1),
            height - margin,
            number(v0)
        );
    }
    svg.push_str("</svg>");
    Ok(svg)
}

/// A polyline through 2-D points.
fn points_path(points: &[(f64, f64)], x: &Axis, y: &Axis) -> String {
    let mut d = String::new();
    for (i, &(px, py)) in points
        .iter()
        .filter(|p| p.0.is_finite() && p.1.is_finite())
        .enumerate()
    {
        let _ = write!(
            d,
            "{}{:.1},{:.1}",
            if i == 0 { 'M' } else { 'L' },
            x.px(px),
            y.px(py)
        );
    }
    d
}

/// Paper 001 Fig. 6: one trial's streams, its segments coloured by class, the labelled phases.
fn class_figure(result: &DatasetTrial) -> anyhow::Result<String> {
    let trial = Trial::load(&result.dir)?;
    let panels = panels(&trial)?;
    let (t0, t1) = range(
        panels
            .iter()
            .flat_map(|p| p.channels.iter().flat_map(|c| c.1.iter().map(|q| q.0))),
    );
    let (left, right, panel_h, band_h) = (90.0, 20.0, 90.0, 18.0);
    let top = 24.0;
    let bottom = top + panel_h * panels.len() as f64;
    let height = bottom + 2.0 * band_h + 30.0;
    let x = Axis::new(t0, t1, (left, WIDTH - right), false);
    let mut svg = svg_open(
        WIDTH,
        height,
        &format!("{} ({})", result.trial, trial.dir.display()),
    );
    for (k, panel) in panels.iter().enumerate() {
        let y_top = top + panel_h * k as f64 + 6.0;
        let y_bottom = top + panel_h * (k + 1) as f64 - 6.0;
        panel_lines(&mut svg, panel, &x, left, y_top, y_bottom);
        let _ = write!(
            svg,
            "<text x=\"{left}\" y=\"{:.1}\" text-anchor=\"end\" dx=\"-4\" font-weight=\"bold\">{}</text>",
            (y_top + y_bottom) / 2.0,
            escape(&panel.name)
        );
    }
    let band = |svg: &mut String,
                row: usize,
                name: &str,
                spans: Vec<(f64, f64, String, String)>| {
        let y = bottom + band_h * row as f64 + 2.0;
        let _ = write!(
            svg,
            "<text x=\"{left}\" y=\"{:.1}\" text-anchor=\"end\" dx=\"-4\">{}</text>",
            y + band_h - 6.0,
            escape(name)
        );
        for (a, b, colour, label) in spans {
            let _ = write!(
                svg,
                "<rect x=\"{:.1}\" y=\"{y:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"{colour}\" \
                 fill-opacity=\"0.75\"><title>{}</title></rect>",
                x.px(a),
                (x.px(b) - x.px(a)).max(1.0),
                band_h - 3.0,
                escape(&label)
            );
            if x.px(b) - x.px(a) > 7.0 * label.len() as f64 {
                let _ = write!(
                    svg,
                    "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\">{}</text>",
                    x.px(a) + 2.0,
                    y + band_h - 7.0,
                    escape(&label)
                );
            }
        }
    };
    band(
        &mut svg,
        0,
        "classes",
        result
            .segments
            .iter()
            .map(|s| {
                (
                    s.start,
                    s.end,
                    cluster_colour(s.cluster).to_owned(),
                    s.cluster.to_string(),
                )
            })
            .collect(),
    );
    let mut names: Vec<&str> = Vec::new();
    let phases = trial
        .labels
        .phase
        .iter()
        .map(|p| {
            let k = names.iter().position(|n| *n == p.name).unwrap_or_else(|| {
                names.push(&p.name);
                names.len() - 1
            });
            // Phase names take the palette from its far end, so they are not read as clusters.
            let colour = COLOURS[(COLOURS.len() - 1 - k % COLOURS.len()) % COLOURS.len()];
            (p.start, p.end, colour.to_owned(), p.name.clone())
        })
        .collect();
    band(&mut svg, 1, "labelled phases", phases);
    time_labels(&mut svg, (left, WIDTH - right), height - 6.0, (t0, t1));
    svg.push_str("</svg>");
    Ok(svg)
}
