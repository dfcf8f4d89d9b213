//! `changepoint.bocpd`: online Bayesian change-point detection, one sample in, change points
//! out as they are detected.

use std::collections::VecDeque;

use segflow::prelude::*;

use super::{Recorded, change, check_width, skipped_note};
use crate::maths::changepoint::bocpd::{Bocpd, Rule};
use crate::maths::changepoint::choice::{AnyModel, ModelName, Prior};
use crate::maths::changepoint::standardize;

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
    /// Expected segment length in samples (hazard 1/lambda), > 1 (paper 000: 200).
    #[serde(default = "default_lambda")]
    #[schemars(extend("exclusiveMinimum" = 1.0))]
    pub lambda: f64,
    /// Detection rule: `half_drop` (paper 000), `map_drop` or `probability`.
    #[serde(default)]
    pub rule: RuleName,
    /// Samples of evidence for the `probability` rule, ≥ 1.
    #[serde(default = "default_lag")]
    #[schemars(range(min = 1))]
    pub lag: usize,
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
}

fn default_model() -> ModelName {
    ModelName::NormalGamma
}
fn default_lambda() -> f64 {
    100.0
}
fn default_lag() -> usize {
    5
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
    rule: Rule,
    detector: Option<Bocpd<AnyModel>>,
    channels: Option<usize>,
    /// (stream index, timestamp) of recent samples, enough to date any reported change.
    recent: VecDeque<(u64, i64)>,
    seen: u64,
    scored: u64,
    skipped: u64,
    changes: u64,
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
        let rule = match params.rule {
            RuleName::HalfDrop => Rule::HalfDrop,
            RuleName::MapDrop => Rule::MapDrop,
            RuleName::Probability => Rule::Probability {
                lag: params.lag,
                threshold: params.min_probability,
            },
        };
        Ok(BocpdNode {
            id: ctx.node_id.clone(),
            offline: params.standardize.then(Recorded::default),
            params,
            rule,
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

    /// Scores one finite sample, number `index` in the stream.
    fn detect(&mut self, index: u64, t: i64, row: &[f64], out: &mut Outputs) {
        let params = &self.params;
        let detector = self.detector.get_or_insert_with(|| {
            let (_, model) = params.prior.models(params.model, row.len()).remove(0);
            let prune = (params.prune_below > 0.0).then_some(params.prune_below);
            Bocpd::new(model, row.len(), params.lambda, self.rule, prune)
        });
        self.recent.push_back((index, t));
        self.scored += 1;
        let step = detector.step(row);
        let keep = detector.longest_run() + self.params.lag + 2;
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
                None => self.restart(),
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
            if row.iter().all(|v| v.is_finite()) {
                self.detect(index, t, row, out);
            } else {
                self.skipped += 1;
            }
        }
        Ok(())
    }

    fn finish(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        let Some(mut rec) = self.offline.take() else {
            return Ok(());
        };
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
            "{} change points in {} samples{}",
            self.changes,
            self.seen,
            skipped_note(self.skipped)
        ))
    }
}
