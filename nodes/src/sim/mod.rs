//! Simulated demonstrations as live sources: one node kind per task, each a thin adapter over
//! [`crate::maths::simulate`] that plays the simulated trial's streams on ports named after
//! them, in time order, fast or at the pace of the demonstration.

pub mod bimanual_bottle;
pub mod bottle_lid;
pub mod peg_in_hole;

use std::collections::VecDeque;
use std::marker::PhantomData;

use segflow::message::{now_ns, seconds_to_ns};
use segflow::prelude::*;

use crate::maths::simulate::{self, Demonstrator};
use crate::replay::{Pace, Pacer};

/// What distinguishes the three kinds.
pub trait Task: Send + 'static {
    /// The simulator's task name.
    const TASK: &'static str;
    /// `sim.<task>`.
    const KIND: &'static str;
    /// One sentence.
    const SUMMARY: &'static str;
    /// One port per stream, in the simulator's stream order.
    const OUTPUTS: &'static [OutputPort];
}

/// The ports of the tool tasks.
const TOOL_OUTPUTS: [OutputPort; 2] = [
    OutputPort {
        name: "ft",
        kind: segflow::MessageKind::Samples,
        doc: "fx[N] fy[N] fz[N] mx[Nm] my[Nm] mz[Nm], every 8 ms",
    },
    OutputPort {
        name: "pose",
        kind: segflow::MessageKind::Samples,
        doc: "px[m] py[m] pz[m] roll[rad] pitch[rad] yaw[rad], every 8 ms",
    },
];

/// Parameters of every `sim.*` kind.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Seed of the randomness; default 0.
    #[serde(default)]
    pub seed: u64,
    /// Which trial of that seed (as `segflow simulate` numbers them from 0); default 0.
    #[serde(default)]
    pub trial: u64,
    /// The demonstrator preset: `A` (default), `B` (slower, harder) or `C` (quicker,
    /// lighter, less consistent).
    #[serde(default = "default_demonstrator")]
    pub demonstrator: String,
    /// `fast` (default) or `recorded` (the demonstration's own pace).
    #[serde(default)]
    pub pace: Pace,
    /// Samples per message for the sensor streams, 1 to 1000000; default 64.
    #[serde(default = "default_batch")]
    #[schemars(range(min = 1, max = 1000000))]
    pub batch: usize,
    /// Samples per message for audio, 1 to 1000000; default 1024.
    #[serde(default = "default_audio_batch")]
    #[schemars(range(min = 1, max = 1000000))]
    pub audio_batch: usize,
}

fn default_demonstrator() -> String {
    "A".into()
}
fn default_batch() -> usize {
    64
}
fn default_audio_batch() -> usize {
    1024
}

/// A `sim.*` node.
pub struct SimSource<T> {
    params: Params,
    demonstrator: Demonstrator,
    /// Batches still to send: (time of the first sample, port, stream, batch).
    queue: VecDeque<(i64, usize, String, Samples)>,
    pacer: Pacer,
    held: Option<(usize, String)>,
    sent: u64,
    task: PhantomData<T>,
}

/// Cuts one stream into batches on `port`.
fn batches(
    port: usize,
    name: &str,
    channels: Vec<Channel>,
    times: &[f64],
    values: &[f64],
    batch: usize,
    out: &mut Vec<(i64, usize, String, Samples)>,
) {
    let channels: std::sync::Arc<[Channel]> = channels.into();
    let width = channels.len();
    for (k, chunk) in times.chunks(batch).enumerate() {
        let start = k * batch;
        let timestamps_ns: Vec<i64> = chunk.iter().map(|&t| seconds_to_ns(t)).collect();
        out.push((
            timestamps_ns[0],
            port,
            name.to_owned(),
            Samples {
                recv_time_ns: 0,
                channels: channels.clone(),
                timestamps_ns,
                values: values[start * width..(start + chunk.len()) * width].to_vec(),
            },
        ));
    }
}

impl<T: Task> NodeKind for SimSource<T> {
    type Params = Params;
    const KIND: &'static str = T::KIND;
    const SUMMARY: &'static str = T::SUMMARY;
    const INPUTS: &'static [segflow::InputPort] = &[];
    const OUTPUTS: &'static [OutputPort] = T::OUTPUTS;

    fn build(params: Params, _ctx: &BuildContext) -> Result<Self, ParamError> {
        let demonstrator = Demonstrator::preset(&params.demonstrator).ok_or_else(|| {
            ParamError::field(
                "demonstrator",
                format!(
                    "unknown preset `{}`; the presets are A, B and C",
                    params.demonstrator
                ),
            )
        })?;
        for (field, v) in [("batch", params.batch), ("audio_batch", params.audio_batch)] {
            if v == 0 {
                return Err(ParamError::field(field, "must be at least 1"));
            }
        }
        Ok(SimSource {
            params,
            demonstrator,
            queue: VecDeque::new(),
            pacer: Pacer::default(),
            held: None,
            sent: 0,
            task: PhantomData,
        })
    }
}

impl<T: Task> Node for SimSource<T> {
    fn start(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        let sim = simulate::simulate(
            T::TASK,
            &self.demonstrator,
            self.params.seed,
            self.params.trial,
        )?;
        let mut all = Vec::new();
        for s in &sim.streams {
            let port = T::OUTPUTS
                .iter()
                .position(|p| p.name == s.name)
                .expect("a port per stream");
            batches(
                port,
                &s.name,
                s.channels.clone(),
                &s.times,
                &s.values,
                self.params.batch,
                &mut all,
            );
        }
        for a in &sim.audio {
            let port = T::OUTPUTS
                .iter()
                .position(|p| p.name == a.name)
                .expect("a port per stream");
            let times: Vec<f64> = (0..a.samples.len())
                .map(|k| a.start + k as f64 / f64::from(a.rate))
                .collect();
            let values: Vec<f64> = a.samples.iter().map(|&v| f64::from(v)).collect();
            batches(
                port,
                &a.name,
                vec![Channel::new("ch1", "")],
                &times,
                &values,
                self.params.audio_batch,
                &mut all,
            );
        }
        // Stable: streams keep their order at equal times.
        all.sort_by_key(|b| b.0);
        self.queue = all.into();
        Ok(())
    }

    fn produce(&mut self, out: &mut Outputs) -> Result<Flow, NodeError> {
        let (port, stream, mut batch) = match (self.held.take(), self.pacer.held()) {
            (Some((port, stream)), Some(batch)) => (port, stream, batch),
            _ => match self.queue.pop_front() {
                Some((_, port, stream, batch)) => (port, stream, batch),
                None => return Ok(Flow::Finished),
            },
        };
        batch.recv_time_ns = now_ns();
        match self.pacer.due(self.params.pace, batch) {
            Some(batch) => {
                self.sent += batch.len() as u64;
                out.send_samples(port, &stream, batch);
            }
            None => self.held = Some((port, stream)),
        }
        Ok(Flow::Continue)
    }

    fn summary(&self) -> Option<String> {
        Some(format!(
            "simulated {} trial {} (seed {}, demonstrator {}): sent {} samples",
            T::TASK,
            self.params.trial,
            self.params.seed,
            self.demonstrator.name,
            self.sent
        ))
    }
}
