//! Recorded trials on disk. A trial is a folder with one CSV per stream (`t` in seconds, then
//! one column per channel named `name[unit]`); a dataset is a folder of trials. Here: reading a
//! stream's CSV, and the per-channel statistics of a dataset that `signal.normalize` divides by.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use segflow::Channel;
use segflow::message::seconds_to_ns;

/// A stream's CSV file, read a batch of rows at a time.
pub struct StreamCsv {
    path: PathBuf,
    reader: csv::Reader<std::fs::File>,
    channels: Vec<Channel>,
    record: csv::StringRecord,
}

impl StreamCsv {
    /// Opens `path` and reads its header.
    pub fn open(path: &Path) -> anyhow::Result<Self> {
        let mut reader = csv::ReaderBuilder::new()
            .has_headers(true)
            .flexible(true)
            .from_path(path)
            .map_err(|e| anyhow::anyhow!("cannot open {}: {e}", path.display()))?;
        let headers = reader
            .headers()
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let first = headers.get(0).map(str::trim).unwrap_or("");
        if first != "t" && first != "t[s]" {
            anyhow::bail!(
                "{} line 1: the first column must be `t` (time in seconds), found `{first}`",
                path.display()
            );
        }
        let channels = headers
            .iter()
            .skip(1)
            .map(Channel::from_column_header)
            .collect();
        Ok(StreamCsv {
            path: path.to_owned(),
            reader,
            channels,
            record: csv::StringRecord::new(),
        })
    }

    /// The channels, from the header.
    pub fn channels(&self) -> &[Channel] {
        &self.channels
    }

    /// Appends up to `max` rows to `timestamps_ns` and `values` (row-major; an empty cell is
    /// NaN); the number of rows read, 0 at the end of the file.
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
                        "{}: column `t`: expected a time in seconds, found `{}`",
                        location(&self.record),
                        &self.record[0]
                    )
                })?;
            timestamps_ns.push(seconds_to_ns(t));
            for (j, field) in self.record.iter().skip(1).enumerate() {
                let field = field.trim();
                let v = if field.is_empty() {
                    f64::NAN
                } else {
                    field.parse().map_err(|_| {
                        anyhow::anyhow!(
                            "{}: column `{}`: expected a number, found `{field}`",
                            location(&self.record),
                            self.channels[j]
                        )
                    })?
                };
                values.push(v);
            }
            rows += 1;
        }
        Ok(rows)
    }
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
        let text = std::fs::read_to_string(path).map_err(|e| {
            anyhow::anyhow!("cannot read the statistics file {}: {e}", path.display())
        })?;
        toml::from_str(&text).map_err(|e| {
            anyhow::anyhow!(
                "{}: not a statistics file written by `segflow stats`: {e}",
                path.display()
            )
        })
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
