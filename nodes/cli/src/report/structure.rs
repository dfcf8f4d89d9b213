//! The report of a dataset graph, from segments to task structure: the class scores, paper
//! 000 Fig. 16 (the demonstrations, where their segments end, the subgoals and the command
//! trajectory through them) and paper 001 Fig. 6 (each trial's streams with its segments
//! coloured by class, the labelled phases beneath).

use anyhow::Context;
use std::fmt::Write as _;

use super::{
    COLOURS, Extent, FrameSizes, Page, PlotAxis, Span, TrialFrame, WIDTH, axis_line, escape,
    extent, number, panels, path_data, svg_open,
};
use crate::eval::StageOutput;
use crate::eval::dataset::{ClassScores, DatasetReport, DatasetTrial};
use segflow::message::Channel;
use segflow_nodes::dataset::{StreamCsv, Trial};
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
            page.add_table(&class_rows(reports));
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
                page.push_figure(subgoal_figure(r, goals));
            }
            page.section(
                &format!("Trials: {}", r.method),
                "As paper 001 Fig. 6: each trial's streams, its segments coloured by class \
                 beneath, and the labelled phases (one colour per phase name) under them.",
            );
            for t in &r.trials {
                page.push_figure(class_figure(t).with_context(|| t.trial.clone()));
            }
        }
        Ok(page)
    }
}

/// The class scores table: per method, a row per trial, then one over the dataset.
fn class_rows(reports: &[DatasetReport]) -> Vec<Vec<String>> {
    let scores = |c: Option<&ClassScores>| match c {
        Some(c) => vec![
            format!("{:.3}", c.ari),
            format!("{:.3}", c.nmi),
            format!("{:.3}", c.purity),
        ],
        None => vec!["-".into(); 3],
    };
    let mut rows = vec![vec![
        "method".to_owned(),
        "trial".into(),
        "segments".into(),
        "ARI".into(),
        "NMI".into(),
        "purity".into(),
    ]];
    for r in reports {
        for t in &r.trials {
            let mut row = vec![
                r.method.clone(),
                t.trial.clone(),
                t.segments.len().to_string(),
            ];
            row.extend(scores(t.classes.as_ref()));
            rows.push(row);
        }
        let segments: usize = r.trials.iter().map(|t| t.segments.len()).sum();
        let mut row = vec![r.method.clone(), "dataset".into(), segments.to_string()];
        row.extend(scores(r.classes.as_ref()));
        rows.push(row);
    }
    rows
}

/// One row of a stream: its time and the values of the columns asked for.
struct StreamRow {
    time: f64,
    values: Vec<f64>,
}

/// The rows of the trial's first CSV stream that holds every one of `headers`, the values
/// in `headers` order.
fn stream_columns(trial: &Trial, headers: &[String]) -> anyhow::Result<Vec<StreamRow>> {
    for name in &trial.csv_streams {
        let (channels, times, values) =
            StreamCsv::read_all(&trial.dir.join(format!("{name}.csv")))?;
        let header: Vec<String> = channels.iter().map(Channel::column_header).collect();
        let Some(columns) = headers
            .iter()
            .map(|h| header.iter().position(|c| c == h))
            .collect::<Option<Vec<usize>>>()
        else {
            continue;
        };
        let width = channels.len().max(1);
        let rows = times
            .iter()
            .zip(values.chunks_exact(width))
            .map(|(&time, row)| StreamRow {
                time,
                values: columns.iter().map(|&c| row[c]).collect(),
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

/// Paper 000 Fig. 16's sizes, px: the plane a square on the left, the command over time on
/// its right.
const FIG16_HEIGHT: f64 = 420.0;
const FIG16_SIDE: f64 = 400.0;
const FIG16_MARGIN: f64 = 50.0;

/// The two features a plane shows, as indices into the subgoals' axes.
#[derive(Debug, Clone, Copy)]
struct PlaneAxes {
    x: usize,
    y: usize,
}

/// The demonstrations on the plane, at most 1500 points each, and where their segments end.
struct Demonstrations {
    paths: Vec<Vec<(f64, f64)>>,
    ends: Vec<SegmentEnd>,
}

/// Where a segment ends on the plane, and its cluster.
struct SegmentEnd {
    x: f64,
    y: f64,
    cluster: i64,
}

/// The command trajectory a stage wrote: per sample, its time and its position on every
/// subgoal axis.
struct CommandTrajectory {
    time: Vec<f64>,
    positions: Vec<Vec<f64>>,
}

/// The plane of Fig. 16, left.
struct Plane {
    axes: PlaneAxes,
    xs: Extent,
    ys: Extent,
    x: PlotAxis,
    y: PlotAxis,
}

/// Paper 000 Fig. 16: the two axes along which the subgoals spread most, then the command.
fn subgoal_figure(report: &DatasetReport, goals: &Subgoals) -> anyhow::Result<String> {
    let axes = widest_axes(goals)?;
    let demonstrations = demonstrations(report, goals, axes)?;
    let command = command_trajectory(report, goals);
    let centres = goals.ordered_centres();
    let plane = Plane::new(axes, &demonstrations, &centres);
    let mut svg = svg_open(
        WIDTH,
        FIG16_HEIGHT,
        &format!("{}: subgoals and command", report.method),
    );
    plane.draw_axes(&mut svg, goals);
    plane.draw_demonstrations(&mut svg, &demonstrations);
    if let Some(command) = &command {
        plane.draw_command(&mut svg, command);
    }
    plane.draw_subgoals(&mut svg, &centres, &goals.transitions.sequence);
    if let Some(command) = &command {
        draw_command_over_time(&mut svg, command, goals);
    }
    svg.push_str("</svg>");
    Ok(svg)
}

/// The two axes along which the subgoal centres spread most, in feature order (the one axis
/// twice when there is only one).
fn widest_axes(goals: &Subgoals) -> anyhow::Result<PlaneAxes> {
    let spread = |a: usize| {
        let centres = extent(goals.subgoals.iter().map(|s| s.centre[a]));
        centres.max - centres.min
    };
    let mut order: Vec<usize> = (0..goals.axes.len()).collect();
    order.sort_by(|&a, &b| spread(b).total_cmp(&spread(a)));
    match order.as_slice() {
        [a, b, ..] => Ok(PlaneAxes {
            x: *a.min(b),
            y: *a.max(b),
        }),
        [a] => Ok(PlaneAxes { x: *a, y: *a }),
        [] => anyhow::bail!("the subgoals have no axes"),
    }
}

/// Each trial's demonstration on the plane, relative to its start when the subgoals are.
fn demonstrations(
    report: &DatasetReport,
    goals: &Subgoals,
    axes: PlaneAxes,
) -> anyhow::Result<Demonstrations> {
    let mut paths = Vec::new();
    let mut ends = Vec::new();
    for t in &report.trials {
        let trial = Trial::load(&t.dir)?;
        let rows = stream_columns(&trial, &goals.axes)?;
        let Some(first) = rows.first().map(|r| r.values.clone()) else {
            continue;
        };
        let base = |v: &[f64], a: usize| v[a] - if report.relative { first[a] } else { 0.0 };
        let step = (rows.len() / 1500).max(1);
        paths.push(
            rows.iter()
                .step_by(step)
                .map(|r| (base(&r.values, axes.x), base(&r.values, axes.y)))
                .collect(),
        );
        for s in &t.segments {
            let at = rows.partition_point(|r| r.time <= s.end + 1e-9);
            if let Some(r) = rows.get(at.saturating_sub(1)) {
                ends.push(SegmentEnd {
                    x: base(&r.values, axes.x),
                    y: base(&r.values, axes.y),
                    cluster: s.cluster,
                });
            }
        }
    }
    Ok(Demonstrations { paths, ends })
}

/// The first stage that wrote samples of every subgoal axis: the command.
fn command_trajectory(report: &DatasetReport, goals: &Subgoals) -> Option<CommandTrajectory> {
    report.stages.iter().find_map(|(_, s)| match s {
        StageOutput::Samples(headers, rows) => {
            let columns: Vec<usize> = goals
                .axes
                .iter()
                .map(|a| headers.iter().position(|h| h == a))
                .collect::<Option<_>>()?;
            Some(CommandTrajectory {
                time: rows.iter().map(|r| r[0]).collect(),
                positions: rows
                    .iter()
                    .map(|r| columns.iter().map(|&c| r[c + 1]).collect())
                    .collect(),
            })
        }
        _ => None,
    })
}

impl Plane {
    /// Wide enough for the demonstrations and the subgoals.
    fn new(axes: PlaneAxes, demonstrations: &Demonstrations, centres: &[&[f64]]) -> Self {
        let points = || demonstrations.paths.iter().flatten();
        let xs = extent(
            points()
                .map(|p| p.0)
                .chain(centres.iter().map(|c| c[axes.x])),
        );
        let ys = extent(
            points()
                .map(|p| p.1)
                .chain(centres.iter().map(|c| c[axes.y])),
        );
        Plane {
            axes,
            xs,
            ys,
            x: PlotAxis::new(xs.min, xs.max, FIG16_MARGIN, FIG16_SIDE - 10.0, false),
            y: PlotAxis::new(ys.min, ys.max, FIG16_HEIGHT - FIG16_MARGIN, 30.0, false),
        }
    }

    /// The y axis line, and both axes' names and extents.
    fn draw_axes(&self, svg: &mut String, goals: &Subgoals) {
        let (height, margin) = (FIG16_HEIGHT, FIG16_MARGIN);
        axis_line(svg, margin, height - margin, 30.0);
        let _ = write!(
            svg,
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{} ({}…{})</text>\
             <text transform=\"translate(14,{:.1}) rotate(-90)\" text-anchor=\"middle\">{} ({}…{})</text>",
            (margin + FIG16_SIDE) / 2.0,
            height - 14.0,
            escape(&goals.axes[self.axes.x]),
            number(self.xs.min),
            number(self.xs.max),
            height / 2.0,
            escape(&goals.axes[self.axes.y]),
            number(self.ys.min),
            number(self.ys.max)
        );
    }

    fn draw_demonstrations(&self, svg: &mut String, demonstrations: &Demonstrations) {
        for path in &demonstrations.paths {
            let _ = write!(
                svg,
                "<path d=\"{}\" fill=\"none\" stroke=\"#777\" stroke-width=\"0.7\"/>",
                self.polyline(path)
            );
        }
        for end in &demonstrations.ends {
            let _ = write!(
                svg,
                "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"3\" fill=\"{}\" fill-opacity=\"0.8\"/>",
                self.x.px(end.x),
                self.y.px(end.y),
                cluster_colour(end.cluster)
            );
        }
    }

    fn draw_command(&self, svg: &mut String, command: &CommandTrajectory) {
        let line: Vec<(f64, f64)> = command
            .positions
            .iter()
            .map(|p| (p[self.axes.x], p[self.axes.y]))
            .collect();
        let _ = write!(
            svg,
            "<path d=\"{}\" fill=\"none\" stroke=\"#E69F00\" stroke-width=\"2.5\"/>",
            self.polyline(&line)
        );
    }

    /// Each subgoal ringed in its cluster's colour and numbered by its place in `sequence`.
    fn draw_subgoals(&self, svg: &mut String, centres: &[&[f64]], sequence: &[usize]) {
        for (rank, (c, cluster)) in centres.iter().zip(sequence).enumerate() {
            let _ = write!(
                svg,
                "<circle cx=\"{cx:.1}\" cy=\"{cy:.1}\" r=\"7\" fill=\"none\" stroke=\"{}\" stroke-width=\"2.5\"/>\
                 <text x=\"{cx:.1}\" y=\"{cy:.1}\" dx=\"9\" dy=\"-6\" font-weight=\"bold\">{}</text>",
                cluster_colour(*cluster as i64),
                rank + 1,
                cx = self.x.px(c[self.axes.x]),
                cy = self.y.px(c[self.axes.y]),
            );
        }
    }

    /// A path through the finite points (unlike `path_data`, which lifts the pen at a gap,
    /// this joins across it).
    fn polyline(&self, points: &[(f64, f64)]) -> String {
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
                self.x.px(px),
                self.y.px(py)
            );
        }
        d
    }
}

/// Fig. 16, right: every axis of the command over time, right of the plane.
fn draw_command_over_time(svg: &mut String, command: &CommandTrajectory, goals: &Subgoals) {
    let (height, margin) = (FIG16_HEIGHT, FIG16_MARGIN);
    let time = &command.time;
    let left = FIG16_SIDE + margin + 20.0;
    let t = PlotAxis::new(
        time[0],
        *time.last().unwrap_or(&1.0),
        left,
        WIDTH - 20.0,
        false,
    );
    let values = extent(command.positions.iter().flatten().copied());
    let v = PlotAxis::new(values.min, values.max, height - margin, 30.0, false);
    axis_line(svg, left, height - margin, 30.0);
    for (a, name) in goals.axes.iter().enumerate() {
        let series: Vec<(f64, f64)> = time
            .iter()
            .zip(&command.positions)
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
            escape(&format!("{name} command"))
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
        number(values.max),
        height - margin,
        number(values.min)
    );
}

const CLASS_SIZES: FrameSizes = FrameSizes {
    left: 90.0,
    panel: 90.0,
    band: 18.0,
    name_inset: 6.0,
    label_inset: 7.0,
    label_width: 7.0,
    foot: 30.0,
};

const CLASS_OPACITY: f64 = 0.75;

/// Paper 001 Fig. 6: one trial's streams, its segments coloured by class, the labelled phases.
fn class_figure(result: &DatasetTrial) -> anyhow::Result<String> {
    let trial = Trial::load(&result.dir)?;
    let panels = panels(&trial)?;
    let frame = TrialFrame::new(&panels, CLASS_SIZES, 2);
    let mut svg = frame.open(&format!("{} ({})", result.trial, trial.dir.display()));
    let left = CLASS_SIZES.left;
    for (k, panel) in panels.iter().enumerate() {
        frame.draw_panel(&mut svg, k, panel);
        let _ = write!(
            svg,
            "<text x=\"{left}\" y=\"{:.1}\" text-anchor=\"end\" dx=\"-4\" font-weight=\"bold\">{}</text>",
            (frame.panel_top(k) + frame.panel_bottom(k)) / 2.0,
            escape(&panel.name)
        );
    }
    let classes: Vec<Span> = result
        .segments
        .iter()
        .map(|s| Span {
            start: s.start,
            end: s.end,
            colour: cluster_colour(s.cluster),
            opacity: CLASS_OPACITY,
            label: s.cluster.to_string(),
        })
        .collect();
    frame.draw_band(&mut svg, 0, "classes", &classes);
    frame.draw_band(&mut svg, 1, "labelled phases", &phase_spans(&trial));
    Ok(frame.close(svg))
}

/// The labelled phases, a colour per phase name.
fn phase_spans(trial: &Trial) -> Vec<Span> {
    let mut names: Vec<&str> = Vec::new();
    trial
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
            Span {
                start: p.start,
                end: p.end,
                colour,
                opacity: CLASS_OPACITY,
                label: p.name.clone(),
            }
        })
        .collect()
}
