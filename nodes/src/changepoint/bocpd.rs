//! `changepoint.bocpd`: online Bayesian change-point detection, one sample in, change points
//! out as they are detected.

use std::collections::VecDeque;

use segflow::prelude::*;

use super::{Recorded, ThinParams, Thinning, change, check_seconds, check_width, skipped_note};
use crate::maths::changepoint::bocpd::{Bocpd, Rule};
use crate::maths::changepoint::choice::{AnyModel, ModelName, Prior};
use crate::maths::changepoint::{apply_scales, channel_scales, standardize};
use crate::period::{PERIOD_INTERVALS, sample_period_s};

/// Which detection rule.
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
pub enum RuleName {
    /// Paper 000: the MAP run length falls below half its previous value.
    #[default]
    HalfDrop,
    /// The MAP run length falls at all.
    MapDrop,
    /// P(run length = `lag`) exceeds `min_probability`.
    Probability,
}

/// Parameters of `changepoint.bocpd`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
pub struct Params {
    /// Observation model: `zero_mean`, `known_variance`, `normal_gamma` (default), `ar1`..`ar3`.
    #[serde(default = "default_model")]
    pub model: ModelName,
    /// Prior parameters of the model.
    #[serde(flatten)]
    pub prior: Prior,
    /// Expected segment duration in seconds, > 0: the hazard per sample is the sample period
    /// over this (paper 000: 200 samples, 2 s at its 100 Hz); default 1.
    #[serde(default = "default_segment_s")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub segment_s: f64,
    /// Detection rule: `half_drop` (paper 000), `map_drop` or `probability`.
    #[serde(default)]
    pub rule: RuleName,
    /// Seconds of evidence for the `probability` rule (at least one sample), > 0; default
    /// 0.05.
    #[serde(default = "default_lag_s")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub lag_s: f64,
    /// Posterior probability the `probability` rule needs, in (0, 1).
    #[serde(default = "default_min_probability")]
    #[schemars(extend("exclusiveMinimum" = 0.0, "exclusiveMaximum" = 1.0))]
    pub min_probability: f64,
    /// Run lengths whose posterior falls below this are dropped, in [0, 1); 0 is exact.
    #[serde(default = "default_prune")]
    #[schemars(range(min = 0.0), extend("exclusiveMaximum" = 1.0))]
    pub prune_below: f64,
    /// Standardise each channel over the whole input first (offline: waits for the end).
    #[serde(default)]
    pub standardize: bool,
    /// Standardise each channel with the mean and standard deviation of the stream's first
    /// this many seconds (held back until then), online: the priors then scale with each
    /// channel (see the README for the equivalent per-channel priors); default off.
    #[serde(default)]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub standardize_s: Option<f64>,
    /// Thinning of the change points found.
    #[serde(flatten)]
    pub thin: ThinParams,
}

fn default_model() -> ModelName {
    ModelName::NormalGamma
}
fn default_segment_s() -> f64 {
    1.0
}
fn default_lag_s() -> f64 {
    0.05
}
fn default_min_probability() -> f64 {
    0.5
}
fn default_prune() -> f64 {
    1e-10
}

/// The `changepoint.bocpd` node.
pub struct BocpdNode {
    id: String,
    params: Params,
    /// The hazard and the rule in samples, once the sample period is known.
    timing: Option<(f64, Rule)>,
    /// The first timestamps, which give the sample period.
    first_times: Vec<i64>,
    /// Finite samples (stream index, time, values) held until the period (and, with
    /// `standardize_s`, the channels' scales) are known.
    pending: Vec<(u64, i64, Vec<f64>)>,
    /// Each channel's (mean, sd) from the first `standardize_s` seconds.
    scales: Option<Vec<(f64, f64)>>,
    detector: Option<Bocpd<AnyModel>>,
    channels: Option<usize>,
    /// (stream index, timestamp) of recent samples, enough to date any reported change.
    recent: VecDeque<(u64, i64)>,
    seen: u64,
    scored: u64,
    skipped: u64,
    changes: u64,
    thin: Thinning,
    stream: String,
    offline: Option<Recorded>,
}

const OUT: usize = 0;

impl NodeKind for BocpdNode {
    type Params = Params;
    const KIND: &'static str = "changepoint.bocpd";
    const SUMMARY: &'static str =
        "Bayesian online change-point detection (exact run-length posterior, optional pruning).";
    const INPUTS: &'static [InputPort] = &[InputPort::new(
        "input",
        &[MessageKind::Samples],
        "the stream to segment",
    )];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::ChangePoints,
        doc: "change points: first sample of each new segment; score = MAP run length, probability = its posterior",
    }];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        if params.model == ModelName::Threshold {
            return Err(ParamError::field(
                "model",
                "BOCPD takes one model; `threshold` stands for one per contact pattern, use changepoint.fearnhead",
            ));
        }
        check_seconds("segment_s", params.segment_s, false)?;
        check_seconds("lag_s", params.lag_s, false)?;
        params.thin.check()?;
        if let Some(v) = params.standardize_s {
            check_seconds("standardize_s", v, false)?;
            if params.standardize {
                return Err(ParamError::field(
                    "standardize_s",
                    "give `standardize = true` (the whole input, offline) or `standardize_s` (the first seconds, online), not both",
                ));
            }
        }
        Ok(BocpdNode {
            id: ctx.node_id.clone(),
            offline: params.standardize.then(Recorded::default),
            thin: Thinning::new(&params.thin),
            params,
            timing: None,
            first_times: Vec::new(),
            pending: Vec::new(),
            scales: None,
            detector: None,
            channels: None,
            recent: VecDeque::new(),
            seen: 0,
            scored: 0,
            skipped: 0,
            changes: 0,
            stream: String::new(),
        })
    }
}

impl BocpdNode {
    /// After a gap the run-length posterior starts afresh: a run never bridges a hole in the
    /// stream (nor two trials of a dataset).
    fn restart(&mut self) {
        self.detector = None;
        self.recent.clear();
        self.scored = 0;
    }

    /// The hazard (as an expected length in samples) and the rule, from the sample period.
    fn timing_for(&self, period_s: Option<f64>) -> Result<(f64, Rule), NodeError> {
        let params = &self.params;
        // Fewer than two distinct times: nothing to detect, any hazard does.
        let period = period_s.unwrap_or(params.segment_s / 100.0);
        let lambda = params.segment_s / period;
        if lambda <= 1.0 {
            anyhow::bail!(
                "node `{}`: segment_s = {} s is not longer than the input's sample period ({period} s); give an expected segment duration of several samples",
                self.id,
                params.segment_s
            );
        }
        let rule = match params.rule {
            RuleName::HalfDrop => Rule::HalfDrop,
            RuleName::MapDrop => Rule::MapDrop,
            RuleName::Probability => Rule::Probability {
                lag: ((params.lag_s / period).round() as usize).max(1),
                threshold: params.min_probability,
            },
        };
        Ok((lambda, rule))
    }

    /// Whether enough is held to fix the timing (and the scales): the first intervals, and
    /// `standardize_s` seconds of samples.
    fn can_settle(&self) -> bool {
        let timed = self.first_times.len() > PERIOD_INTERVALS;
        let scaled = match (
            self.params.standardize_s,
            self.pending.first(),
            self.pending.last(),
        ) {
            (None, ..) => true,
            (Some(s), Some(first), Some(last)) => (last.1 - first.1) as f64 * 1e-9 >= s,
            (Some(_), ..) => false,
        };
        self.timing.is_none() && timed && scaled
    }

    /// Fixes the timing and the scales from what was seen so far and scores the samples
    /// held for them.
    fn settle(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        if self.timing.is_none() {
            self.timing = Some(self.timing_for(sample_period_s(&self.first_times))?);
        }
        if self.params.standardize_s.is_some() && self.scales.is_none() {
            let width = self.pending.first().map_or(1, |p| p.2.len());
            let held: Vec<f64> = self.pending.iter().flat_map(|p| p.2.clone()).collect();
            self.scales = Some(channel_scales(&held, width));
        }
        for (index, t, row) in std::mem::take(&mut self.pending) {
            self.detect_scaled(index, t, &row, out);
        }
        Ok(())
    }

    /// [`Self::detect`] after the first seconds' standardisation, when there is one.
    fn detect_scaled(&mut self, index: u64, t: i64, row: &[f64], out: &mut Outputs) {
        match &self.scales {
            Some(scales) => {
                let mut scaled = row.to_vec();
                apply_scales(&mut scaled, scales);
                self.detect(index, t, &scaled, out);
            }
            None => self.detect(index, t, row, out),
        }
    }

    /// Scores one finite sample, number `index` in the stream (the timing is known).
    fn detect(&mut self, index: u64, t: i64, row: &[f64], out: &mut Outputs) {
        let Some((lambda, rule)) = self.timing else {
            return;
        };
        let params = &self.params;
        if self.detector.is_none() {
            self.thin.start(t);
        }
        let detector = self.detector.get_or_insert_with(|| {
            let (_, model) = params.prior.models(params.model, row.len()).remove(0);
            let prune = (params.prune_below > 0.0).then_some(params.prune_below);
            Bocpd::new(model, row.len(), lambda, rule, prune)
        });
        self.recent.push_back((index, t));
        self.scored += 1;
        let step = detector.step(row);
        let lag = match rule {
            Rule::Probability { lag, .. } => lag,
            _ => 0,
        };
        let keep = detector.longest_run() + lag + 2;
        while self.recent.len() > keep {
            self.recent.pop_front();
        }
        // The detector counts scored samples only; `recent` maps them back to the stream.
        if let Some(first) = step.change
            && let Some(&(stream_index, t_ns)) = self
                .recent
                .iter()
                .rev()
                .nth((self.scored - 1 - first) as usize)
            && self.thin.admit(t_ns)
        {
            self.changes += 1;
            out.send(
                OUT,
                change(
                    &self.stream,
                    t_ns,
                    stream_index,
                    step.map_run as f64,
                    step.map_probability,
                ),
            );
        }
    }
}

impl Node for BocpdNode {
    fn process(&mut self, _input: usize, msg: Message, out: &mut Outputs) -> Result<(), NodeError> {
        if let Body::Gap(_) = &msg.body {
            match &mut self.offline {
                Some(rec) => rec.mark_gap(),
                None => {
                    // What was held belongs to the run the gap ends.
                    self.settle(out)?;
                    self.restart();
                }
            }
            return Ok(());
        }
        let Body::Samples(s) = &msg.body else {
            return Ok(());
        };
        if self.stream.is_empty() {
            self.stream = msg.stream.clone();
        }
        if let Some(rec) = &mut self.offline {
            return rec.push(&self.id, &msg.stream, s);
        }
        check_width(&mut self.channels, &self.id, s.channels.len())?;
        for (t, row) in s.rows() {
            let index = self.seen;
            self.seen += 1;
            if self.first_times.len() <= PERIOD_INTERVALS {
                self.first_times.push(t);
            }
            if !row.iter().all(|v| v.is_finite()) {
                self.skipped += 1;
            } else if self.timing.is_some() {
                self.detect_scaled(index, t, row, out);
            } else {
                self.pending.push((index, t, row.to_vec()));
            }
            if self.can_settle() {
                self.settle(out)?;
            }
        }
        Ok(())
    }

    fn finish(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        let Some(mut rec) = self.offline.take() else {
            return self.settle(out);
        };
        self.timing = Some(self.timing_for(sample_period_s(&rec.timestamps_ns))?);
        let width = rec.channels.unwrap_or(1);
        standardize(&mut rec.values, width);
        for run in rec.runs() {
            self.restart();
            for k in run {
                let row = &rec.values[k * width..(k + 1) * width];
                self.detect(rec.indices[k], rec.timestamps_ns[k], row, out);
            }
        }
        self.seen = rec.seen;
        self.skipped = rec.skipped;
        Ok(())
    }

    fn summary(&self) -> Option<String> {
        Some(format!(
            "{} change points in {} samples{}{}",
            self.changes,
            self.seen,
            self.thin.note(),
            skipped_note(self.skipped)
        ))
    }
}
