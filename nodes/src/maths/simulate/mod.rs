//! Demonstrations with known ground truth, for demos and tests without hardware: the tool
//! tasks of paper 000 (a rigid tool on an F/T sensor pushed by a compliant hand against
//! spring-damper contacts with friction, [`tool`]) and the bimanual bottle task of paper 001
//! ([`bimanual`]). A simulated trial is written in the dataset format (`crate::dataset`).

pub mod bimanual;
pub mod bottle_lid;
pub mod peg_in_hole;
pub mod tool;

use std::io::Write;
use std::path::Path;

use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, Normal};
use segflow::Channel;

use crate::dataset::{Labels, Trial, TrialInfo, WavStream};

/// The tasks the simulator knows.
pub const TASKS: [&str; 3] = ["peg_in_hole", "bottle_lid", "bimanual_bottle"];

/// How a person demonstrates: the same task, faster or slower, pressing harder or softer
/// (paper 000 §III-B compares two demonstrators).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Demonstrator {
    /// A name for `trial.toml`.
    pub name: String,
    /// Durations are multiplied by this (2 = twice as slow).
    pub slowness: f64,
    /// Contact forces are multiplied by this.
    pub force: f64,
    /// Trial-to-trial spread of durations and forces (relative standard deviation).
    pub variability: f64,
}

impl Demonstrator {
    /// The presets: `A` (the reference), `B` (slower and pressing harder), `C` (quicker,
    /// lighter and less consistent).
    pub fn preset(name: &str) -> Option<Self> {
        let (slowness, force, variability) = match name {
            "A" => (1.0, 1.0, 0.1),
            "B" => (1.5, 1.4, 0.1),
            "C" => (0.8, 0.8, 0.2),
            _ => return None,
        };
        Some(Demonstrator {
            name: name.to_owned(),
            slowness,
            force,
            variability,
        })
    }

    /// Checks the numbers.
    pub fn check(&self) -> Result<(), String> {
        for (what, v, lo, hi) in [
            ("slowness", self.slowness, 0.2, 5.0),
            ("force", self.force, 0.2, 5.0),
            ("variability", self.variability, 0.0, 0.5),
        ] {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err(format!("{what} must be in [{lo}, {hi}], found {v}"));
            }
        }
        Ok(())
    }
}

/// Seeded randomness with the few draws the tasks need.
pub struct Random(StdRng);

impl Random {
    /// The generator of trial `trial` of a run seeded `seed`: trials are independent of how
    /// many are made.
    pub fn new(seed: u64, trial: u64) -> Self {
        Random(StdRng::seed_from_u64(
            seed ^ trial.wrapping_mul(0x9E37_79B9_7F4A_7C15),
        ))
    }

    /// A normal draw.
    pub fn normal(&mut self, mean: f64, sd: f64) -> f64 {
        if sd <= 0.0 {
            return mean;
        }
        Normal::new(mean, sd).expect("finite").sample(&mut self.0)
    }

    /// A uniform draw in `[lo, hi)`.
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.0.random::<f64>()
    }

    /// `value` scaled by a factor drawn around 1 with relative spread `spread` (kept positive).
    pub fn vary(&mut self, value: f64, spread: f64) -> f64 {
        value * self.normal(1.0, spread).clamp(0.3, 3.0)
    }
}

/// Minimum-jerk interpolation from 0 to 1 over `s` in [0, 1] (smooth reaching movements).
pub fn min_jerk(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
}

/// Its derivative with respect to `s`.
pub fn min_jerk_rate(s: f64) -> f64 {
    if !(0.0..=1.0).contains(&s) {
        return 0.0;
    }
    30.0 * s * s * (1.0 - s) * (1.0 - s)
}

/// Physiological tremor: noise through a resonance near `hz` (a second-order AR process),
/// with standard deviation about `sd`.
pub struct Tremor {
    a1: f64,
    a2: f64,
    gain: f64,
    y1: f64,
    y2: f64,
}

impl Tremor {
    /// At sample period `dt`.
    pub fn new(hz: f64, sd: f64, dt: f64) -> Self {
        let r: f64 = 0.98;
        let w = 2.0 * std::f64::consts::PI * hz * dt;
        let (a1, a2) = (2.0 * r * w.cos(), -r * r);
        // Stationary variance of y = a1 y1 + a2 y2 + e with unit e.
        let var = (1.0 - a2) / ((1.0 + a2) * ((1.0 - a2).powi(2) - a1 * a1));
        Tremor {
            a1,
            a2,
            gain: sd / var.sqrt(),
            y1: 0.0,
            y2: 0.0,
        }
    }

    /// The next value.
    pub fn next(&mut self, rng: &mut Random) -> f64 {
        let y = self.a1 * self.y1 + self.a2 * self.y2 + rng.normal(0.0, 1.0);
        self.y2 = self.y1;
        self.y1 = y;
        y * self.gain
    }
}

/// One sampled stream of a simulated trial.
#[derive(Debug, Clone)]
pub struct Stream {
    /// File name without `.csv`.
    pub name: String,
    /// Channels.
    pub channels: Vec<Channel>,
    /// Sample times, seconds on the trial clock.
    pub times: Vec<f64>,
    /// Row-major values.
    pub values: Vec<f64>,
    /// Decimals written (the sensor's resolution, which keeps the files small).
    pub decimals: usize,
}

impl Stream {
    /// An empty stream with channels from `name[unit]` headers.
    pub fn new(name: &str, headers: &[&str], decimals: usize) -> Self {
        Stream {
            name: name.to_owned(),
            channels: headers
                .iter()
                .map(|h| Channel::from_column_header(h))
                .collect(),
            times: Vec::new(),
            values: Vec::new(),
            decimals,
        }
    }

    /// Appends a sample.
    pub fn push(&mut self, t: f64, row: &[f64]) {
        debug_assert_eq!(row.len(), self.channels.len());
        self.times.push(t);
        self.values.extend_from_slice(row);
    }

    /// Row `i`.
    pub fn row(&self, i: usize) -> &[f64] {
        let w = self.channels.len();
        &self.values[i * w..(i + 1) * w]
    }

    fn write(&self, path: &Path) -> anyhow::Result<()> {
        let file = std::fs::File::create(path)
            .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", path.display()))?;
        let mut w = std::io::BufWriter::new(file);
        let header: Vec<String> = std::iter::once("t".to_owned())
            .chain(self.channels.iter().map(Channel::column_header))
            .collect();
        writeln!(w, "{}", header.join(","))?;
        for (i, t) in self.times.iter().enumerate() {
            write!(w, "{t:.4}")?;
            for v in self.row(i) {
                // `-0.000` reads back as zero; keep the files tidy.
                let v = if v.abs() < 0.5 * 10f64.powi(-(self.decimals as i32)) {
                    0.0
                } else {
                    *v
                };
                write!(w, ",{v:.*}", self.decimals)?;
            }
            writeln!(w)?;
        }
        w.flush()
            .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))
    }
}

/// Audio of a simulated trial (mono, full scale 1).
#[derive(Debug, Clone)]
pub struct Audio {
    /// File name without `.wav`.
    pub name: String,
    /// Sample rate, Hz.
    pub rate: u32,
    /// Trial time of the first sample.
    pub start: f64,
    /// Samples in [-1, 1].
    pub samples: Vec<f32>,
}

/// A simulated trial: streams, audio and the ground truth.
#[derive(Debug, Clone)]
pub struct SimTrial {
    /// The task.
    pub task: String,
    /// Who "demonstrated" it.
    pub demonstrator: String,
    /// CSV streams.
    pub streams: Vec<Stream>,
    /// WAV streams.
    pub audio: Vec<Audio>,
    /// Labelled points and cues.
    pub labels: Labels,
}

impl SimTrial {
    /// Writes the trial folder `dir` in the dataset format.
    pub fn write(&self, dir: &Path) -> anyhow::Result<()> {
        std::fs::create_dir_all(dir)
            .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", dir.display()))?;
        for s in &self.streams {
            s.write(&dir.join(format!("{}.csv", s.name)))?;
        }
        let mut info = TrialInfo {
            task: Some(self.task.clone()),
            demonstrator: Some(self.demonstrator.clone()),
            ..TrialInfo::default()
        };
        for a in &self.audio {
            let path = dir.join(format!("{}.wav", a.name));
            let spec = hound::WavSpec {
                channels: 1,
                sample_rate: a.rate,
                bits_per_sample: 16,
                sample_format: hound::SampleFormat::Int,
            };
            let fail = |e: hound::Error| anyhow::anyhow!("cannot write {}: {e}", path.display());
            let mut w = hound::WavWriter::create(&path, spec).map_err(fail)?;
            for &s in &a.samples {
                w.write_sample((f64::from(s).clamp(-1.0, 1.0) * 32767.0).round() as i16)
                    .map_err(fail)?;
            }
            w.finalize().map_err(fail)?;
            info.streams
                .insert(a.name.clone(), WavStream { start: a.start });
        }
        Trial {
            dir: dir.to_owned(),
            csv_streams: Vec::new(),
            wav_streams: Vec::new(),
            info,
            labels: self.labels.clone(),
        }
        .save_metadata()
    }
}

/// Simulates trial number `trial` of `task`.
pub fn simulate(
    task: &str,
    demonstrator: &Demonstrator,
    seed: u64,
    trial: u64,
) -> anyhow::Result<SimTrial> {
    let mut rng = Random::new(seed, trial);
    match task {
        "peg_in_hole" => Ok(peg_in_hole::simulate(demonstrator, &mut rng)),
        "bottle_lid" => Ok(bottle_lid::simulate(demonstrator, &mut rng)),
        "bimanual_bottle" => Ok(bimanual::simulate(demonstrator, &mut rng)),
        other => anyhow::bail!(
            "unknown task `{other}`; the simulator knows {}",
            TASKS.join(", ")
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tremor_has_the_asked_spread_and_min_jerk_its_shape() {
        let mut rng = Random::new(1, 0);
        let mut t = Tremor::new(9.0, 2.0, 0.001);
        let xs: Vec<f64> = (0..200_000).map(|_| t.next(&mut rng)).collect();
        let sd = (xs.iter().map(|x| x * x).sum::<f64>() / xs.len() as f64).sqrt();
        assert!((sd - 2.0).abs() < 0.3, "{sd}");
        assert_eq!(
            (min_jerk(0.0), min_jerk(0.5), min_jerk(1.0)),
            (0.0, 0.5, 1.0)
        );
        assert!((min_jerk_rate(0.5) - 1.875).abs() < 1e-12);
    }

    /// Both tool tasks, every demonstrator: four contact events, in order, well apart, and
    /// the last one well before the end of the recording.
    #[test]
    fn every_tool_trial_has_its_four_contact_events_in_order() {
        for task in ["peg_in_hole", "bottle_lid"] {
            for who in ["A", "B", "C"] {
                let d = Demonstrator::preset(who).unwrap();
                for trial in 0..8 {
                    let sim = simulate(task, &d, 11, trial).unwrap();
                    let t: Vec<f64> = sim.labels.point.iter().map(|p| p.t).collect();
                    assert!(
                        t.len() == 4
                            && t.iter().all(|t| t.is_finite())
                            && t.windows(2).all(|w| w[0] + 0.05 < w[1]),
                        "{task} {who} trial {trial}: {t:?}"
                    );
                    let end = *sim.streams[0].times.last().unwrap();
                    assert!(t[3] < end - 0.5, "{task} {who} {trial}: {t:?} end {end}");
                }
            }
        }
    }

    #[test]
    fn trials_are_reproducible_and_independent_of_their_number() {
        let a = Demonstrator::preset("A").unwrap();
        let one = simulate("peg_in_hole", &a, 7, 3).unwrap();
        let again = simulate("peg_in_hole", &a, 7, 3).unwrap();
        let other = simulate("peg_in_hole", &a, 7, 4).unwrap();
        assert_eq!(one.streams[0].values, again.streams[0].values);
        assert_ne!(one.streams[0].values, other.streams[0].values);
        assert!(simulate("juggling", &a, 1, 0).is_err());
    }
}
