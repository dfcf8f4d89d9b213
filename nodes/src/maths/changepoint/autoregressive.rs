//! Bayesian AR(p) segments (paper 001 §3.2.2): y = Hβ + ε with the p previous values as the
//! regressors, β | σ² ~ N(0, σ² δ² I), σ² ~ IG(ν/2, γ/2) (Fearnhead's parametrisation, the
//! reference's §4.3). The lags at a segment's start come from before it, across the change.
//!
//! So a segment's statistics are sums over its samples of lagged products (yy, y·y₋ₖ,
//! y₋ₖ·y₋ₗ), and Fearnhead and PELT take every candidate segment's marginal in closed form
//! from running sums: a p×p LDLᵀ factorisation of HᵀH + δ⁻²I per candidate and sample gives
//! the residual sum and the determinant, with no statistics kept per candidate. BOCPD
//! updates each run's statistics by recursive least squares instead.

use std::cell::RefCell;
use std::ops::{Add, Div, Mul, Sub};

use wide::f64x4;

use super::model::{
    HalfStepGammaTable, LN_PI, ObservationModel, Sample, ln_in_place, predict_one, sum_ln_many,
};

/// AR(`order`) over `channels` independent channels.
#[derive(Debug, Clone)]
pub struct Autoregressive {
    order: usize,
    nu: f64,
    gamma: f64,
    delta_sq: f64,
    channels: usize,
    half_step: HalfStepGammaTable,
    /// By segment length n: the part of the log marginal that depends on n alone, and the
    /// exponent (n + ν)/2 of γ + the residual sum.
    by_length: Vec<(f64, f64)>,
}

impl Autoregressive {
    /// Order 1 to 8 (the paper uses 1 to 3); prior `nu`, `gamma`, coefficient scale `delta`.
    pub fn new(order: usize, nu: f64, gamma: f64, delta: f64, channels: usize) -> Self {
        assert!((1..=8).contains(&order), "AR order {order} is not in 1..=8");
        Autoregressive {
            order,
            nu,
            gamma,
            delta_sq: delta * delta,
            channels,
            half_step: HalfStepGammaTable::new(nu / 2.0),
            by_length: Vec::new(),
        }
    }

    /// Running-sum numbers per channel: yy, the p products y·y₋ₖ, and the p(p+1)/2
    /// products y₋ₖ·y₋ₗ (k <= l).
    fn additive_per_channel(&self) -> usize {
        let p = self.order;
        1 + p + p * (p + 1) / 2
    }

    /// Whether `other` has this model's prior and channels, so that the two differ in their
    /// order alone and one factorisation at the higher order serves both.
    fn same_prior(&self, other: &Self) -> bool {
        (self.nu, self.gamma, self.delta_sq, self.channels)
            == (other.nu, other.gamma, other.delta_sq, other.channels)
    }

    /// [`ObservationModel::marginals_ending_at_together`] of AR models, `sums[m]` the
    /// running sums of `models[m]`. Models of one prior share one LDLᵀ factorisation at their
    /// highest order: AR(p)'s normal matrix is the leading p×p block of AR(P)'s, so the first
    /// p steps of AR(P)'s factorisation are AR(p)'s own, operation for operation (the same
    /// marginals to the bit, at a fraction of the arithmetic).
    pub(crate) fn marginals_of_orders(
        models: &[&Autoregressive],
        sums: &[&[f64]],
        s: usize,
        starts: &[usize],
        acc: &mut [Vec<f64>],
    ) {
        let highest = (0..models.len()).max_by_key(|&m| models[m].order);
        match highest {
            Some(h) if models.iter().all(|m| m.same_prior(models[h])) => {
                Self::marginals_family(models, sums[h], models[h].order, s, starts, acc)
            }
            _ => {
                for ((model, sums), acc) in models.iter().zip(sums).zip(acc) {
                    let out = std::slice::from_mut(acc);
                    Self::marginals_family(&[model], sums, model.order, s, starts, out);
                }
            }
        }
    }

    /// [`Autoregressive::marginals_by_factor`] for a highest order known at run time.
    fn marginals_family<A: AsMut<[f64]>>(
        family: &[&Autoregressive],
        sums: &[f64],
        order: usize,
        s: usize,
        starts: &[usize],
        outs: &mut [A],
    ) {
        match order {
            1 => Self::marginals_by_factor::<1, A>(family, sums, s, starts, outs),
            2 => Self::marginals_by_factor::<2, A>(family, sums, s, starts, outs),
            3 => Self::marginals_by_factor::<3, A>(family, sums, s, starts, outs),
            4 => Self::marginals_by_factor::<4, A>(family, sums, s, starts, outs),
            5 => Self::marginals_by_factor::<5, A>(family, sums, s, starts, outs),
            6 => Self::marginals_by_factor::<6, A>(family, sums, s, starts, outs),
            7 => Self::marginals_by_factor::<7, A>(family, sums, s, starts, outs),
            _ => Self::marginals_by_factor::<8, A>(family, sums, s, starts, outs),
        }
    }

    /// The marginals of every model of `family` (one prior, orders up to `P`) for the
    /// segments from `starts` to `s` into `outs`, from `sums`, the running sums of an
    /// order-`P` model: one factorisation per candidate and channel for all of them.
    fn marginals_by_factor<const P: usize, A: AsMut<[f64]>>(
        family: &[&Autoregressive],
        sums: &[f64],
        s: usize,
        starts: &[usize],
        outs: &mut [A],
    ) {
        let first = family[0];
        let per_channel = 1 + P + P * (P + 1) / 2;
        let width = first.channels * per_channel;
        let end = &sums[(s + 1) * width..(s + 2) * width];
        let inverse_prior = 1.0 / first.delta_sq;
        // Per model and candidate, the products over channels of γ + the residual sum, then
        // those of det(HᵀH + δ⁻²I); their logarithms four at a time, model by model.
        let count = starts.len();
        if count == 0 {
            return;
        }
        SCRATCH.with_borrow_mut(|scratch| {
            // Every number is written before it is read: no fill.
            let len = 2 * count * family.len();
            if scratch.len() < len {
                scratch.resize(len, 0.0);
            }
            let logs = &mut scratch[..len];
            let channels = |t: usize| {
                let start = &sums[t * width..(t + 1) * width];
                end.chunks_exact(per_channel)
                    .zip(start.chunks_exact(per_channel))
                    .map(|(e, st)| ldl_solve::<P, f64>(|i| e[i] - st[i], inverse_prior, 1.0))
            };
            let mut done = 0;
            if first.channels == 1 {
                // Four segments at a time, their sums gathered into the lanes.
                let (gamma, prior) = (f64x4::splat(first.gamma), f64x4::splat(inverse_prior));
                for (i, four) in starts.chunks_exact(4).enumerate() {
                    let rows: [&[f64]; 4] = std::array::from_fn(|k| &sums[four[k] * width..]);
                    let sum = |j: usize| {
                        f64x4::splat(end[j]) - f64x4::from(std::array::from_fn(|k| rows[k][j]))
                    };
                    let factors = ldl_solve::<P, f64x4>(sum, prior, f64x4::ONE);
                    for (model, logs) in family.iter().zip(logs.chunks_exact_mut(2 * count)) {
                        let (rss, det) = factors[model.order - 1];
                        logs[4 * i..4 * i + 4].copy_from_slice(&(gamma + rss).to_array());
                        logs[count + 4 * i..count + 4 * i + 4].copy_from_slice(&det.to_array());
                    }
                }
                done = count - count % 4;
            }
            for (i, &t) in starts.iter().enumerate().skip(done) {
                for logs in logs.chunks_exact_mut(2 * count) {
                    (logs[i], logs[count + i]) = (1.0, 1.0);
                }
                for factors in channels(t) {
                    for (model, logs) in family.iter().zip(logs.chunks_exact_mut(2 * count)) {
                        let (rss, det) = factors[model.order - 1];
                        logs[i] *= first.gamma + rss;
                        logs[count + i] *= det;
                    }
                }
            }
            for ((model, logs), out) in family
                .iter()
                .zip(logs.chunks_exact_mut(2 * count))
                .zip(outs)
            {
                let k = model.order - 1;
                if first.channels == 1 {
                    // One channel: no product that could leave the normal range.
                    ln_in_place(logs);
                }
                let (spreads, determinants) = logs.split_at_mut(count);
                if first.channels > 1 {
                    sum_ln_many(spreads, |i| {
                        channels(starts[i]).map(|f| first.gamma + f[k].0)
                    });
                    sum_ln_many(determinants, |i| channels(starts[i]).map(|f| f[k].1));
                }
                // Four candidates at a time, then the rest one by one.
                let (out, whole) = (out.as_mut(), count - count % 4);
                let lanes = |v: &[f64]| f64x4::from([v[0], v[1], v[2], v[3]]);
                let fours = (out[..whole].chunks_exact_mut(4))
                    .zip(starts.chunks_exact(4))
                    .zip(spreads.chunks_exact(4).zip(determinants.chunks_exact(4)));
                for ((o, t), (ln_spread, ln_det)) in fours {
                    let by_length: [(f64, f64); 4] =
                        std::array::from_fn(|i| model.by_length[s + 1 - t[i]]);
                    let term = f64x4::from(std::array::from_fn(|i| by_length[i].0));
                    let exponent = f64x4::from(std::array::from_fn(|i| by_length[i].1));
                    let (ln_spread, ln_det) = (lanes(ln_spread), lanes(ln_det));
                    let v = from_logs(term, exponent, ln_spread, ln_det, f64x4::splat(0.5));
                    o.copy_from_slice(&v.to_array());
                }
                let rest = spreads[whole..].iter().zip(&determinants[whole..]);
                for ((o, &t), (ln_spread, ln_det)) in
                    out[whole..].iter_mut().zip(&starts[whole..]).zip(rest)
                {
                    let (term, exponent) = model.by_length[s + 1 - t];
                    *o = from_logs(term, exponent, *ln_spread, *ln_det, 0.5);
                }
            }
        });
    }

    fn per_channel(&self) -> usize {
        let p = self.order;
        p * p + p + 1
    }

    /// [`ObservationModel::predict_update_many`] for order `P`: each segment's statistics
    /// are updated in one pass, keeping per channel the two numbers its predictive's
    /// logarithms need; the logarithms follow four at a time.
    fn predict_update_order<const P: usize>(
        &self,
        stats: &mut [f64],
        x: Sample<'_>,
        out: &mut [f64],
    ) {
        let d = self.channels;
        let width = P * P + P + 1;
        let k = 1 + d * width;
        // Per segment and channel: w (dof · scale² of the Student-t) and the residual e.
        let mut kept: Vec<f64> = Vec::with_capacity(out.len() * 2 * d);
        let mut spread: Vec<f64> = Vec::with_capacity(out.len());
        let lags: Vec<[f64; P]> = (0..d)
            .map(|c| std::array::from_fn(|j| x.past[j * d + c]))
            .collect();
        for (st, o) in stats.chunks_exact_mut(k).zip(out.iter_mut()) {
            let (mut scale_product, mut spread_product) = (1.0, 1.0);
            for (c, ch) in st[1..].chunks_exact_mut(width).enumerate() {
                let mut state = Rls::<P>::load(ch);
                let (w, e) = state.step(&lags[c], x.now[c], self.gamma);
                state.store(ch);
                kept.extend([w, e]);
                scale_product *= w;
                spread_product *= w + e * e;
            }
            st[0] += 1.0;
            *o = scale_product;
            spread.push(spread_product);
        }
        // A product outside the normal range is taken again channel by channel.
        let terms = |i: usize, with_residual: bool| {
            kept[i * 2 * d..(i + 1) * 2 * d]
                .chunks_exact(2)
                .map(move |we| {
                    if with_residual {
                        we[0] + we[1] * we[1]
                    } else {
                        we[0]
                    }
                })
        };
        sum_ln_many(out, |i| terms(i, false));
        sum_ln_many(&mut spread, |i| terms(i, true));
        let channels = d as f64;
        for ((st, o), ln_spread) in stats.chunks_exact(k).zip(out.iter_mut()).zip(&spread) {
            // The statistics already count this sample.
            let n = st[0] as usize - 1;
            let dof = self.nu + n as f64;
            *o = channels * (self.half_step.get(n) - 0.5 * LN_PI) + 0.5 * dof * *o
                - 0.5 * (dof + 1.0) * ln_spread;
        }
    }
}

/// One channel's statistics as the step uses them: M (P×P), β and the residual sum, in the
/// order they are stored.
struct Rls<const P: usize> {
    m: [[f64; P]; P],
    beta: [f64; P],
    residual_ss: f64,
}

impl<const P: usize> Rls<P> {
    #[inline(always)]
    fn load(ch: &[f64]) -> Self {
        Rls {
            m: std::array::from_fn(|i| std::array::from_fn(|j| ch[i * P + j])),
            beta: std::array::from_fn(|i| ch[P * P + i]),
            residual_ss: ch[P * P + P],
        }
    }

    #[inline(always)]
    fn store(&self, ch: &mut [f64]) {
        for (row, m) in ch.chunks_exact_mut(P).zip(&self.m) {
            row.copy_from_slice(m);
        }
        ch[P * P..P * P + P].copy_from_slice(&self.beta);
        ch[P * P + P] = self.residual_ss;
    }

    /// One recursive-least-squares step with regressors `h` and value `y`: the gain
    /// M h / (1 + hᵀMh) moves β by the residual e = y − hᵀβ, M loses the gain's outer product,
    /// the residual sum grows by e² / (1 + hᵀMh). Returns the predictive's (w, e) before the
    /// step, w = (γ + residual sum)(1 + hᵀMh).
    #[inline(always)]
    fn step(&mut self, h: &[f64; P], y: f64, gamma: f64) -> (f64, f64) {
        let mut mh = [0.0; P];
        let (mut hmh, mut mean) = (1.0, 0.0);
        for i in 0..P {
            mh[i] = self.m[i].iter().zip(h).map(|(m, h)| m * h).sum();
            hmh += h[i] * mh[i];
            mean += h[i] * self.beta[i];
        }
        let w = (gamma + self.residual_ss) * hmh;
        let e = y - mean;
        let inv = 1.0 / hmh;
        for i in 0..P {
            let gain = mh[i] * inv;
            for (m, mh_j) in self.m[i].iter_mut().zip(&mh) {
                *m -= gain * mh_j;
            }
            self.beta[i] += gain * e;
        }
        self.residual_ss += e * e * inv;
        (w, e)
    }
}

// Statistics: [n, then per channel: M = (HᵀH + δ⁻²I)⁻¹ (p×p), the posterior mean β = M Hᵀy
// (p), and the residual sum yᵀy − yᵀH M Hᵀy], kept by recursive least squares, O(p²) per
// step and channel; |M| is needed only by the closed-form marginal, which takes it from M.
impl ObservationModel for Autoregressive {
    fn stats_len(&self) -> usize {
        1 + self.channels * self.per_channel()
    }

    fn lags(&self) -> usize {
        self.order
    }

    fn reserve(&mut self, len: usize) {
        self.half_step.reserve(len);
        let (p, channels) = (self.order as f64, self.channels as f64);
        while self.by_length.len() <= len {
            let n = self.by_length.len() as f64;
            let half = (n + self.nu) / 2.0;
            let term = -n / 2.0 * LN_PI + self.nu / 2.0 * self.gamma.ln()
                - p / 2.0 * self.delta_sq.ln()
                + libm::lgamma(half)
                - libm::lgamma(self.nu / 2.0);
            self.by_length.push((channels * term, half));
        }
    }

    fn init(&self, stats: &mut [f64]) {
        let p = self.order;
        stats[0] = 0.0;
        for ch in stats[1..].chunks_exact_mut(self.per_channel()) {
            ch.fill(0.0);
            for i in 0..p {
                ch[i * p + i] = self.delta_sq;
            }
        }
    }

    fn predict_update(&self, stats: &mut [f64], x: Sample<'_>) -> f64 {
        predict_one(self, stats, x)
    }

    // The logarithms of the Student-t predictives four at a time (most of the cost when
    // taken one by one), with the arithmetic specialised for the paper's orders.
    fn predict_update_many(&self, stats: &mut [f64], x: Sample<'_>, out: &mut [f64]) {
        match self.order {
            1 => self.predict_update_order::<1>(stats, x, out),
            2 => self.predict_update_order::<2>(stats, x, out),
            3 => self.predict_update_order::<3>(stats, x, out),
            4 => self.predict_update_order::<4>(stats, x, out),
            5 => self.predict_update_order::<5>(stats, x, out),
            6 => self.predict_update_order::<6>(stats, x, out),
            7 => self.predict_update_order::<7>(stats, x, out),
            _ => self.predict_update_order::<8>(stats, x, out),
        }
    }

    fn additive_len(&self) -> usize {
        self.channels * self.additive_per_channel()
    }

    fn additive(&self, x: Sample<'_>, out: &mut [f64]) {
        let (p, d) = (self.order, self.channels);
        for (c, row) in out
            .chunks_exact_mut(self.additive_per_channel())
            .enumerate()
        {
            let y = x.now[c];
            let lag = |k: usize| x.past[k * d + c];
            row[0] = y * y;
            for k in 0..p {
                row[1 + k] = y * lag(k);
            }
            let mut at = 1 + p;
            for k in 0..p {
                for l in k..p {
                    row[at] = lag(k) * lag(l);
                    at += 1;
                }
            }
        }
    }

    fn marginals_ending_at(&self, sums: &[f64], s: usize, starts: &[usize], out: &mut [f64]) {
        Self::marginals_family(&[self], sums, self.order, s, starts, &mut [out]);
    }

    fn marginals_ending_at_together(
        models: &[Self],
        sums: &[Vec<f64>],
        s: usize,
        starts: &[usize],
        acc: &mut [Vec<f64>],
    ) {
        let models: Vec<&Autoregressive> = models.iter().collect();
        let sums: Vec<&[f64]> = sums.iter().map(Vec::as_slice).collect();
        Self::marginals_of_orders(&models, &sums, s, starts, acc);
    }

    fn log_marginal(&self, stats: &[f64]) -> f64 {
        let p = self.order;
        let n = stats[0];
        stats[1..]
            .chunks_exact(self.per_channel())
            .map(|ch| {
                let (m, rest) = ch.split_at(p * p);
                let residual_ss = rest[p];
                -n / 2.0 * LN_PI + self.nu / 2.0 * self.gamma.ln()
                    - (n + self.nu) / 2.0 * (self.gamma + residual_ss).ln()
                    + 0.5 * (ln_det(m, p) - p as f64 * self.delta_sq.ln())
                    + libm::lgamma((n + self.nu) / 2.0)
                    - libm::lgamma(self.nu / 2.0)
            })
            .sum()
    }
}

thread_local! {
    /// [`Autoregressive::marginals_by_factor`]'s products and their logarithms, kept from one
    /// call to the next: a new buffer for every sample cost a fill of 2 × models × live
    /// candidates numbers, a tenth of the AR stage.
    static SCRATCH: RefCell<Vec<f64>> = const { RefCell::new(Vec::new()) };
}

/// A segment's log marginal from the logarithms of its γ + residual sum and its determinant:
/// `term` − `exponent` · `ln_spread` − ½ `ln_det`, with the part that depends on its length
/// alone (`term`, and the `exponent` (n + ν)/2) from the by-length table. `T` is f64, or
/// f64x4 for four segments at once (the same operations lane by lane).
#[inline(always)]
fn from_logs<T: Copy + Sub<Output = T> + Mul<Output = T>>(
    term: T,
    exponent: T,
    ln_spread: T,
    ln_det: T,
    half: T,
) -> T {
    term - exponent * ln_spread - half * ln_det
}

/// The residual sum yy − bᵀG⁻¹b and det G of one channel's segment, whose sums (yy, b, the
/// upper triangle of HᵀH by rows) are `sum(0..)`, G = HᵀH + `inverse_prior`·I, by LDLᵀ:
/// G = L D Lᵀ with L unit lower triangular, det G = Π D, and with c = L⁻¹b the residual sum
/// is yy − Σ c²/D. Element k − 1 of the result is that pair for the leading k×k block (the
/// first k lags): AR(k)'s, which the first k rows give. `T` is f64, or f64x4 for four
/// segments at once.
#[inline(always)]
fn ldl_solve<const P: usize, T>(sum: impl Fn(usize) -> T, inverse_prior: T, one: T) -> [(T, T); P]
where
    T: Copy + Default + Add<Output = T> + Sub<Output = T> + Mul<Output = T> + Div<Output = T>,
{
    // g(i, j), i <= j, in the row-major upper triangle after yy and b.
    let g = |i: usize, j: usize| sum(1 + P + i * P - i * (i + 1) / 2 + j);
    let mut l = [[T::default(); P]; P];
    let mut d = [T::default(); P];
    let mut inverse_d = [T::default(); P];
    let mut c = [T::default(); P];
    let (mut residual_ss, mut det) = (sum(0), one);
    let mut by_order = [(T::default(), T::default()); P];
    for i in 0..P {
        // Row i of L from the rows above it; then D_i, then c_i.
        for j in 0..i {
            let mut v = g(j, i);
            for k in 0..j {
                v = v - l[i][k] * l[j][k] * d[k];
            }
            l[i][j] = v * inverse_d[j];
        }
        let mut diagonal = g(i, i) + inverse_prior;
        let mut ci = sum(1 + i);
        for k in 0..i {
            diagonal = diagonal - l[i][k] * l[i][k] * d[k];
            ci = ci - l[i][k] * c[k];
        }
        d[i] = diagonal;
        inverse_d[i] = one / diagonal;
        c[i] = ci;
        residual_ss = residual_ss - ci * ci * inverse_d[i];
        det = det * diagonal;
        by_order[i] = (residual_ss, det);
    }
    by_order
}

/// ln det of the symmetric positive definite `p × p` matrix `m`, by Cholesky.
fn ln_det(m: &[f64], p: usize) -> f64 {
    let mut l = m.to_vec();
    let mut sum = 0.0;
    for j in 0..p {
        let mut d = l[j * p + j];
        for k in 0..j {
            d -= l[j * p + k] * l[j * p + k];
        }
        let d = d.max(f64::MIN_POSITIVE).sqrt();
        sum += 2.0 * d.ln();
        l[j * p + j] = d;
        for i in j + 1..p {
            let mut v = l[i * p + j];
            for k in 0..j {
                v -= l[i * p + k] * l[j * p + k];
            }
            l[i * p + j] = v / d;
        }
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maths::changepoint::model::testing::chain_and_marginal;
    use crate::maths::changepoint::testing::fixture;

    #[test]
    fn segments_match_the_oracle() {
        let f = fixture("ar");
        let series: Vec<f64> = serde_json::from_value(f["series"].clone()).unwrap();
        for seg in f["segments"].as_array().unwrap() {
            let order = seg["order"].as_u64().unwrap() as usize;
            let (start, end) = (
                seg["start"].as_u64().unwrap() as usize,
                seg["end"].as_u64().unwrap() as usize,
            );
            let mut m = Autoregressive::new(order, 2.0, 0.2, 1.0, 1);
            m.reserve(end);
            let mut stats = vec![0.0; m.stats_len()];
            m.init(&mut stats);
            let mut chain = 0.0;
            for t in start..end {
                let past: Vec<f64> = (1..=order).map(|k| series[t - k]).collect();
                chain += m.predict_update(
                    &mut stats,
                    Sample {
                        now: &series[t..t + 1],
                        past: &past,
                    },
                );
            }
            let closed = m.log_marginal(&stats);
            let expected = seg["log_evidence"].as_f64().unwrap();
            assert!(
                (closed - expected).abs() < 1e-9,
                "AR({order}): {closed} vs {expected}"
            );
            assert!(
                (chain - closed).abs() < 1e-9,
                "AR({order}): {chain} vs {closed}"
            );
        }
    }

    /// Running sums of `model`'s additive numbers over `rows` (`channels` wide), three lags
    /// with zeros before the first row.
    fn running_sums(model: &Autoregressive, rows: &[f64], channels: usize) -> Vec<f64> {
        let k = model.additive_len();
        let n = rows.len() / channels;
        let mut sums = vec![0.0; (n + 1) * k];
        for i in 0..n {
            let past: Vec<f64> = (1..=3)
                .flat_map(|lag| {
                    (0..channels).map(move |c| match i.checked_sub(lag) {
                        Some(j) => rows[j * channels + c],
                        None => 0.0,
                    })
                })
                .collect();
            let now = &rows[i * channels..(i + 1) * channels];
            let (done, next) = sums.split_at_mut((i + 1) * k);
            model.additive(Sample { now, past: &past }, &mut next[..k]);
            for (v, before) in next[..k].iter_mut().zip(&done[i * k..]) {
                *v += before;
            }
        }
        sums
    }

    #[test]
    fn one_factorisation_gives_every_order_its_own_marginals() {
        use crate::maths::changepoint::testing::piecewise;
        for channels in [1, 2] {
            let rows = piecewise(&[(70, 1.0), (50, 3.0)], channels, 7);
            let n = rows.len() / channels;
            // Out of order, so that the highest is found; and a set whose priors differ,
            // which goes model by model.
            let shared = [2, 3, 1].map(|p| Autoregressive::new(p, 2.0, 0.2, 0.8, channels));
            let mut mixed = shared.clone();
            mixed[1] = Autoregressive::new(3, 2.0, 0.5, 0.8, channels);
            for mut models in [shared, mixed] {
                models.iter_mut().for_each(|m| m.reserve(n + 1));
                let sums: Vec<Vec<f64>> = models
                    .iter()
                    .map(|m| running_sums(m, &rows, channels))
                    .collect();
                for s in [0, 1, 2, 5, 6, 7, 40, n - 1] {
                    // Every start (exact), and some (pruned), counts not all multiples of 4.
                    let every: Vec<usize> = (0..=s).collect();
                    let some: Vec<usize> = (0..=s).filter(|t| t % 3 != 1).collect();
                    for starts in [every, some] {
                        let mut together = vec![vec![0.0; starts.len()]; 3];
                        Autoregressive::marginals_ending_at_together(
                            &models,
                            &sums,
                            s,
                            &starts,
                            &mut together,
                        );
                        for ((model, sums), together) in models.iter().zip(&sums).zip(&together) {
                            let mut alone = vec![0.0; starts.len()];
                            model.marginals_ending_at(sums, s, &starts, &mut alone);
                            // The same operations: the same numbers to the bit.
                            assert_eq!(together, &alone, "AR({}), s {s}", model.order);
                        }
                        // From the first sample, what the updates give.
                        let mut model = models[0].clone();
                        let prefix = &rows[..(s + 1) * channels];
                        let (chain, _) = chain_and_marginal(&mut model, prefix, channels);
                        assert!((together[0][0] - chain).abs() < 1e-9 * chain.abs().max(1.0));
                    }
                }
            }
        }
    }

    #[test]
    fn two_channels_agree_with_the_chain_rule() {
        let rows = [
            0.3, -1.0, 0.1, 2.0, -0.4, 0.5, 0.9, 0.2, 0.1, -0.3, 0.4, 0.0,
        ];
        for order in 1..=3 {
            let (chain, closed) =
                chain_and_marginal(&mut Autoregressive::new(order, 2.0, 0.2, 0.8, 2), &rows, 2);
            assert!((chain - closed).abs() < 1e-9, "AR({order})");
        }
    }
}
