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
use segflow_nodes::dataset::{StreamCsv, Trial};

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
        self.push(method_list(reports));
        let point_reports: Vec<&Report> = reports.iter().filter(|r| r.points.is_some()).collect();
        if !point_reports.is_empty() {
            self.add_detection_rates(&point_reports);
        }
        for r in reports.iter().filter(|r| !r.cues.is_empty()) {
            self.add_cue_charts(r);
        }
        self.add_trials(reports);
    }

    /// Paper 000's table and bars, for the methods scored on labelled points.
    fn add_detection_rates(&mut self, point_reports: &[&Report]) {
        self.section(
            "Detection rates",
            "Paper 000's protocol (Fig. 9): a labelled point is detected when a change \
             point falls in its window; further change points in the window and change \
             points outside every window are false positives.",
        );
        self.push(detection_table(point_reports));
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

    /// Paper 001's bars per cue, for one method scored on cues.
    fn add_cue_charts(&mut self, report: &Report) {
        self.section(
            &format!("Cues: {}", report.method),
            "Paper 001's protocol (Fig. 3): the change point nearest the main beep within \
             [c3, (c4 + next c1)/2] gives the timing error; the borders within \
             [c3, (c4 + next c3)/2] are counted; no change point there: undetected.",
        );
        let cues: Vec<String> = report.cues.iter().map(|c| c.name.clone()).collect();
        let timing: Vec<f64> = report
            .cues
            .iter()
            .map(|c| c.mean_timing_error.unwrap_or(f64::NAN))
            .collect();
        let borders: Vec<f64> = report.cues.iter().map(|c| c.mean_borders).collect();
        let undetected: Vec<f64> = report.cues.iter().map(|c| c.undetected).collect();
        self.push(bar_chart("Mean timing error [s]", &cues, &timing));
        self.push(bar_chart("Borders per cue window", &cues, &borders));
        self.push(bar_chart(
            "Fraction of trials undetected",
            &cues,
            &undetected,
        ));
    }

    /// One figure per trial of the first method, every method drawn in it.
    fn add_trials(&mut self, reports: &[Report]) {
        let Some(first) = reports.first() else {
            return;
        };
        self.section(
            "Trials",
            "Each trial's streams; change points dashed, one colour per method; labelled \
             windows shaded grey; the graphs' other sinks (such as a first stage's contact \
             segments) as bands under the signals.",
        );
        let names: Vec<String> = reports.iter().map(|r| r.method.clone()).collect();
        self.push(legend(&names));
        for (k, trial) in first.trials.iter().enumerate() {
            let results: Vec<MethodTrial> = reports
                .iter()
                .filter_map(|r| {
                    r.trials.get(k).map(|result| MethodTrial {
                        method: &r.method,
                        result,
                    })
                })
                .collect();
            self.push_figure(trial_figure(&results).with_context(|| trial.trial.clone()));
        }
    }

    /// A figure, or in its place why it could not be drawn (the rest of the page still is).
    fn push_figure(&mut self, figure: anyhow::Result<String>) {
        match figure {
            Ok(svg) => self.push(svg),
            Err(e) => self.push(format!(
                "<p class=\"error\">{}</p>",
                escape(&format!("{e:#}"))
            )),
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

/// The lowest and highest of some values.
#[derive(Debug, Clone, Copy)]
struct Extent {
    min: f64,
    max: f64,
}

/// The finite extent of some values, or 0 to 1 when none is finite.
fn extent(values: impl Iterator<Item = f64>) -> Extent {
    let (min, max) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if min <= max {
        Extent { min, max }
    } else {
        Extent { min: 0.0, max: 1.0 }
    }
}

/// A chart's axis: maps data values (their log10 for a log axis) linearly onto pixels from
/// `from_px` to `to_px` (the other way round for y, whose pixels grow downwards).
#[derive(Debug, Clone, Copy)]
struct PlotAxis {
    data: Extent,
    from_px: f64,
    to_px: f64,
    log: bool,
}

impl PlotAxis {
    /// An empty data extent is widened by half a unit each way, so a constant draws mid-axis.
    fn new(min: f64, max: f64, from_px: f64, to_px: f64, log: bool) -> Self {
        let (min, max) = if log {
            (min.log10(), max.log10())
        } else {
            (min, max)
        };
        let data = if max > min {
            Extent { min, max }
        } else {
            Extent {
                min: min - 0.5,
                max: max + 0.5,
            }
        };
        PlotAxis {
            data,
            from_px,
            to_px,
            log,
        }
    }

    fn px(&self, v: f64) -> f64 {
        let v = if self.log { v.log10() } else { v };
        self.from_px
            + (v - self.data.min) / (self.data.max - self.data.min) * (self.to_px - self.from_px)
    }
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
    let max = extent(values.iter().copied()).max.max(1e-9);
    let y = PlotAxis::new(0.0, max * 1.1, height - bottom, top, false);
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
    let xs = extent(series.iter().flat_map(|s| s.points.iter().map(|p| p.0)));
    let ys = extent(series.iter().flat_map(|s| s.points.iter().map(|p| p.1)));
    let log_x = log_x && xs.min > 0.0;
    let x = PlotAxis::new(xs.min, xs.max, left, WIDTH - right, log_x);
    let y = PlotAxis::new(ys.min.min(0.0), ys.max, height - bottom, top, false);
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
        number(xs.min),
        WIDTH - right,
        height - bottom + 16.0,
        number(xs.max),
        (left + WIDTH - right) / 2.0,
        height - 10.0,
        escape(x_label),
        number(ys.max),
        number(ys.min.min(0.0)),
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
fn path_data(points: &[(f64, f64)], x: &PlotAxis, y: &PlotAxis) -> String {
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

/// The methods compared, each with its graph and the settings files it ran with.
fn method_list(reports: &[Report]) -> String {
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
    methods
}

/// One stream of a trial, thinned for drawing.
struct Panel {
    name: String,
    /// Per channel, the (t, value) points to draw.
    channels: Vec<Vec<(f64, f64)>>,
}

/// The points to draw of a channel sampled at times `t` from `t0` to `t1`: all of them when
/// there are few, else the lowest and the highest of each of `WIDTH / 2` columns, so that
/// thinning keeps every spike.
fn column_extremes(t: &[f64], v: &[f64], t0: f64, t1: f64) -> Vec<(f64, f64)> {
    let columns = (WIDTH / 2.0) as usize;
    if t.len() <= 2 * columns {
        return t.iter().copied().zip(v.iter().copied()).collect();
    }
    let mut out = Vec::with_capacity(2 * columns);
    let mut current: Option<ColumnExtremes> = None;
    let column = |ti: f64| (((ti - t0) / (t1 - t0).max(1e-9)) * columns as f64) as usize;
    for (&ti, &vi) in t.iter().zip(v) {
        let c = column(ti);
        match &mut current {
            Some(extremes) if extremes.column == c => extremes.add(ti, vi),
            _ => {
                let next = ColumnExtremes {
                    column: c,
                    low: (ti, vi),
                    high: (ti, vi),
                };
                if let Some(done) = current.replace(next) {
                    done.push_to(&mut out);
                }
            }
        }
    }
    if let Some(done) = current {
        done.push_to(&mut out);
    }
    out
}

/// The lowest and the highest (t, value) point of one column.
struct ColumnExtremes {
    column: usize,
    low: (f64, f64),
    high: (f64, f64),
}

impl ColumnExtremes {
    fn add(&mut self, t: f64, v: f64) {
        if v < self.low.1 {
            self.low = (t, v);
        }
        if v > self.high.1 {
            self.high = (t, v);
        }
    }

    /// Both points, in time order.
    fn push_to(self, out: &mut Vec<(f64, f64)>) {
        out.extend(if self.low.0 <= self.high.0 {
            [self.low, self.high]
        } else {
            [self.high, self.low]
        });
    }
}

/// The trial's CSV streams and its WAV streams (mono or the first channel).
fn panels(trial: &Trial) -> anyhow::Result<Vec<Panel>> {
    let csv = trial.csv_streams.iter().map(|name| csv_panel(trial, name));
    let wav = trial.wav_streams.iter().map(|name| wav_panel(trial, name));
    csv.chain(wav).collect()
}

/// A CSV stream: time in the first column, a channel in each of the others.
fn csv_panel(trial: &Trial, name: &str) -> anyhow::Result<Panel> {
    let (channels, t, values) = StreamCsv::read_all(&trial.dir.join(format!("{name}.csv")))?;
    let times = extent(t.iter().copied());
    let width = channels.len();
    Ok(Panel {
        name: name.to_owned(),
        channels: (0..width)
            .map(|c| {
                let column: Vec<f64> = values.iter().skip(c).step_by(width).copied().collect();
                column_extremes(&t, &column, times.min, times.max)
            })
            .collect(),
    })
}

/// A WAV stream's first channel, scaled to ±1, on the trial clock from the stream's start.
fn wav_panel(trial: &Trial, name: &str) -> anyhow::Result<Panel> {
    let path = trial.dir.join(format!("{name}.wav"));
    let file = segflow::files::open_regular(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let mut reader = hound::WavReader::new(std::io::BufReader::new(file))
        .with_context(|| format!("cannot read {} as WAV", path.display()))?;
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
    let times = extent(t.iter().copied());
    Ok(Panel {
        name: name.to_owned(),
        channels: vec![column_extremes(&t, &values, times.min, times.max)],
    })
}

/// Where a trial figure's stream panels start, px.
const FRAME_TOP: f64 = 24.0;

/// Right of a trial figure's time axis, px.
const FRAME_RIGHT: f64 = 20.0;

/// The sizes of one kind of trial figure, px.
#[derive(Debug, Clone, Copy)]
struct FrameSizes {
    /// Left of the time axis, where the panels' and bands' names go.
    left: f64,
    panel: f64,
    band: f64,
    /// A band's name sits this far above the band's bottom.
    name_inset: f64,
    /// And its spans' labels this far.
    label_inset: f64,
    /// A span is labelled when it is wider than this per byte of its label.
    label_width: f64,
    /// Under the bands: the time labels.
    foot: f64,
}

/// A labelled stretch of time in a band.
struct Span {
    start: f64,
    end: f64,
    colour: &'static str,
    opacity: f64,
    label: String,
}

/// What the trial figures share: a panel per stream from the top, bands of spans under the
/// panels, and one time axis across both.
struct TrialFrame {
    time: PlotAxis,
    times: Extent,
    sizes: FrameSizes,
    /// The panels' bottom, the first band's top.
    bottom: f64,
    height: f64,
}

impl TrialFrame {
    fn new(panels: &[Panel], sizes: FrameSizes, bands: usize) -> Self {
        let times = extent(
            panels
                .iter()
                .flat_map(|p| p.channels.iter().flatten().map(|q| q.0)),
        );
        let bottom = FRAME_TOP + sizes.panel * panels.len() as f64;
        TrialFrame {
            time: PlotAxis::new(times.min, times.max, sizes.left, WIDTH - FRAME_RIGHT, false),
            times,
            sizes,
            bottom,
            height: bottom + sizes.band * bands as f64 + sizes.foot,
        }
    }

    fn open(&self, title: &str) -> String {
        svg_open(WIDTH, self.height, title)
    }

    fn panel_top(&self, k: usize) -> f64 {
        FRAME_TOP + self.sizes.panel * k as f64 + 6.0
    }

    fn panel_bottom(&self, k: usize) -> f64 {
        FRAME_TOP + self.sizes.panel * (k + 1) as f64 - 6.0
    }

    fn band_top(&self, row: usize) -> f64 {
        self.bottom + self.sizes.band * row as f64
    }

    /// Panel `k`'s channels, each its own hue, with its axis line; the extent of its values.
    fn draw_panel(&self, svg: &mut String, k: usize, panel: &Panel) -> Extent {
        let (y_top, y_bottom) = (self.panel_top(k), self.panel_bottom(k));
        let values = extent(panel.channels.iter().flatten().map(|q| q.1));
        let y = PlotAxis::new(values.min, values.max, y_bottom, y_top, false);
        axis_line(svg, self.sizes.left, y_bottom, y_top);
        for (c, points) in panel.channels.iter().enumerate() {
            let _ = write!(
                svg,
                "<path d=\"{}\" fill=\"none\" stroke=\"hsl({}, 45%, 45%)\" stroke-width=\"0.8\"/>",
                path_data(points, &self.time, &y),
                (c * 47) % 360
            );
        }
        values
    }

    /// Band `row`: its name on the left, its spans along the time axis, labelled where the
    /// label fits.
    fn draw_band(&self, svg: &mut String, row: usize, name: &str, spans: &[Span]) {
        let (left, band) = (self.sizes.left, self.sizes.band);
        let y = self.band_top(row) + 2.0;
        let _ = write!(
            svg,
            "<text x=\"{left}\" y=\"{:.1}\" text-anchor=\"end\" dx=\"-4\">{}</text>",
            y + band - self.sizes.name_inset,
            escape(name)
        );
        for span in spans {
            let (a, b) = (self.time.px(span.start), self.time.px(span.end));
            let _ = write!(
                svg,
                "<rect x=\"{a:.1}\" y=\"{y:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"{}\" \
                 fill-opacity=\"{}\"><title>{}</title></rect>",
                (b - a).max(1.0),
                band - 3.0,
                span.colour,
                span.opacity,
                escape(&span.label)
            );
            if b - a > self.sizes.label_width * span.label.len() as f64 {
                let _ = write!(
                    svg,
                    "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\">{}</text>",
                    a + 2.0,
                    y + band - self.sizes.label_inset,
                    escape(&span.label)
                );
            }
        }
    }

    /// The first and last time under the axis, and the end of the figure.
    fn close(&self, mut svg: String) -> String {
        let y = self.height - 6.0;
        let _ = write!(
            svg,
            "<text x=\"{:.1}\" y=\"{y:.1}\">{} s</text><text x=\"{:.1}\" y=\"{y:.1}\" \
             text-anchor=\"end\">{} s</text>",
            self.sizes.left,
            number(self.times.min),
            WIDTH - FRAME_RIGHT,
            number(self.times.max)
        );
        svg.push_str("</svg>");
        svg
    }
}

const TRIAL_SIZES: FrameSizes = FrameSizes {
    left: 60.0,
    panel: 110.0,
    band: 16.0,
    name_inset: 5.0,
    label_inset: 6.0,
    label_width: 8.0,
    foot: 24.0,
};

/// One method's result on the trial a figure draws.
struct MethodTrial<'a> {
    method: &'a str,
    result: &'a TrialResult,
}

/// A stage sink's segments, in a band of their method's colour.
struct StageBand<'a> {
    method: usize,
    node: &'a str,
    segments: &'a [StageSegment],
}

/// One trial: a panel per stream, shared time axis, every method's change points and stages.
fn trial_figure(results: &[MethodTrial]) -> anyhow::Result<String> {
    let first = results.first().context("no result")?.result;
    let trial = Trial::load(&first.dir)?;
    let panels = panels(&trial)?;
    let bands: Vec<StageBand> = results
        .iter()
        .enumerate()
        .flat_map(|(method, r)| {
            r.result.stages.iter().filter_map(move |(node, s)| match s {
                StageOutput::Segments(segments) => Some(StageBand {
                    method,
                    node,
                    segments,
                }),
                _ => None,
            })
        })
        .collect();
    // One method: its change points dashed across the signals. Several: a row of dashes each.
    let method_rows = if results.len() > 1 { results.len() } else { 0 };
    let frame = TrialFrame::new(&panels, TRIAL_SIZES, method_rows + bands.len());
    let mut svg = frame.open(&format!("{} ({})", first.trial, trial.dir.display()));
    // Label windows first, under everything.
    draw_label_windows(&mut svg, &frame, &trial);
    draw_signal_panels(&mut svg, &frame, &panels);
    draw_change_points(&mut svg, &frame, results);
    for (b, band) in bands.iter().enumerate() {
        let colour = COLOURS[band.method % COLOURS.len()];
        let spans: Vec<Span> = band
            .segments
            .iter()
            .enumerate()
            .map(|(i, s)| Span {
                start: s.start,
                end: s.end,
                colour,
                // Neighbouring segments told apart by their shade.
                opacity: if i % 2 == 0 { 0.55 } else { 0.3 },
                label: s.label.clone(),
            })
            .collect();
        frame.draw_band(&mut svg, method_rows + b, band.node, &spans);
    }
    Ok(frame.close(svg))
}

/// The labelled windows shaded across the panels: each point's, and each cue's from its
/// third beep to halfway between its fourth and the next cue's first (the trial's end after
/// the last).
fn draw_label_windows(svg: &mut String, frame: &TrialFrame, trial: &Trial) {
    let labels = &trial.labels;
    let points = labels.point.iter().map(|p| Extent {
        min: p.t - p.before,
        max: p.t + p.after,
    });
    let cues = labels.cue.iter().enumerate().map(|(i, c)| {
        let next = labels
            .cue
            .get(i + 1)
            .map_or(frame.times.max, |n| n.beeps[0]);
        Extent {
            min: c.beeps[2],
            max: (c.beeps[3] + next) / 2.0,
        }
    });
    let (top, x) = (FRAME_TOP, &frame.time);
    for window in points.chain(cues) {
        let _ = write!(
            svg,
            "<rect x=\"{:.1}\" y=\"{top}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"#000\" \
             fill-opacity=\"0.12\"/>",
            x.px(window.min),
            (x.px(window.max) - x.px(window.min)).max(1.0),
            frame.bottom - top
        );
    }
}

/// Each stream's panel, named at its top left, its value range on the left.
fn draw_signal_panels(svg: &mut String, frame: &TrialFrame, panels: &[Panel]) {
    let left = frame.sizes.left;
    for (k, panel) in panels.iter().enumerate() {
        let values = frame.draw_panel(svg, k, panel);
        let (y_top, y_bottom) = (frame.panel_top(k), frame.panel_bottom(k));
        let _ = write!(
            svg,
            "<text x=\"{left}\" y=\"{:.1}\" dx=\"4\" font-weight=\"bold\">{}</text>\
             <text x=\"{left}\" y=\"{y_top:.1}\" text-anchor=\"end\" dx=\"-4\" dy=\"10\">{}</text>\
             <text x=\"{left}\" y=\"{y_bottom:.1}\" text-anchor=\"end\" dx=\"-4\">{}</text>",
            y_top + 10.0,
            escape(&panel.name),
            number(values.max),
            number(values.min)
        );
    }
}

/// Each method's change points, dashed in its colour: across the panels when there is one
/// method, else in a row of its own under them, named.
fn draw_change_points(svg: &mut String, frame: &TrialFrame, results: &[MethodTrial]) {
    let (left, band) = (frame.sizes.left, frame.sizes.band);
    for (m, r) in results.iter().enumerate() {
        let colour = COLOURS[m % COLOURS.len()];
        let (y0, y1) = if results.len() == 1 {
            (FRAME_TOP, frame.bottom)
        } else {
            let y = frame.band_top(m);
            let _ = write!(
                svg,
                "<text x=\"{left}\" y=\"{:.1}\" text-anchor=\"end\" dx=\"-4\" fill=\"{colour}\" \
                 font-size=\"10\">{}</text>",
                y + band - 4.0,
                escape(r.method)
            );
            (y + 2.0, y + band - 2.0)
        };
        for &t in &r.result.change_points {
            let _ = write!(
                svg,
                "<line x1=\"{px:.1}\" y1=\"{y0:.1}\" x2=\"{px:.1}\" y2=\"{y1:.1}\" stroke=\"{colour}\" \
                 stroke-dasharray=\"4 3\" stroke-width=\"1\"/>",
                px = frame.time.px(t)
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thinning_keeps_each_columns_extremes() {
        let t: Vec<f64> = (0..100_000).map(|i| i as f64 * 1e-4).collect();
        let v: Vec<f64> = t.iter().map(|t| (t * 50.0).sin()).collect();
        let d = column_extremes(&t, &v, 0.0, 10.0);
        assert!(d.len() <= WIDTH as usize + 2, "{}", d.len());
        let Extent { min: lo, max: hi } = extent(d.iter().map(|p| p.1));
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
