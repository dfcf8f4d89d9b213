//! `audio.normalize`: the audio preprocessing of paper 001 §3.1. Samples above an artefact
//! threshold are dropped (each run of them reported as a gap), the rest subsampled to a
//! chosen rate (an integer step) behind an anti-aliasing filter, and scaled so that the amplitudes span
//! ±`rho`.
//!
//! The paper says only "normalized to a given variance range with respect to the amplitudes
//! of individual samples" with a range parameter ρ in {6, 8, 10, 12}; our reading is a linear
//! scaling that maps the peak amplitude (after artefact removal) to ρ, per channel. With
//! `full_scale` the peak is taken as known (the recorder's range) and the node streams;
//! without it the node measures the peak and emits at end-of-stream.

use std::sync::Arc;

use segflow::message::{Body, Gap, now_ns};
use segflow::prelude::*;

use crate::batch::check_width;
use crate::maths::decimate::{Decimator, antialias_taps};
use crate::period::{ByPeriod, samples_in, shown};

/// Parameters of `audio.normalize`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// The amplitude range after scaling, > 0: the peak maps to ±rho (paper 001: 6 to 12,
    /// chosen 12); default 12.
    #[serde(default = "default_rho")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub rho: f64,
    /// Subsample to about this rate: every n-th sample is kept, n = round(input rate /
    /// rate_hz) from 1 to 64, behind a low-pass at the new Nyquist frequency; default: no
    /// subsampling.
    #[serde(default)]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub rate_hz: Option<f64>,
    /// The anti-aliasing filter's reach on each side of a kept sample, in seconds; default 8
    /// periods of the subsampled rate.
    #[serde(default)]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub filter_s: Option<f64>,
    /// Samples whose amplitude exceeds this (input units) are recording artefacts: dropped,
    /// counted and reported as gaps; default none.
    #[serde(default)]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub artefact_threshold: Option<f64>,
    /// The input's known peak amplitude (e.g. 1.0 for float WAV): scale by rho / full_scale
    /// and stream; default: measure the peak over the whole stream and emit at its end.
    #[serde(default)]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub full_scale: Option<f64>,
}

fn default_rho() -> f64 {
    12.0
}

/// The largest subsampling step.
const MAX_STEP: usize = 64;

/// Filter taps on each side, at most.
const MAX_HALF_LENGTH: usize = 4096;

/// What leaves the node, in order (kept until the scale is known when it is measured).
enum Item {
    Rows(Decimated),
    Gap(Gap),
}

/// Decimated samples, row-major.
#[derive(Default)]
struct Decimated {
    times: Vec<i64>,
    values: Vec<f64>,
}

impl Decimated {
    fn push(&mut self, t: i64, row: &[f64]) {
        self.times.push(t);
        self.values.extend_from_slice(row);
    }
}

/// The `audio.normalize` node.
pub struct AudioNormalizeNode {
    id: String,
    decimator: ByPeriod<Decimator>,
    stream: Stream,
}

/// The node's state apart from the subsampler.
struct Stream {
    params: Params,
    width: Option<usize>,
    channels: Option<Arc<[Channel]>>,
    stream: String,
    /// The run of artefact samples being dropped: first and last time.
    artefacts: Option<(i64, i64)>,
    dropped: u64,
    non_finite: u64,
    last_t: Option<i64>,
    out_of_order: u64,
    seen: u64,
    /// Measured scaling: everything kept for the end, and the peak per channel.
    held: Vec<Item>,
    /// Decimated since the last item.
    current: Decimated,
    peak: Vec<f64>,
    sent: u64,
}

const OUT: usize = 0;

impl NodeKind for AudioNormalizeNode {
    type Params = Params;
    const KIND: &'static str = "audio.normalize";
    const SUMMARY: &'static str = "Paper 001's audio preprocessing: artefacts dropped and reported, anti-aliased subsampling, amplitudes scaled to ±rho.";
    const INPUTS: &'static [InputPort] = &[InputPort::new(
        "input",
        &[MessageKind::Samples],
        "audio samples",
    )];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "the preprocessed audio: every n-th sample (n from `rate_hz`) with its own time; a gap for each run of dropped artefacts",
    }];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        for (name, v) in [
            ("rho", Some(params.rho)),
            ("artefact_threshold", params.artefact_threshold),
            ("full_scale", params.full_scale),
        ] {
            if v.is_some_and(|v| !v.is_finite()) {
                return Err(ParamError::field(name, "must be a finite amplitude"));
            }
        }
        for (name, v) in [("rate_hz", params.rate_hz), ("filter_s", params.filter_s)] {
            if v.is_some_and(|v| !v.is_finite()) {
                return Err(ParamError::field(name, "must be a finite number"));
            }
        }
        // Without subsampling there is nothing to anti-alias, nor a period to wait for.
        let decimator = match params.rate_hz {
            None => ByPeriod::ready(Decimator::new(1, antialias_taps(1, 0))),
            Some(_) => ByPeriod::learning(),
        };
        Ok(AudioNormalizeNode {
            id: ctx.node_id.clone(),
            decimator,
            stream: Stream {
                params,
                width: None,
                channels: None,
                stream: String::new(),
                artefacts: None,
                dropped: 0,
                non_finite: 0,
                last_t: None,
                out_of_order: 0,
                seen: 0,
                held: Vec::new(),
                peak: Vec::new(),
                current: Decimated::default(),
                sent: 0,
            },
        })
    }
}

/// The subsampler for the input's sample period (none when the input has no period or the
/// node does not subsample).
fn subsampler(
    id: &str,
    (rate_hz, filter_s): (Option<f64>, Option<f64>),
    period_s: Option<f64>,
) -> Result<Decimator, NodeError> {
    let (Some(rate), Some(period)) = (rate_hz, period_s) else {
        return Ok(Decimator::new(1, antialias_taps(1, 0)));
    };
    let step = ((1.0 / period / rate).round() as usize).max(1);
    if step > MAX_STEP {
        anyhow::bail!(
            "node `{id}`: rate_hz = {rate} keeps one sample in {step} of this input's {} Hz; at most one in {MAX_STEP}, give a higher rate_hz",
            shown(1.0 / period)
        );
    }
    let half = match (step, filter_s) {
        (1, _) => 0,
        (_, Some(reach)) => samples_in(reach, period, 1),
        (_, None) => 8 * step,
    };
    if half > MAX_HALF_LENGTH {
        anyhow::bail!(
            "node `{id}`: filter_s = {} s is {half} taps on each side at this input's {} Hz; at most {MAX_HALF_LENGTH}, give a shorter filter_s",
            filter_s.unwrap_or(f64::NAN),
            shown(1.0 / period)
        );
    }
    Ok(Decimator::new(step, antialias_taps(step, half)))
}

impl Stream {
    /// `rate_hz` and `filter_s`, what the subsampler is made from.
    fn subsampling(&self) -> (Option<f64>, Option<f64>) {
        (self.params.rate_hz, self.params.filter_s)
    }

    /// Closes the current run of dropped artefacts: a gap from its first to its last sample.
    fn close_artefacts(&mut self) {
        if let Some((from_ns, to_ns)) = self.artefacts.take() {
            let reason = format!(
                "audio artefacts dropped (amplitude above {})",
                self.params.artefact_threshold.unwrap_or(f64::INFINITY)
            );
            self.held.push(Item::Gap(Gap {
                from_ns,
                to_ns,
                reason,
            }));
        }
    }

    /// Closes the current run of decimated samples: it goes out before what follows.
    fn keep(&mut self) {
        let rows = std::mem::take(&mut self.current);
        let w = self.width.unwrap_or(1).max(1);
        self.peak.resize(w, 0.0);
        for row in rows.values.chunks_exact(w) {
            for (p, v) in self.peak.iter_mut().zip(row) {
                *p = p.max(v.abs());
            }
        }
        if !rows.times.is_empty() {
            self.held.push(Item::Rows(rows));
        }
    }

    fn filter_block(&mut self, decimator: &mut Decimator, times: &[i64], values: &[f64]) {
        let current = &mut self.current;
        decimator.push_block(times, values, &mut |t, v| current.push(t, v));
    }

    /// The decimator's pending samples, and the end of the current run.
    fn flush_run(&mut self, decimator: &mut Decimator) {
        let current = &mut self.current;
        decimator.flush(&mut |t, v| current.push(t, v));
        self.keep();
    }

    /// With a known full scale, nothing waits for the end.
    fn send_if_streaming(&mut self, out: &mut Outputs) {
        if let Some(full_scale) = self.params.full_scale {
            let scale = vec![self.params.rho / full_scale; self.width.unwrap_or(0)];
            self.send_held(out, &scale);
        }
    }

    /// Sends what is held, scaled by `scale` per channel.
    fn send_held(&mut self, out: &mut Outputs, scale: &[f64]) {
        let Some(channels) = self.channels.clone() else {
            return;
        };
        let w = channels.len().max(1);
        for item in std::mem::take(&mut self.held) {
            match item {
                Item::Rows(mut rows) => {
                    for row in rows.values.chunks_exact_mut(w) {
                        row.iter_mut().zip(scale).for_each(|(v, s)| *v *= s);
                    }
                    self.sent += rows.times.len() as u64;
                    let samples = Samples {
                        recv_time_ns: now_ns(),
                        channels: channels.clone(),
                        timestamps_ns: rows.times,
                        values: rows.values,
                    };
                    out.send_samples(OUT, &self.stream, samples);
                }
                Item::Gap(gap) => out.send(OUT, Message::new(self.stream.clone(), Body::Gap(gap))),
            }
        }
    }
}

impl Stream {
    /// Drops artefacts from one message, subsamples and scales the rest; holds or sends.
    fn handle(
        &mut self,
        id: &str,
        decimator: &mut Decimator,
        msg: Message,
        out: &mut Outputs,
    ) -> Result<(), NodeError> {
        let Body::Samples(s) = &msg.body else {
            if let Body::Gap(gap) = msg.body {
                self.flush_run(decimator);
                self.close_artefacts();
                self.held.push(Item::Gap(gap));
                self.send_if_streaming(out);
            }
            return Ok(());
        };
        check_width(&mut self.width, id, s.channels.len())?;
        if self.channels.is_none() {
            self.channels = Some(s.channels.clone());
            self.stream = msg.stream.clone();
        }
        let threshold = self.params.artefact_threshold.unwrap_or(f64::INFINITY);
        let w = s.channels.len();
        // Runs of good samples go to the filter a block at a time.
        let mut run_start = None;
        self.seen += s.len() as u64;
        let mut last_t = self.last_t;
        for (i, (t, row)) in s.rows().enumerate() {
            let in_order = last_t.is_none_or(|last| t > last);
            if in_order && row.iter().all(|v| v.is_finite() && v.abs() <= threshold) {
                last_t = Some(t);
                if run_start.is_none() {
                    self.close_artefacts();
                    run_start = Some(i);
                }
                continue;
            }
            if let Some(start) = run_start.take() {
                self.filter_block(
                    decimator,
                    &s.timestamps_ns[start..i],
                    &s.values[start * w..i * w],
                );
            }
            if !in_order {
                self.out_of_order += 1;
                continue;
            }
            last_t = Some(t);
            if row.iter().all(|v| v.is_finite()) {
                self.dropped += 1;
            } else {
                self.non_finite += 1;
            }
            match &mut self.artefacts {
                Some(run) => run.1 = t,
                None => {
                    // No filter window spans the hole: what came before goes out first.
                    self.flush_run(decimator);
                    self.artefacts = Some((t, t));
                }
            }
        }
        if let Some(start) = run_start {
            self.filter_block(decimator, &s.timestamps_ns[start..], &s.values[start * w..]);
        }
        self.last_t = last_t;
        self.keep();
        self.send_if_streaming(out);
        Ok(())
    }
    /// Ends the stream: everything held goes out, scaled.
    fn finish(&mut self, decimator: &mut Decimator, out: &mut Outputs) -> Result<(), NodeError> {
        self.flush_run(decimator);
        self.close_artefacts();
        let width = self.width.unwrap_or(0);
        let scale: Vec<f64> = match self.params.full_scale {
            Some(full_scale) => vec![self.params.rho / full_scale; width],
            // A silent channel (peak 0) is left as it is.
            None => (0..width)
                .map(|c| match self.peak.get(c) {
                    Some(p) if *p > 0.0 => self.params.rho / p,
                    _ => 1.0,
                })
                .collect(),
        };
        self.send_held(out, &scale);
        Ok(())
    }
}

impl Node for AudioNormalizeNode {
    fn process(&mut self, _input: usize, msg: Message, out: &mut Outputs) -> Result<(), NodeError> {
        let subsampling = self.stream.subsampling();
        self.decimator.process(
            msg,
            |period| subsampler(&self.id, subsampling, Some(period)),
            |decimator, msg| self.stream.handle(&self.id, decimator, msg, out),
        )
    }

    fn finish(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        // A short input: what was held goes through now, with the period it showed.
        let subsampling = self.stream.subsampling();
        self.decimator.finish(
            |period| subsampler(&self.id, subsampling, period),
            |decimator, msg| self.stream.handle(&self.id, decimator, msg, out),
        )?;
        match self.decimator.part_mut() {
            Some(decimator) => self.stream.finish(decimator, out),
            None => Ok(()),
        }
    }

    fn summary(&self) -> Option<String> {
        let s = &self.stream;
        Some(format!(
            "{} samples in, {} out{}; {} artefacts dropped, {} NaN or infinite samples dropped, {} out of order dropped",
            s.seen,
            s.sent,
            match self.decimator.part().map_or(1, Decimator::factor) {
                1 => String::new(),
                n => format!(" (one in {n} kept)"),
            },
            s.dropped,
            s.non_finite,
            s.out_of_order
        ))
    }
}
