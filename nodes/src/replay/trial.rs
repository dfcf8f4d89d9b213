//! `replay.trial`: plays a whole trial folder, one output port per stream (`ft.csv` on port
//! `ft`, `audio.wav` on `audio`), all streams interleaved in time order, fast or at recorded
//! speed.

use std::collections::VecDeque;
use std::path::PathBuf;

use segflow::prelude::*;

use super::csv::{self as replay_csv, ReplayCsvNode};
use super::wav::{self as replay_wav, ReplayWavNode};
use super::{Pace, Pacer};
use crate::dataset::Trial;

/// Parameters of `replay.trial`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// The trial folder (CSV and WAV streams, optional `trial.toml` and `labels.toml`).
    #[schemars(extend("x-segflow-file" = "reads"))]
    pub path: PathBuf,
    /// The streams to play, each on the output port of its name; default every stream in the
    /// folder.
    #[serde(default)]
    pub streams: Option<Vec<String>>,
    /// `fast` or `recorded`; default `fast`.
    #[serde(default)]
    pub pace: Pace,
    /// CSV samples per message, 1 to 1000000; default 64.
    #[serde(default = "default_batch")]
    #[schemars(range(min = 1, max = 1000000))]
    pub batch: usize,
    /// WAV frames per message, 1 to 1000000; default 1024.
    #[serde(default = "default_audio_batch")]
    #[schemars(range(min = 1, max = 1000000))]
    pub audio_batch: usize,
}

pub(super) fn default_batch() -> usize {
    64
}
pub(super) fn default_audio_batch() -> usize {
    1024
}

/// The trial's streams the parameters ask for: CSV ones, then WAV ones.
fn chosen_streams(params: &Params) -> Result<(Vec<String>, Vec<String>), ParamError> {
    let trial =
        Trial::load(&params.path).map_err(|e| ParamError::field("path", format!("{e:#}")))?;
    let Some(wanted) = &params.streams else {
        return Ok((trial.csv_streams, trial.wav_streams));
    };
    let (mut csv, mut wav) = (Vec::new(), Vec::new());
    for name in wanted {
        if trial.csv_streams.contains(name) {
            csv.push(name.clone());
        } else if trial.wav_streams.contains(name) {
            wav.push(name.clone());
        } else {
            let have: Vec<&str> = trial
                .csv_streams
                .iter()
                .chain(&trial.wav_streams)
                .map(String::as_str)
                .collect();
            return Err(ParamError::field(
                "streams",
                format!(
                    "{} has no stream `{name}` (no {name}.csv or {name}.wav); it has: {}",
                    params.path.display(),
                    have.join(", ")
                ),
            ));
        }
    }
    Ok((csv, wav))
}

/// One stream being played: its replay node, and what it produced but was not yet sent.
struct Player {
    port: usize,
    name: String,
    node: Box<dyn Node>,
    out: Outputs,
    queue: VecDeque<Message>,
    finished: bool,
}

impl Player {
    /// Makes sure a message is queued unless the stream has ended.
    fn fill(&mut self) -> Result<(), NodeError> {
        while self.queue.is_empty() && !self.finished {
            self.finished = self.node.produce(&mut self.out)? == Flow::Finished;
            if let Some(e) = self.out.take_error() {
                return Err(e);
            }
            self.queue.extend(self.out.take(0));
        }
        Ok(())
    }

    /// The time that orders this stream's next message (gaps first).
    fn next_time(&self) -> Option<i64> {
        self.queue.front().map(|m| match &m.body {
            Body::Samples(s) => s.timestamps_ns.first().copied().unwrap_or(i64::MIN),
            _ => i64::MIN,
        })
    }
}

/// The `replay.trial` node.
pub struct ReplayTrialNode {
    params: Params,
    players: Vec<Player>,
    pacer: Pacer,
    /// The port of the batch the pacer holds.
    held_port: usize,
    sent: Vec<u64>,
}

impl NodeKind for ReplayTrialNode {
    type Params = Params;
    const KIND: &'static str = "replay.trial";
    const SUMMARY: &'static str = "Plays a trial folder, one output port per stream (ft, pose, audio, …), interleaved in time, fast or at recorded speed.";
    const INPUTS: &'static [segflow::InputPort] = &[];
    const OUTPUTS: &'static [OutputPort] = &[];
    const OUTPUTS_FROM_PARAMS: bool = true;

    fn outputs_for(params: &Params) -> Option<Vec<DeclaredOutput>> {
        // Unknown when the folder cannot be read: `build` reports why, not the wirings.
        let (csv, wav) = chosen_streams(params).ok()?;
        Some(
            csv.into_iter()
                .chain(wav)
                .map(|port| DeclaredOutput {
                    port,
                    kind: MessageKind::Samples,
                })
                .collect(),
        )
    }

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        let (csv, wav) = chosen_streams(&params)?;
        let mut players = Vec::new();
        let mut add = |name: &str, node: Box<dyn Node>, outputs: &[OutputPort]| {
            players.push(Player {
                port: players.len(),
                name: name.to_owned(),
                node,
                out: Outputs::collecting(outputs),
                queue: VecDeque::new(),
                finished: false,
            })
        };
        for name in csv {
            let p = replay_csv::Params {
                path: params.path.join(format!("{name}.csv")),
                stream: Some(name.clone()),
                pace: Pace::Fast,
                batch: params.batch,
            };
            add(
                &name,
                Box::new(ReplayCsvNode::build(p, ctx)?),
                ReplayCsvNode::OUTPUTS,
            );
        }
        for name in wav {
            let p = replay_wav::Params {
                path: params.path.join(format!("{name}.wav")),
                stream: Some(name.clone()),
                start_s: None,
                pace: Pace::Fast,
                batch: params.audio_batch,
            };
            add(
                &name,
                Box::new(ReplayWavNode::build(p, ctx)?),
                ReplayWavNode::OUTPUTS,
            );
        }
        if players.is_empty() {
            return Err(ParamError::field(
                "path",
                format!("{} has no CSV or WAV stream to play", params.path.display()),
            ));
        }
        let sent = vec![0; players.len()];
        Ok(ReplayTrialNode {
            params,
            players,
            pacer: Pacer::default(),
            held_port: 0,
            sent,
        })
    }
}

impl Node for ReplayTrialNode {
    fn start(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        for p in &mut self.players {
            p.node.start(out)?;
        }
        Ok(())
    }

    fn produce(&mut self, out: &mut Outputs) -> Result<Flow, NodeError> {
        let (port, body) = if let Some(held) = self.pacer.held() {
            (self.held_port, Body::Samples(held))
        } else {
            for p in &mut self.players {
                p.fill()?;
            }
            let Some(next) = self
                .players
                .iter_mut()
                .filter(|p| !p.queue.is_empty())
                .min_by_key(|p| p.next_time())
            else {
                return Ok(Flow::Finished);
            };
            (next.port, next.queue.pop_front().expect("not empty").body)
        };
        let stream = self.players[port].name.clone();
        match body {
            Body::Samples(batch) => {
                if let Some(batch) = self.pacer.due(self.params.pace, batch) {
                    self.sent[port] += batch.len() as u64;
                    out.send_samples(port, &stream, batch);
                } else {
                    self.held_port = port;
                }
            }
            body => out.send(port, Message::new(stream, body)),
        }
        Ok(Flow::Continue)
    }

    fn finish(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        // Stopped while a batch waited for its time: what was due goes out.
        if let Some(batch) = self.pacer.due_now() {
            let port = self.held_port;
            self.sent[port] += batch.len() as u64;
            let stream = self.players[port].name.clone();
            out.send_samples(port, &stream, batch);
        }
        Ok(())
    }

    /// The least advanced stream's share: the trial ends with it.
    fn progress(&self) -> Option<f64> {
        self.players
            .iter()
            .map(|p| match p.finished && p.queue.is_empty() {
                true => Some(1.0),
                false => p.node.progress(),
            })
            .try_fold(1.0f64, |least, p| p.map(|p| least.min(p)))
    }

    fn summary(&self) -> Option<String> {
        let parts: Vec<String> = self
            .players
            .iter()
            .map(|p| format!("{} {}", self.sent[p.port], p.name))
            .collect();
        Some(format!(
            "sent {} samples from {}",
            parts.join(", "),
            self.params.path.display()
        ))
    }
}
