//! `changepoint.pelt`: penalised exact segmentation (PELT) at end-of-stream, over the same
//! observation models as the Bayesian detectors: what users of ruptures or R's changepoint
//! reach for, with BIC or MBIC penalties, and the within/skip of `changepoint.fearnhead`.

use segflow::prelude::*;

use super::ThinParams;
use super::fearnhead::{Common, FearnheadNode, Method, Models, Penalty, PenaltyName};
use crate::maths::changepoint::choice::{ModelName, Prior};

/// Parameters of `changepoint.pelt`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
pub struct Params {
    /// Model or list of models (each segment's cost is the best one's log marginal), as
    /// `changepoint.fearnhead` takes them; default `normal_gamma`.
    #[serde(default = "default_models")]
    pub model: Models,
    /// Prior weight of each listed model, > 0; default equal.
    #[serde(default)]
    pub weights: Vec<f64>,
    /// Prior parameters of the models.
    #[serde(flatten)]
    pub prior: Prior,
    /// Nats a change costs: `bic` (k/2 · ln n, k the models' free parameters per segment,
    /// n the samples segmented; the default), `mbic` ((k + 1)/2 · ln n) or a number > 0.
    #[serde(default = "default_penalty")]
    pub penalty: Penalty,
    /// Standardise each channel over the input (each marked segment separately) first.
    #[serde(default)]
    pub standardize: bool,
    /// Upstream segments with these labels are not segmented further.
    #[serde(default)]
    pub skip_labels: Vec<String>,
    /// Thinning of the change points found.
    #[serde(flatten)]
    pub thin: ThinParams,
}

fn default_models() -> Models {
    Models::One(ModelName::NormalGamma)
}

fn default_penalty() -> Penalty {
    Penalty::Named(PenaltyName::Bic)
}

/// The `changepoint.pelt` node: the offline machinery of `changepoint.fearnhead` with PELT's
/// recursion.
pub struct PeltNode(FearnheadNode);

impl NodeKind for PeltNode {
    type Params = Params;
    const KIND: &'static str = "changepoint.pelt";
    const SUMMARY: &'static str = "Penalised exact segmentation (PELT, BIC/MBIC or a fixed penalty) over the observation models, at end-of-stream.";
    const INPUTS: &'static [InputPort] = FearnheadNode::INPUTS;
    const OUTPUTS: &'static [OutputPort] = &[
        OutputPort {
            name: "out",
            kind: MessageKind::ChangePoints,
            doc: "first sample of every segment but the stream's first, skipped upstream segments included; score = the penalised log likelihood, probability NaN",
        },
        OutputPort {
            name: "segments",
            kind: MessageKind::Segments,
            doc: "every segment, labelled with its best model (`parent/model` inside an upstream segment)",
        },
    ];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        if let Penalty::Nats(v) = params.penalty
            && !(v.is_finite() && v > 0.0)
        {
            return Err(ParamError::field(
                "penalty",
                format!("{v} is not a penalty: give `bic`, `mbic` or a finite number of nats > 0"),
            ));
        }
        let common = Common {
            model: &params.model,
            weights: &params.weights,
            prior: &params.prior,
            standardize: params.standardize,
            skip_labels: &params.skip_labels,
            thin: &params.thin,
        };
        FearnheadNode::new(&ctx.node_id, common, Method::Pelt(params.penalty)).map(PeltNode)
    }
}

impl Node for PeltNode {
    fn process(&mut self, input: usize, msg: Message, out: &mut Outputs) -> Result<(), NodeError> {
        self.0.process(input, msg, out)
    }

    fn finish(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        self.0.finish(out)
    }

    fn summary(&self) -> Option<String> {
        self.0.summary()
    }
}
