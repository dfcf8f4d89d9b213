//! `changepoint.fearnhead`: exact offline segmentation at end-of-stream, of the whole input or
//! of each segment an upstream node marks (paper 001's two stages: tactile segments first, then
//! the audio inside each contact segment).

use segflow::message::{Body, Segment};
use segflow::prelude::*;
use serde::Deserialize as _;

use super::{Recorded, ThinParams, Thinning, change, check_seconds, skipped_note};
use crate::maths::changepoint::choice::{AnyModel, ModelName, Prior};
use crate::maths::changepoint::fearnhead::{Fearnhead, Pelt, Segmentation};
use crate::maths::changepoint::standardize;
use crate::maths::parallel::{parallel_map, workers};
use crate::period::sample_period_s;

/// One model or several.
#[derive(Debug, Clone, PartialEq, serde::Serialize, schemars::JsonSchema)]
#[serde(untagged)]
pub enum Models {
    /// A single model.
    One(ModelName),
    /// A set, equally weighted a priori.
    Many(Vec<ModelName>),
}

// By hand, so a misspelt name gets the list of names rather than "did not match any variant".
impl<'de> serde::Deserialize<'de> for Models {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visit;
        impl<'de> serde::de::Visitor<'de> for Visit {
            type Value = Models;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a model name or a list of model names")
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Models, E> {
                use serde::de::IntoDeserializer;
                ModelName::deserialize(v.into_deserializer()).map(Models::One)
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut seq: A,
            ) -> Result<Models, A::Error> {
                let mut list = Vec::new();
                while let Some(m) = seq.next_element::<ModelName>()? {
                    list.push(m);
                }
                Ok(Models::Many(list))
            }
        }
        d.deserialize_any(Visit)
    }
}

/// Parameters of `changepoint.fearnhead`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
pub struct Params {
    /// Model or list of models: `zero_mean`, `known_variance`, `normal_gamma` (default),
    /// `threshold` (one per contact pattern), `ar1`, `ar2`, `ar3`.
    #[serde(default = "default_models")]
    pub model: Models,
    /// Prior weight of each listed model, > 0, normalised here; a name that stands for several
    /// models (`threshold`) shares its weight evenly. Default: equal weights.
    #[serde(default)]
    pub weights: Vec<f64>,
    /// Prior parameters of the models.
    #[serde(flatten)]
    pub prior: Prior,
    /// Expected segment duration in seconds, > 0 (geometric p = sample period / segment_s,
    /// at most 1); default: the duration of the input being segmented (paper 001's first
    /// stage, λ = 1/T).
    #[serde(default)]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub segment_s: Option<f64>,
    /// Drop candidate segment starts this many nats behind the best path (near linear time;
    /// no change probabilities then); default exact.
    #[serde(default)]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub prune_nats: Option<f64>,
    /// Standardise each channel over the input (each marked segment separately) first.
    #[serde(default)]
    pub standardize: bool,
    /// Upstream segments with these labels are not segmented further (paper 001 drops `lr`,
    /// no contact on either hand).
    #[serde(default)]
    pub skip_labels: Vec<String>,
    /// Thinning of the change points found (a dropped change merges two segments; the
    /// merged one keeps the first's label).
    #[serde(flatten)]
    pub thin: ThinParams,
}

fn default_models() -> Models {
    Models::One(ModelName::NormalGamma)
}

/// How each range is segmented: Fearnhead's Bayesian recursion, or PELT's penalised one
/// (`changepoint.pelt`).
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Method {
    /// Geometric segment lengths of mean `segment_s` (default: the range's duration).
    Bayes {
        segment_s: Option<f64>,
        prune_nats: Option<f64>,
    },
    /// A penalty per change.
    Pelt(Penalty),
}

/// The penalty of a change in `changepoint.pelt`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, schemars::JsonSchema)]
#[serde(untagged)]
pub enum Penalty {
    /// `bic` or `mbic`.
    Named(PenaltyName),
    /// Nats, > 0.
    Nats(f64),
}

/// A penalty by name; k is the models' free parameters per segment, n the samples segmented.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum PenaltyName {
    /// Schwarz's: k/2 · ln n nats (k ln n on the −2 log-likelihood scale).
    Bic,
    /// Zhang & Siegmund's modified BIC, its leading term: (k + 1)/2 · ln n nats.
    Mbic,
}

// By hand, so a misspelt name gets the list of names rather than "did not match any variant".
impl<'de> serde::Deserialize<'de> for Penalty {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visit;
        impl serde::de::Visitor<'_> for Visit {
            type Value = Penalty;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("`bic`, `mbic` or a number of nats")
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Penalty, E> {
                use serde::de::IntoDeserializer;
                PenaltyName::deserialize(v.into_deserializer()).map(Penalty::Named)
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<Penalty, E> {
                Ok(Penalty::Nats(v))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Penalty, E> {
                Ok(Penalty::Nats(v as f64))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Penalty, E> {
                Ok(Penalty::Nats(v as f64))
            }
        }
        d.deserialize_any(Visit)
    }
}

/// The `changepoint.fearnhead` node, and the core of `changepoint.pelt`.
pub struct FearnheadNode {
    id: String,
    names: Vec<ModelName>,
    weights: Vec<f64>,
    prior: Prior,
    standardize: bool,
    skip_labels: Vec<String>,
    method: Method,
    samples: Recorded,
    within: Vec<Segment>,
    changes: u64,
    segments: u64,
    thin: Thinning,
}

/// What both offline kinds take besides their method.
pub(crate) struct Common<'a> {
    pub model: &'a Models,
    pub weights: &'a [f64],
    pub prior: &'a Prior,
    pub standardize: bool,
    pub skip_labels: &'a [String],
    pub thin: &'a ThinParams,
}

const OUT: usize = 0;
const SEGMENTS: usize = 1;
const SAMPLES: usize = 0;
const WITHIN: usize = 1;

impl NodeKind for FearnheadNode {
    type Params = Params;
    const KIND: &'static str = "changepoint.fearnhead";
    const SUMMARY: &'static str = "Exact offline Bayesian segmentation (Fearnhead 2006) under a set of models, at end-of-stream.";
    const INPUTS: &'static [InputPort] = &[
        InputPort::new("input", &[MessageKind::Samples], "the stream to segment"),
        InputPort {
            name: "within",
            accepts: &[MessageKind::Segments],
            multiple: false,
            required: false,
            doc: "segments to segment further (each one on its own); default: the whole input",
        },
    ];
    const OUTPUTS: &'static [OutputPort] = &[
        OutputPort {
            name: "out",
            kind: MessageKind::ChangePoints,
            doc: "first sample of every segment but the stream's first, skipped upstream segments included; probability = posterior (NaN when pruned or skipped)",
        },
        OutputPort {
            name: "segments",
            kind: MessageKind::Segments,
            doc: "every segment, labelled with its MAP model (`parent/model` inside an upstream segment)",
        },
    ];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        if let Some(v) = params.segment_s {
            check_seconds("segment_s", v, false)?;
        }
        let common = Common {
            model: &params.model,
            weights: &params.weights,
            prior: &params.prior,
            standardize: params.standardize,
            skip_labels: &params.skip_labels,
            thin: &params.thin,
        };
        let method = Method::Bayes {
            segment_s: params.segment_s,
            prune_nats: params.prune_nats,
        };
        FearnheadNode::new(&ctx.node_id, common, method)
    }
}

impl FearnheadNode {
    /// The node, its settings checked.
    pub(crate) fn new(id: &str, common: Common<'_>, method: Method) -> Result<Self, ParamError> {
        let names = match common.model {
            Models::One(m) => vec![*m],
            Models::Many(list) if list.is_empty() => {
                return Err(ParamError::field("model", "the list of models is empty"));
            }
            Models::Many(list) => list.clone(),
        };
        if !common.weights.is_empty() && common.weights.len() != names.len() {
            return Err(ParamError::field(
                "weights",
                format!(
                    "{} weights for {} models; give one per model",
                    common.weights.len(),
                    names.len()
                ),
            ));
        }
        if let Some(bad) = common
            .weights
            .iter()
            .find(|w| !(w.is_finite() && **w > 0.0))
        {
            return Err(ParamError::field(
                "weights",
                format!("{bad} is not a positive weight"),
            ));
        }
        common.thin.check()?;
        Ok(FearnheadNode {
            id: id.to_owned(),
            thin: Thinning::new(common.thin),
            names,
            weights: common.weights.to_vec(),
            prior: common.prior.clone(),
            standardize: common.standardize,
            skip_labels: common.skip_labels.to_vec(),
            method,
            samples: Recorded::default(),
            within: Vec::new(),
            changes: 0,
            segments: 0,
        })
    }
}

/// One segmentation to do: kept samples `range`, inside the upstream segment `parent`.
struct Job {
    range: std::ops::Range<usize>,
    parent: Option<String>,
}

/// What one job found: the segmentation and the label of each model it indexes.
struct Found {
    result: Segmentation,
    labels: Vec<String>,
}

impl FearnheadNode {
    /// Segments kept samples `range`: pure, so jobs run side by side.
    fn segmentation(&self, range: std::ops::Range<usize>) -> Found {
        let width = self.samples.channels.unwrap_or(1);
        let n = range.len();
        let mut data = self.samples.values[range.start * width..range.end * width].to_vec();
        if self.standardize {
            standardize(&mut data, width);
        }
        let mut weights = Vec::new();
        let (labels, mut models): (Vec<String>, Vec<AnyModel>) = self
            .names
            .iter()
            .enumerate()
            .flat_map(|(i, name)| {
                let expanded = self.prior.models(*name, width);
                let share = self.weights.get(i).copied().unwrap_or(1.0) / expanded.len() as f64;
                weights.extend(std::iter::repeat_n(share, expanded.len()));
                expanded
            })
            .unzip();
        let result = match self.method {
            Method::Bayes {
                segment_s,
                prune_nats,
            } => {
                let times = &self.samples.timestamps_ns[range.clone()];
                let lambda = match (segment_s, sample_period_s(times)) {
                    (Some(segment_s), Some(period)) => segment_s / period,
                    _ => n as f64,
                }
                .max(1.0 + 1e-9);
                Fearnhead {
                    p: 1.0 / lambda,
                    prune_nats,
                }
                .segment(&mut models, &weights, &data, width)
            }
            Method::Pelt(penalty) => {
                let k = self
                    .names
                    .iter()
                    .map(|name| self.prior.parameters(*name, width))
                    .max()
                    .unwrap_or(1) as f64;
                let ln_n = (n as f64).ln();
                let penalty = match penalty {
                    Penalty::Named(PenaltyName::Bic) => k / 2.0 * ln_n,
                    Penalty::Named(PenaltyName::Mbic) => (k + 1.0) / 2.0 * ln_n,
                    Penalty::Nats(nats) => nats,
                };
                let margin = k / 2.0 * ln_n;
                Pelt { penalty, margin }.segment(&mut models, &weights, &data, width)
            }
        };
        Found { result, labels }
    }

    /// Every job's segmentation, the longest first on as many threads as there are cores
    /// (contact segments are independent), in job order.
    fn segment_all(&self, jobs: &[Job]) -> Vec<Found> {
        let mut order: Vec<usize> = (0..jobs.len()).collect();
        order.sort_by_key(|&j| std::cmp::Reverse(jobs[j].range.len()));
        let mut found = parallel_map(jobs.len(), workers(0), |i, _: &mut ()| {
            (order[i], self.segmentation(jobs[order[i]].range.clone()))
        });
        found.sort_unstable_by_key(|f| f.0);
        found.into_iter().map(|f| f.1).collect()
    }

    /// Sends what a job found: its change points and its segments.
    fn emit(&mut self, job: &Job, found: &Found, out: &mut Outputs) {
        let (range, result) = (&job.range, &found.result);
        let n = range.len();
        let stream = self.samples.stream.clone();
        // Each kept segment's first sample and model: a dropped change point extends the
        // segment before it.
        let t = &self.samples.timestamps_ns;
        self.thin.start(t[range.start]);
        let mut starts = vec![(0, result.models[0])];
        for (&change, &model) in result.changes.iter().zip(&result.models[1..]) {
            if self.thin.admit(t[range.start + change]) {
                starts.push((change, model));
            }
        }
        for (k, &(start, model)) in starts.iter().enumerate() {
            let end = starts.get(k + 1).map_or(n, |s| s.0);
            let (first, last) = (range.start + start, range.start + end - 1);
            let index = self.samples.indices[first];
            if index > 0 {
                let probability = result
                    .change_probability
                    .as_ref()
                    .map_or(f64::NAN, |p| if start == 0 { f64::NAN } else { p[start] });
                self.changes += 1;
                out.send(
                    OUT,
                    change(
                        &stream,
                        self.samples.timestamps_ns[first],
                        index,
                        result.log_map,
                        probability,
                    ),
                );
            }
            let model = &found.labels[model];
            self.segments += 1;
            let label = job
                .parent
                .as_ref()
                .map_or_else(|| model.clone(), |p| format!("{p}/{model}"));
            out.send(
                SEGMENTS,
                Message::new(
                    stream.clone(),
                    Body::Segment(Segment {
                        start_ns: self.samples.timestamps_ns[first],
                        end_ns: self.samples.timestamps_ns[last],
                        start_index: index,
                        end_index: self.samples.indices[last] + 1,
                        label,
                    }),
                ),
            );
        }
    }

    /// Where a skipped upstream segment starts, the segment before it ends: still a border.
    fn skipped_border(&mut self, range: std::ops::Range<usize>, out: &mut Outputs) {
        if let Some(&index) = self.samples.indices.get(range.start)
            && !range.is_empty()
            && index > 0
        {
            self.changes += 1;
            let stream = self.samples.stream.clone();
            let t = self.samples.timestamps_ns[range.start];
            out.send(OUT, change(&stream, t, index, f64::NAN, f64::NAN));
        }
    }
}

impl Node for FearnheadNode {
    fn process(&mut self, input: usize, msg: Message, _out: &mut Outputs) -> Result<(), NodeError> {
        match (&msg.body, input) {
            (Body::Samples(s), _) => self.samples.push(&self.id, &msg.stream, s)?,
            (Body::Segment(seg), WITHIN) => self.within.push(seg.clone()),
            (Body::Gap(_), SAMPLES) => self.samples.mark_gap(),
            _ => {}
        }
        Ok(())
    }

    fn finish(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        // Skipped upstream segments mark a border in place, between the segmented ones.
        let mut jobs: Vec<Job> = Vec::new();
        let mut borders: Vec<(usize, std::ops::Range<usize>)> = Vec::new();
        if self.within.is_empty() {
            jobs.extend(self.samples.runs().into_iter().map(|range| Job {
                range,
                parent: None,
            }));
        }
        for seg in std::mem::take(&mut self.within) {
            // The kept samples whose time falls inside the upstream segment.
            let t = &self.samples.timestamps_ns;
            let range =
                t.partition_point(|v| *v < seg.start_ns)..t.partition_point(|v| *v <= seg.end_ns);
            if self.skip_labels.contains(&seg.label) {
                borders.push((jobs.len(), range));
            } else if !range.is_empty() {
                jobs.push(Job {
                    range,
                    parent: Some(seg.label),
                });
            }
        }
        let found = self.segment_all(&jobs);
        let mut borders = borders.into_iter().peekable();
        for (i, (job, found)) in jobs.iter().zip(&found).enumerate() {
            while let Some((_, range)) = borders.next_if(|(before, _)| *before == i) {
                self.skipped_border(range, out);
            }
            self.emit(job, found, out);
        }
        for (_, range) in borders {
            self.skipped_border(range, out);
        }
        Ok(())
    }

    fn summary(&self) -> Option<String> {
        Some(format!(
            "{} segments, {} change points in {} samples{}{}",
            self.segments,
            self.changes,
            self.samples.seen,
            self.thin.note(),
            skipped_note(self.samples.skipped)
        ))
    }
}
