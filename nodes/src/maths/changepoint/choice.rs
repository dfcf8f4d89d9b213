//! Models chosen by name in a graph file, with their prior parameters: what the detector nodes
//! deserialise, and one enum that runs any of them.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::autoregressive::Autoregressive;
use super::known_variance::KnownVariance;
use super::model::{ObservationModel, Sample, marginals_one_by_one};
use super::normal_gamma::NormalGamma;
use super::threshold::Threshold;
use super::zero_mean::ZeroMean;

/// A model by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ModelName {
    /// Zero-mean Normal, Gamma prior on the precision (`a0`, `b0`).
    ZeroMean,
    /// Unknown mean, known variance (`mu0`, `sigma0_sq`, `sigma_sq`).
    KnownVariance,
    /// Unknown mean and variance (`mu0`, `k0`, `a0`, `b0`).
    NormalGamma,
    /// Contact threshold models of every hand (`gamma`, `p_o`, `hands`): 2^hands joint models.
    Threshold,
    /// AR(1) (`ar_nu`, `ar_gamma`, `ar_delta`).
    Ar1,
    /// AR(2).
    Ar2,
    /// AR(3).
    Ar3,
}

/// Prior parameters of every model; each model reads the ones it needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Prior {
    /// Gamma shape of the precision (zero_mean, normal_gamma), > 0.
    #[serde(default = "one")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub a0: f64,
    /// Gamma rate of the precision (zero_mean, normal_gamma), > 0 (paper 000: 20).
    #[serde(default = "one")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub b0: f64,
    /// Prior mean (known_variance, normal_gamma).
    #[serde(default)]
    pub mu0: f64,
    /// Pseudo-count of the prior mean (normal_gamma), > 0.
    #[serde(default = "one")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub k0: f64,
    /// Prior variance of the mean (known_variance), > 0.
    #[serde(default = "one")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub sigma0_sq: f64,
    /// Known noise variance (known_variance), > 0.
    #[serde(default = "one")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub sigma_sq: f64,
    /// Contact threshold γ in the input's units (threshold; paper 001: 15 to 80).
    #[serde(default = "default_gamma")]
    pub gamma: f64,
    /// Probability that a sample does not fit its contact model (threshold), in (0, 1).
    #[serde(default = "default_p_o")]
    #[schemars(extend("exclusiveMinimum" = 0.0, "exclusiveMaximum" = 1.0))]
    pub p_o: f64,
    /// Hands the channels are split into, in order (threshold), 1 to 8.
    #[serde(default = "default_hands")]
    #[schemars(range(min = 1, max = 8))]
    pub hands: usize,
    /// Inverse-gamma ν of the noise variance (ar1..ar3), > 0.
    #[serde(default = "default_ar_nu")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub ar_nu: f64,
    /// Inverse-gamma γ of the noise variance (ar1..ar3), > 0.
    #[serde(default = "default_ar_gamma")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub ar_gamma: f64,
    /// Prior scale δ of the AR coefficients (ar1..ar3), > 0.
    #[serde(default = "one")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub ar_delta: f64,
}

fn one() -> f64 {
    1.0
}
fn default_gamma() -> f64 {
    40.0
}
fn default_p_o() -> f64 {
    0.1
}
fn default_hands() -> usize {
    2
}
fn default_ar_nu() -> f64 {
    2.0
}
fn default_ar_gamma() -> f64 {
    0.2
}

impl Prior {
    /// Free parameters per segment of the model `name` over `channels` channels (what BIC
    /// counts): a precision or a mean per channel, both for `normal_gamma`, p coefficients
    /// and a variance for AR(p), one contact flag per hand for `threshold`.
    pub fn parameters(&self, name: ModelName, channels: usize) -> usize {
        match name {
            ModelName::ZeroMean | ModelName::KnownVariance => channels,
            ModelName::NormalGamma => 2 * channels,
            ModelName::Threshold => self.hands,
            ModelName::Ar1 => 2 * channels,
            ModelName::Ar2 => 3 * channels,
            ModelName::Ar3 => 4 * channels,
        }
    }

    /// The models `name` stands for over `channels` channels, each with a label (`threshold`
    /// gives one per contact pattern, `lr` … `LR`).
    pub fn models(&self, name: ModelName, channels: usize) -> Vec<(String, AnyModel)> {
        let one = |label: &str, m: AnyModel| vec![(label.to_owned(), m)];
        match name {
            ModelName::ZeroMean => one(
                "zero_mean",
                AnyModel::ZeroMean(ZeroMean::new(self.a0, self.b0, channels)),
            ),
            ModelName::KnownVariance => one(
                "known_variance",
                AnyModel::KnownVariance(KnownVariance::new(
                    self.mu0,
                    self.sigma0_sq,
                    self.sigma_sq,
                    channels,
                )),
            ),
            ModelName::NormalGamma => one(
                "normal_gamma",
                AnyModel::NormalGamma(NormalGamma::new(
                    self.mu0, self.k0, self.a0, self.b0, channels,
                )),
            ),
            ModelName::Threshold => Threshold::all(self.gamma, self.p_o, self.hands, channels)
                .into_iter()
                .map(|(label, m)| (label, AnyModel::Threshold(m)))
                .collect(),
            ModelName::Ar1 | ModelName::Ar2 | ModelName::Ar3 => {
                let order = match name {
                    ModelName::Ar1 => 1,
                    ModelName::Ar2 => 2,
                    _ => 3,
                };
                one(
                    &format!("ar{order}"),
                    AnyModel::Autoregressive(Autoregressive::new(
                        order,
                        self.ar_nu,
                        self.ar_gamma,
                        self.ar_delta,
                        channels,
                    )),
                )
            }
        }
    }
}

/// Any of the models, so one detector can hold a mixed set.
#[derive(Debug, Clone)]
pub enum AnyModel {
    /// See [`ZeroMean`].
    ZeroMean(ZeroMean),
    /// See [`KnownVariance`].
    KnownVariance(KnownVariance),
    /// See [`NormalGamma`].
    NormalGamma(NormalGamma),
    /// See [`Threshold`].
    Threshold(Threshold),
    /// See [`Autoregressive`].
    Autoregressive(Autoregressive),
}

macro_rules! each {
    ($self:expr, $m:ident => $body:expr) => {
        match $self {
            AnyModel::ZeroMean($m) => $body,
            AnyModel::KnownVariance($m) => $body,
            AnyModel::NormalGamma($m) => $body,
            AnyModel::Threshold($m) => $body,
            AnyModel::Autoregressive($m) => $body,
        }
    };
}

impl ObservationModel for AnyModel {
    fn stats_len(&self) -> usize {
        each!(self, m => m.stats_len())
    }
    fn lags(&self) -> usize {
        each!(self, m => m.lags())
    }
    fn reserve(&mut self, len: usize) {
        each!(self, m => m.reserve(len))
    }
    fn init(&self, stats: &mut [f64]) {
        each!(self, m => m.init(stats))
    }
    #[inline]
    fn predict_update(&self, stats: &mut [f64], x: Sample<'_>) -> f64 {
        each!(self, m => m.predict_update(stats, x))
    }
    fn predict_update_many(&self, stats: &mut [f64], x: Sample<'_>, out: &mut [f64]) {
        each!(self, m => m.predict_update_many(stats, x, out))
    }
    fn log_marginal(&self, stats: &[f64]) -> f64 {
        each!(self, m => m.log_marginal(stats))
    }
    fn additive_len(&self) -> usize {
        each!(self, m => m.additive_len())
    }
    fn additive(&self, x: Sample<'_>, out: &mut [f64]) {
        each!(self, m => m.additive(x, out))
    }
    fn marginals_ending_at(&self, sums: &[f64], s: usize, starts: &[usize], out: &mut [f64]) {
        each!(self, m => m.marginals_ending_at(sums, s, starts, out))
    }
    // A set of AR models only (paper 001's AR(1..3)) shares its factorisations; any other
    // set goes model by model.
    fn marginals_ending_at_together(
        models: &[Self],
        sums: &[Vec<f64>],
        s: usize,
        starts: &[usize],
        acc: &mut [Vec<f64>],
    ) {
        let autoregressive: Option<Vec<&Autoregressive>> = models
            .iter()
            .map(|m| match m {
                AnyModel::Autoregressive(ar) => Some(ar),
                _ => None,
            })
            .collect();
        match autoregressive {
            Some(ar) => {
                let sums: Vec<&[f64]> = sums.iter().map(Vec::as_slice).collect();
                Autoregressive::marginals_of_orders(&ar, &sums, s, starts, acc);
            }
            None => marginals_one_by_one(models, sums, s, starts, acc),
        }
    }
}
