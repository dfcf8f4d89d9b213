//! `features.dft`: sliding-window DFT magnitudes of the lowest frequencies (paper 001 §5 keeps
//! ten of the audio), one output sample per window at the time of its middle sample.

use std::sync::Arc;

use segflow::prelude::*;

use crate::batch::{Rows, check_width};
use crate::maths::dft::{SlidingDft, Taper};

/// Parameters of `features.dft`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Samples per window, 2 to 1048576; default 256.
    #[serde(default = "default_window")]
    #[schemars(range(min = 2, max = 1048576))]
    pub window: usize,
    /// Samples from one window to the next, ≥ 1; default half the window.
    #[serde(default)]
    #[schemars(range(min = 1))]
    pub hop: Option<usize>,
    /// Coefficients kept, the lowest frequencies from 0 (DC) up, at most window / 2 + 1;
    /// default 10.
    #[serde(default = "default_coefficients")]
    #[schemars(range(min = 1))]
    pub coefficients: usize,
    /// Taper applied to each window: `hann` (default), `hamming`, `blackman`, `rectangular`.
    #[serde(default)]
    pub taper: Taper,
    /// A longer pause between samples, in seconds, starts the windows afresh (as a gap
    /// message does): no window spans it; default 0.1.
    #[serde(default = "default_max_gap")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub max_gap_s: f64,
}

fn default_max_gap() -> f64 {
    0.1
}

fn default_window() -> usize {
    256
}

fn default_coefficients() -> usize {
    10
}

/// The `features.dft` node.
pub struct DftNode {
    id: String,
    keep: usize,
    dft: SlidingDft,
    width: Option<usize>,
    channels: Option<Arc<[Channel]>>,
    stream: String,
    last_t: Option<i64>,
    max_gap_ns: i64,
    dropped: u64,
    rows: Rows,
}

const OUT: usize = 0;

impl NodeKind for DftNode {
    type Params = Params;
    const KIND: &'static str = "features.dft";
    const SUMMARY: &'static str = "Sliding-window DFT: magnitudes of the lowest-frequency coefficients of each channel, one sample per window.";
    const INPUTS: &'static [InputPort] = &[InputPort::new(
        "input",
        &[MessageKind::Samples],
        "the stream to transform (audio)",
    )];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "per window, at its middle sample's time: `<channel>_f<k>` = |X_k| for k = 0 .. coefficients, unnormalised like numpy.fft.rfft; NaN for a window holding a NaN",
    }];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        if !params.max_gap_s.is_finite() {
            return Err(ParamError::field(
                "max_gap_s",
                "must be a finite duration in seconds",
            ));
        }
        if params.coefficients > params.window / 2 + 1 {
            return Err(ParamError::field(
                "coefficients",
                format!(
                    "a window of {} samples has {} coefficients (window / 2 + 1)",
                    params.window,
                    params.window / 2 + 1
                ),
            ));
        }
        let hop = params.hop.unwrap_or((params.window / 2).max(1));
        Ok(DftNode {
            id: ctx.node_id.clone(),
            keep: params.coefficients,
            dft: SlidingDft::new(params.window, hop, params.coefficients, params.taper),
            width: None,
            channels: None,
            stream: String::new(),
            last_t: None,
            max_gap_ns: (params.max_gap_s * 1e9) as i64,
            dropped: 0,
            rows: Rows::default(),
        })
    }
}

impl Node for DftNode {
    fn process(&mut self, _input: usize, msg: Message, out: &mut Outputs) -> Result<(), NodeError> {
        match &msg.body {
            Body::Samples(s) => {
                check_width(&mut self.width, &self.id, s.channels.len())?;
                let keep = self.keep;
                let channels = self.channels.get_or_insert_with(|| {
                    s.channels
                        .iter()
                        .flat_map(|c| {
                            (0..keep)
                                .map(|k| Channel::new(format!("{}_f{k}", c.name), c.unit.clone()))
                        })
                        .collect()
                });
                if self.stream.is_empty() {
                    self.stream = msg.stream.clone();
                }
                let rows = &mut self.rows;
                for (t, row) in s.rows() {
                    // Windows count samples, so a sample out of order is dropped.
                    if self.last_t.is_some_and(|last| t <= last) {
                        self.dropped += 1;
                        continue;
                    }
                    if self.last_t.is_some_and(|last| t - last > self.max_gap_ns) {
                        self.dft.restart();
                    }
                    self.last_t = Some(t);
                    self.dft.push(t, row, &mut |t, m| rows.push(t, m));
                }
                rows.send(out, OUT, &self.stream, channels, s.recv_time_ns);
            }
            Body::Gap(_) => {
                // No window spans a hole.
                self.dft.restart();
                out.send(OUT, msg);
            }
            _ => out.send(OUT, msg),
        }
        Ok(())
    }

    fn summary(&self) -> Option<String> {
        let note = if self.dropped > 0 {
            format!(
                "; {} samples dropped (time not after the previous one)",
                self.dropped
            )
        } else {
            String::new()
        };
        Some(format!("{} windows{note}", self.rows.sent))
    }
}
