//! The observation-model contract shared by BOCPD and Fearnhead: a model keeps the sufficient
//! statistics of one segment in a flat slice of numbers (so the algorithms store thousands of
//! candidate segments in one allocation), predicts the next sample, updates, and gives the log
//! marginal likelihood of the segment so far. Multivariate data is a product over independent
//! channels (paper 000 eq. 12).

/// One sample as a model sees it: every channel now, and the `lags` samples before it.
#[derive(Debug, Clone, Copy)]
pub struct Sample<'a> {
    /// Channel values of this sample.
    pub now: &'a [f64],
    /// The previous samples, most recent first, `lags × channels` values; zeros before the
    /// first sample of the input.
    pub past: &'a [f64],
}

/// A Bayesian model of the samples of one segment.
pub trait ObservationModel {
    /// How many numbers the statistics of one segment take.
    fn stats_len(&self) -> usize;

    /// How many previous samples the predictive needs (AR order).
    fn lags(&self) -> usize {
        0
    }

    /// Makes room for segments up to `len` samples long (tables indexed by segment length).
    fn reserve(&mut self, len: usize) {
        let _ = len;
    }

    /// Writes the statistics of an empty segment (the prior).
    fn init(&self, stats: &mut [f64]);

    /// log p(x | the segment so far), then adds `x` to the segment. One call because the
    /// algorithms always do both, and the two share most of their work.
    fn predict_update(&self, stats: &mut [f64], x: Sample<'_>) -> f64;

    /// log p(the whole segment so far), in closed form.
    fn log_marginal(&self, stats: &[f64]) -> f64;
}

/// `ln Γ(a + ½) − ln Γ(a)` for `a = a0 + n/2`, n = 0, 1, 2, …: the Student-t normaliser of
/// the conjugate models, shared by every channel and every segment of the same length.
#[derive(Debug, Clone)]
pub(crate) struct HalfStepGammaTable {
    a0: f64,
    values: Vec<f64>,
}

impl HalfStepGammaTable {
    pub(crate) fn new(a0: f64) -> Self {
        let mut t = HalfStepGammaTable {
            a0,
            values: Vec::new(),
        };
        t.reserve(64);
        t
    }

    pub(crate) fn reserve(&mut self, n: usize) {
        while self.values.len() <= n {
            let a = self.a0 + self.values.len() as f64 / 2.0;
            self.values.push(libm::lgamma(a + 0.5) - libm::lgamma(a));
        }
    }

    /// The value for `n` samples; `n` must have been reserved.
    #[inline]
    pub(crate) fn get(&self, n: usize) -> f64 {
        self.values[n]
    }
}

/// `Σ ln v` of positive numbers as one logarithm of their product, which is exact to rounding
/// and several times cheaper; falls back to the sum when the product leaves the f64 range.
#[inline]
pub(crate) fn sum_ln(values: impl Iterator<Item = f64> + Clone) -> f64 {
    let product: f64 = values.clone().product();
    if product.is_normal() {
        product.ln()
    } else {
        values.map(f64::ln).sum()
    }
}

/// Terms this far (in nats) below the largest of a log-sum-exp are skipped: e^−40 ≈ 4e−18 is
/// below a double's resolution next to 1, so the sum is unchanged to rounding while most
/// run lengths (almost all of them improbable) cost no exponential.
pub(crate) const NEGLIGIBLE: f64 = -40.0;

/// ln Σ e^v.
pub(crate) fn logsumexp(values: impl Iterator<Item = f64> + Clone) -> f64 {
    let mut once = values.clone();
    if let (Some(only), None) = (once.next(), once.next()) {
        return only;
    }
    let max = values.clone().fold(f64::NEG_INFINITY, f64::max);
    if max == f64::NEG_INFINITY {
        return max;
    }
    let sum: f64 = values
        .map(|v| v - max)
        .filter(|d| *d > NEGLIGIBLE)
        .map(f64::exp)
        .sum();
    max + sum.ln()
}

pub(crate) const LN_PI: f64 = 1.144_729_885_849_400_2;
pub(crate) const LN_2PI: f64 = 1.837_877_066_409_345_5;

#[cfg(test)]
pub(crate) mod testing {
    use super::{ObservationModel, Sample};

    /// Sum of sequential predictives over `rows` (row-major, `channels` wide), and the closed
    /// form at the end: they must agree.
    pub(crate) fn chain_and_marginal<M: ObservationModel>(
        model: &mut M,
        rows: &[f64],
        channels: usize,
    ) -> (f64, f64) {
        let n = rows.len() / channels;
        model.reserve(n + 1);
        let mut stats = vec![0.0; model.stats_len()];
        model.init(&mut stats);
        let lags = model.lags();
        let mut chain = 0.0;
        let mut past = vec![0.0; lags * channels];
        for t in 0..n {
            for k in 0..lags {
                for c in 0..channels {
                    past[k * channels + c] = if t > k {
                        rows[(t - k - 1) * channels + c]
                    } else {
                        0.0
                    };
                }
            }
            let now = &rows[t * channels..(t + 1) * channels];
            chain += model.predict_update(&mut stats, Sample { now, past: &past });
        }
        (chain, model.log_marginal(&stats))
    }
}
