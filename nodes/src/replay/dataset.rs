//! `replay.dataset`: plays every trial of a dataset folder one after another, so that one
//! graph sees many demonstrations (clustering segments across them needs that).
//!
//! The trials follow one another on a dataset clock: each trial's times are shifted so that it
//! starts `spacing_s` after the previous one ended, and every stream carries a gap between two
//! trials, so that filters and detectors restart instead of bridging two demonstrations. Port
//! `trials` sends one segment per trial, labelled with the trial folder's name, once the trial
//! has been played: `start_ns` is the trial's time 0 on the dataset clock (trial time =
//! dataset time − `start_ns`) and `end_ns` its last sample.

use std::path::{Path, PathBuf};

use segflow::message::{Body, Gap, Segment};
use segflow::prelude::*;

use super::Pace;
use super::trial::{self as replay_trial, ReplayTrialNode};
use crate::dataset::Trial;

/// Parameters of `replay.dataset`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// The dataset folder: one subfolder per trial, played in name order.
    #[schemars(extend("x-segflow-file" = "reads"))]
    pub path: PathBuf,
    /// The streams to play, each on the output port of its name; every trial must have them.
    /// Default: the streams of the first trial.
    #[serde(default)]
    pub streams: Option<Vec<String>>,
    /// The trials to play (subfolder names); default every trial.
    #[serde(default)]
    pub trials: Option<Vec<String>>,
    /// `fast` or `recorded` (each trial at its recorded speed); default `fast`.
    #[serde(default)]
    pub pace: Pace,
    /// Time between the end of one trial and the start of the next on the dataset clock,
    /// seconds, 0 to 3600; default 1.
    #[serde(default = "default_spacing")]
    #[schemars(range(min = 0.0, max = 3600.0))]
    pub spacing_s: f64,
    /// CSV samples per message, 1 to 1000000; default 64.
    #[serde(default = "replay_trial::default_batch")]
    #[schemars(range(min = 1, max = 1000000))]
    pub batch: usize,
    /// WAV frames per message, 1 to 1000000; default 1024.
    #[serde(default = "replay_trial::default_audio_batch")]
    #[schemars(range(min = 1, max = 1000000))]
    pub audio_batch: usize,
}

fn default_spacing() -> f64 {
    1.0
}

/// The trial folders to play and the streams every one of them has.
struct Plan {
    trials: Vec<PathBuf>,
    streams: Vec<String>,
}

fn trial_folders(dataset: &Path) -> Result<Vec<PathBuf>, ParamError> {
    let entries = std::fs::read_dir(dataset).map_err(|e| {
        ParamError::field(
            "path",
            format!("cannot read the dataset folder {}: {e}", dataset.display()),
        )
    })?;
    let mut found: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    found.sort();
    Ok(found)
}

fn plan(params: &Params) -> Result<Plan, ParamError> {
    let mut loaded = Vec::new();
    for dir in trial_folders(&params.path)? {
        let trial = Trial::load(&dir).map_err(|e| ParamError::field("path", format!("{e:#}")))?;
        if !trial.csv_streams.is_empty() || !trial.wav_streams.is_empty() {
            loaded.push(trial);
        }
    }
    if let Some(wanted) = &params.trials {
        let names: Vec<String> = loaded.iter().map(trial_name).collect();
        if let Some(missing) = wanted.iter().find(|w| !names.contains(w)) {
            return Err(ParamError::field(
                "trials",
                format!(
                    "{} has no trial `{missing}`; it has: {}",
                    params.path.display(),
                    names.join(", ")
                ),
            ));
        }
        loaded.retain(|t| wanted.contains(&trial_name(t)));
    }
    let Some(first) = loaded.first() else {
        return Err(ParamError::field(
            "path",
            format!(
                "{} holds no trial folder (a subfolder with CSV or WAV streams)",
                params.path.display()
            ),
        ));
    };
    let streams = params.streams.clone().unwrap_or_else(|| {
        first
            .csv_streams
            .iter()
            .chain(&first.wav_streams)
            .cloned()
            .collect()
    });
    for trial in &loaded {
        let has = |s: &String| trial.csv_streams.contains(s) || trial.wav_streams.contains(s);
        if let Some(missing) = streams.iter().find(|s| !has(s)) {
            return Err(ParamError::field(
                if params.streams.is_some() {
                    "streams"
                } else {
                    "path"
                },
                format!(
                    "trial {} has no stream `{missing}` (no {missing}.csv or {missing}.wav), which {}",
                    trial.dir.display(),
                    if params.streams.is_some() {
                        "`streams` asks for".to_owned()
                    } else {
                        format!("the first trial {} has", first.dir.display())
                    }
                ),
            ));
        }
    }
    Ok(Plan {
        trials: loaded.into_iter().map(|t| t.dir).collect(),
        streams,
    })
}

fn trial_name(trial: &Trial) -> String {
    folder_name(&trial.dir)
}

fn folder_name(dir: &Path) -> String {
    dir.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// The trial being played.
struct Playing {
    name: String,
    node: ReplayTrialNode,
    out: Outputs,
    /// Dataset time of the trial's time 0, ns.
    offset_ns: i64,
    /// Latest shifted sample time sent, ns.
    last_ns: Option<i64>,
}

/// The `replay.dataset` node.
pub struct ReplayDatasetNode {
    params: Params,
    plan: Plan,
    ctx: BuildContext,
    next_trial: usize,
    playing: Option<Playing>,
    /// Dataset time at which the next trial starts, ns.
    next_offset_ns: i64,
    /// The previous trial's name and last time, for the gap before the next one.
    previous: Option<(String, i64)>,
    samples: u64,
}

impl ReplayDatasetNode {
    fn trials_port(&self) -> usize {
        self.plan.streams.len()
    }

    fn start_trial(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        let dir = self.plan.trials[self.next_trial].clone();
        self.next_trial += 1;
        let params = replay_trial::Params {
            path: dir.clone(),
            streams: Some(self.plan.streams.clone()),
            pace: self.params.pace,
            batch: self.params.batch,
            audio_batch: self.params.audio_batch,
        };
        let ports = ReplayTrialNode::outputs_for(&params).unwrap_or_default();
        let mut node = ReplayTrialNode::build(params, &self.ctx)
            .map_err(|e| anyhow::anyhow!("trial {}: {e}", dir.display()))?;
        let mut trial_out = Outputs::collecting_declared(&ports);
        node.start(&mut trial_out)?;
        let name = folder_name(&dir);
        if let Some((from, last_ns)) = self.previous.take() {
            for port in 0..self.plan.streams.len() {
                out.send(
                    port,
                    Message::new(
                        self.plan.streams[port].clone(),
                        Body::Gap(Gap {
                            from_ns: last_ns,
                            to_ns: self.next_offset_ns,
                            reason: format!("trial boundary: {from} ended, {name} starts"),
                        }),
                    ),
                );
            }
        }
        tracing::info!(trial = %name, "playing");
        self.playing = Some(Playing {
            name,
            node,
            out: trial_out,
            offset_ns: self.next_offset_ns,
            last_ns: None,
        });
        Ok(())
    }

    /// The trial ended: its segment on `trials`, and where the next one starts.
    fn end_trial(&mut self, out: &mut Outputs, trial: Playing) {
        let last = trial.last_ns.unwrap_or(trial.offset_ns);
        out.send(
            self.trials_port(),
            Message::new(
                "trials",
                Body::Segment(Segment {
                    start_ns: trial.offset_ns,
                    end_ns: last,
                    start_index: 0,
                    end_index: 0,
                    label: trial.name.clone(),
                }),
            ),
        );
        let spacing = (self.params.spacing_s * 1e9).round() as i64;
        self.next_offset_ns = last.max(trial.offset_ns) + spacing.max(1);
        self.previous = Some((trial.name, last));
    }
}

impl NodeKind for ReplayDatasetNode {
    type Params = Params;
    const KIND: &'static str = "replay.dataset";
    const SUMMARY: &'static str = "Plays every trial of a dataset folder one after another on one clock, a gap between trials, and each trial's span on port `trials`.";
    const INPUTS: &'static [InputPort] = &[];
    const OUTPUTS: &'static [OutputPort] = &[];
    const OUTPUTS_FROM_PARAMS: bool = true;

    fn outputs_for(params: &Params) -> Option<Vec<DeclaredOutput>> {
        // Unknown when the folder cannot be read: `build` reports why, not the wirings.
        let plan = plan(params).ok()?;
        let mut ports: Vec<DeclaredOutput> = plan
            .streams
            .into_iter()
            .map(|port| DeclaredOutput {
                port,
                kind: MessageKind::Samples,
            })
            .collect();
        ports.push(DeclaredOutput {
            port: "trials".into(),
            kind: MessageKind::Segments,
        });
        Some(ports)
    }

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        if !(params.spacing_s.is_finite() && (0.0..=3600.0).contains(&params.spacing_s)) {
            return Err(ParamError::field(
                "spacing_s",
                "must be between 0 and 3600 seconds",
            ));
        }
        let plan = plan(&params)?;
        if let Some(port) = plan.streams.iter().find(|s| *s == "trials") {
            return Err(ParamError::field(
                "streams",
                format!(
                    "a stream named `{port}` would clash with the `trials` port; rename the file"
                ),
            ));
        }
        Ok(ReplayDatasetNode {
            params,
            plan,
            ctx: ctx.clone(),
            next_trial: 0,
            playing: None,
            next_offset_ns: 0,
            previous: None,
            samples: 0,
        })
    }
}

impl Node for ReplayDatasetNode {
    fn produce(&mut self, out: &mut Outputs) -> Result<Flow, NodeError> {
        if self.playing.is_none() {
            if self.next_trial == self.plan.trials.len() {
                return Ok(Flow::Finished);
            }
            self.start_trial(out)?;
        }
        let trial = self.playing.as_mut().expect("a trial is playing");
        let flow = trial.node.produce(&mut trial.out)?;
        if let Some(e) = trial.out.take_error() {
            return Err(e.context(format!("trial {}", trial.name)));
        }
        for port in 0..self.plan.streams.len() {
            for mut msg in trial.out.take(port) {
                match &mut msg.body {
                    Body::Samples(s) => {
                        s.timestamps_ns
                            .iter_mut()
                            .for_each(|t| *t += trial.offset_ns);
                        if let Some(&last) = s.timestamps_ns.last() {
                            trial.last_ns = Some(trial.last_ns.map_or(last, |l| l.max(last)));
                        }
                        self.samples += s.len() as u64;
                    }
                    Body::Gap(g) => {
                        g.from_ns += trial.offset_ns;
                        g.to_ns += trial.offset_ns;
                    }
                    _ => {}
                }
                out.send(port, msg);
            }
        }
        if flow == Flow::Finished {
            let trial = self.playing.take().expect("a trial is playing");
            self.end_trial(out, trial);
        }
        Ok(Flow::Continue)
    }

    /// Whole trials played, plus the share of the one playing.
    fn progress(&self) -> Option<f64> {
        let trials = self.plan.trials.len();
        if trials == 0 {
            return Some(1.0);
        }
        let playing = self
            .playing
            .as_ref()
            .map_or(Some(0.0), |p| p.node.progress())?;
        let done = self.next_trial as f64 - f64::from(u8::from(self.playing.is_some()));
        Some(((done + playing) / trials as f64).min(1.0))
    }

    fn summary(&self) -> Option<String> {
        Some(format!(
            "sent {} samples of {} trials from {}",
            self.samples,
            self.next_trial,
            self.params.path.display()
        ))
    }
}
