//! `--report out.html`: one self-contained page (inline SVG and CSS, nothing fetched) with the
//! figures the papers show: each trial's signals with the change points dashed and the label
//! windows shaded (paper 000 Figs. 6, 7, 9; paper 001 Fig. 2 with both stages), the
//! detection-rate table and the FP and F-score bars per method (Figs. 10, 11), the timing
//! error, borders and undetected cues per cue (paper 001 Figs. 4, 5), and for `tune` the
//! sweep of the metric over the grid (paper 000 Fig. 12).

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Context;

use crate::eval::{Report, StageOutput, StageSegment, TrialResult};
use segflow_nodes::dataset::Trial;

mod structure;

/// Colours of the methods, in order (colour-blind safe, Okabe-Ito).
const COLOURS: [&str; 8] = [
    "#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000", "#F0E442",
];

/// Width of every chart, px.
const WIDTH: f64 = 900.0;

/// A report page being built.
#[derive(Debug, Default)]
pub struct Page {
    title: String,
    body: String,
}

impl Page {
    /// An empty page.
    pub fn new(title: &str) -> Self {
        Page {
            title: title.to_owned(),
            body: String::new(),
        }
    }

    /// A heading and a paragraph.
    pub fn section(&mut self, heading: &str, text: &str) {
        let _ = write!(
            self.body,
            "<h2>{}</h2>\n<p>{}</p>\n",
            escape(heading),
            escape(text)
        );
    }

    /// Raw HTML made by this module.
    fn push(&mut self, html: String) {
        self.body.push_str(&html);
        self.body.push('\n');
    }

    /// The page for `segflow eval`: the comparison, the per-cue charts, every trial.
    pub fn evaluation(reports: &[Report]) -> Page {
        let dataset = reports.first().map_or("", |r| r.dataset.as_str());
        let mut page = Page::new(&format!("segflow eval: {dataset}"));
        page.add_evaluation(reports);
        page
    }

    /// The tables, charts and trial figures of an evaluation.
    pub fn add_evaluation(&mut self, reports: &[Report]) {
        let names: Vec<String> = reports.iter().map(|r| r.method.clone()).collect();
        let mut methods = String::from("<ul>");
        for r in reports {
            let settings = if r.settings.is_empty() {
                String::new()
            } else {
                format!(", settings from {}", r.settings.join(", "))
            };
            let _ = write!(
                methods,
                "<li><b>{}</b>: {}{}</li>",
                escape(&r.method),
                escape(&r.graph),
                escape(&settings)
            );
        }
        methods.push_str("</ul>");
        self.push(methods);
        let point_reports: Vec<&Report> = reports.iter().filter(|r| r.points.is_some()).collect();
        if !point_reports.is_empty() {
            self.section(
                "Detection rates",
                "Paper 000's protocol (Fig. 9): a labelled point is detected when a change \
                 point falls in its window; further change points in the window and change \
                 points outside every window are false positives.",
            );
            self.push(detection_table(&point_reports));
            let fp: Vec<f64> = point_reports
                .iter()
                .filter_map(|r| r.points.as_ref().map(|p| p.false_positives_per_point))
                .collect();
            let f: Vec<f64> = point_reports
                .iter()
                .filter_map(|r| r.points.as_ref().map(|p| p.f_score))
                .collect();
            let labels: Vec<String> = point_reports.iter().map(|r| r.method.clone()).collect();
            self.push(bar_chart(
                "False positives per labelled point",
                &labels,
                &fp,
            ));
            self.push(bar_chart("F-score", &labels, &f));
        }
        for r in reports.iter().filter(|r| !r.cues.is_empty()) {
            self.section(
                &format!("Cues: {}", r.method),
                "Paper 001's protocol (Fig. 3): the change point nearest the main beep within \
                 [c3, (c4 + next c1)/2] gives the timing error; the borders within \
                 [c3, (c4 + next c3)/2] are counted; no change point there: undetected.",
            );
            let cues: Vec<String> = r.cues.iter().map(|c| c.name.clone()).collect();
            let timing: Vec<f64> = r
                .cues
                .iter()
                .map(|c| c.mean_timing_error.unwrap_or(f64::NAN))
                .collect();
            let borders: Vec<f64> = r.cues.iter().map(|c| c.mean_borders).collect();
            let undetected: Vec<f64> = r.cues.iter().map(|c| c.undetected).collect();
            self.push(bar_chart("Mean timing error [s]", &cues, &timing));
            self.push(bar_chart("Borders per cue window", &cues, &borders));
            self.push(bar_chart(
                "Fraction of trials undetected",
                &cues,
                &undetected,
            ));
        }
        if let Some(first) = reports.first() {
            self.section(
                "Trials",
                "Each trial's streams; change points dashed, one colour per method; labelled \
                 windows shaded grey; the graphs' other sinks (such as a first stage's contact \
                 segments) as bands under the signals.",
            );
            self.push(legend(&names));
            for (k, trial) in first.trials.iter().enumerate() {
                let all: Vec<(&str, &TrialResult)> = reports
                    .iter()
                    .filter_map(|r| r.trials.get(k).map(|t| (r.method.as_str(), t)))
                    .collect();
                match trial_figure(&all) {
                    Ok(svg) => self.push(svg),
                    Err(e) => self.push(format!(
                        "<p class=\"error\">{}: {}</p>",
                        escape(&trial.trial),
                        escape(&format!("{e:#}"))
                    )),
                }
            }
        }
    }

    /// A line chart of several series over a shared x axis (log-scaled when asked).
    pub fn add_sweep(&mut self, title: &str, x_label: &str, log_x: bool, series: &[Series]) {
        self.push(line_chart(title, x_label, log_x, series));
    }

    /// A table of rows of cells, the first row the header.
    pub fn add_table(&mut self, rows: &[Vec<String>]) {
        let mut html = String::from("<table>\n");
        for (i, row) in rows.iter().enumerate() {
            let cell = if i == 0 { "th" } else { "td" };
            html.push_str("<tr>");
            for c in row {
                let _ = write!(html, "<{cell}>{}</{cell}>", escape(c));
            }
            html.push_str("</tr>\n");
        }
        html.push_str("</table>");
        self.push(html);
    }

    /// The whole HTML document.
    pub fn html(&self) -> String {
        format!(
            "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
             <title>{title}</title>\n<style>\n{STYLE}</style>\n</head>\n<body>\n<h1>{title}</h1>\n\
             {body}</body>\n</html>\n",
            title = escape(&self.title),
            body = self.body
        )
    }
}

/// One named line in a sweep.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend text.
    pub name: String,
    /// (x, y) points; NaN y values leave a hole.
    pub points: Vec<(f64, f64)>,
}

const STYLE: &str = "body { font-family: sans-serif; margin: 2em; color: #222; }
table { border-collapse: collapse; margin: 1em 0; }
th, td { border: 1px solid #bbb; padding: 0.2em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
svg { display: block; margin: 1em 0; background: #fff; }
svg text { font-size: 12px; }
.error { color: #b00; }
";

/// Writes the page whole, or not at all.
pub fn write(path: &Path, page: &Page) -> anyhow::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let partial = path.with_extension("html.partial");
    std::fs::write(&partial, page.html())
        .and_then(|()| std::fs::rename(&partial, path))
        .with_context(|| format!("cannot write the report {}", path.display()))
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Linear map from a data range onto a pixel range.
#[derive(Debug, Clone, Copy)]
struct Axis {
    from: (f64, f64),
    to: (f64, f64),
    log: bool,
}

impl Axis {
    fn new(min: f64, max: f64, to: (f64, f64), log: bool) -> Self {
        let (min, max) = if log {
            (min.log10(), max.log10())
        } else {
            (min, max)
        };
        let (min, max) = if max > min {
            (min, max)
        } else {
            (min - 0.5, max + 0.5)
        };
        Axis {
            from: (min, max),
            to,
            log,
        }
    }

    fn px(&self, v: f64) -> f64 {
        let v = if self.log { v.log10() } else { v };
        self.to.0 + (v - self.from.0) / (self.from.1 - self.from.0) * (self.to.1 - self.to.0)
    }
}

/// The finite range of some values, or (0, 1).
fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo <= hi { (lo, hi) } else { (0.0, 1.0) }
}

fn number(v: f64) -> String {
    if v == 0.0 || (1e-2..1e4).contains(&v.abs()) {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        format!("{v:.0e}")
    }
}

fn bar_chart(title: &str, labels: &[String], values: &[f64]) -> String {
    let height = 260.0;
    let (left, bottom, top) = (60.0, 90.0, 30.0);
    let max = range(values.iter().copied()).1.max(1e-9);
    let y = Axis::new(0.0, max * 1.1, (height - bottom, top), false);
    let slot = (WIDTH - left - 10.0) / labels.len().max(1) as f64;
    let mut svg = svg_open(WIDTH, height, title);
    axis_line(&mut svg, left, height - bottom, top);
    let _ = write!(
        svg,
        "<text x=\"{left}\" y=\"{top}\" text-anchor=\"end\" dx=\"-4\">{}</text>",
        number(max * 1.1)
    );
    for (i, (label, v)) in labels.iter().zip(values).enumerate() {
        let x = left + slot * i as f64 + slot * 0.15;
        let colour = COLOURS[i % COLOURS.len()];
        if v.is_finite() {
            let _ = write!(
                svg,
                "<rect x=\"{x:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"{colour}\"/>\
                 <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
                y.px(*v),
                slot * 0.7,
                (height - bottom) - y.px(*v),
                x + slot * 0.35,
                y.px(*v) - 4.0,
                number(*v)
            );
        } else {
            let _ = write!(
                svg,
                "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">none</text>",
                x + slot * 0.35,
                height - bottom - 4.0
            );
        }
        let _ = write!(
            svg,
            "<text transform=\"translate({:.1},{:.1}) rotate(30)\">{}</text>",
            x + slot * 0.2,
            height - bottom + 14.0,
            escape(label)
        );
    }
    svg.push_str("</svg>");
    svg
}

fn line_chart(title: &str, x_label: &str, log_x: bool, series: &[Series]) -> String {
    let height = 300.0;
    let (left, bottom, top, right) = (60.0, 50.0, 30.0, 40.0);
    let (x0, x1) = range(series.iter().flat_map(|s| s.points.iter().map(|p| p.0)));
    let (y0, y1) = range(series.iter().flat_map(|s| s.points.iter().map(|p| p.1)));
    let log_x = log_x && x0 > 0.0;
    let x = Axis::new(x0, x1, (left, WIDTH - right), log_x);
    let y = Axis::new(y0.min(0.0), y1, (height - bottom, top), false);
    let mut svg = svg_open(WIDTH, height, title);
    axis_line(&mut svg, left, height - bottom, top);
    let _ = write!(
        svg,
        "<line x1=\"{left}\" y1=\"{b}\" x2=\"{r}\" y2=\"{b}\" stroke=\"#444\"/>\
         <text x=\"{left}\" y=\"{}\">{}</text><text x=\"{}\" y=\"{}\" text-anchor=\"end\">{}</text>\
         <text x=\"{:.1}\" y=\"{}\" text-anchor=\"middle\">{}</text>\
         <text x=\"{left}\" y=\"{top}\" text-anchor=\"end\" dx=\"-4\">{}</text>\
         <text x=\"{left}\" y=\"{b}\" text-anchor=\"end\" dx=\"-4\">{}</text>",
        height - bottom + 16.0,
        number(x0),
        WIDTH - right,
        height - bottom + 16.0,
        number(x1),
        (left + WIDTH - right) / 2.0,
        height - 10.0,
        escape(x_label),
        number(y1),
        number(y0.min(0.0)),
        b = height - bottom,
        r = WIDTH - right,
    );
    for (i, s) in series.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let d = path_data(&s.points, &x, &y);
        for &(px, py) in s.points.iter().filter(|p| p.1.is_finite()) {
            let _ = write!(
                svg,
                "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"2.5\" fill=\"{colour}\"/>",
                x.px(px),
                y.px(py)
            );
        }
        let _ = write!(
            svg,
            "<path d=\"{d}\" fill=\"none\" stroke=\"{colour}\" stroke-width=\"1.5\"/>"
        );
        if series.len() > 1 {
            let _ = write!(
                svg,
                "<text x=\"{:.1}\" y=\"{:.1}\" fill=\"{colour}\">{}</text>",
                left + 10.0,
                top + 16.0 * (i as f64 + 1.0),
                escape(&s.name)
            );
        }
    }
    svg.push_str("</svg>");
    svg
}

/// An SVG path through the points, lifting the pen over NaN values.
fn path_data(points: &[(f64, f64)], x: &Axis, y: &Axis) -> String {
    let mut d = String::new();
    let mut pen_down = false;
    for &(px, py) in points {
        if !py.is_finite() {
            pen_down = false;
            continue;
        }
        let pen = if pen_down { 'L' } else { 'M' };
        let _ = write!(d, "{pen}{:.1},{:.1}", x.px(px), y.px(py));
        pen_down = true;
    }
    d
}

fn svg_open(width: f64, height: f64, title: &str) -> String {
    format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{height}\" \
         viewBox=\"0 0 {width} {height}\"><text x=\"{}\" y=\"16\" text-anchor=\"middle\" \
         font-weight=\"bold\">{}</text>",
        width / 2.0,
        escape(title)
    )
}

fn axis_line(svg: &mut String, x: f64, y_bottom: f64, y_top: f64) {
    let _ = write!(
        svg,
        "<line x1=\"{x}\" y1=\"{y_bottom}\" x2=\"{x}\" y2=\"{y_top}\" stroke=\"#444\"/>"
    );
}

fn legend(names: &[String]) -> String {
    let mut html = String::from("<p>");
    for (i, n) in names.iter().enumerate() {
        let _ = write!(
            html,
            "<span style=\"color:{}\">&#9472;&#9472; {}</span>&nbsp;&nbsp; ",
            COLOURS[i % COLOURS.len()],
            escape(n)
        );
    }
    html.push_str("</p>");
    html
}

fn detection_table(reports: &[&Report]) -> String {
    let points = reports
        .iter()
        .filter_map(|r| r.points.as_ref().map(|p| p.detection_rate.len()))
        .max()
        .unwrap_or(0);
    let mut html = String::from("<table>\n<tr><th>method</th>");
    for k in 1..=points {
        let _ = write!(html, "<th>point {k} [%]</th>");
    }
    html.push_str("<th>FP per point</th><th>precision</th><th>recall</th><th>F-score</th></tr>\n");
    for r in reports {
        let Some(p) = &r.points else { continue };
        let _ = write!(html, "<tr><td>{}</td>", escape(&r.method));
        for d in &p.detection_rate {
            let _ = write!(html, "<td>{:.0}</td>", d * 100.0);
        }
        let _ = writeln!(
            html,
            "<td>{:.2}</td><td>{:.2}</td><td>{:.2}</td><td>{:.2}</td></tr>",
            p.false_positives_per_point, p.precision, p.recall, p.f_score
        );
    }
    html.push_str("</table>");
    html
}

/// One stream of a trial, decimated for drawing.
struct Panel {
    name: String,
    /// Per channel: its name and the (t, value) points to draw.
    channels: Vec<(String, Vec<(f64, f64)>)>,
}

/// At most this many points per channel: the min and max of each of `WIDTH / 2` columns.
fn decimate(t: &[f64], v: &[f64], t0: f64, t1: f64) -> Vec<(f64, f64)> {
    let columns = (WIDTH / 2.0) as usize;
    if t.len() <= 2 * columns {
        return t.iter().copied().zip(v.iter().copied()).collect();
    }
    let mut out = Vec::with_capacity(2 * columns);
    let mut bucket: Option<(usize, f64, f64, f64, f64)> = None;
    let column = |ti: f64| (((ti - t0) / (t1 - t0).max(1e-9)) * columns as f64) as usize;
    for (&ti, &vi) in t.iter().zip(v) {
        let c = column(ti);
        match &mut bucket {
            Some((bc, lo_t, lo, hi_t, hi)) if *bc == c => {
                if vi < *lo {
                    (*lo_t, *lo) = (ti, vi);
                }
                if vi > *hi {
                    (*hi_t, *hi) = (ti, vi);
                }
            }
            _ => {
                flush(&mut out, bucket);
                bucket = Some((c, ti, vi, ti, vi));
            }
        }
    }
    flush(&mut out, bucket);
    out
}

/// A column's minimum and maximum, in time order.
fn flush(out: &mut Vec<(f64, f64)>, bucket: Option<(usize, f64, f64, f64, f64)>) {
    if let Some((_, lo_t, lo, hi_t, hi)) = bucket {
        out.extend(if lo_t <= hi_t {
            [(lo_t, lo), (hi_t, hi)]
        } else {
            [(hi_t, hi), (lo_t, lo)]
        });
    }
}

/// The trial's CSV streams and its WAV streams (mono or the first channel).
fn panels(trial: &Trial) -> anyhow::Result<Vec<Panel>> {
    let mut panels = Vec::new();
    for name in &trial.csv_streams {
        let path = trial.dir.join(format!("{name}.csv"));
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
        let mut columns: Vec<Vec<f64>> = vec![Vec::new(); header.len()];
        for line in lines.filter(|l| !l.trim().is_empty()) {
            for (c, field) in columns.iter_mut().zip(line.split(',')) {
                c.push(field.trim().parse().unwrap_or(f64::NAN));
            }
        }
        let t = columns.first().cloned().unwrap_or_default();
        let (t0, t1) = range(t.iter().copied());
        panels.push(Panel {
            name: name.clone(),
            channels: header
                .iter()
                .zip(&columns)
                .skip(1)
                .map(|(h, v)| (h.to_string(), decimate(&t, v, t0, t1)))
                .collect(),
        });
    }
    for name in &trial.wav_streams {
        let path = trial.dir.join(format!("{name}.wav"));
        let mut reader = hound::WavReader::open(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let spec = reader.spec();
        let scale = match spec.sample_format {
            hound::SampleFormat::Float => 1.0,
            hound::SampleFormat::Int => 2f64.powi(spec.bits_per_sample as i32 - 1),
        };
        let values: Vec<f64> = match spec.sample_format {
            hound::SampleFormat::Float => reader
                .samples::<f32>()
                .step_by(spec.channels as usize)
                .map(|s| s.map(f64::from))
                .collect::<Result<_, _>>()?,
            hound::SampleFormat::Int => reader
                .samples::<i32>()
                .step_by(spec.channels as usize)
                .map(|s| s.map(|v| v as f64 / scale))
                .collect::<Result<_, _>>()?,
        };
        let start = trial.info.streams.get(name).map_or(0.0, |s| s.start);
        let t: Vec<f64> = (0..values.len())
            .map(|i| start + i as f64 / spec.sample_rate as f64)
            .collect();
        let (t0, t1) = range(t.iter().copied());
        panels.push(Panel {
            name: name.clone(),
            channels: vec![(name.clone(), decimate(&t, &values, t0, t1))],
        });
    }
    Ok(panels)
}

/// One trial: a panel per stream, shared time axis, every method's change points and stages.
fn trial_figure(results: &[(&str, &TrialResult)]) -> anyhow::Result<String> {
    let first = results.first().context("no result")?.1;
    let trial = Trial::load(&first.dir)?;
    let panels = panels(&trial)?;
    let (t0, t1) = range(
        panels
            .iter()
            .flat_map(|p| p.channels.iter().flat_map(|c| c.1.iter().map(|q| q.0))),
    );
    let (left, right, panel_h, band_h) = (60.0, 20.0, 110.0, 16.0);
    let bands: Vec<(usize, &String, &Vec<StageSegment>)> = results
        .iter()
        .enumerate()
        .flat_map(|(m, r)| {
            r.1.stages.iter().filter_map(move |(node, s)| match s {
                StageOutput::Segments(segs) => Some((m, node, segs)),
                _ => None,
            })
        })
        .collect();
    // One method: its change points dashed across the signals. Several: a row of dashes each.
    let rows = if results.len() > 1 { results.len() } else { 0 };
    let height = 24.0 + panel_h * panels.len() as f64 + band_h * (bands.len() + rows) as f64 + 24.0;
    let x = Axis::new(t0, t1, (left, WIDTH - right), false);
    let mut svg = svg_open(
        WIDTH,
        height,
        &format!("{} ({})", first.trial, trial.dir.display()),
    );
    let (top, bottom) = (24.0, 24.0 + panel_h * panels.len() as f64);
    // Label windows first, under everything.
    let mut windows: Vec<(f64, f64)> = trial
        .labels
        .point
        .iter()
        .map(|p| (p.t - p.before, p.t + p.after))
        .collect();
    for (i, c) in trial.labels.cue.iter().enumerate() {
        let next = trial.labels.cue.get(i + 1).map_or(t1, |n| n.beeps[0]);
        windows.push((c.beeps[2], (c.beeps[3] + next) / 2.0));
    }
    for (a, b) in windows {
        let _ = write!(
            svg,
            "<rect x=\"{:.1}\" y=\"{top}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"#000\" \
             fill-opacity=\"0.12\"/>",
            x.px(a),
            (x.px(b) - x.px(a)).max(1.0),
            bottom - top
        );
    }
    for (k, panel) in panels.iter().enumerate() {
        let y_top = top + panel_h * k as f64 + 6.0;
        let y_bottom = top + panel_h * (k + 1) as f64 - 6.0;
        let (v0, v1) = panel_lines(&mut svg, panel, &x, left, y_top, y_bottom);
        let _ = write!(
            svg,
            "<text x=\"{left}\" y=\"{:.1}\" dx=\"4\" font-weight=\"bold\">{}</text>\
             <text x=\"{left}\" y=\"{y_top:.1}\" text-anchor=\"end\" dx=\"-4\" dy=\"10\">{}</text>\
             <text x=\"{left}\" y=\"{y_bottom:.1}\" text-anchor=\"end\" dx=\"-4\">{}</text>",
            y_top + 10.0,
            escape(&panel.name),
            number(v1),
            number(v0)
        );
    }
    for (m, (method, r)) in results.iter().enumerate() {
        let colour = COLOURS[m % COLOURS.len()];
        let (y0, y1) = if rows == 0 {
            (top, bottom)
        } else {
            let y = bottom + band_h * m as f64;
            let _ = write!(
                svg,
                "<text x=\"{left}\" y=\"{:.1}\" text-anchor=\"end\" dx=\"-4\" fill=\"{colour}\" \
                 font-size=\"10\">{}</text>",
                y + band_h - 4.0,
                escape(method)
            );
            (y + 2.0, y + band_h - 2.0)
        };
        for &t in &r.change_points {
            let _ = write!(
                svg,
                "<line x1=\"{px:.1}\" y1=\"{y0:.1}\" x2=\"{px:.1}\" y2=\"{y1:.1}\" stroke=\"{colour}\" \
                 stroke-dasharray=\"4 3\" stroke-width=\"1\"/>",
                px = x.px(t)
            );
        }
    }
    for (b, (m, node, segments)) in bands.iter().enumerate() {
        let y = bottom + band_h * (rows + b) as f64 + 2.0;
        let _ = write!(
            svg,
            "<text x=\"{left}\" y=\"{:.1}\" text-anchor=\"end\" dx=\"-4\">{}</text>",
            y + band_h - 5.0,
            escape(node)
        );
        for (
            i,
            StageSegment {
                start: a,
                end: e,
                label,
            },
        ) in segments.iter().enumerate()
        {
            let _ = write!(
                svg,
                "<rect x=\"{:.1}\" y=\"{y:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"{}\" \
                 fill-opacity=\"{}\"><title>{}</title></rect>",
                x.px(*a),
                (x.px(*e) - x.px(*a)).max(1.0),
                band_h - 3.0,
                COLOURS[*m % COLOURS.len()],
                if i % 2 == 0 { 0.55 } else { 0.3 },
                escape(label)
            );
            if x.px(*e) - x.px(*a) > 8.0 * label.len() as f64 {
                let _ = write!(
                    svg,
                    "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\">{}</text>",
                    x.px(*a) + 2.0,
                    y + band_h - 6.0,
                    escape(label)
                );
            }
        }
    }
    time_labels(&mut svg, (left, WIDTH - right), height - 6.0, (t0, t1));
    svg.push_str("</svg>");
    Ok(svg)
}

/// The first and last time under a time axis from `x.0` to `x.1`.
fn time_labels(svg: &mut String, x: (f64, f64), y: f64, (t0, t1): (f64, f64)) {
    let _ = write!(
        svg,
        "<text x=\"{:.1}\" y=\"{y:.1}\">{} s</text><text x=\"{:.1}\" y=\"{y:.1}\" \
         text-anchor=\"end\">{} s</text>",
        x.0,
        number(t0),
        x.1,
        number(t1)
    );
}

/// One panel's channels between `y_top` and `y_bottom`, each its own hue, with its axis line.
fn panel_lines(
    svg: &mut String,
    panel: &Panel,
    x: &Axis,
    left: f64,
    y_top: f64,
    y_bottom: f64,
) -> (f64, f64) {
    let (v0, v1) = range(panel.channels.iter().flat_map(|c| c.1.iter().map(|q| q.1)));
    let y = Axis::new(v0, v1, (y_bottom, y_top), false);
    axis_line(svg, left, y_bottom, y_top);
    for (c, (_, points)) in panel.channels.iter().enumerate() {
        let _ = write!(
            svg,
            "<path d=\"{}\" fill=\"none\" stroke=\"hsl({}, 45%, 45%)\" stroke-width=\"0.8\"/>",
            path_data(points, x, &y),
            (c * 47) % 360
        );
    }
    (v0, v1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimation_keeps_each_columns_extremes() {
        let t: Vec<f64> = (0..100_000).map(|i| i as f64 * 1e-4).collect();
        let v: Vec<f64> = t.iter().map(|t| (t * 50.0).sin()).collect();
        let d = decimate(&t, &v, 0.0, 10.0);
        assert!(d.len() <= WIDTH as usize + 2, "{}", d.len());
        let (lo, hi) = range(d.iter().map(|p| p.1));
        assert!(lo < -0.999 && hi > 0.999, "{lo} {hi}");
        assert!(d.windows(2).all(|w| w[0].0 <= w[1].0), "time order kept");
    }

    #[test]
    fn text_is_escaped_and_the_page_is_whole() {
        let mut page = Page::new("a <b> & \"c\"");
        page.add_table(&[vec!["x".into()], vec!["<script>".into()]]);
        let html = page.html();
        assert!(html.contains("a &lt;b&gt; &amp; &quot;c&quot;"));
        assert!(html.contains("<td>&lt;script&gt;</td>"));
        assert!(html.starts_with("<!DOCTYPE html>") && html.ends_with("</html>\n"));
        assert!(
            !html.contains("src=") && !html.contains("href="),
            "nothing to fetch"
        );
    }
}
