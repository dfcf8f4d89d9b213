//! `stream.align`: streams with different rates and clocks (125 Hz force, 100 Hz gloves, kHz
//! audio) onto one clock and one grid of times, by interpolation or sample-and-hold.

use std::sync::Arc;

use segflow::prelude::*;

use super::{Seen, joined};
use crate::batch::Rows;
use crate::maths::align::{Aligner, ClockOffset, Resample};

/// Which clock the inputs' timestamps are on.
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
pub enum Clock {
    /// One clock already (a recorded trial, or sensors stamped by one host).
    #[default]
    Shared,
    /// Each stream its own sensor clock: its offset to the host clock is estimated from the
    /// times the batches arrived (the minimum delay per window, a line through them).
    Estimate,
}

/// Parameters of `stream.align`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Output rate in Hz, > 0.
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub rate_hz: f64,
    /// `linear` (default) interpolation or `hold` (the last sample at or before).
    #[serde(default)]
    pub method: Resample,
    /// `shared` (default): the inputs' timestamps are on one clock already; `estimate`: each
    /// stream has its own clock, whose offset to the host clock is estimated from the times
    /// its batches arrived (the least delay per `clock_window_s`, a line through them).
    #[serde(default)]
    pub clock: Clock,
    /// Samples further apart than this (seconds) are not interpolated between: the values
    /// there are NaN; default 0.1.
    #[serde(default = "default_max_gap")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub max_gap_s: f64,
    /// With `clock = "estimate"`: seconds per offset measurement window; default 2 (as LSL).
    #[serde(default = "default_clock_window")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub clock_window_s: f64,
    /// Name of the aligned stream; default `aligned`.
    #[serde(default = "default_stream")]
    pub stream: String,
}

fn default_max_gap() -> f64 {
    0.1
}

fn default_clock_window() -> f64 {
    2.0
}

fn default_stream() -> String {
    "aligned".to_owned()
}

/// The `stream.align` node.
pub struct AlignNode {
    id: String,
    params: Params,
    aligner: Aligner,
    clocks: Vec<ClockOffset>,
    inputs: Vec<Seen>,
    channels: Option<Arc<[Channel]>>,
    rows: Rows,
}

const OUT: usize = 0;

impl NodeKind for AlignNode {
    type Params = Params;
    const KIND: &'static str = "stream.align";
    const SUMMARY: &'static str = "Brings streams with different rates and clocks onto one clock and one grid (interpolation or sample-and-hold).";
    const INPUTS: &'static [InputPort] = &[InputPort {
        name: "inputs",
        accepts: &[MessageKind::Samples],
        multiple: true,
        required: true,
        doc: "the streams, in output channel order",
    }];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "every input's channels at each grid time, from the latest first sample to the earliest last one; NaN across a stream's gaps",
    }];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        for (name, v) in [
            ("rate_hz", params.rate_hz),
            ("max_gap_s", params.max_gap_s),
            ("clock_window_s", params.clock_window_s),
        ] {
            if !v.is_finite() {
                return Err(ParamError::field(name, "must be a finite number"));
            }
        }
        let n = ctx.inputs.len();
        Ok(AlignNode {
            id: ctx.node_id.clone(),
            aligner: Aligner::new(
                n,
                (1e9 / params.rate_hz).round() as i64,
                (params.max_gap_s * 1e9) as i64,
                params.method,
            ),
            clocks: vec![ClockOffset::new((params.clock_window_s * 1e9) as i64); n],
            inputs: (0..n).map(|_| Seen::default()).collect(),
            params,
            channels: None,
            rows: Rows::default(),
        })
    }
}

impl Node for AlignNode {
    fn process(&mut self, input: usize, msg: Message, out: &mut Outputs) -> Result<(), NodeError> {
        let Body::Samples(s) = &msg.body else {
            match msg.body {
                Body::Gap(_) => self.rows.hold_gap(msg),
                _ => out.send(OUT, msg),
            }
            return Ok(());
        };
        self.inputs[input].note(&self.id, &msg.stream, s)?;
        let clock = &mut self.clocks[input];
        if let (Clock::Estimate, Some(&last)) = (self.params.clock, s.timestamps_ns.last()) {
            clock.observe(last, s.recv_time_ns);
        }
        for (t, row) in s.rows() {
            let t = match self.params.clock {
                Clock::Shared => t,
                Clock::Estimate => t + clock.offset_at(t),
            };
            self.aligner.push(input, t, row);
        }
        if self.channels.is_none() {
            self.channels = joined(&self.id, self.inputs.iter())?;
        }
        if let Some(channels) = &self.channels {
            let rows = &mut self.rows;
            self.aligner.drain(&mut |t, r| rows.push(t, r));
            rows.send(out, OUT, &self.params.stream, channels, s.recv_time_ns);
        }
        Ok(())
    }

    fn finish(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        self.rows.send_gaps(out, OUT);
        Ok(())
    }

    fn summary(&self) -> Option<String> {
        let dropped = self.aligner.dropped();
        let note = if dropped > 0 {
            format!("; {dropped} samples dropped (time not after the previous one of their stream)")
        } else {
            String::new()
        };
        Some(format!(
            "{} samples at {} Hz{note}",
            self.rows.sent, self.params.rate_hz
        ))
    }
}
