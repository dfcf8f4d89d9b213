//! `features.dft`: sliding-window DFT magnitudes of the lowest frequencies (paper 001 §5 keeps
//! ten of the audio), one output sample per window at the time of its middle sample.

use std::sync::Arc;

use segflow::prelude::*;

use crate::batch::{Rows, check_width};
use crate::maths::dft::{SlidingDft, Taper};
use crate::period::{ByPeriod, samples_in, shown};

/// Parameters of `features.dft`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Seconds per window, > 0 (2 to 1048576 samples); default 0.064.
    #[serde(default = "default_window")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub window_s: f64,
    /// Seconds from one window to the next, > 0 (at least one sample); default half the
    /// window.
    #[serde(default)]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub hop_s: Option<f64>,
    /// Coefficients kept, the lowest frequencies from 0 (DC) up, at most (samples per
    /// window) / 2 + 1; default 10.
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

fn default_window() -> f64 {
    0.064
}

/// The longest window, in samples.
const MAX_WINDOW: usize = 1 << 20;

fn default_coefficients() -> usize {
    10
}

/// The `features.dft` node.
pub struct DftNode {
    id: String,
    params: Params,
    dft: ByPeriod<SlidingDft>,
    stream: Stream,
}

/// What the node sends and counts, apart from the transform.
struct Stream {
    keep: usize,
    width: Option<usize>,
    channels: Option<Arc<[Channel]>>,
    name: String,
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
        for (name, v) in [("window_s", Some(params.window_s)), ("hop_s", params.hop_s)] {
            if v.is_some_and(|v| !v.is_finite()) {
                return Err(ParamError::field(
                    name,
                    "must be a finite duration in seconds",
                ));
            }
        }
        Ok(DftNode {
            id: ctx.node_id.clone(),
            dft: ByPeriod::learning(),
            stream: Stream {
                keep: params.coefficients,
                width: None,
                channels: None,
                name: String::new(),
                last_t: None,
                max_gap_ns: (params.max_gap_s * 1e9) as i64,
                dropped: 0,
                rows: Rows::default(),
            },
            params,
        })
    }
}

impl DftNode {
    /// The transform for the input's sample period (the shortest window that holds the
    /// coefficients when the input has no period).
    fn transform(
        id: &str,
        params: &Params,
        period_s: Option<f64>,
    ) -> Result<SlidingDft, NodeError> {
        let fewest = (2 * params.coefficients).saturating_sub(2).max(2);
        let (window, hop) = match period_s {
            Some(p) => {
                let window = samples_in(params.window_s, p, 1);
                (
                    window,
                    params
                        .hop_s
                        .map_or(window / 2, |h| samples_in(h, p, 1))
                        .max(1),
                )
            }
            None => (fewest, 1),
        };
        if !(2..=MAX_WINDOW).contains(&window) {
            anyhow::bail!(
                "node `{id}`: window_s = {} s is {window} samples at this input's sample period ({} s); a window holds 2 to {MAX_WINDOW}",
                params.window_s,
                shown(period_s.unwrap_or(f64::NAN))
            );
        }
        if params.coefficients > window / 2 + 1 {
            anyhow::bail!(
                "node `{id}`: window_s = {} s is {window} samples at this input's sample period ({} s), which give {} coefficients (samples / 2 + 1), not the {} asked for; give window_s of at least {} s or fewer coefficients",
                params.window_s,
                shown(period_s.unwrap_or(f64::NAN)),
                window / 2 + 1,
                params.coefficients,
                shown(fewest as f64 * period_s.unwrap_or(f64::NAN))
            );
        }
        Ok(SlidingDft::new(
            window,
            hop,
            params.coefficients,
            params.taper,
        ))
    }
}

impl Stream {
    /// Transforms one message (a gap starts the windows afresh) and sends what is ready.
    fn handle(
        &mut self,
        id: &str,
        dft: &mut SlidingDft,
        msg: Message,
        out: &mut Outputs,
    ) -> Result<(), NodeError> {
        match &msg.body {
            Body::Samples(s) => {
                check_width(&mut self.width, id, s.channels.len())?;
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
                if self.name.is_empty() {
                    self.name = msg.stream.clone();
                }
                let rows = &mut self.rows;
                for (t, row) in s.rows() {
                    // Windows count samples, so a sample out of order is dropped.
                    if self.last_t.is_some_and(|last| t <= last) {
                        self.dropped += 1;
                        continue;
                    }
                    if self.last_t.is_some_and(|last| t - last > self.max_gap_ns) {
                        dft.restart();
                    }
                    self.last_t = Some(t);
                    dft.push(t, row, &mut |t, m| rows.push(t, m));
                }
                rows.send(out, OUT, &self.name, channels, s.recv_time_ns);
            }
            Body::Gap(_) => {
                // No window spans a hole.
                dft.restart();
                out.send(OUT, msg);
            }
            _ => out.send(OUT, msg),
        }
        Ok(())
    }
}

impl Node for DftNode {
    fn process(&mut self, _input: usize, msg: Message, out: &mut Outputs) -> Result<(), NodeError> {
        self.dft.process(
            msg,
            |period| Self::transform(&self.id, &self.params, Some(period)),
            |dft, msg| self.stream.handle(&self.id, dft, msg, out),
        )
    }

    fn finish(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        // A short input: what was held goes through now, with the period it showed.
        self.dft.finish(
            |period| Self::transform(&self.id, &self.params, period),
            |dft, msg| self.stream.handle(&self.id, dft, msg, out),
        )
    }

    fn summary(&self) -> Option<String> {
        let note = if self.stream.dropped > 0 {
            format!(
                "; {} samples dropped (time not after the previous one)",
                self.stream.dropped
            )
        } else {
            String::new()
        };
        Some(format!("{} windows{note}", self.stream.rows.sent))
    }
}
