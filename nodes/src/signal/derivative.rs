//! `signal.derivative`: time derivative per channel, in units per second, from the timestamps.

use std::sync::Arc;

use segflow::prelude::*;

use crate::batch::{Rows, check_width};
use crate::maths::derivative::{Derivative, Window};

/// How the derivative is taken.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// (x_i − x_{i−1}) / (t_i − t_{i−1}): no lag.
    #[default]
    Backward,
    /// The parabola through the samples before and after: one sample of lag.
    Central,
    /// Savitzky-Golay: a least-squares polynomial of `order` over `half_width` samples on
    /// each side, on the real sample times; `half_width` samples of lag.
    SavitzkyGolay,
}

/// Parameters of `signal.derivative`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// `backward` (default), `central` or `savitzky_golay`.
    #[serde(default)]
    pub method: Method,
    /// Savitzky-Golay: samples on each side, 1 to 50; default 3.
    #[serde(default = "default_half_width")]
    #[schemars(range(min = 1, max = 50))]
    pub half_width: usize,
    /// Savitzky-Golay: polynomial order, 1 to 6 and at most 2 · half_width; default 2.
    #[serde(default = "default_order")]
    #[schemars(range(min = 1, max = 6))]
    pub order: usize,
    /// A longer pause between samples, in seconds, starts afresh: no derivative spans it;
    /// default 0.25.
    #[serde(default = "default_max_gap")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub max_gap_s: f64,
}

fn default_half_width() -> usize {
    3
}

fn default_order() -> usize {
    2
}

fn default_max_gap() -> f64 {
    0.25
}

/// The `signal.derivative` node.
pub struct DerivativeNode {
    id: String,
    derivative: Derivative,
    width: Option<usize>,
    channels: Option<Arc<[Channel]>>,
    stream: String,
    rows: Rows,
    seen: u64,
}

const OUT: usize = 0;

impl NodeKind for DerivativeNode {
    type Params = Params;
    const KIND: &'static str = "signal.derivative";
    const SUMMARY: &'static str = "Time derivative per channel in units per second, from the timestamps (backward, central or Savitzky-Golay; uneven sampling is exact).";
    const INPUTS: &'static [InputPort] = &[InputPort::new(
        "input",
        &[MessageKind::Samples],
        "the stream to differentiate",
    )];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "the derivative, same channels, units per second; a sample out for every sample in (the last ones at the end of a run or of the stream); NaN where the window holds a NaN",
    }];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        if !params.max_gap_s.is_finite() {
            return Err(ParamError::field(
                "max_gap_s",
                "must be a finite duration in seconds",
            ));
        }
        let window = match params.method {
            Method::Backward => Window::BACKWARD,
            Method::Central => Window::CENTRAL,
            Method::SavitzkyGolay => {
                if params.order > 2 * params.half_width {
                    return Err(ParamError::field(
                        "order",
                        format!(
                            "a polynomial of order {} needs at least {} samples; the window has 2 · half_width + 1 = {}",
                            params.order,
                            params.order + 1,
                            2 * params.half_width + 1
                        ),
                    ));
                }
                Window::savitzky_golay(params.half_width, params.order)
            }
        };
        Ok(DerivativeNode {
            id: ctx.node_id.clone(),
            derivative: Derivative::new(window, (params.max_gap_s * 1e9) as i64),
            width: None,
            channels: None,
            stream: String::new(),
            rows: Rows::default(),
            seen: 0,
        })
    }
}

/// `N` becomes `N/s`; no unit becomes `1/s`.
fn per_second(channels: &[Channel]) -> Arc<[Channel]> {
    channels
        .iter()
        .map(|c| {
            let unit = if c.unit.is_empty() {
                "1".to_owned()
            } else {
                c.unit.clone()
            };
            Channel::new(c.name.clone(), format!("{unit}/s"))
        })
        .collect()
}

impl DerivativeNode {
    fn send(&mut self, out: &mut Outputs, recv_time_ns: i64) {
        if let Some(channels) = &self.channels {
            self.rows
                .send(out, OUT, &self.stream, channels, recv_time_ns);
        }
    }
}

impl Node for DerivativeNode {
    fn process(&mut self, _input: usize, msg: Message, out: &mut Outputs) -> Result<(), NodeError> {
        let rows = &mut self.rows;
        let mut emit = |t: i64, v: &[f64]| rows.push(t, v);
        match &msg.body {
            Body::Samples(s) => {
                check_width(&mut self.width, &self.id, s.channels.len())?;
                if self.channels.is_none() {
                    self.channels = Some(per_second(&s.channels));
                    self.stream = msg.stream.clone();
                }
                for (t, row) in s.rows() {
                    self.derivative.push(t, row, &mut emit);
                }
                self.seen += s.len() as u64;
                self.send(out, s.recv_time_ns);
            }
            Body::Gap(_) => {
                // Nothing spans a hole: the run ends here, and the gap goes on.
                self.derivative.flush(&mut emit);
                self.send(out, segflow::message::now_ns());
                out.send(OUT, msg);
            }
            _ => out.send(OUT, msg),
        }
        Ok(())
    }

    fn finish(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        let rows = &mut self.rows;
        self.derivative.flush(&mut |t, v| rows.push(t, v));
        self.send(out, segflow::message::now_ns());
        Ok(())
    }

    fn summary(&self) -> Option<String> {
        let dropped = self.derivative.dropped();
        let note = if dropped > 0 {
            format!("; {dropped} samples dropped (time not after the previous one)")
        } else {
            String::new()
        };
        Some(format!(
            "{} samples in, {} out{note}",
            self.seen, self.rows.sent
        ))
    }
}
