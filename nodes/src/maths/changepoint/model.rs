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

    /// [`ObservationModel::marginals_ending_at`] of every model of a set into `acc[m]`
    /// (already `starts.len()` long), `sums[m]` the running sums of `models[m]`: one call per
    /// sample for the whole set, so that models which share work override it (AR models of
    /// one prior take every order's marginal from one factorisation).
    fn marginals_ending_at_together(
        models: &[Self],
        sums: &[Vec<f64>],
        s: usize,
        starts: &[usize],
        acc: &mut [Vec<f64>],
    ) where
        Self: Sized,
    {
        marginals_one_by_one(models, sums, s, starts, acc);
    }
}

/// [`ObservationModel::marginals_ending_at_together`] with no shared work: each model's
/// marginals by its own [`ObservationModel::marginals_ending_at`].
pub(crate) fn marginals_one_by_one<M: ObservationModel>(
    models: &[M],
    sums: &[Vec<f64>],
    s: usize,
    starts: &[usize],
    acc: &mut [Vec<f64>],
) {
    for ((model, sums), acc) in models.iter().zip(sums).zip(acc) {
        model.marginals_ending_at(sums, s, starts, acc);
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
/// left to `f64::ln`, lane by lane. On a CPU with AVX2 the same operations run four lanes to
/// an instruction instead of two (the same numbers to the bit: no fused multiply-adds).
pub(crate) fn ln_in_place(values: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2.
        unsafe { ln_in_place_avx2(values) };
        return;
    }
    ln_in_place_lanes(values);
}

/// [`ln_in_place`] compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn ln_in_place_avx2(values: &mut [f64]) {
    ln_in_place_lanes(values);
}

/// [`ln_in_place`] for whatever the caller is compiled for: lane by lane, which the compiler
/// vectorises.
#[inline(always)]
fn ln_in_place_lanes(values: &mut [f64]) {
    let whole = values.len() - values.len() % 4;
    // Usually every number is in range: one test of all of them (a vectorised reduction),
    // then the logarithms with no test per chunk.
    let in_range = values[..whole].iter().fold(true, |all, v| {
        all & (*v >= f64::MIN_POSITIVE) & (*v < f64::INFINITY)
    });
    if in_range {
        values[..whole].iter_mut().for_each(|v| *v = ln_normal(*v));
        values[whole..].iter_mut().for_each(|x| *x = x.ln());
        return;
    }
    let mut chunks = values.chunks_exact_mut(4);
    for chunk in &mut chunks {
        if chunk
            .iter()
            .all(|v| *v >= f64::MIN_POSITIVE && *v < f64::INFINITY)
        {
            chunk.iter_mut().for_each(|v| *v = ln_normal(*v));
        } else {
            chunk.iter_mut().for_each(|x| *x = x.ln());
        }
    }
    chunks.into_remainder().iter_mut().for_each(|x| *x = x.ln());
}

/// ln of a positive normal number by the operations of `wide`'s `f64x4::ln` in a build
/// without FMA, one lane of it (Cephes' rational approximation on [√½, √2), with ln 2 split
/// in two), so that the vectorised and lane-by-lane logarithms agree to the bit.
#[inline(always)]
fn ln_normal(v: f64) -> f64 {
    const P: [f64; 6] = [
        7.708_387_337_558_854E0,
        1.793_686_785_078_198_2E1,
        1.449_892_253_416_109_3E1,
        4.705_791_198_788_817E0,
        4.974_949_949_767_47E-1,
        1.018_756_638_045_809_3E-4,
    ];
    const Q: [f64; 5] = [
        2.312_516_201_267_653_4E1,
        7.115_447_506_185_639E1,
        8.298_752_669_127_766E1,
        4.522_791_458_375_322_5E1,
        1.128_735_871_891_674_6E1,
    ];
    const LN2_HI: f64 = f64::from_bits(0x3FE6_2E42_FEE0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3DEA_39EF_3579_3C76);
    const TWO_52: f64 = 4_503_599_627_370_496.0;
    let bits = v.to_bits();
    // The mantissa in [½, 1) and the exponent, as `wide` takes them from the bits.
    let m = f64::from_bits((bits & 0x000F_FFFF_FFFF_FFFF) | 0x3FE0_0000_0000_0000);
    let e = f64::from_bits((bits >> 52) | TWO_52.to_bits()) - (TWO_52 + 1023.0);
    let above = m > std::f64::consts::SQRT_2 * 0.5;
    let (x, fe) = if above { (m, e + 1.0) } else { (m + m, e) };
    let x = x - 1.0;
    let x2 = x * x;
    let x4 = x2 * x2;
    let px = (P[3] * x + P[2]) * x2 + ((P[5] * x + P[4]) * x4 + (P[1] * x + P[0]));
    let px = x2 * x * px;
    let qx = x2 * (x * Q[3] + Q[2]) + (x4 * (Q[4] + x) + (x * Q[1] + Q[0]));
    let res = fe * LN2_LO + px / qx;
    let res = res + (x - x2 * 0.5);
    fe * LN2_HI + res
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

#[cfg(test)]
mod tests {
    /// `wide`'s logarithm where it is the reference: x86-64 builds without FMA, whose
    /// `mul_add` is a multiply then an add.
    #[cfg(all(target_arch = "x86_64", not(target_feature = "fma")))]
    #[test]
    fn logarithms_are_wides_to_the_bit() {
        use super::{ln_in_place, ln_in_place_lanes};
        use wide::f64x4;
        // Random normal numbers of every exponent, and the edges: powers of two, √½ times
        // them, and their neighbours.
        let mut state = 0x9e37_79b9_7f4a_7c15_u64;
        let mut values: Vec<f64> = (0..40_000)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                f64::from_bits(state & 0x7fff_ffff_ffff_ffff)
            })
            .filter(|v| v.is_normal())
            .collect();
        for k in -1022..1024 {
            let p = 2f64.powi(k);
            for v in [p, p * std::f64::consts::FRAC_1_SQRT_2] {
                let bits = v.to_bits();
                values.extend([bits - 1, bits, bits + 1].map(f64::from_bits));
            }
        }
        values.retain(|v| v.is_normal());
        values.extend([1.0, 0.2, f64::MIN_POSITIVE, f64::MAX]);
        values.truncate(values.len() / 4 * 4);
        let by_wide: Vec<u64> = values
            .chunks_exact(4)
            .flat_map(|c| f64x4::from([c[0], c[1], c[2], c[3]]).ln().to_array())
            .map(f64::to_bits)
            .collect();
        let (mut dispatched, mut lanes) = (values.clone(), values.clone());
        ln_in_place(&mut dispatched);
        ln_in_place_lanes(&mut lanes);
        for (i, ((d, l), w)) in dispatched.iter().zip(&lanes).zip(&by_wide).enumerate() {
            assert_eq!(d.to_bits(), *w, "ln {:e}", values[i]);
            assert_eq!(l.to_bits(), *w, "ln {:e}", values[i]);
        }
        // A chunk with a number out of range is f64::ln's, the others still wide's; so are
        // the last numbers that make no chunk.
        for odd in [0.0, 1e-310, f64::INFINITY, -1.0] {
            let mut some = values[..14].to_vec();
            some[5] = odd;
            let expected: Vec<u64> = (some.iter().enumerate())
                .map(|(i, v)| match i {
                    4..8 | 12.. => v.ln().to_bits(),
                    _ => by_wide[i],
                })
                .collect();
            let (mut dispatched, mut lanes) = (some.clone(), some.clone());
            ln_in_place(&mut dispatched);
            ln_in_place_lanes(&mut lanes);
            for got in [dispatched, lanes] {
                let got: Vec<u64> = got.iter().map(|v| v.to_bits()).collect();
                assert_eq!(got, expected, "with {odd:e}");
            }
        }
    }
}
