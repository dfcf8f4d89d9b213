//! Recorded trials on disk. A trial is a folder with one CSV per stream (`t` in seconds, then
//! one column per channel named `name[unit]`), WAV files for audio, an optional `trial.toml`
//! (what the trial is; where each WAV stream starts on the trial clock) and an optional
//! `labels.toml` (ground truth: labelled points with tolerance windows, paper 000; cues with
//! their four beeps, paper 001); a dataset is a folder of trials. Here: reading and writing
//! those files, reading a stream's CSV, and the per-channel statistics of a dataset that
//! `signal.normalize` divides by.

use anyhow::Context;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use segflow::message::seconds_to_ns;
use segflow::prelude::*;

/// A stream's CSV file, read a batch of rows at a time.
pub struct StreamCsv {
    path: PathBuf,
    /// The file's size in bytes, against which reading progresses.
    size: u64,
    reader: csv::Reader<segflow::files::BoundedLines<std::fs::File>>,
    channels: Vec<Channel>,
    record: csv::StringRecord,
}

impl StreamCsv {
    /// Opens `path` and reads its header.
    pub fn open(path: &Path) -> anyhow::Result<Self> {
        let mut reader = csv::ReaderBuilder::new()
            .has_headers(true)
            .flexible(true)
            .from_reader(
                segflow::files::open_lines(path)
                    .map_err(|e| anyhow::anyhow!("cannot open {}: {e}", path.display()))?,
            );
        let headers = reader
            .headers()
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let first = headers.get(0).map(str::trim).unwrap_or("");
        if first != "t" && first != "t[s]" {
            anyhow::bail!(
                "{} line 1: the first column must be `t` (time in seconds); is it a CSV of a recording?",
                path.display()
            );
        }
        let channels = headers
            .iter()
            .skip(1)
            .map(Channel::from_column_header)
            .collect();
        let size = std::fs::metadata(path).map_or(0, |m| m.len());
        Ok(StreamCsv {
            path: path.to_owned(),
            size,
            reader,
            channels,
            record: csv::StringRecord::new(),
        })
    }

    /// The channels, from the header.
    pub fn channels(&self) -> &[Channel] {
        &self.channels
    }

    /// The share of the file read so far, from 0 to 1.
    pub fn fraction_read(&self) -> f64 {
        match self.size {
            0 => 1.0,
            size => (self.reader.position().byte() as f64 / size as f64).min(1.0),
        }
    }

    /// Appends up to `max` rows to `timestamps_ns` and `values` (row-major; an empty cell is
    /// NaN); the number of rows read, 0 at the end of the file. On a bad row, the rows before
    /// it stay appended.
    pub fn read(
        &mut self,
        max: usize,
        timestamps_ns: &mut Vec<i64>,
        values: &mut Vec<f64>,
    ) -> anyhow::Result<usize> {
        let width = self.channels.len();
        let path = &self.path;
        let location = |record: &csv::StringRecord| {
            let line = record.position().map(|p| p.line()).unwrap_or(0);
            format!("{} line {line}", path.display())
        };
        let mut rows = 0;
        while rows < max {
            let more = self
                .reader
                .read_record(&mut self.record)
                .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            if !more {
                break;
            }
            if self.record.len() != width + 1 {
                anyhow::bail!(
                    "{}: expected {} fields (t and {width} channels), found {}",
                    location(&self.record),
                    width + 1,
                    self.record.len()
                );
            }
            let t: f64 = self.record[0]
                .trim()
                .parse()
                .ok()
                .filter(|t: &f64| t.is_finite())
                .ok_or_else(|| {
                    anyhow::anyhow!(
                        "{}: column `t`: expected a time in seconds, found {}",
                        location(&self.record),
                        not_a_number(&self.record[0])
                    )
                })?;
            // The row's values are checked before any is kept, so that the output holds whole
            // rows only when a row is refused.
            let start = values.len();
            for (j, field) in self.record.iter().skip(1).enumerate() {
                let field = field.trim();
                let v = if field.is_empty() {
                    f64::NAN
                } else {
                    let parsed = field.parse().map_err(|_| {
                        anyhow::anyhow!(
                            "{}: column `{}`: expected a number, found {}",
                            location(&self.record),
                            self.channels[j],
                            not_a_number(field)
                        )
                    });
                    match parsed {
                        Ok(v) => v,
                        Err(e) => {
                            values.truncate(start);
                            return Err(e);
                        }
                    }
                };
                values.push(v);
            }
            timestamps_ns.push(seconds_to_ns(t));
            rows += 1;
        }
        Ok(rows)
    }
}

impl StreamCsv {
    /// The whole stream at once: its channels, each sample's time in seconds, and the values
    /// row-major.
    pub fn read_all(path: &Path) -> anyhow::Result<(Vec<Channel>, Vec<f64>, Vec<f64>)> {
        let mut csv = StreamCsv::open(path)?;
        let (mut timestamps_ns, mut values) = (Vec::new(), Vec::new());
        while csv.read(1 << 16, &mut timestamps_ns, &mut values)? > 0 {}
        let times = timestamps_ns.iter().map(|t| *t as f64 * 1e-9).collect();
        Ok((csv.channels, times, values))
    }
}

/// `trial.toml`: what the trial is, and where its WAV streams start on the trial clock.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrialInfo {
    /// The task, e.g. `peg_in_hole`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task: Option<String>,
    /// Who demonstrated it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub demonstrator: Option<String>,
    /// Per WAV stream (file name without `.wav`).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub streams: BTreeMap<String, WavStream>,
}

/// Where a WAV stream sits on the trial clock.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WavStream {
    /// Trial time of the first sample, seconds.
    pub start: f64,
}

/// `labels.toml`: the ground truth of a trial.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Labels {
    /// Labelled segmentation points (paper 000, Fig. 9).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub point: Vec<Point>,
    /// Cues (paper 001 §4.1).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cue: Vec<Cue>,
    /// Labelled phases: the action class of each stretch of the trial, the ground truth that
    /// cluster labels are scored against.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub phase: Vec<Phase>,
}

/// A labelled phase `[start, end)` of a trial and its action class.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Phase {
    /// Trial time of the phase's start, seconds.
    pub start: f64,
    /// Trial time of its end, seconds, after `start`.
    pub end: f64,
    /// The action class; the same name for the same kind of action in every trial.
    pub name: String,
}

impl Labels {
    /// The class of the phase that holds trial time `t` (seconds), if any.
    pub fn phase_at(&self, t: f64) -> Option<&str> {
        let after = self.phase.partition_point(|p| p.start <= t);
        let phase = self.phase.get(after.checked_sub(1)?)?;
        (t < phase.end).then_some(phase.name.as_str())
    }
}

/// A labelled point: a detection counts within `[t − before, t + after]`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Point {
    /// What happens there, e.g. `contact`.
    pub name: String,
    /// Trial time, seconds.
    pub t: f64,
    /// Tolerance before `t`, seconds, ≥ 0.
    pub before: f64,
    /// Tolerance after `t`, seconds, ≥ 0.
    pub after: f64,
}

/// A cue: the times of its four beeps c1..c4 (paper 001 §4.1), ascending.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cue {
    /// The action cued, e.g. `pick up`.
    pub name: String,
    /// Trial times of the four beeps, seconds.
    pub beeps: [f64; 4],
}

/// One trial folder: its streams and its optional metadata and labels.
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    /// The folder.
    pub dir: PathBuf,
    /// CSV streams (file names without `.csv`), in name order.
    pub csv_streams: Vec<String>,
    /// WAV streams (file names without `.wav`), in name order.
    pub wav_streams: Vec<String>,
    /// `trial.toml`, or the default when there is none.
    pub info: TrialInfo,
    /// `labels.toml`, or none when there is none.
    pub labels: Labels,
}

impl Trial {
    /// Reads a trial folder. Malformed `trial.toml` or `labels.toml` is an error naming the
    /// file, the line and what was expected.
    pub fn load(dir: &Path) -> anyhow::Result<Self> {
        let entries = std::fs::read_dir(dir)
            .map_err(|e| anyhow::anyhow!("cannot read the trial folder {}: {e}", dir.display()))?;
        let (mut csv_streams, mut wav_streams) = (Vec::new(), Vec::new());
        for entry in entries {
            let path = entry
                .map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?
                .path();
            let stem = path.file_stem().and_then(|s| s.to_str()).map(str::to_owned);
            match (stem, path.extension().and_then(|e| e.to_str())) {
                (Some(stem), Some("csv")) => csv_streams.push(stem),
                (Some(stem), Some("wav")) => wav_streams.push(stem),
                _ => {}
            }
        }
        csv_streams.sort();
        wav_streams.sort();
        let info = read_trial_info(dir)?.unwrap_or_default();
        let labels_path = dir.join("labels.toml");
        let labels: Labels = read_optional_toml(&labels_path)?.unwrap_or_default();
        check_labels(&labels, &labels_path)?;
        let trial_path = dir.join("trial.toml");
        if let Some(name) = info.streams.keys().find(|s| !wav_streams.contains(s)) {
            anyhow::bail!(
                "{}: [streams.{name}] gives a start time, but the trial has no {name}.wav",
                trial_path.display()
            );
        }
        Ok(Trial {
            dir: dir.to_owned(),
            csv_streams,
            wav_streams,
            info,
            labels,
        })
    }

    /// Writes `trial.toml` and `labels.toml` into the trial folder (none when empty).
    pub fn save_metadata(&self) -> anyhow::Result<()> {
        std::fs::create_dir_all(&self.dir)
            .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", self.dir.display()))?;
        for (name, text, empty) in [
            (
                "trial.toml",
                toml::to_string(&self.info)?,
                self.info == TrialInfo::default(),
            ),
            (
                "labels.toml",
                toml::to_string(&self.labels)?,
                self.labels == Labels::default(),
            ),
        ] {
            if !empty {
                let path = self.dir.join(name);
                std::fs::write(&path, text)
                    .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
            }
        }
        Ok(())
    }
}

/// Refuses labels that parse but make no sense, naming the file, the line of the offending
/// table and what was expected.
fn check_labels(labels: &Labels, path: &Path) -> anyhow::Result<()> {
    let text = segflow::files::read_text(path).unwrap_or_default();
    let at = |table: &str, n: usize| match table_line(&text, table, n) {
        Some(line) => format!("{} line {line}", path.display()),
        None => path.display().to_string(),
    };
    for (n, p) in labels.point.iter().enumerate() {
        if !(p.t.is_finite() && p.before >= 0.0 && p.after >= 0.0) {
            anyhow::bail!(
                "{}: point `{}`: `t` must be a time and `before`, `after` tolerances ≥ 0 (seconds)",
                at("point", n),
                p.name
            );
        }
    }
    for (n, c) in labels.cue.iter().enumerate() {
        if !c.beeps.windows(2).all(|w| w[0] <= w[1]) || !c.beeps.iter().all(|b| b.is_finite()) {
            anyhow::bail!(
                "{}: cue `{}`: `beeps` must be four ascending times (c1 ≤ c2 ≤ c3 ≤ c4), found {:?}",
                at("cue", n),
                c.name,
                c.beeps
            );
        }
    }
    let mut previous_end = f64::NEG_INFINITY;
    for (n, p) in labels.phase.iter().enumerate() {
        if !(p.start.is_finite() && p.end.is_finite() && p.start < p.end) {
            anyhow::bail!(
                "{}: phase `{}`: `start` and `end` must be times in seconds with start < end, found start = {}, end = {}",
                at("phase", n),
                p.name,
                p.start,
                p.end
            );
        }
        if p.name.trim().is_empty() {
            anyhow::bail!(
                "{}: phase from {} s to {} s: `name` (its action class) is empty",
                at("phase", n),
                p.start,
                p.end
            );
        }
        if p.start < previous_end {
            anyhow::bail!(
                "{}: phase `{}` starts at {} s, before the phase above it ends ({previous_end} s); phases must be in time order and must not overlap",
                at("phase", n),
                p.name,
                p.start
            );
        }
        previous_end = p.end;
    }
    Ok(())
}

/// The 1-based line of the `n`-th `[[table]]` header of a TOML text.
fn table_line(text: &str, table: &str, n: usize) -> Option<usize> {
    let header = format!("[[{table}]]");
    text.lines()
        .enumerate()
        .filter(|(_, line)| line.trim() == header)
        .nth(n)
        .map(|(i, _)| i + 1)
}

/// A trial's `trial.toml`, if it has one.
pub fn read_trial_info(dir: &Path) -> anyhow::Result<Option<TrialInfo>> {
    read_optional_toml(&dir.join("trial.toml"))
}

/// Parses a TOML file if it exists; an error names the file and the line.
fn read_optional_toml<T: serde::de::DeserializeOwned>(path: &Path) -> anyhow::Result<Option<T>> {
    let text = match segflow::files::read_text(path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => anyhow::bail!("cannot read {}: {e}", path.display()),
    };
    parse_toml(path, &text).map(Some)
}

/// Parses a data file's TOML; an error names the file and the line, and shows none of the
/// file's text (it need not be the file the user meant).
fn parse_toml<T: serde::de::DeserializeOwned>(path: &Path, text: &str) -> anyhow::Result<T> {
    toml::from_str(text).map_err(|e| {
        let line = e
            .span()
            .map(|span| text[..span.start].matches('\n').count() + 1)
            .map(|l| format!(" line {l}"))
            .unwrap_or_default();
        anyhow::anyhow!("{}{line}: {}", path.display(), e.message())
    })
}

/// What a cell that is not a number holds, without its text (a data file's content is not
/// echoed: it need not be the file the user meant).
fn not_a_number(cell: &str) -> String {
    let hint = if cell.contains(',') {
        " (a decimal comma?)"
    } else {
        ""
    };
    format!(
        "a cell of {} characters that is not one{hint}",
        cell.chars().count()
    )
}

/// The trial folders of a dataset, in name order: its subfolders that hold one of `streams`,
/// or the dataset folder itself when it holds them (a single trial).
pub fn trials(dataset: &Path, streams: &[String]) -> anyhow::Result<Vec<PathBuf>> {
    let has_stream = |dir: &Path| {
        streams
            .iter()
            .any(|s| dir.join(format!("{s}.csv")).is_file())
    };
    if has_stream(dataset) {
        return Ok(vec![dataset.to_owned()]);
    }
    let entries = std::fs::read_dir(dataset).map_err(|e| {
        anyhow::anyhow!("cannot read the dataset folder {}: {e}", dataset.display())
    })?;
    let mut found = Vec::new();
    for entry in entries {
        let path = entry
            .map_err(|e| anyhow::anyhow!("{}: {e}", dataset.display()))?
            .path();
        if path.is_dir() && has_stream(&path) {
            found.push(path);
        }
    }
    found.sort();
    Ok(found)
}

/// One channel's statistics over a dataset.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChannelStats {
    /// The channel's unit.
    pub unit: String,
    /// Finite values counted.
    pub count: u64,
    /// Their mean.
    pub mean: f64,
    /// Their standard deviation (population: divided by `count`).
    pub std: f64,
    /// NaN or infinite values left out.
    pub non_finite: u64,
}

/// The statistics file `segflow stats` writes: per stream, per channel.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetStats {
    /// The dataset folder, as given.
    pub dataset: String,
    /// The trial folders, relative to the dataset.
    pub trials: Vec<String>,
    /// `streams.<stream>.<channel>`.
    pub streams: BTreeMap<String, BTreeMap<String, ChannelStats>>,
}

impl DatasetStats {
    /// Reads a statistics file.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = segflow::files::read_text(path).map_err(|e| {
            anyhow::anyhow!("cannot read the statistics file {}: {e}", path.display())
        })?;
        parse_toml(path, &text).context("not a statistics file written by `segflow stats`")
    }

    /// The statistics of `stream`'s `channel`, or an error that says what the file has.
    pub fn channel(
        &self,
        path: &Path,
        stream: &str,
        channel: &str,
    ) -> anyhow::Result<&ChannelStats> {
        let Some(channels) = self.streams.get(stream) else {
            anyhow::bail!(
                "{} has no stream `{stream}`; it has: {}",
                path.display(),
                self.streams.keys().cloned().collect::<Vec<_>>().join(", ")
            );
        };
        channels.get(channel).ok_or_else(|| {
            anyhow::anyhow!(
                "{}: stream `{stream}` has no channel `{channel}`; it has: {}",
                path.display(),
                channels.keys().cloned().collect::<Vec<_>>().join(", ")
            )
        })
    }

    /// The statistics of `streams` over every trial of `dataset`; `progress(done, total)`
    /// after each trial. A trial without one of the streams is an error that names it.
    pub fn compute(
        dataset: &Path,
        streams: &[String],
        mut progress: impl FnMut(usize, usize),
    ) -> anyhow::Result<Self> {
        let trials = trials(dataset, streams)?;
        if trials.is_empty() {
            anyhow::bail!(
                "{}: no trial folder holds any of {}",
                dataset.display(),
                streams
                    .iter()
                    .map(|s| format!("{s}.csv"))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        let mut sums: BTreeMap<String, Vec<(Channel, Welford)>> = BTreeMap::new();
        let (mut times, mut values) = (Vec::new(), Vec::new());
        for (done, trial) in trials.iter().enumerate() {
            for stream in streams {
                let path = trial.join(format!("{stream}.csv"));
                if !path.is_file() {
                    anyhow::bail!(
                        "trial {} has no {stream}.csv (every trial needs every stream given to --streams)",
                        trial.display()
                    );
                }
                let mut csv = StreamCsv::open(&path)?;
                let entry = sums.entry(stream.clone()).or_insert_with(|| {
                    csv.channels()
                        .iter()
                        .map(|c| (c.clone(), Welford::default()))
                        .collect()
                });
                if entry.iter().map(|(c, _)| c).ne(csv.channels().iter()) {
                    anyhow::bail!(
                        "{}: its channels differ from the first trial's {stream}.csv",
                        path.display()
                    );
                }
                let width = csv.channels().len();
                loop {
                    times.clear();
                    values.clear();
                    if csv.read(65_536, &mut times, &mut values)? == 0 {
                        break;
                    }
                    for row in values.chunks_exact(width.max(1)) {
                        for ((_, w), v) in entry.iter_mut().zip(row) {
                            w.add(*v);
                        }
                    }
                }
            }
            progress(done + 1, trials.len());
        }
        let relative = |t: &PathBuf| {
            t.strip_prefix(dataset)
                .map(|p| p.display().to_string())
                .ok()
                .filter(|p| !p.is_empty())
                .unwrap_or_else(|| ".".to_owned())
        };
        Ok(DatasetStats {
            dataset: dataset.display().to_string(),
            trials: trials.iter().map(relative).collect(),
            streams: sums
                .into_iter()
                .map(|(stream, channels)| {
                    let channels = channels
                        .into_iter()
                        .map(|(c, w)| (c.name.clone(), w.stats(&c.unit)))
                        .collect();
                    (stream, channels)
                })
                .collect(),
        })
    }
}

/// Running mean and variance (Welford), numerically stable over millions of values.
#[derive(Debug, Clone, Default)]
struct Welford {
    count: u64,
    mean: f64,
    m2: f64,
    non_finite: u64,
}

impl Welford {
    fn add(&mut self, v: f64) {
        if !v.is_finite() {
            self.non_finite += 1;
            return;
        }
        self.count += 1;
        let delta = v - self.mean;
        self.mean += delta / self.count as f64;
        self.m2 += delta * (v - self.mean);
    }

    fn stats(&self, unit: &str) -> ChannelStats {
        ChannelStats {
            unit: unit.to_owned(),
            count: self.count,
            mean: self.mean,
            std: if self.count > 0 {
                (self.m2 / self.count as f64).sqrt()
            } else {
                f64::NAN
            },
            non_finite: self.non_finite,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statistics_pool_every_trial() {
        let dir = tempfile::tempdir().unwrap();
        let write = |trial: &str, body: &str| {
            let folder = dir.path().join(trial);
            std::fs::create_dir_all(&folder).unwrap();
            std::fs::write(folder.join("ft.csv"), body).unwrap();
        };
        write("trial01", "t,fx[N],fz[N]\n0,1,10\n0.1,3,\n");
        write("trial02", "t,fx[N],fz[N]\n0,5,20\n0.1,7,30\n");
        let mut steps = Vec::new();
        let stats =
            DatasetStats::compute(dir.path(), &["ft".into()], |d, n| steps.push((d, n))).unwrap();
        assert_eq!(steps, [(1, 2), (2, 2)]);
        assert_eq!(stats.trials, ["trial01", "trial02"]);
        let fx = &stats.streams["ft"]["fx"];
        // 1, 3, 5, 7: mean 4, population variance 5.
        assert_eq!((fx.count, fx.mean, fx.unit.as_str()), (4, 4.0, "N"));
        assert!((fx.std - 5f64.sqrt()).abs() < 1e-12);
        let fz = &stats.streams["ft"]["fz"];
        assert_eq!((fz.count, fz.non_finite, fz.mean), (3, 1, 20.0));
        // The file round-trips.
        let path = dir.path().join("stats.toml");
        std::fs::write(&path, toml::to_string(&stats).unwrap()).unwrap();
        assert_eq!(DatasetStats::load(&path).unwrap(), stats);
        let err = stats.channel(&path, "ft", "fy").unwrap_err().to_string();
        assert!(
            err.contains("no channel `fy`") && err.contains("fx, fz"),
            "{err}"
        );
    }

    /// The trial of `../shared/data/trial-format-example`, written out.
    fn example_trial(dir: &Path) {
        std::fs::write(dir.join("ft.csv"), "t,fx[N]\n0,1\n").unwrap();
        std::fs::write(dir.join("audio.wav"), b"").unwrap();
        std::fs::write(
            dir.join("trial.toml"),
            "task = \"peg_in_hole\"\ndemonstrator = \"A\"\n\n[streams.audio]\nstart = 0.0\n",
        )
        .unwrap();
        std::fs::write(
            dir.join("labels.toml"),
            "[[point]]\nname = \"contact\"\nt = 0.016\nbefore = 0.08\nafter = 0.08\n\n[[cue]]\nname = \"pick up\"\nbeeps = [0.0, 0.3, 0.6, 0.9]\n",
        )
        .unwrap();
    }

    #[test]
    fn a_trial_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        example_trial(dir.path());
        let trial = Trial::load(dir.path()).unwrap();
        assert_eq!(trial.csv_streams, ["ft"]);
        assert_eq!(trial.wav_streams, ["audio"]);
        assert_eq!(trial.info.task.as_deref(), Some("peg_in_hole"));
        assert_eq!(trial.labels.point[0].before, 0.08);
        assert_eq!(trial.labels.cue[0].beeps, [0.0, 0.3, 0.6, 0.9]);
        let copy = tempfile::tempdir().unwrap();
        let written = Trial {
            dir: copy.path().to_owned(),
            ..trial.clone()
        };
        written.save_metadata().unwrap();
        std::fs::write(copy.path().join("ft.csv"), "t,fx[N]\n0,1\n").unwrap();
        std::fs::write(copy.path().join("audio.wav"), b"").unwrap();
        assert_eq!(Trial::load(copy.path()).unwrap(), written);
    }

    #[test]
    fn malformed_metadata_is_located() {
        let dir = tempfile::tempdir().unwrap();
        example_trial(dir.path());
        let labels = dir.path().join("labels.toml");
        let cases = [
            ("[[cue]]\nname = \"a\"\nbeeps = [0.0, 0.3]\n", "line 3"),
            (
                "[[point]]\nname = \"a\"\nt = 1.0\nbefore = 0.1\nafter = 0.1\nwhen = 2\n",
                "unknown field `when`",
            ),
            (
                "[[point]]\nname = \"a\"\nt = 1.0\nbefore = -0.1\nafter = 0.1\n",
                "tolerances ≥ 0",
            ),
            (
                "[[cue]]\nname = \"a\"\nbeeps = [0.9, 0.3, 0.6, 1.0]\n",
                "four ascending times",
            ),
        ];
        for (text, expected) in cases {
            std::fs::write(&labels, text).unwrap();
            let e = format!("{:#}", Trial::load(dir.path()).unwrap_err());
            assert!(
                e.contains("labels.toml") && e.contains(expected),
                "{text}: {e}"
            );
        }
        std::fs::remove_file(&labels).unwrap();
        std::fs::remove_file(dir.path().join("audio.wav")).unwrap();
        let e = format!("{:#}", Trial::load(dir.path()).unwrap_err());
        assert!(
            e.contains("trial.toml") && e.contains("no audio.wav"),
            "{e}"
        );
    }

    #[test]
    fn a_trial_without_the_stream_is_named() {
        let dir = tempfile::tempdir().unwrap();
        for (trial, file) in [("a", "ft.csv"), ("b", "pose.csv")] {
            std::fs::create_dir_all(dir.path().join(trial)).unwrap();
            std::fs::write(dir.path().join(trial).join(file), "t,x\n0,1\n").unwrap();
        }
        let streams = ["ft".to_owned(), "pose".to_owned()];
        let err = DatasetStats::compute(dir.path(), &streams, |_, _| {})
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("has no pose.csv") && err.contains("/a"),
            "{err}"
        );
    }
}
