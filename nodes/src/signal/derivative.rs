//! `signal.derivative`: time derivative per channel, in units per second, from the timestamps.

use std::sync::Arc;

use segflow::prelude::*;

use crate::batch::{Rows, check_width};
use crate::maths::derivative::{Derivative, Window};
use crate::period::{ByPeriod, samples_in, shown};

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
    /// Savitzky-Golay: a least-squares polynomial of `order` over `half_width_s` seconds on
    /// each side, on the real sample times; that much lag.
    SavitzkyGolay,
}

/// Parameters of `signal.derivative`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// `backward` (default), `central` or `savitzky_golay`.
    #[serde(default)]
    pub method: Method,
    /// Savitzky-Golay: seconds of samples on each side, > 0 (at least one sample, at most
    /// 1000); default 0.03.
    #[serde(default = "default_half_width")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub half_width_s: f64,
    /// Savitzky-Golay: polynomial order, 1 to 6, below the window's sample count; default 2.
    #[serde(default = "default_order")]
    #[schemars(range(min = 1, max = 6))]
    pub order: usize,
    /// A longer pause between samples, in seconds, starts afresh: no derivative spans it;
    /// default 0.25.
    #[serde(default = "default_max_gap")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub max_gap_s: f64,
}

fn default_half_width() -> f64 {
    0.03
}

/// Savitzky-Golay windows longer than this many samples on a side cost more than they smooth.
const MAX_HALF_WIDTH: usize = 1000;

fn default_order() -> usize {
    2
}

fn default_max_gap() -> f64 {
    0.25
}

/// The `signal.derivative` node.
pub struct DerivativeNode {
    id: String,
    params: Params,
    derivative: ByPeriod<Derivative>,
    stream: Stream,
}

/// What the node sends and counts, apart from the differentiator.
#[derive(Default)]
struct Stream {
    width: Option<usize>,
    channels: Option<Arc<[Channel]>>,
    name: String,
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
        if !params.half_width_s.is_finite() {
            return Err(ParamError::field(
                "half_width_s",
                "must be a finite duration in seconds",
            ));
        }
        let max_gap_ns = (params.max_gap_s * 1e9) as i64;
        let derivative = match params.method {
            Method::Backward => ByPeriod::ready(Derivative::new(Window::BACKWARD, max_gap_ns)),
            Method::Central => ByPeriod::ready(Derivative::new(Window::CENTRAL, max_gap_ns)),
            Method::SavitzkyGolay => ByPeriod::learning(),
        };
        Ok(DerivativeNode {
            id: ctx.node_id.clone(),
            params,
            derivative,
            stream: Stream::default(),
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
    /// The Savitzky-Golay differentiator for the input's sample period (the shortest window
    /// the order allows when the input has no period).
    fn savitzky_golay(
        id: &str,
        params: &Params,
        period_s: Option<f64>,
    ) -> Result<Derivative, NodeError> {
        let fewest = params.order.div_ceil(2).max(1);
        let half_width = period_s.map_or(fewest, |p| samples_in(params.half_width_s, p, 1));
        if half_width > MAX_HALF_WIDTH {
            anyhow::bail!(
                "node `{id}`: half_width_s = {} s is {half_width} samples at this input's sample period; at most {MAX_HALF_WIDTH} are allowed, give a shorter duration",
                params.half_width_s
            );
        }
        if params.order > 2 * half_width {
            anyhow::bail!(
                "node `{id}`: half_width_s = {} s is {half_width} samples on each side at this input's sample period ({} s): {} samples in all, too few for a polynomial of order {}; give half_width_s of at least {} s or a lower order",
                params.half_width_s,
                shown(period_s.unwrap_or(f64::NAN)),
                2 * half_width + 1,
                params.order,
                shown(fewest as f64 * period_s.unwrap_or(f64::NAN))
            );
        }
        Ok(Derivative::new(
            Window::savitzky_golay(half_width, params.order),
            (params.max_gap_s * 1e9) as i64,
        ))
    }
}

impl Stream {
    /// Differentiates one message (a gap ends the run) and sends what is ready.
    fn handle(
        &mut self,
        id: &str,
        derivative: &mut Derivative,
        msg: Message,
        out: &mut Outputs,
    ) -> Result<(), NodeError> {
        let rows = &mut self.rows;
        let mut emit = |t: i64, v: &[f64]| rows.push(t, v);
        match &msg.body {
            Body::Samples(s) => {
                check_width(&mut self.width, id, s.channels.len())?;
                if self.channels.is_none() {
                    self.channels = Some(per_second(&s.channels));
                    self.name = msg.stream.clone();
                }
                for (t, row) in s.rows() {
                    derivative.push(t, row, &mut emit);
                }
                self.seen += s.len() as u64;
                self.send(out, s.recv_time_ns);
            }
            Body::Gap(_) => {
                // Nothing spans a hole: the run ends here, and the gap goes on.
                derivative.flush(&mut emit);
                self.send(out, segflow::message::now_ns());
                out.send(OUT, msg);
            }
            _ => out.send(OUT, msg),
        }
        Ok(())
    }

    fn send(&mut self, out: &mut Outputs, recv_time_ns: i64) {
        if let Some(channels) = &self.channels {
            self.rows.send(out, OUT, &self.name, channels, recv_time_ns);
        }
    }
}

impl Node for DerivativeNode {
    fn process(&mut self, _input: usize, msg: Message, out: &mut Outputs) -> Result<(), NodeError> {
        self.derivative.process(
            msg,
            |period| Self::savitzky_golay(&self.id, &self.params, Some(period)),
            |derivative, msg| self.stream.handle(&self.id, derivative, msg, out),
        )
    }

    fn finish(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        // A short input: what was held goes through now, with the period it showed.
        self.derivative.finish(
            |period| Self::savitzky_golay(&self.id, &self.params, period),
            |derivative, msg| self.stream.handle(&self.id, derivative, msg, out),
        )?;
        if let Some(derivative) = self.derivative.part_mut() {
            let rows = &mut self.stream.rows;
            derivative.flush(&mut |t, v| rows.push(t, v));
        }
        self.stream.send(out, segflow::message::now_ns());
        Ok(())
    }

    fn summary(&self) -> Option<String> {
        let dropped = self.derivative.part().map_or(0, Derivative::dropped);
        let note = if dropped > 0 {
            format!("; {dropped} samples dropped (time not after the previous one)")
        } else {
            String::new()
        };
        Some(format!(
            "{} samples in, {} out{note}",
            self.stream.seen, self.stream.rows.sent
        ))
    }
}
