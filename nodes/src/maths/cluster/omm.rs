//! Ordered Means Models (OMMs) and k-OMMs clustering of segments into action classes
//! (Großekathöfer et al. 2011/2012; Barchunova et al., §5: "an efficient variant of HMMs with
//! flexible left-to-right topology and Gaussian emission densities", clustered like k-means with
//! the distance d(X, θ) = −ln p(X | θ)). The model below is a reconstruction; every choice that
//! the papers leave open (or that memory of them does) is stated here and is what the code does.
//!
//! # The model
//!
//! - Parameters θ = (μ_1 … μ_K) ∈ R^{K×D}, K states in a fixed left-to-right order, and one
//!   isotropic variance σ² per model: emissions N(x; μ_k, σ²I). No transition probabilities.
//! - An alignment maps frame t (of T) to a state a_t. [`Alignment::NonDecreasing`] (the
//!   default) allows self-loops, a_1 ≤ … ≤ a_T, so a segment may be longer than K; there are
//!   |A| = C(T+K−1, T) of them. [`Alignment::Strict`] requires a_1 < … < a_T (each state emits at
//!   most once, states may be skipped), hence T ≤ K (an error otherwise), |A| = C(K, T).
//! - Start and end are free: a_1 and a_T may be any state, so a segment that matches only part
//!   of a prototype pays only for the share of alignments that stay in that part.
//! - All alignments are equally likely: p(X | θ) = |A|⁻¹ Σ_{a∈A} Π_t N(x_t; μ_{a_t}, σ²I); ln |A|
//!   comes from `lgamma`.
//! - Distance ([`Distance`]): −ln p(X | θ) / T per frame (the default, so that segments of
//!   different lengths compare) or −ln p(X | θ) in total.
//!
//! # Computation
//!
//! The forward recursion α_1(k) = ln N(x_1|μ_k), α_t(k) = ln N(x_t|μ_k) + ln Σ_{j≤k} e^{α_{t−1}(j)}
//! (j < k for the strict variant), ln p = ln Σ_k e^{α_T(k)} − ln |A|, costs O(T·K·D). It is exact
//! in log space with no logarithm per cell: each α_t(k) is held as o + ln m with a multiplier
//! m ≥ 1 (folded into o past 2^64), and prefix sums are taken relative to the running maximum
//! of o, so the largest term of every sum is at least 1 and nothing that matters can underflow
//! (a per-frame-scaled linear forward would silently drop alignments when σ is small next to
//! the jumps in the data). Terms below e^−90 of that (under 2^−65 even with the largest
//! multiplier) count as 0, and groups of four of them cost no exponential; every other cell
//! costs one exponential, four at a time (`wide` vectors, a polynomial within 2 ulp). The
//! backward recursion (β plus the emission) is the same recursion on the time- and
//! state-reversed emissions, run as a second lane beside the forward one; posteriors
//! γ_t(k) ∝ e^{α_t(k) + β_t(k)} are normalised per frame.
//!
//! Emissions come from ‖x − c‖² − 2(x − c)·(μ − c) + ‖μ − c‖²: one T×D by D×(models·K) product
//! per segment (nalgebra's `gemm`, i.e. matrixmultiply, which picks AVX2/FMA/AVX-512 at run
//! time), with c the mean of all means, so that the cancellation error stays near ε‖x − c‖²/σ²
//! per frame. Where only the nearest model matters (k-OMMs seeding and assignment,
//! [`OmmSet::classify`]), models are run in order of the bound −ln p(X | θ) ≥
//! −Σ_t max_k ln N(x_t|μ_k) (no alignment beats every frame taking its best state), and a model
//! whose bound exceeds the best exact distance so far by a relative 10⁻⁹ (far above rounding)
//! is not run at all: the nearest model and its distance are exactly those of evaluating all.
//!
//! Values beyond ±[`MAX_ABS_VALUE`] and σ² outside [[`MIN_VARIANCE`], [`MAX_VARIANCE`]] are
//! refused so that every emission and every sum above stays finite.
//!
//! # Training (EM)
//!
//! E-step: forward–backward posteriors γ_t(k) for every training segment. M-step:
//! μ_k = Σ_i w_i Σ_t γ^i_t(k) x^i_t / Σ_i w_i Σ_t γ^i_t(k) with w_i = 1/T_i for the per-frame
//! distance (every segment counts once, whatever its length, so EM increases exactly the
//! k-OMMs objective) and w_i = 1 for the total one. A state whose weighted mass is at most
//! 10⁻¹² of the total keeps its mean: it explains nothing, and a weighted mean of the few frames
//! it barely touches would be noise; keeping it is still a (generalised) EM step, so the
//! objective never decreases. σ² is either fixed ([`Variance::Fixed`], the default) or
//! re-estimated ([`Variance::Estimated`]) as Σ w γ ‖x − μ_k‖² / (D Σ_i w_i T_i) with the new
//! means, floored at `min` (a cluster of identical segments would otherwise collapse to σ² = 0).
//! Initialisation ([`Omm::from_segment`]): one segment linearly resampled to K points, μ_i at
//! frame position i(T−1)/(K−1) (the middle frame when K = 1).
//!
//! # k-OMMs
//!
//! [`k_omms`]: the first prototype is a uniformly drawn segment; each further one is drawn with
//! probability ∝ d_i − min_j d_j, d_i the distance of segment i to its nearest prototype so far
//! (the shift makes per-frame NLLs, which may be negative, into weights ≥ 0); segments already
//! drawn get weight 0, and when all weights are 0 the draw is uniform over the rest. Each
//! prototype is [`Omm::from_segment`] of its segment. Then: assign every segment to the model of
//! smallest distance (ties to the lower index); stop if no label changed; give an empty cluster
//! the worst-explained segment of a cluster with ≥ 2 members (and a model resampled from it);
//! re-estimate every model with `em_iterations` EM iterations on its members (continuing from
//! its current means); repeat, at most `max_iterations` times. The result reports each
//! segment's label and distance, Σ distances (the objective) and whether it converged.
//! Segments are spread over threads (std scoped threads; per-segment results are combined in
//! segment order), so the result does not depend on how many.

use std::ops::Range;

use nalgebra::{DMatrixView, DMatrixViewMut};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};
use wide::bytemuck::cast;
use wide::{f64x4, u64x4};

use crate::maths::parallel::{parallel_map, workers};

/// Largest magnitude accepted in data and means: far beyond any sensor, small enough that
/// squared distances over σ² never overflow.
pub const MAX_ABS_VALUE: f64 = 1e50;
/// Smallest σ² accepted (see [`MAX_ABS_VALUE`]).
pub const MIN_VARIANCE: f64 = 1e-50;
/// Largest σ² accepted.
pub const MAX_VARIANCE: f64 = 1e50;

/// Multipliers are folded into their logarithm past this (2^64): rarely, even in a flat lattice
/// where they grow by up to K per step.
const FOLD: f64 = 18446744073709551616.0;
/// Exponents below this are taken as 0 in the lattice: a term m·e^v with m ≤ 2^64 is then below
/// 2^−65 of a sum that is at least 1.
const LATTICE_FLOOR: f64 = -90.0;
/// The same for posteriors, which carry two multipliers: 2^128 · e^−135 < 2^−66.
const POSTERIOR_FLOOR: f64 = -135.0;
/// Share of the posterior mass at or below which a state keeps its mean in the M-step.
const EMPTY_STATE: f64 = 1e-12;
const FILE_FORMAT: &str = "segflow-omm";
const FILE_VERSION: u32 = 1;

/// Everything that can be wrong with the input; the maths itself never fails.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OmmError {
    /// A segment without frames has no likelihood.
    #[error("omm: a segment needs at least one frame")]
    EmptySegment,
    /// Frames of no values cannot be compared.
    #[error("omm: the dimension D must be at least 1")]
    ZeroDimension,
    /// The values do not split into frames of D.
    #[error("omm: {values} values are not a whole number of {dim}-dimensional frames")]
    RaggedSegment { values: usize, dim: usize },
    /// NaN, ±∞ or beyond ±[`MAX_ABS_VALUE`] in a segment.
    #[error(
        "omm: value {value} at frame {frame}, channel {channel} is not a finite number within \
         ±1e50"
    )]
    BadValue {
        frame: usize,
        channel: usize,
        value: f64,
    },
    /// The segment's D is not the model's.
    #[error("omm: the segment has {found} channels but the model expects {expected}")]
    DimensionMismatch { expected: usize, found: usize },
    /// K = 0.
    #[error("omm: an OMM needs at least one state (K = 0)")]
    ZeroStates,
    /// σ² ≤ 0, NaN, or outside [[`MIN_VARIANCE`], [`MAX_VARIANCE`]].
    #[error("omm: variance σ² = {0} is outside [1e-50, 1e50]")]
    BadVariance(f64),
    /// An estimated σ² whose floor is above its start.
    #[error("omm: the variance floor {min} is above the initial variance {initial}")]
    VarianceFloor { min: f64, initial: f64 },
    /// The strict alignment cannot place more frames than states.
    #[error(
        "omm: the strict alignment takes at most K = {states} frames, the segment has {frames}"
    )]
    TooLongForStrict { frames: usize, states: usize },
    /// Nothing to train or cluster.
    #[error("omm: no segments given")]
    NoSegments,
    /// k = 0.
    #[error("omm: k-OMMs needs at least one cluster (k = 0)")]
    ZeroClusters,
    /// Each cluster is seeded from its own segment.
    #[error("omm: k = {clusters} clusters need at least as many segments, got {segments}")]
    TooFewSegments { clusters: usize, segments: usize },
    /// Means that are not K × D values.
    #[error("omm: {found} mean values are not K × D = {expected}")]
    MeansShape { expected: usize, found: usize },
    /// NaN, ±∞ or beyond ±[`MAX_ABS_VALUE`] in a model's means.
    #[error(
        "omm: mean {value} of state {state}, channel {channel} is not a finite number within \
         ±1e50"
    )]
    BadMean {
        state: usize,
        channel: usize,
        value: f64,
    },
    /// A set without models classifies nothing.
    #[error("omm: a model set needs at least one model")]
    NoModels,
    /// Distances under different D or configurations do not compare.
    #[error("omm: the models of one set must share D and the configuration")]
    MixedModels,
    /// Channel names that are not one per channel.
    #[error("omm: {names} channel names for {dim} channels")]
    ChannelNames { names: usize, dim: usize },
    /// A model file that does not parse or does not hold a valid model set.
    #[error("omm: model file: {0}")]
    File(String),
}

/// Which alignments of frames to states count (see the module docs).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Alignment {
    /// a_1 ≤ … ≤ a_T: self-loops, so segments longer than K fit.
    #[default]
    NonDecreasing,
    /// a_1 < … < a_T: each state emits at most once; needs T ≤ K.
    Strict,
}

/// How −ln p(X | θ) becomes the clustering distance.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Distance {
    /// Divided by T, so that long segments do not dominate the objective and the assignment.
    #[default]
    PerFrame,
    /// As is: the paper's objective.
    Total,
}

/// How training treats σ².
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Variance {
    /// A hyper-parameter that sets the scale of "similar"; never changed.
    Fixed(f64),
    /// Starts at `initial`, re-estimated in every M-step, never below `min`.
    Estimated {
        /// σ² of a fresh model, before its first M-step.
        initial: f64,
        /// The floor that keeps a tight cluster from collapsing to σ² = 0.
        min: f64,
    },
}

impl Variance {
    /// σ² of a freshly initialised model.
    pub fn initial(&self) -> f64 {
        match *self {
            Variance::Fixed(v) => v,
            Variance::Estimated { initial, .. } => initial,
        }
    }
}

/// Finite and within ±[`MAX_ABS_VALUE`].
fn usable(v: f64) -> bool {
    v.is_finite() && v.abs() <= MAX_ABS_VALUE
}

fn check_variance(v: f64) -> Result<(), OmmError> {
    if (MIN_VARIANCE..=MAX_VARIANCE).contains(&v) {
        Ok(())
    } else {
        Err(OmmError::BadVariance(v))
    }
}

/// The shape and training rules of an OMM, shared by all models of a k-OMMs fit and written to
/// the model file so that a reader evaluates distances the same way.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OmmConfig {
    /// K, the number of states (means): the temporal resolution of a prototype.
    pub states: usize,
    /// Which alignments count (self-loops or not).
    #[serde(default)]
    pub alignment: Alignment,
    /// Fixed or estimated σ².
    pub variance: Variance,
    /// Per-frame or total NLL, for assignment and (as weights) for training.
    #[serde(default)]
    pub distance: Distance,
}

impl OmmConfig {
    /// K states, a fixed σ² and the default alignment and distance: the usual choice.
    pub fn new(states: usize, variance: f64) -> Self {
        OmmConfig {
            states,
            alignment: Alignment::default(),
            variance: Variance::Fixed(variance),
            distance: Distance::default(),
        }
    }

    /// Refuses K = 0 and unusable variances before any work starts.
    pub fn validate(&self) -> Result<(), OmmError> {
        if self.states == 0 {
            return Err(OmmError::ZeroStates);
        }
        match self.variance {
            Variance::Fixed(v) => check_variance(v),
            Variance::Estimated { initial, min } => {
                check_variance(initial)?;
                check_variance(min)?;
                if min > initial {
                    return Err(OmmError::VarianceFloor { min, initial });
                }
                Ok(())
            }
        }
    }

    fn strict(&self) -> bool {
        self.alignment == Alignment::Strict
    }

    fn weight(&self, frames: usize) -> f64 {
        match self.distance {
            Distance::PerFrame => 1.0 / frames as f64,
            Distance::Total => 1.0,
        }
    }
}

/// One segment: T frames of D values, row-major, checked once here so that the maths after it
/// needs no checks.
#[derive(Debug, Clone, Copy)]
pub struct Segment<'a> {
    values: &'a [f64],
    dim: usize,
}

impl<'a> Segment<'a> {
    /// Refuses empty, ragged and non-finite (or absurdly large) data.
    pub fn new(values: &'a [f64], dim: usize) -> Result<Self, OmmError> {
        if dim == 0 {
            return Err(OmmError::ZeroDimension);
        }
        if values.is_empty() {
            return Err(OmmError::EmptySegment);
        }
        if !values.len().is_multiple_of(dim) {
            return Err(OmmError::RaggedSegment {
                values: values.len(),
                dim,
            });
        }
        if let Some(i) = values.iter().position(|&v| !usable(v)) {
            return Err(OmmError::BadValue {
                frame: i / dim,
                channel: i % dim,
                value: values[i],
            });
        }
        Ok(Segment { values, dim })
    }

    /// T.
    pub fn frames(&self) -> usize {
        self.values.len() / self.dim
    }

    /// D.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// The frames, row-major.
    pub fn values(&self) -> &'a [f64] {
        self.values
    }
}

/// One Ordered Means Model: its configuration, σ² and K × D means.
#[derive(Debug, Clone, PartialEq)]
pub struct Omm {
    config: OmmConfig,
    dim: usize,
    variance: f64,
    means: Vec<f64>,
}

/// Posterior state probabilities of one segment under one model.
#[derive(Debug, Clone, PartialEq)]
pub struct Posteriors {
    /// ln p(X | θ).
    pub log_likelihood: f64,
    /// γ_t(k) = P(a_t = k | X), row-major T × K; each row sums to 1.
    pub gamma: Vec<f64>,
}

/// The result of [`Omm::train`].
#[derive(Debug, Clone, PartialEq)]
pub struct Training {
    /// The model after the last iteration.
    pub model: Omm,
    /// The objective Σ_i w_i ln p(X_i | θ) (w_i as in the module docs) before each iteration and
    /// after the last; EM never lets it decrease.
    pub objective: Vec<f64>,
}

impl Omm {
    /// A model from explicit means (row-major K × D, K = `config.states`), e.g. read from a file.
    pub fn new(
        config: OmmConfig,
        dim: usize,
        variance: f64,
        means: Vec<f64>,
    ) -> Result<Self, OmmError> {
        config.validate()?;
        check_variance(variance)?;
        if dim == 0 {
            return Err(OmmError::ZeroDimension);
        }
        let expected = config.states * dim;
        if means.len() != expected {
            return Err(OmmError::MeansShape {
                expected,
                found: means.len(),
            });
        }
        if let Some(i) = means.iter().position(|&v| !usable(v)) {
            return Err(OmmError::BadMean {
                state: i / dim,
                channel: i % dim,
                value: means[i],
            });
        }
        Ok(Omm {
            config,
            dim,
            variance,
            means,
        })
    }

    /// The standard initialisation: `segment` linearly resampled to K points, σ² at its initial
    /// value.
    pub fn from_segment(segment: &Segment<'_>, config: &OmmConfig) -> Result<Self, OmmError> {
        config.validate()?;
        let (frames, dim, k) = (segment.frames(), segment.dim, config.states);
        let x = segment.values;
        let mut means = Vec::with_capacity(k * dim);
        for i in 0..k {
            let position = if k == 1 {
                (frames - 1) as f64 / 2.0
            } else {
                i as f64 * (frames - 1) as f64 / (k - 1) as f64
            };
            let lo = (position.floor() as usize).min(frames - 1);
            let hi = (lo + 1).min(frames - 1);
            let f = position - lo as f64;
            let (a, b) = (&x[lo * dim..][..dim], &x[hi * dim..][..dim]);
            means.extend(a.iter().zip(b).map(|(a, b)| a + f * (b - a)));
        }
        Omm::new(*config, dim, config.variance.initial(), means)
    }

    /// How it was built and is to be trained and compared.
    pub fn config(&self) -> &OmmConfig {
        &self.config
    }

    /// D.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// K.
    pub fn states(&self) -> usize {
        self.config.states
    }

    /// The current σ² (after training, the estimate when it is estimated).
    pub fn variance(&self) -> f64 {
        self.variance
    }

    /// Row-major K × D.
    pub fn means(&self) -> &[f64] {
        &self.means
    }

    fn check(&self, segment: &Segment<'_>) -> Result<(), OmmError> {
        check_segment(segment, self.dim, &self.config)
    }

    /// ln p(X | θ).
    pub fn log_likelihood(&self, segment: &Segment<'_>) -> Result<f64, OmmError> {
        self.check(segment)?;
        let bank = Bank::new(std::slice::from_ref(self));
        Ok(bank.log_likelihoods(segment, &mut Scratch::default())[0])
    }

    /// d(X, θ) as configured ([`Distance`]).
    pub fn distance(&self, segment: &Segment<'_>) -> Result<f64, OmmError> {
        let ll = self.log_likelihood(segment)?;
        Ok(distance(ll, segment.frames(), self.config.distance))
    }

    /// Forward–backward state posteriors.
    pub fn posteriors(&self, segment: &Segment<'_>) -> Result<Posteriors, OmmError> {
        self.check(segment)?;
        let bank = Bank::new(std::slice::from_ref(self));
        let mut scratch = Scratch::default();
        let log_likelihood = bank.forward_backward(0, segment, &mut scratch);
        Ok(Posteriors {
            log_likelihood,
            gamma: scratch.gamma,
        })
    }

    /// `iterations` EM iterations from this model on `segments` (on all cores).
    pub fn train(&self, segments: &[Segment<'_>], iterations: usize) -> Result<Training, OmmError> {
        if segments.is_empty() {
            return Err(OmmError::NoSegments);
        }
        for s in segments {
            self.check(s)?;
        }
        let threads = workers(0);
        let labels = vec![0; segments.len()];
        let weights = weights(segments, &self.config);
        let mut model = self.clone();
        let models = std::slice::from_mut(&mut model);
        let mut objective = Vec::with_capacity(iterations + 1);
        for _ in 0..iterations {
            objective.push(em_round(models, segments, &labels, &weights, threads)[0]);
        }
        let lls = log_likelihoods(&Bank::new(models), segments, threads);
        objective.push(lls.iter().zip(&weights).map(|(l, w)| w * l).sum());
        Ok(Training { model, objective })
    }
}

fn check_segment(segment: &Segment<'_>, dim: usize, config: &OmmConfig) -> Result<(), OmmError> {
    if segment.dim != dim {
        return Err(OmmError::DimensionMismatch {
            expected: dim,
            found: segment.dim,
        });
    }
    if config.strict() && segment.frames() > config.states {
        return Err(OmmError::TooLongForStrict {
            frames: segment.frames(),
            states: config.states,
        });
    }
    Ok(())
}

fn distance(log_likelihood: f64, frames: usize, kind: Distance) -> f64 {
    match kind {
        Distance::PerFrame => -log_likelihood / frames as f64,
        Distance::Total => -log_likelihood,
    }
}

fn weights(segments: &[Segment<'_>], config: &OmmConfig) -> Vec<f64> {
    segments.iter().map(|s| config.weight(s.frames())).collect()
}

/// ln |A|: the number of alignments of `frames` frames to `states` states.
fn log_alignments(frames: usize, states: usize, strict: bool) -> f64 {
    let (t, k) = (frames as f64, states as f64);
    if strict {
        libm::lgamma(k + 1.0) - libm::lgamma(t + 1.0) - libm::lgamma(k - t + 1.0)
    } else {
        libm::lgamma(t + k) - libm::lgamma(t + 1.0) - libm::lgamma(k)
    }
}

/// The label of a segment under a set of models.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Classification {
    /// Index of the nearest model.
    pub label: usize,
    /// Its distance.
    pub distance: f64,
}

/// Fitted models with what a reader needs to use them: the shared configuration (inside each
/// model), D, and optionally the channel names of the data they were fitted on.
#[derive(Debug, Clone, PartialEq)]
pub struct OmmSet {
    models: Vec<Omm>,
    channels: Option<Vec<String>>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SetFile {
    format: String,
    version: u32,
    dim: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    channels: Option<Vec<String>>,
    config: OmmConfig,
    models: Vec<ModelFile>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelFile {
    variance: f64,
    /// K rows of D.
    means: Vec<Vec<f64>>,
}

impl OmmSet {
    /// Models that share D and the configuration (so that their distances compare).
    pub fn new(models: Vec<Omm>) -> Result<Self, OmmError> {
        let first = models.first().ok_or(OmmError::NoModels)?;
        if models
            .iter()
            .any(|m| m.dim != first.dim || m.config != first.config)
        {
            return Err(OmmError::MixedModels);
        }
        Ok(OmmSet {
            models,
            channels: None,
        })
    }

    /// Names the D channels, so that a reader can check it is fed the same data.
    pub fn with_channels(mut self, names: Vec<String>) -> Result<Self, OmmError> {
        if names.len() != self.dim() {
            return Err(OmmError::ChannelNames {
                names: names.len(),
                dim: self.dim(),
            });
        }
        self.channels = Some(names);
        Ok(self)
    }

    /// The models, in label order.
    pub fn models(&self) -> &[Omm] {
        &self.models
    }

    /// D.
    pub fn dim(&self) -> usize {
        self.models[0].dim
    }

    /// The configuration all models share.
    pub fn config(&self) -> &OmmConfig {
        &self.models[0].config
    }

    /// The names of the D channels, when known.
    pub fn channels(&self) -> Option<&[String]> {
        self.channels.as_deref()
    }

    /// d(X, θ_j) for every model j.
    pub fn distances(&self, segment: &Segment<'_>) -> Result<Vec<f64>, OmmError> {
        check_segment(segment, self.dim(), self.config())?;
        let bank = Bank::new(&self.models);
        let lls = bank.log_likelihoods(segment, &mut Scratch::default());
        let kind = self.config().distance;
        Ok(lls
            .into_iter()
            .map(|ll| distance(ll, segment.frames(), kind))
            .collect())
    }

    /// The nearest model (ties to the lower index) and its distance; cheaper than
    /// [`OmmSet::distances`], since models that cannot be nearest are not evaluated in full.
    pub fn classify(&self, segment: &Segment<'_>) -> Result<Classification, OmmError> {
        check_segment(segment, self.dim(), self.config())?;
        let bank = Bank::new(&self.models);
        let d = bank.screened(
            segment,
            self.config().distance,
            f64::INFINITY,
            &mut Scratch::default(),
        );
        let label = argmin(&d);
        Ok(Classification {
            label,
            distance: d[label],
        })
    }

    /// The model file: format tag and version, D, channel names, the configuration, and each
    /// model's σ² and means.
    pub fn to_toml(&self) -> Result<String, OmmError> {
        let dim = self.dim();
        let file = SetFile {
            format: FILE_FORMAT.into(),
            version: FILE_VERSION,
            dim,
            channels: self.channels.clone(),
            config: *self.config(),
            models: self
                .models
                .iter()
                .map(|m| ModelFile {
                    variance: m.variance,
                    means: m.means.chunks(dim).map(<[f64]>::to_vec).collect(),
                })
                .collect(),
        };
        toml::to_string(&file).map_err(|e| OmmError::File(e.to_string()))
    }

    /// Reads [`OmmSet::to_toml`]'s output back, checking every shape and value; every
    /// problem is an [`OmmError::File`] that says what is wrong where.
    pub fn from_toml_str(text: &str) -> Result<Self, OmmError> {
        let invalid = |e: OmmError| file_error("", &e);
        let file: SetFile = toml::from_str(text).map_err(|e| OmmError::File(e.to_string()))?;
        if file.format != FILE_FORMAT {
            return Err(OmmError::File(format!(
                "format is \"{}\", expected \"{FILE_FORMAT}\"",
                file.format
            )));
        }
        if file.version != FILE_VERSION {
            return Err(OmmError::File(format!(
                "version {} is not supported (only {FILE_VERSION})",
                file.version
            )));
        }
        file.config.validate().map_err(invalid)?;
        let mut models = Vec::with_capacity(file.models.len());
        for (j, m) in file.models.into_iter().enumerate() {
            if m.means.len() != file.config.states || m.means.iter().any(|r| r.len() != file.dim) {
                return Err(OmmError::File(format!(
                    "model {j}: means must be {} rows of {} values",
                    file.config.states, file.dim
                )));
            }
            let means = m.means.into_iter().flatten().collect();
            let model = Omm::new(file.config, file.dim, m.variance, means)
                .map_err(|e| file_error(&format!("model {j}: "), &e))?;
            models.push(model);
        }
        let set = OmmSet::new(models).map_err(invalid)?;
        match file.channels {
            Some(names) => set.with_channels(names).map_err(invalid),
            None => Ok(set),
        }
    }
}

/// A model-file error that explains `cause` (without repeating its "omm: ").
fn file_error(context: &str, cause: &OmmError) -> OmmError {
    let message = cause.to_string();
    OmmError::File(format!("{context}{}", message.trim_start_matches("omm: ")))
}

/// The index of the smallest value, the first of equal ones.
fn argmin(values: &[f64]) -> usize {
    let mut best = 0;
    for (i, v) in values.iter().enumerate() {
        if *v < values[best] {
            best = i;
        }
    }
    best
}

/// Settings of [`k_omms`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KOmmsConfig {
    /// k, the number of clusters (models).
    pub clusters: usize,
    /// The shape and training rules shared by the k models.
    pub model: OmmConfig,
    /// Rounds of assign + re-estimate at most; the fit reports whether it converged before.
    #[serde(default = "default_max_iterations")]
    pub max_iterations: usize,
    /// EM iterations per model per round: a few suffice, since the next round continues them.
    #[serde(default = "default_em_iterations")]
    pub em_iterations: usize,
    /// Seeds the k-means++ draw: the same seed and data give the same fit.
    #[serde(default)]
    pub seed: u64,
    /// Worker threads; 0 takes every core. The result does not depend on it.
    #[serde(default)]
    pub threads: usize,
}

fn default_max_iterations() -> usize {
    100
}

fn default_em_iterations() -> usize {
    2
}

impl KOmmsConfig {
    /// k clusters of `model`s with the default iteration limits, on all cores.
    pub fn new(clusters: usize, model: OmmConfig, seed: u64) -> Self {
        KOmmsConfig {
            clusters,
            model,
            max_iterations: default_max_iterations(),
            em_iterations: default_em_iterations(),
            seed,
            threads: 0,
        }
    }
}

/// The result of [`k_omms`].
#[derive(Debug, Clone, PartialEq)]
pub struct KOmmsFit {
    /// The k prototypes, ready to classify new segments or to be saved.
    pub models: OmmSet,
    /// The cluster of every segment: its nearest model in `models`.
    pub labels: Vec<usize>,
    /// Every segment's distance to its model.
    pub distances: Vec<f64>,
    /// Σ distances, the minimised objective.
    pub objective: f64,
    /// Rounds of assign + re-estimate done.
    pub iterations: usize,
    /// Whether the last round changed no label (rather than hitting `max_iterations`).
    pub converged: bool,
}

/// Clusters `segments` into k groups with k OMM prototypes (see the module docs).
pub fn k_omms(segments: &[Segment<'_>], config: &KOmmsConfig) -> Result<KOmmsFit, OmmError> {
    let model = &config.model;
    model.validate()?;
    let k = config.clusters;
    if k == 0 {
        return Err(OmmError::ZeroClusters);
    }
    let first = segments.first().ok_or(OmmError::NoSegments)?;
    let n = segments.len();
    if n < k {
        return Err(OmmError::TooFewSegments {
            clusters: k,
            segments: n,
        });
    }
    for s in segments {
        check_segment(s, first.dim, model)?;
    }
    let threads = workers(config.threads);
    let weights = weights(segments, model);
    // Distances of every segment to every model of `bank`, exact where they decide the nearest
    // model (below `ceiling[i]`), bounds elsewhere (see `Bank::screened`).
    let screened = |bank: &Bank, ceiling: Option<&[f64]>| -> Vec<f64> {
        parallel_map(n, threads, |i, s| {
            let ceiling = ceiling.map_or(f64::INFINITY, |c| c[i]);
            bank.screened(&segments[i], model.distance, ceiling, s)
        })
        .concat()
    };

    // k-means++ seeding; `dist` (n × k) is also the first assignment's distance matrix.
    let mut rng = StdRng::seed_from_u64(config.seed);
    let mut models: Vec<Omm> = Vec::with_capacity(k);
    let mut chosen = vec![false; n];
    let mut nearest = vec![f64::INFINITY; n];
    let mut dist = vec![0.0; n * k];
    let mut pick = rng.random_range(0..n);
    for c in 0..k {
        chosen[pick] = true;
        models.push(Omm::from_segment(&segments[pick], model)?);
        let column = screened(&Bank::new(&models[c..=c]), Some(&nearest));
        for (i, d) in column.into_iter().enumerate() {
            dist[i * k + c] = d;
            nearest[i] = nearest[i].min(d);
        }
        if c + 1 < k {
            pick = spread_pick(&nearest, &chosen, &mut rng);
        }
    }

    let assign = |dist: &[f64]| -> Vec<usize> { dist.chunks(k).map(argmin).collect() };
    let mut labels = assign(&dist);
    let mut iterations = 0;
    let mut converged = false;
    while iterations < config.max_iterations {
        reseed_empty(&mut models, &mut labels, &dist, segments, model)?;
        for _ in 0..config.em_iterations {
            em_round(&mut models, segments, &labels, &weights, threads);
        }
        dist = screened(&Bank::new(&models), None);
        let new = assign(&dist);
        iterations += 1;
        if new == labels {
            converged = true;
            break;
        }
        labels = new;
    }
    let distances: Vec<f64> = labels
        .iter()
        .enumerate()
        .map(|(i, &c)| dist[i * k + c])
        .collect();
    Ok(KOmmsFit {
        models: OmmSet::new(models)?,
        objective: distances.iter().sum(),
        labels,
        distances,
        iterations,
        converged,
    })
}

/// The k-means++ draw: probability ∝ (distance to the nearest prototype − smallest such).
fn spread_pick(nearest: &[f64], chosen: &[bool], rng: &mut StdRng) -> usize {
    let floor = nearest.iter().copied().fold(f64::INFINITY, f64::min);
    let weight = |i: usize| if chosen[i] { 0.0 } else { nearest[i] - floor };
    let total: f64 = (0..nearest.len()).map(weight).sum();
    if total > 0.0 && total.is_finite() {
        let target = rng.random::<f64>() * total;
        let mut sum = 0.0;
        let mut last = None;
        for i in 0..nearest.len() {
            let w = weight(i);
            if w > 0.0 {
                sum += w;
                last = Some(i);
                if sum > target {
                    return i;
                }
            }
        }
        if let Some(i) = last {
            return i;
        }
    }
    let free: Vec<usize> = (0..chosen.len()).filter(|&i| !chosen[i]).collect();
    free[rng.random_range(0..free.len())]
}

/// Gives every empty cluster the worst-explained segment of a cluster that can spare one.
fn reseed_empty(
    models: &mut [Omm],
    labels: &mut [usize],
    dist: &[f64],
    segments: &[Segment<'_>],
    config: &OmmConfig,
) -> Result<(), OmmError> {
    let k = models.len();
    let mut counts = vec![0usize; k];
    for &c in labels.iter() {
        counts[c] += 1;
    }
    let mut own: Vec<f64> = labels
        .iter()
        .enumerate()
        .map(|(i, &c)| dist[i * k + c])
        .collect();
    for c in 0..k {
        if counts[c] > 0 {
            continue;
        }
        let mut worst: Option<usize> = None;
        for i in 0..labels.len() {
            if counts[labels[i]] >= 2 && worst.is_none_or(|w| own[i] > own[w]) {
                worst = Some(i);
            }
        }
        // n ≥ k, so some cluster has two members while one is empty.
        let Some(i) = worst else { continue };
        counts[labels[i]] -= 1;
        counts[c] = 1;
        labels[i] = c;
        own[i] = f64::NEG_INFINITY;
        models[c] = Omm::from_segment(&segments[i], config)?;
    }
    Ok(())
}

/// One EM iteration of every model on the segments labelled with it; returns each model's
/// objective Σ w ln p before the update.
fn em_round(
    models: &mut [Omm],
    segments: &[Segment<'_>],
    labels: &[usize],
    weights: &[f64],
    threads: usize,
) -> Vec<f64> {
    let bank = Bank::new(models);
    let (k, d) = (bank.states, bank.dim);
    let per_segment = parallel_map(segments.len(), threads, |i, s| {
        let ll = bank.forward_backward(labels[i], &segments[i], s);
        SegmentStats::new(ll, weights[i], s, k, d)
    });
    let mut totals: Vec<SegmentStats> = (0..models.len())
        .map(|_| SegmentStats::zero(k, d))
        .collect();
    for (stats, &c) in per_segment.iter().zip(labels) {
        totals[c].add(stats);
    }
    for (model, t) in models.iter_mut().zip(&totals) {
        if t.frames > 0.0 {
            t.update(model, &bank.centre);
        }
    }
    totals.iter().map(|t| t.objective).collect()
}

/// Weighted sufficient statistics of one segment's posteriors, in centred coordinates.
struct SegmentStats {
    objective: f64,
    frames: f64,
    /// Σ w ‖x − c‖².
    square: f64,
    /// Σ w γ_t(k) per state.
    mass: Vec<f64>,
    /// Σ w γ_t(k) (x_t − c), K × D.
    sum: Vec<f64>,
}

impl SegmentStats {
    fn zero(k: usize, d: usize) -> Self {
        SegmentStats {
            objective: 0.0,
            frames: 0.0,
            square: 0.0,
            mass: vec![0.0; k],
            sum: vec![0.0; k * d],
        }
    }

    /// From the posteriors and centred frames that `Bank::forward_backward` left in `s`.
    fn new(log_likelihood: f64, w: f64, s: &Scratch, k: usize, d: usize) -> Self {
        let mut stats = SegmentStats::zero(k, d);
        let frames = s.norm.len();
        stats.objective = w * log_likelihood;
        stats.frames = w * frames as f64;
        stats.square = w * s.norm.iter().sum::<f64>();
        for gamma in s.gamma.chunks_exact(k) {
            stats
                .mass
                .iter_mut()
                .zip(gamma)
                .for_each(|(m, g)| *m += w * g);
        }
        // sum (K × D, row-major) = w γᵀ X: column-major, sumᵀ = w Xᵀ γ.
        let x = DMatrixView::from_slice(&s.centred, d, frames);
        let gamma = DMatrixView::from_slice_with_strides(&s.gamma, frames, k, k, 1);
        DMatrixViewMut::from_slice(&mut stats.sum, d, k).gemm(w, &x, &gamma, 0.0);
        stats
    }

    fn add(&mut self, other: &SegmentStats) {
        self.objective += other.objective;
        self.frames += other.frames;
        self.square += other.square;
        self.mass
            .iter_mut()
            .zip(&other.mass)
            .for_each(|(a, b)| *a += b);
        self.sum
            .iter_mut()
            .zip(&other.sum)
            .for_each(|(a, b)| *a += b);
    }

    /// The M-step (see the module docs) on `model`.
    fn update(&self, model: &mut Omm, centre: &[f64]) {
        let d = model.dim;
        let total: f64 = self.mass.iter().sum();
        let mut spread = self.square;
        for (state, mean) in model.means.chunks_exact_mut(d).enumerate() {
            let (mass, sum) = (self.mass[state], &self.sum[state * d..][..d]);
            if mass > EMPTY_STATE * total {
                for ((m, s), c) in mean.iter_mut().zip(sum).zip(centre) {
                    *m = s / mass + c;
                }
            }
            // Σ_t w γ ‖x − μ‖² = Σ w γ ‖x‖² − 2 μ·Σ w γ x + ‖μ‖² Σ w γ, all centred.
            let (mut dot, mut norm) = (0.0, 0.0);
            for ((m, s), c) in mean.iter().zip(sum).zip(centre) {
                dot += (m - c) * s;
                norm += (m - c) * (m - c);
            }
            spread += mass * norm - 2.0 * dot;
        }
        if let Variance::Estimated { min, .. } = model.config.variance {
            model.variance = (spread / (d as f64 * self.frames)).clamp(min, MAX_VARIANCE);
        }
    }
}

/// ln p(X_i | θ_j) for every segment i and every model j of `bank`, row-major n × models.
fn log_likelihoods(bank: &Bank, segments: &[Segment<'_>], threads: usize) -> Vec<f64> {
    parallel_map(segments.len(), threads, |i, s| {
        bank.log_likelihoods(&segments[i], s)
    })
    .concat()
}

/// Working memory of one thread, reused from segment to segment.
#[derive(Default)]
struct Scratch {
    /// x − c, T × D.
    centred: Vec<f64>,
    /// ‖x_t − c‖².
    norm: Vec<f64>,
    /// Log emissions, T × columns.
    emit: Vec<f64>,
    /// One model's log emissions as two lanes: forward, and time- and state-reversed.
    paired: Vec<f64>,
    lattice: Lattice,
    /// Posteriors, T × K.
    gamma: Vec<f64>,
}

/// Models laid out to evaluate segments against all of them at once: centred means as the
/// D × (models·K) matrix of one product per segment, model j's states in columns jK..(j+1)K.
struct Bank {
    dim: usize,
    states: usize,
    strict: bool,
    models: usize,
    centre: Vec<f64>,
    /// (μ − c) channel-major: `means_t[d * columns + column]`.
    means_t: Vec<f64>,
    /// ‖μ − c‖², 1/(2σ²) and −D/2 ln(2πσ²) per column.
    norms: Vec<f64>,
    scale: Vec<f64>,
    offset: Vec<f64>,
}

impl Bank {
    /// `models` share D and the configuration.
    fn new(models: &[Omm]) -> Self {
        let (dim, states) = (models[0].dim, models[0].config.states);
        let columns = models.len() * states;
        let mut centre = vec![0.0; dim];
        for mean in models.iter().flat_map(|m| m.means.chunks_exact(dim)) {
            centre.iter_mut().zip(mean).for_each(|(c, v)| *c += v);
        }
        centre.iter_mut().for_each(|c| *c /= columns as f64);
        let mut means_t = vec![0.0; dim * columns];
        let (mut norms, mut scale, mut offset) = (vec![0.0; columns], Vec::new(), Vec::new());
        for model in models {
            let log_norm = -0.5 * dim as f64 * (std::f64::consts::TAU * model.variance).ln();
            for mean in model.means.chunks_exact(dim) {
                let column = scale.len();
                for (d, (v, c)) in mean.iter().zip(&centre).enumerate() {
                    means_t[d * columns + column] = v - c;
                    norms[column] += (v - c) * (v - c);
                }
                scale.push(0.5 / model.variance);
                offset.push(log_norm);
            }
        }
        Bank {
            dim,
            states,
            strict: models[0].config.strict(),
            models: models.len(),
            centre,
            means_t,
            norms,
            scale,
            offset,
        }
    }

    fn columns(&self) -> usize {
        self.norms.len()
    }

    /// ln N(x_t; μ, σ²I) of `segment` for the columns `range`, into `s.emit`
    /// (T × range.len()); also leaves the centred frames and their squared norms in `s`.
    fn emissions(&self, segment: &Segment<'_>, range: Range<usize>, s: &mut Scratch) {
        let d = self.dim;
        let (columns, width) = (self.columns(), range.len());
        s.centred.clear();
        s.norm.clear();
        for x in segment.values.chunks_exact(d) {
            let start = s.centred.len();
            s.centred
                .extend(x.iter().zip(&self.centre).map(|(v, c)| v - c));
            s.norm
                .push(s.centred[start..].iter().map(|v| v * v).sum::<f64>());
        }
        // Every value is overwritten (`gemm` with β = 0 reads none), so old ones may stay.
        s.emit.resize(segment.frames() * width, 0.0);
        // emit (T × width, row-major) = X (T × D) · M (D × width): as column-major matrices
        // emitᵀ = Mᵀ Xᵀ, one `gemm` (matrixmultiply, which picks AVX2/FMA at run time).
        let means = &self.means_t[range.start..];
        let means = DMatrixView::from_slice_with_strides(means, width, d, 1, columns);
        let x = DMatrixView::from_slice(&s.centred, d, segment.frames());
        DMatrixViewMut::from_slice(&mut s.emit, width, segment.frames()).gemm(1.0, &means, &x, 0.0);
        let (norms, scale, offset) = (
            &self.norms[range.clone()],
            &self.scale[range.clone()],
            &self.offset[range],
        );
        for (row, &norm) in s.emit.chunks_exact_mut(width).zip(&s.norm) {
            for j in 0..width {
                let square = norm + norms[j] - 2.0 * row[j];
                row[j] = offset[j] - scale[j] * if square > 0.0 { square } else { 0.0 };
            }
        }
    }

    /// ln p(X | θ_j) − ln |A| of model j, from the emissions in `s.emit`.
    fn log_likelihood(&self, j: usize, frames: usize, s: &mut Scratch) -> f64 {
        let (k, columns) = (self.states, self.columns());
        let [total] = lattice::<1>(
            &s.emit[j * k..],
            columns,
            frames,
            k,
            self.strict,
            &mut s.lattice,
        );
        total - log_alignments(frames, k, self.strict)
    }

    /// ln p(X | θ_j) for every model j.
    fn log_likelihoods(&self, segment: &Segment<'_>, s: &mut Scratch) -> Vec<f64> {
        self.emissions(segment, 0..self.columns(), s);
        (0..self.models)
            .map(|j| self.log_likelihood(j, segment.frames(), s))
            .collect()
    }

    /// d(X, θ_j) for every model j, except that a model which cannot be nearer than `ceiling`
    /// or than the nearest one found gets a lower bound of its distance instead (above both):
    /// p(X | θ) ≤ Π_t max_k N(x_t; μ_k, σ²I), since no alignment beats every frame taking its
    /// best state. The bound costs no lattice, so the nearest model costs little more than
    /// the emissions; the margin keeps rounding from ever changing which model is nearest.
    fn screened(
        &self,
        segment: &Segment<'_>,
        kind: Distance,
        ceiling: f64,
        s: &mut Scratch,
    ) -> Vec<f64> {
        let (frames, k) = (segment.frames(), self.states);
        self.emissions(segment, 0..self.columns(), s);
        let mut best_case = vec![0.0; self.models];
        for row in s.emit.chunks_exact(self.columns()) {
            for (b, part) in best_case.iter_mut().zip(row.chunks_exact(k)) {
                *b += max_of(part);
            }
        }
        let mut d: Vec<f64> = best_case
            .iter()
            .map(|&ll| distance(ll, frames, kind))
            .collect();
        let mut order: Vec<usize> = (0..self.models).collect();
        order.sort_by(|&a, &b| d[a].total_cmp(&d[b]));
        let mut best = ceiling;
        for j in order {
            if d[j] > best + 1e-9 * best.abs().max(1.0) {
                break;
            }
            d[j] = distance(self.log_likelihood(j, frames, s), frames, kind);
            best = best.min(d[j]);
        }
        d
    }

    /// ln p(X | θ_j) and the posteriors γ (into `s.gamma`) of model j.
    fn forward_backward(&self, j: usize, segment: &Segment<'_>, s: &mut Scratch) -> f64 {
        let (frames, k) = (segment.frames(), self.states);
        let cells = frames * k;
        self.emissions(segment, j * k..(j + 1) * k, s);
        // β_t(k) + e_t(k) obeys the forward recursion in reversed time and state order: run
        // it as the second lane of the forward one.
        s.paired.clear();
        s.paired.extend(
            s.emit
                .iter()
                .zip(s.emit.iter().rev())
                .flat_map(|(f, b)| [*f, *b]),
        );
        let [total, _] = lattice::<2>(&s.paired, 2 * k, frames, k, self.strict, &mut s.lattice);
        s.gamma.clear();
        s.gamma.resize(cells, 0.0);
        // γ ∝ e^{α + β} with α in lane 0 at cell i and β + e in lane 1 at cell n − 1 − i
        // (reversed time and states), normalised per frame.
        let (o, m) = (&s.lattice.o, &s.lattice.m);
        fn pairs(v: &[f64]) -> impl Iterator<Item = (&[f64], &[f64])> {
            v.chunks_exact(2).zip(v.chunks_exact(2).rev())
        }
        for ((g, (f, b)), e) in s.gamma.iter_mut().zip(pairs(o)).zip(&s.emit) {
            *g = f[0] + b[1] - e;
        }
        for row in s.gamma.chunks_exact_mut(k) {
            let top = max_of(row);
            row.iter_mut().for_each(|g| *g -= top);
        }
        exp_in_place(&mut s.gamma, POSTERIOR_FLOOR);
        for (g, (f, b)) in s.gamma.iter_mut().zip(pairs(m)) {
            *g *= f[0] * b[1];
        }
        for row in s.gamma.chunks_exact_mut(k) {
            let share = 1.0 / sum_of(row);
            row.iter_mut().for_each(|g| *g *= share);
        }
        total - log_alignments(frames, k, self.strict)
    }
}

/// The forward lattice of L independent runs in lockstep: cell (s, k, lane) at
/// `(s * K + k) * L + lane` holds ln α_s(k) = o + ln m, m ≥ 1 where reachable, (−∞, 0) where
/// not.
#[derive(Default)]
struct Lattice {
    o: Vec<f64>,
    m: Vec<f64>,
    /// Per step: o_j − (max of o before j), then its exponential.
    q: Vec<f64>,
}

/// ln Σ_a Π_s e^{emit_s(a_s)} over the alignments of `steps` steps to `k` states, for L lanes at
/// once (row s of the log emissions at `emit[s * stride..]`, laid out state-major, lane-minor),
/// keeping every step's cells in `l`. The recursion is two serial scans over the states per
/// step; L independent lanes in one pass hide their latency (and vectorise).
fn lattice<const L: usize>(
    emit: &[f64],
    stride: usize,
    steps: usize,
    k: usize,
    strict: bool,
    l: &mut Lattice,
) -> [f64; L] {
    let width = k * L;
    l.o.clear();
    l.o.extend_from_slice(&emit[..width]);
    l.o.resize(steps * width, 0.0);
    l.m.clear();
    l.m.resize(steps * width, 1.0);
    l.q.resize(width, 0.0);
    let shift = usize::from(strict);
    for s in 1..steps {
        let (before, after) = l.o.split_at_mut(s * width);
        let (o, next_o) = (&before[(s - 1) * width..], &mut after[..width]);
        let (before, after) = l.m.split_at_mut(s * width);
        let (m, next_m) = (&before[(s - 1) * width..], &mut after[..width]);
        // States j ∈ [from, k − shift) of the previous step feed states j + shift ∈ [reach, k).
        let from = if strict { s - 1 } else { 0 };
        let reach = from + shift;
        let cells = (k - reach) * L;
        let (o, m) = (&o[from * L..][..cells], &m[from * L..][..cells]);
        let q = &mut l.q[..cells];
        // Running maximum of o: exclusive into q (as o_j − max), inclusive into next_o.
        let mut top = [f64::NEG_INFINITY; L];
        for ((o, q), r) in o
            .chunks_exact(L)
            .zip(q.chunks_exact_mut(L))
            .zip(next_o[reach * L..].chunks_exact_mut(L))
        {
            for lane in 0..L {
                q[lane] = o[lane] - top[lane];
                top[lane] = if o[lane] > top[lane] {
                    o[lane]
                } else {
                    top[lane]
                };
                r[lane] = top[lane];
            }
        }
        exp_in_place(q, LATTICE_FLOOR);
        // Σ_{i≤j} m_i e^{o_i − max_{i≤j} o}, rescaled by e^{old max − o_j} = 1/q where o_j is a
        // new maximum (q > 1): the largest term is always m ≥ 1, so nothing that counts
        // underflows. Branch-free (min instead of if), so that lanes do not mispredict.
        let (mut sum, mut largest) = ([0.0; L], [0.0; L]);
        for ((m, q), r) in m
            .chunks_exact(L)
            .zip(q.chunks_exact(L))
            .zip(next_m[reach * L..].chunks_exact_mut(L))
        {
            for lane in 0..L {
                let inverse = 1.0 / q[lane];
                let rescale = if inverse < 1.0 { inverse } else { 1.0 };
                let share = if q[lane] < 1.0 { q[lane] } else { 1.0 };
                sum[lane] = sum[lane] * rescale + m[lane] * share;
                largest[lane] = if sum[lane] > largest[lane] {
                    sum[lane]
                } else {
                    largest[lane]
                };
                r[lane] = sum[lane];
            }
        }
        next_o[..reach * L].fill(f64::NEG_INFINITY);
        next_m[..reach * L].fill(0.0);
        let e = &emit[s * stride..][..width];
        for (o, e) in next_o[reach * L..].iter_mut().zip(&e[reach * L..]) {
            *o += e;
        }
        if largest.iter().any(|&v| v > FOLD) {
            let (o, m) = (&mut next_o[reach * L..], &mut next_m[reach * L..]);
            ln_in_place(m);
            o.iter_mut().zip(m.iter_mut()).for_each(|(o, m)| {
                *o += *m;
                *m = 1.0;
            });
        }
    }
    let last = (steps - 1) * width;
    let (o, m) = (&l.o[last..], &l.m[last..]);
    std::array::from_fn(|lane| {
        let cells = || o.iter().zip(m).skip(lane).step_by(L);
        let top = cells().fold(f64::NEG_INFINITY, |a, (o, _)| a.max(*o));
        let sum: f64 = cells().map(|(o, m)| m * (o - top).exp()).sum();
        top + sum.ln()
    })
}

/// e^v in place, with every v < `floor` flushed to 0 and whole groups of four such skipped:
/// most cells of a sharply peaked lattice cost no exponential.
fn exp_in_place(values: &mut [f64], floor: f64) {
    let mut chunks = values.chunks_exact_mut(4);
    for c in &mut chunks {
        let v = f64x4::from([c[0], c[1], c[2], c[3]]);
        if v.simd_lt(f64x4::splat(floor)).all() {
            c.fill(0.0);
        } else {
            c.copy_from_slice(&exp(v, floor).to_array());
        }
    }
    let rest = chunks.into_remainder();
    if !rest.is_empty() {
        let mut padded = [floor; 4];
        padded[..rest.len()].copy_from_slice(rest);
        let v = exp(f64x4::from(padded), floor).to_array();
        rest.copy_from_slice(&v[..rest.len()]);
    }
}

/// e^x within 2 ulp for x ≥ `floor` ≥ −700 (0 below it), saturating at e^700 so that its
/// reciprocal stays a normal number; about twice as fast as `wide`'s own on the baseline
/// x86-64 target, which has to handle every input.
#[inline(always)]
fn exp(x: f64x4, floor: f64) -> f64x4 {
    // Adding 1.5 · 2^52 rounds to an integer, which then sits in the low mantissa bits.
    const SHIFTER: f64 = 6755399441055744.0;
    let s = f64x4::splat;
    let c = x.fast_min(s(700.0)).fast_max(s(floor));
    let y = c * s(std::f64::consts::LOG2_E) + s(SHIFTER);
    let n = y - s(SHIFTER);
    let r = (c - n * s(0.693145751953125)) - n * s(1.4286068203094173e-6);
    // e^r for |r| ≤ ln 2 / 2: Taylor to degree 12 (error below an ulp), Estrin's scheme.
    let (r2, r4) = (r * r, (r * r) * (r * r));
    let low = (s(1.0) + r) + r2 * (s(0.5) + r * s(1.0 / 6.0));
    let mid = (s(1.0 / 24.0) + r * s(1.0 / 120.0)) + r2 * (s(1.0 / 720.0) + r * s(1.0 / 5040.0));
    let high = (s(1.0 / 40320.0) + r * s(1.0 / 362880.0))
        + r2 * (s(1.0 / 3628800.0) + r * s(1.0 / 39916800.0))
        + r4 * s(1.0 / 479001600.0);
    let p = low + r4 * (mid + r4 * high);
    let bits: u64x4 = cast(y);
    let scale: f64x4 = cast((bits - u64x4::splat(SHIFTER.to_bits()) + u64x4::splat(1023)) << 52u32);
    x.simd_lt(s(floor)).select(f64x4::ZERO, p * scale)
}

/// The largest of `values` (−∞ if empty), four at a time rather than in one serial chain.
fn max_of(values: &[f64]) -> f64 {
    let mut chunks = values.chunks_exact(4);
    let mut top = f64x4::splat(f64::NEG_INFINITY);
    for c in &mut chunks {
        top = top.fast_max(f64x4::from([c[0], c[1], c[2], c[3]]));
    }
    let rest = chunks.remainder().iter().copied();
    top.to_array()
        .into_iter()
        .chain(rest)
        .fold(f64::NEG_INFINITY, f64::max)
}

/// Σ values, four at a time.
fn sum_of(values: &[f64]) -> f64 {
    let mut chunks = values.chunks_exact(4);
    let mut sum = f64x4::ZERO;
    for c in &mut chunks {
        sum += f64x4::from([c[0], c[1], c[2], c[3]]);
    }
    sum.reduce_add() + chunks.remainder().iter().sum::<f64>()
}

/// ln v in place for v ≥ 1 (multipliers), four at a time (`wide`'s, within about an ulp).
fn ln_in_place(values: &mut [f64]) {
    for c in values.chunks_mut(4) {
        let mut padded = [1.0; 4];
        padded[..c.len()].copy_from_slice(c);
        let v = f64x4::from(padded).ln().to_array();
        c.copy_from_slice(&v[..c.len()]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rng(seed: u64) -> StdRng {
        StdRng::seed_from_u64(seed)
    }

    fn normal(rng: &mut StdRng) -> f64 {
        let (u, v): (f64, f64) = (rng.random(), rng.random());
        (-2.0 * (1.0 - u).ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }

    fn random_values(rng: &mut StdRng, n: usize, spread: f64) -> Vec<f64> {
        (0..n).map(|_| spread * normal(rng)).collect()
    }

    fn config(states: usize, variance: f64, alignment: Alignment) -> OmmConfig {
        OmmConfig {
            alignment,
            ..OmmConfig::new(states, variance)
        }
    }

    fn log_normal(x: &[f64], mean: &[f64], variance: f64) -> f64 {
        let square: f64 = x.iter().zip(mean).map(|(a, b)| (a - b) * (a - b)).sum();
        -0.5 * x.len() as f64 * (std::f64::consts::TAU * variance).ln() - square / (2.0 * variance)
    }

    fn logsumexp(values: &[f64]) -> f64 {
        let top = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if top == f64::NEG_INFINITY {
            return top;
        }
        top + values.iter().map(|v| (v - top).exp()).sum::<f64>().ln()
    }

    /// Every alignment with its log weight Π_t N(x_t | μ_{a_t}).
    fn alignments(omm: &Omm, x: &[f64]) -> Vec<(Vec<usize>, f64)> {
        let (d, k) = (omm.dim(), omm.states());
        let frames = x.len() / d;
        let strict = omm.config().alignment == Alignment::Strict;
        let mut out = Vec::new();
        for code in 0..k.pow(frames as u32) {
            let a: Vec<usize> = (0..frames).map(|t| code / k.pow(t as u32) % k).collect();
            let ordered = a
                .windows(2)
                .all(|w| if strict { w[0] < w[1] } else { w[0] <= w[1] });
            if ordered {
                let w = (0..frames)
                    .map(|t| {
                        log_normal(
                            &x[t * d..][..d],
                            &omm.means()[a[t] * d..][..d],
                            omm.variance(),
                        )
                    })
                    .sum();
                out.push((a, w));
            }
        }
        out
    }

    /// ln p(X | θ) by summing over every alignment.
    fn brute_force(omm: &Omm, x: &[f64]) -> f64 {
        let all = alignments(omm, x);
        let weights: Vec<f64> = all.iter().map(|a| a.1).collect();
        logsumexp(&weights) - (all.len() as f64).ln()
    }

    /// The textbook O(T K²) log-space forward recursion, for sequences too long to enumerate.
    fn reference(omm: &Omm, x: &[f64]) -> f64 {
        let (d, k) = (omm.dim(), omm.states());
        let strict = omm.config().alignment == Alignment::Strict;
        let emit = |t: usize, state: usize| {
            log_normal(
                &x[t * d..][..d],
                &omm.means()[state * d..][..d],
                omm.variance(),
            )
        };
        let frames = x.len() / d;
        let mut alpha: Vec<f64> = (0..k).map(|state| emit(0, state)).collect();
        for t in 1..frames {
            alpha = (0..k)
                .map(|state| {
                    let end = if strict { state } else { state + 1 };
                    emit(t, state) + logsumexp(&alpha[..end])
                })
                .collect();
        }
        logsumexp(&alpha) - log_alignments(frames, k, strict)
    }

    fn random_model(
        rng: &mut StdRng,
        k: usize,
        d: usize,
        variance: f64,
        alignment: Alignment,
    ) -> Omm {
        Omm::new(
            config(k, variance, alignment),
            d,
            variance,
            random_values(rng, k * d, 1.0),
        )
        .unwrap()
    }

    #[test]
    fn forward_matches_every_alignment_summed() {
        let mut rng = rng(1);
        for alignment in [Alignment::NonDecreasing, Alignment::Strict] {
            for k in 1..=4 {
                for frames in 1..=5 {
                    if alignment == Alignment::Strict && frames > k {
                        continue;
                    }
                    for variance in [0.01, 0.3, 1.0, 5.0] {
                        let omm = random_model(&mut rng, k, 2, variance, alignment);
                        let x = random_values(&mut rng, frames * 2, 1.5);
                        let got = omm.log_likelihood(&Segment::new(&x, 2).unwrap()).unwrap();
                        let want = brute_force(&omm, &x);
                        assert!(
                            (got - want).abs() <= 1e-9,
                            "{alignment:?} K={k} T={frames} σ²={variance}: {got} vs {want}"
                        );
                    }
                }
            }
        }
    }

    /// Alignments whose weights differ by thousands of nats: a per-frame-scaled linear forward
    /// would lose the path that only wins at the end.
    #[test]
    fn forward_stays_exact_across_huge_gaps() {
        // Means A then B; data B then A, with σ small: every path is e^−thousands.
        let omm = Omm::new(
            config(2, 0.01, Alignment::NonDecreasing),
            1,
            0.01,
            vec![0.0, 3.0],
        )
        .unwrap();
        let x = [3.0, 3.0, 0.0, 0.0, 0.0];
        let got = omm.log_likelihood(&Segment::new(&x, 1).unwrap()).unwrap();
        let want = brute_force(&omm, &x);
        assert!((got - want).abs() <= 1e-9 * want.abs(), "{got} vs {want}");
        let strict = Omm::new(
            config(5, 0.001, Alignment::Strict),
            1,
            0.001,
            vec![0.0, 9.0, 0.0, 9.0, 0.0],
        )
        .unwrap();
        let x = [9.0, 0.0, 0.0, 9.0];
        let got = strict
            .log_likelihood(&Segment::new(&x, 1).unwrap())
            .unwrap();
        let want = brute_force(&strict, &x);
        assert!((got - want).abs() <= 1e-9 * want.abs(), "{got} vs {want}");
    }

    /// Long, flat lattices make the multipliers grow until they are folded into logarithms.
    #[test]
    fn forward_matches_the_textbook_recursion_on_long_segments() {
        let mut rng = rng(2);
        for (alignment, frames, k, variance) in [
            (Alignment::NonDecreasing, 400, 7, 100.0),
            (Alignment::NonDecreasing, 400, 30, 1000.0),
            (Alignment::Strict, 150, 300, 1000.0),
            (Alignment::NonDecreasing, 300, 30, 0.05),
            (Alignment::NonDecreasing, 50, 13, 1.0),
            (Alignment::Strict, 40, 60, 50.0),
            (Alignment::Strict, 23, 23, 0.2),
        ] {
            let omm = random_model(&mut rng, k, 3, variance, alignment);
            let x = random_values(&mut rng, frames * 3, 1.0);
            let got = omm.log_likelihood(&Segment::new(&x, 3).unwrap()).unwrap();
            let want = reference(&omm, &x);
            assert!(
                (got - want).abs() <= 1e-10 * want.abs().max(1.0),
                "{alignment:?} T={frames} K={k}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn posteriors_match_every_alignment_weighed() {
        let mut rng = rng(3);
        for alignment in [Alignment::NonDecreasing, Alignment::Strict] {
            for k in 1..=4 {
                for frames in 1..=5 {
                    if alignment == Alignment::Strict && frames > k {
                        continue;
                    }
                    let omm = random_model(&mut rng, k, 2, 0.5, alignment);
                    let x = random_values(&mut rng, frames * 2, 1.0);
                    let p = omm.posteriors(&Segment::new(&x, 2).unwrap()).unwrap();
                    assert!((p.log_likelihood - brute_force(&omm, &x)).abs() <= 1e-9);
                    let all = alignments(&omm, &x);
                    let total = logsumexp(&all.iter().map(|a| a.1).collect::<Vec<_>>());
                    let mut want = vec![0.0; frames * k];
                    for (a, w) in &all {
                        for (t, &state) in a.iter().enumerate() {
                            want[t * k + state] += (w - total).exp();
                        }
                    }
                    for (t, row) in p.gamma.chunks(k).enumerate() {
                        let sum: f64 = row.iter().sum();
                        assert!((sum - 1.0).abs() <= 1e-12, "frame {t} sums to {sum}");
                    }
                    for (g, w) in p.gamma.iter().zip(&want) {
                        assert!(
                            (g - w).abs() <= 1e-9,
                            "{alignment:?} K={k} T={frames}: {g} vs {w}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn posteriors_sum_to_one_on_long_segments() {
        let mut rng = rng(4);
        for (alignment, frames, k, variance) in [
            (Alignment::NonDecreasing, 300, 20, 0.01),
            (Alignment::NonDecreasing, 300, 30, 1000.0),
            (Alignment::Strict, 30, 45, 0.1),
        ] {
            let omm = random_model(&mut rng, k, 2, variance, alignment);
            let x = random_values(&mut rng, frames * 2, 1.0);
            let p = omm.posteriors(&Segment::new(&x, 2).unwrap()).unwrap();
            assert!(
                (p.log_likelihood - reference(&omm, &x)).abs() <= 1e-10 * p.log_likelihood.abs()
            );
            for row in p.gamma.chunks(k) {
                assert!((row.iter().sum::<f64>() - 1.0).abs() <= 1e-12);
                assert!(row.iter().all(|g| (0.0..=1.0 + 1e-15).contains(g)));
            }
        }
    }

    #[test]
    fn em_never_decreases_the_objective() {
        let mut rng = rng(5);
        let variances = [
            Variance::Fixed(0.3),
            Variance::Estimated {
                initial: 2.0,
                min: 1e-3,
            },
        ];
        for case in 0..8 {
            let alignment = if case % 2 == 0 {
                Alignment::NonDecreasing
            } else {
                Alignment::Strict
            };
            let distance = if case % 4 < 2 {
                Distance::PerFrame
            } else {
                Distance::Total
            };
            let config = OmmConfig {
                states: 6,
                alignment,
                variance: variances[case / 4],
                distance,
            };
            let data: Vec<Vec<f64>> = (0..5)
                .map(|_| {
                    let frames = rng.random_range(2..=6);
                    random_values(&mut rng, frames * 2, 1.0)
                })
                .collect();
            let segments: Vec<Segment> = data.iter().map(|x| Segment::new(x, 2).unwrap()).collect();
            let start = Omm::from_segment(&segments[0], &config).unwrap();
            let training = start.train(&segments, 15).unwrap();
            assert_eq!(training.objective.len(), 16);
            for w in training.objective.windows(2) {
                assert!(
                    w[1] >= w[0] - 1e-9 * w[0].abs(),
                    "case {case}: {:?}",
                    training.objective
                );
            }
            assert!(
                training.objective[15] > training.objective[0],
                "case {case}: no progress"
            );
            if let Variance::Fixed(v) = config.variance {
                assert_eq!(training.model.variance(), v);
            } else {
                assert_ne!(training.model.variance(), 2.0);
            }
        }
    }

    /// `classes` piecewise-constant templates of D = 3, `per_class` warped, noisy copies each
    /// of 20–40 frames, interleaved.
    fn planted(seed: u64, classes: usize, per_class: usize) -> (Vec<Vec<f64>>, Vec<usize>) {
        let mut rng = rng(seed);
        let templates: Vec<Vec<f64>> = (0..classes)
            .map(|_| random_values(&mut rng, 4 * 3, 2.0))
            .collect();
        let mut data = Vec::new();
        let mut truth = Vec::new();
        for i in 0..classes * per_class {
            let class = i % classes;
            let frames = rng.random_range(20..=40);
            let mut cuts: Vec<f64> = (0..3).map(|_| rng.random_range(0.15..0.85)).collect();
            cuts.sort_by(f64::total_cmp);
            let mut x = Vec::with_capacity(frames * 3);
            for t in 0..frames {
                let u = t as f64 / frames as f64;
                let piece = cuts.iter().filter(|&&c| c <= u).count();
                for d in 0..3 {
                    x.push(templates[class][piece * 3 + d] + 0.3 * normal(&mut rng));
                }
            }
            data.push(x);
            truth.push(class);
        }
        (data, truth)
    }

    /// Whether `labels` is `truth` up to renaming.
    fn same_partition(labels: &[usize], truth: &[usize]) -> bool {
        let mut map = std::collections::HashMap::new();
        let mut seen = std::collections::HashSet::new();
        labels.iter().zip(truth).all(|(l, t)| match map.get(t) {
            Some(m) => m == l,
            None => {
                map.insert(*t, *l);
                seen.insert(*l)
            }
        })
    }

    #[test]
    fn k_omms_recovers_planted_clusters_deterministically() {
        let (data, truth) = planted(6, 3, 10);
        let segments: Vec<Segment> = data.iter().map(|x| Segment::new(x, 3).unwrap()).collect();
        let mut config = KOmmsConfig::new(3, OmmConfig::new(8, 0.1), 42);
        let fit = k_omms(&segments, &config).unwrap();
        assert!(fit.converged);
        assert!(same_partition(&fit.labels, &truth), "{:?}", fit.labels);
        let total: f64 = fit.distances.iter().sum();
        assert!((fit.objective - total).abs() <= 1e-9 * total.abs());
        for (i, s) in segments.iter().enumerate() {
            let c = fit.models.classify(s).unwrap();
            assert_eq!(c.label, fit.labels[i]);
            assert!((c.distance - fit.distances[i]).abs() <= 1e-12 * c.distance.abs());
        }
        assert_eq!(k_omms(&segments, &config).unwrap(), fit);
        config.threads = 1;
        assert_eq!(k_omms(&segments, &config).unwrap(), fit);
        config.threads = 3;
        assert_eq!(k_omms(&segments, &config).unwrap(), fit);
    }

    #[test]
    fn k_omms_variants_recover_planted_clusters() {
        let (data, truth) = planted(7, 3, 10);
        let segments: Vec<Segment> = data.iter().map(|x| Segment::new(x, 3).unwrap()).collect();
        let variants = [
            OmmConfig {
                distance: Distance::Total,
                ..OmmConfig::new(8, 0.1)
            },
            OmmConfig {
                variance: Variance::Estimated {
                    initial: 1.0,
                    min: 0.01,
                },
                ..OmmConfig::new(8, 0.1)
            },
            config(40, 0.1, Alignment::Strict),
        ];
        for model in variants {
            let fit = k_omms(&segments, &KOmmsConfig::new(3, model, 3)).unwrap();
            assert!(
                same_partition(&fit.labels, &truth),
                "{model:?}: {:?}",
                fit.labels
            );
        }
    }

    /// The pruned assignment (bounds instead of lattices) picks the model the exact distances do.
    #[test]
    fn classify_agrees_with_all_distances() {
        let mut rng = rng(8);
        for case in 0..40 {
            let (k, variance) = (rng.random_range(1..6), [0.05, 0.5, 5.0][case % 3]);
            let models: Vec<Omm> = (0..5)
                .map(|_| random_model(&mut rng, k, 2, variance, Alignment::NonDecreasing))
                .collect();
            let set = OmmSet::new(models).unwrap();
            let frames = rng.random_range(1..12);
            let x = random_values(&mut rng, frames * 2, 1.0);
            let segment = Segment::new(&x, 2).unwrap();
            let d = set.distances(&segment).unwrap();
            let c = set.classify(&segment).unwrap();
            assert_eq!(c.label, argmin(&d));
            assert_eq!(c.distance, d[c.label]);
        }
    }

    #[test]
    fn models_survive_a_round_trip_through_toml() {
        let (data, _) = planted(9, 2, 4);
        let segments: Vec<Segment> = data.iter().map(|x| Segment::new(x, 3).unwrap()).collect();
        let model = OmmConfig {
            variance: Variance::Estimated {
                initial: 0.5,
                min: 0.01,
            },
            ..OmmConfig::new(5, 0.1)
        };
        let fit = k_omms(&segments, &KOmmsConfig::new(2, model, 1)).unwrap();
        let names = vec!["x".to_string(), "y".to_string(), "z".to_string()];
        let set = fit.models.with_channels(names).unwrap();
        let text = set.to_toml().unwrap();
        let back = OmmSet::from_toml_str(&text).unwrap();
        assert_eq!(back, set);
        for s in &segments {
            assert_eq!(back.classify(s).unwrap(), set.classify(s).unwrap());
        }
        let wrong = Segment::new(&[1.0, 2.0, 3.0, 4.0], 2).unwrap();
        assert_eq!(
            back.classify(&wrong),
            Err(OmmError::DimensionMismatch {
                expected: 3,
                found: 2
            })
        );
        assert!(text.contains("format = \"segflow-omm\""));
    }

    #[test]
    fn bad_model_files_are_refused_with_reasons() {
        let good = OmmSet::new(vec![
            Omm::new(OmmConfig::new(2, 0.5), 2, 0.5, vec![0.0, 1.0, 2.0, 3.0]).unwrap(),
        ])
        .unwrap()
        .to_toml()
        .unwrap();
        assert!(OmmSet::from_toml_str(&good).is_ok());
        let broken = [
            ("not toml at all [", "expected `=`"),
            (&good.replace("segflow-omm", "other"), "format"),
            (&good.replace("version = 1", "version = 9"), "version 9"),
            (&good.replace("dim = 2", "dim = 3"), "rows of 3"),
            (
                &good.replace("variance = 0.5\n", "variance = -1.0\n"),
                "outside",
            ),
            (
                &good.replace("dim = 2", "dim = 2\nextra = 1"),
                "unknown field",
            ),
            (
                &good.replace("states = 2", "states = 0"),
                "at least one state",
            ),
            (
                &good.replace("dim = 2", "dim = 2\nchannels = [\"a\"]"),
                "1 channel names",
            ),
        ];
        for (text, reason) in broken {
            match OmmSet::from_toml_str(text) {
                Err(OmmError::File(message)) => assert!(message.contains(reason), "{message}"),
                other => panic!("{text}: {other:?}"),
            }
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        use OmmError::*;
        let x = [0.0, 1.0, 2.0, 3.0];
        assert_eq!(Segment::new(&[], 2).unwrap_err(), EmptySegment);
        assert_eq!(Segment::new(&x, 0).unwrap_err(), ZeroDimension);
        assert_eq!(
            Segment::new(&x[..3], 2).unwrap_err(),
            RaggedSegment { values: 3, dim: 2 }
        );
        for bad in [f64::NAN, f64::INFINITY, -1e51] {
            let y = [0.0, 1.0, bad, 3.0];
            assert!(matches!(
                Segment::new(&y, 2),
                Err(BadValue {
                    frame: 1,
                    channel: 0,
                    ..
                })
            ));
        }
        let segment = Segment::new(&x, 2).unwrap();
        assert_eq!(OmmConfig::new(0, 1.0).validate(), Err(ZeroStates));
        assert_eq!(
            Omm::from_segment(&segment, &OmmConfig::new(0, 1.0)),
            Err(ZeroStates)
        );
        for v in [0.0, -1.0, f64::NAN, f64::INFINITY, 1e-60, 1e60] {
            assert!(matches!(
                OmmConfig::new(3, v).validate(),
                Err(BadVariance(_))
            ));
        }
        let floor = OmmConfig {
            variance: Variance::Estimated {
                initial: 0.1,
                min: 1.0,
            },
            ..OmmConfig::new(3, 1.0)
        };
        assert_eq!(
            floor.validate(),
            Err(VarianceFloor {
                min: 1.0,
                initial: 0.1
            })
        );

        let omm = Omm::from_segment(&segment, &OmmConfig::new(3, 1.0)).unwrap();
        let three = Segment::new(&[0.0; 6], 3).unwrap();
        let mismatch = DimensionMismatch {
            expected: 2,
            found: 3,
        };
        assert_eq!(omm.log_likelihood(&three), Err(mismatch.clone()));
        assert_eq!(omm.posteriors(&three), Err(mismatch.clone()));
        assert_eq!(omm.train(&[segment, three], 1), Err(mismatch.clone()));
        assert_eq!(omm.train(&[], 1), Err(NoSegments));

        let strict = Omm::from_segment(&segment, &config(1, 1.0, Alignment::Strict)).unwrap();
        assert_eq!(
            strict.distance(&segment),
            Err(TooLongForStrict {
                frames: 2,
                states: 1
            })
        );

        assert_eq!(
            Omm::new(OmmConfig::new(2, 1.0), 2, 1.0, vec![0.0; 3]),
            Err(MeansShape {
                expected: 4,
                found: 3
            })
        );
        assert!(matches!(
            Omm::new(
                OmmConfig::new(2, 1.0),
                2,
                1.0,
                vec![0.0, 0.0, f64::NAN, 0.0]
            ),
            Err(BadMean {
                state: 1,
                channel: 0,
                ..
            })
        ));
        assert_eq!(
            Omm::new(OmmConfig::new(2, 1.0), 0, 1.0, vec![]),
            Err(ZeroDimension)
        );
        assert_eq!(
            Omm::new(OmmConfig::new(2, 1.0), 2, 0.0, vec![0.0; 4]),
            Err(BadVariance(0.0))
        );

        assert_eq!(OmmSet::new(vec![]), Err(NoModels));
        let other = Omm::from_segment(&segment, &OmmConfig::new(2, 1.0)).unwrap();
        assert_eq!(OmmSet::new(vec![omm.clone(), other]), Err(MixedModels));
        let set = OmmSet::new(vec![omm.clone()]).unwrap();
        assert_eq!(set.classify(&three), Err(mismatch.clone()));
        assert_eq!(set.distances(&three), Err(mismatch.clone()));
        assert_eq!(
            set.with_channels(vec!["a".into()]),
            Err(ChannelNames { names: 1, dim: 2 })
        );

        let two = [segment, segment];
        let kc = |clusters, model| KOmmsConfig::new(clusters, model, 0);
        assert_eq!(k_omms(&[], &kc(1, OmmConfig::new(3, 1.0))), Err(NoSegments));
        assert_eq!(
            k_omms(&two, &kc(0, OmmConfig::new(3, 1.0))),
            Err(ZeroClusters)
        );
        assert_eq!(
            k_omms(&two, &kc(3, OmmConfig::new(3, 1.0))),
            Err(TooFewSegments {
                clusters: 3,
                segments: 2
            })
        );
        assert_eq!(
            k_omms(&two, &kc(1, OmmConfig::new(0, 1.0))),
            Err(ZeroStates)
        );
        assert_eq!(
            k_omms(&two, &kc(1, OmmConfig::new(3, -1.0))),
            Err(BadVariance(-1.0))
        );
        assert_eq!(
            k_omms(&[segment, three], &kc(1, OmmConfig::new(3, 1.0))),
            Err(mismatch)
        );
        assert_eq!(
            k_omms(&two, &kc(1, config(1, 1.0, Alignment::Strict))),
            Err(TooLongForStrict {
                frames: 2,
                states: 1
            })
        );
    }

    /// Identical segments: every k-means++ weight is 0, clusters must be re-seeded, and σ²
    /// estimation must stop at its floor.
    #[test]
    fn degenerate_data_still_clusters() {
        let x = [1.0, 2.0, 1.0, 2.0, 1.0, 2.0];
        let segments = vec![Segment::new(&x, 2).unwrap(); 4];
        let model = OmmConfig {
            variance: Variance::Estimated {
                initial: 1.0,
                min: 0.01,
            },
            ..OmmConfig::new(2, 1.0)
        };
        let fit = k_omms(&segments, &KOmmsConfig::new(3, model, 5)).unwrap();
        assert_eq!(fit.labels.len(), 4);
        assert!(fit.distances.iter().all(|d| d.is_finite()));
        assert!(fit.models.models().iter().all(|m| m.variance() >= 0.01));
    }

    #[test]
    fn from_segment_resamples_linearly() {
        let x = [0.0, 10.0, 1.0, 20.0, 2.0, 30.0];
        let segment = Segment::new(&x, 2).unwrap();
        let five = Omm::from_segment(&segment, &OmmConfig::new(5, 1.0)).unwrap();
        assert_eq!(
            five.means(),
            &[0.0, 10.0, 0.5, 15.0, 1.0, 20.0, 1.5, 25.0, 2.0, 30.0]
        );
        let one = Omm::from_segment(&segment, &OmmConfig::new(1, 1.0)).unwrap();
        assert_eq!(one.means(), &[1.0, 20.0]);
    }

    #[test]
    fn exp_is_accurate() {
        let mut worst = 0.0f64;
        for i in 0..100_000 {
            let x = -89.9 + 789.9 * i as f64 / 100_000.0;
            let got = exp(f64x4::splat(x), LATTICE_FLOOR).to_array()[0];
            worst = worst.max((got / x.exp() - 1.0).abs());
        }
        assert!(worst < 1e-15, "{worst}");
        let edge = exp(
            f64x4::from([-91.0, f64::NEG_INFINITY, f64::INFINITY, 800.0]),
            LATTICE_FLOOR,
        );
        assert_eq!(edge.to_array(), [0.0, 0.0, 700f64.exp(), 700f64.exp()]);
    }
}
