//! The observation-model contract shared by BOCPD and Fearnhead: a model keeps the sufficient
//! statistics of one segment in a flat slice of numbers (so the algorithms store thousands of
//! candidate segments in one allocation), predicts the next sample, updates, and gives the log
//! marginal likelihood of the segment so far. Multivariate data is a product over independent
//! channels (paper 000 eq. 12).

use wide::f64x4;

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

    /// [`ObservationModel::predict_update`] of every segment in `stats` (`out.len()` of
    /// them, back to back), the same sample for all: the hot loop of both algorithms. Models
    /// override it to take their logarithms four at a time.
    fn predict_update_many(&self, stats: &mut [f64], x: Sample<'_>, out: &mut [f64]) {
        let k = self.stats_len();
        for (segment, lp) in stats.chunks_exact_mut(k).zip(out.iter_mut()) {
            *lp = self.predict_update(segment, x);
        }
    }

    /// log p(the whole segment so far), in closed form.
    fn log_marginal(&self, stats: &[f64]) -> f64;

    /// How many numbers a sample adds to running sums from which any segment's marginal
    /// follows in closed form, with no pass over the segment; 0 (the default) for models
    /// whose closed form from sums loses precision (a mean and a variance from Σx and Σx²
    /// cancel). Fearnhead and PELT use the sums when every model has them: one closed form
    /// per candidate segment and sample, and no statistics kept per candidate.
    fn additive_len(&self) -> usize {
        0
    }

    /// This sample's `additive_len` numbers. Only called when `additive_len` is not 0.
    fn additive(&self, x: Sample<'_>, out: &mut [f64]) {
        let _ = (x, out);
    }

    /// log p(data[t..=s]) into `out[i]` for each start t = `starts[i]` (all <= s), from
    /// `sums`, whose row i (`additive_len` wide) sums the numbers of data[..i]. Only called
    /// when `additive_len` is not 0, after `reserve(s + 1)`.
    fn marginals_ending_at(&self, sums: &[f64], s: usize, starts: &[usize], out: &mut [f64]) {
        let _ = (sums, s, starts, out);
    }
}

/// [`ObservationModel::predict_update`] of one segment through the model's batch method, for
/// models whose batch method is the real implementation.
#[inline]
pub(crate) fn predict_one<M: ObservationModel + ?Sized>(
    model: &M,
    stats: &mut [f64],
    x: Sample<'_>,
) -> f64 {
    let mut out = [0.0];
    model.predict_update_many(stats, x, &mut out);
    out[0]
}

/// Natural logarithms of positive normal numbers in place, four at a time (`wide`'s SIMD
/// logarithm, within about an ulp of `f64::ln`). Anything else (zero, subnormal, infinite) is
/// left to `f64::ln`, lane by lane.
pub(crate) fn ln_in_place(values: &mut [f64]) {
    let (low, high) = (f64x4::splat(f64::MIN_POSITIVE), f64x4::splat(f64::INFINITY));
    let mut chunks = values.chunks_exact_mut(4);
    for chunk in &mut chunks {
        let v = f64x4::from([chunk[0], chunk[1], chunk[2], chunk[3]]);
        if (v.simd_ge(low) & v.simd_lt(high)).all() {
            chunk.copy_from_slice(&v.ln().to_array());
        } else {
            chunk.iter_mut().for_each(|x| *x = x.ln());
        }
    }
    chunks.into_remainder().iter_mut().for_each(|x| *x = x.ln());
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

/// `Σ ln v` of many groups of positive numbers, each as one logarithm of their product (exact
/// to rounding and several times cheaper): `products[i]` holds the product of group `i`;
/// `group(i)` gives its values again for the rare product outside the normal f64 range.
pub(crate) fn sum_ln_many<I: Iterator<Item = f64>>(
    products: &mut [f64],
    group: impl Fn(usize) -> I,
) {
    ln_in_place(products);
    let lowest = f64::MIN_POSITIVE.ln();
    for (i, p) in products.iter_mut().enumerate() {
        // Overflowed (+∞), underflowed (−∞) or subnormal (precision lost).
        if !(*p >= lowest && *p < f64::INFINITY) {
            *p = group(i).map(f64::ln).sum();
        }
    }
}

/// Terms this far (in nats) below the largest of a log-sum-exp are skipped: e^−40 ≈ 4e−18 is
/// below a double's resolution next to 1, so the sum is unchanged to rounding while most
/// run lengths (almost all of them improbable) cost no exponential.
pub(crate) const NEGLIGIBLE: f64 = -40.0;

/// The largest of `values` (−∞ when empty), four at a time.
pub(crate) fn max_of(values: &[f64]) -> f64 {
    let mut chunks = values.chunks_exact(4);
    let mut max = f64x4::splat(f64::NEG_INFINITY);
    for c in &mut chunks {
        max = max.fast_max(f64x4::from([c[0], c[1], c[2], c[3]]));
    }
    let lanes = max.to_array().into_iter();
    lanes
        .chain(chunks.remainder().iter().copied())
        .fold(f64::NEG_INFINITY, f64::max)
}

/// e^(v − max) of a chunk, or `None` when all four are below `floor` (negligible).
#[inline(always)]
fn shifted_exp(chunk: &[f64], max: f64x4, floor: f64x4) -> Option<f64x4> {
    let v = f64x4::from([chunk[0], chunk[1], chunk[2], chunk[3]]);
    // Whole chunks of negligible terms (most of them, in a long input) cost nothing.
    v.simd_gt(floor).any().then(|| (v - max).exp())
}

/// ln Σ e^v over a slice, and its largest element; the exponentials four at a time.
pub(crate) fn logsumexp_slice(values: &[f64]) -> (f64, f64) {
    let max = max_of(values);
    if max == f64::NEG_INFINITY {
        return (max, max);
    }
    let (shift, floor) = (f64x4::splat(max), f64x4::splat(max + NEGLIGIBLE));
    let mut sums = f64x4::ZERO;
    let mut chunks = values.chunks_exact(4);
    for c in &mut chunks {
        if let Some(e) = shifted_exp(c, shift, floor) {
            sums += e;
        }
    }
    let tail: f64 = chunks.remainder().iter().map(|v| (v - max).exp()).sum();
    (max + (sums.reduce_add() + tail).ln(), max)
}

/// ln Σ e^v over a slice, leaving each element's share e^(v − ln Σ) in its place (0 for
/// the negligible ones).
pub(crate) fn normalise_exp(values: &mut [f64]) -> f64 {
    let max = max_of(values);
    if max == f64::NEG_INFINITY {
        values.fill(0.0);
        return max;
    }
    let (shift, floor) = (f64x4::splat(max), f64x4::splat(max + NEGLIGIBLE));
    let mut sums = f64x4::ZERO;
    let mut chunks = values.chunks_exact_mut(4);
    for c in &mut chunks {
        let e = shifted_exp(c, shift, floor).unwrap_or(f64x4::ZERO);
        sums += e;
        c.copy_from_slice(&e.to_array());
    }
    let mut tail = 0.0;
    for v in chunks.into_remainder() {
        *v = (*v - max).exp();
        tail += *v;
    }
    let total = sums.reduce_add() + tail;
    let share = 1.0 / total;
    values.iter_mut().for_each(|v| *v *= share);
    max + total.ln()
}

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

    /// The closed-form log marginal of a one-channel segment `values` (its statistics built by
    /// the updates, then [`ObservationModel::log_marginal`]).
    pub(crate) fn segment_marginal<M: ObservationModel>(model: &mut M, values: &[f64]) -> f64 {
        chain_and_marginal(model, values, 1).1
    }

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
