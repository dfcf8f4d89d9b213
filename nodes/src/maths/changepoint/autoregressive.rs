//! Bayesian AR(p) segments (paper 001 §3.2.2): y = Hβ + ε with the p previous values as the
//! regressors, β | σ² ~ N(0, σ² δ² I), σ² ~ IG(ν/2, γ/2) (Fearnhead's parametrisation, the
//! reference's §4.3). The lags at a segment's start come from before it, across the change.
//!
//! So a segment's statistics are sums over its samples of lagged products (yy, y·y₋ₖ,
//! y₋ₖ·y₋ₗ), and Fearnhead and PELT take every candidate segment's marginal in closed form
//! from running sums: a p×p LDLᵀ factorisation of HᵀH + δ⁻²I per candidate and sample gives
//! the residual sum and the determinant, with no statistics kept per candidate. BOCPD
//! updates each run's statistics by recursive least squares instead.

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

    /// [`ObservationModel::marginals_ending_at`] for order `P`.
    fn marginals_order<const P: usize>(
        &self,
        sums: &[f64],
        s: usize,
        starts: &[usize],
        out: &mut [f64],
    ) {
        let width = self.channels * self.additive_per_channel();
        let per_channel = self.additive_per_channel();
        let end = &sums[(s + 1) * width..(s + 2) * width];
        let inverse_prior = 1.0 / self.delta_sq;
        // Per candidate, the products over channels of γ + the residual sum, then those of
        // det(HᵀH + δ⁻²I); their logarithms four at a time.
        let count = out.len();
        let mut logs = vec![0.0; 2 * count];
        let (spreads, determinants) = logs.split_at_mut(count);
        let channels = |t: usize| {
            let start = &sums[t * width..(t + 1) * width];
            end.chunks_exact(per_channel)
                .zip(start.chunks_exact(per_channel))
                .map(|(e, st)| ldl_solve::<P, f64>(|i| e[i] - st[i], inverse_prior, 1.0))
        };
        let mut done = 0;
        if self.channels == 1 {
            // Four segments at a time, their sums gathered into the lanes.
            let (gamma, prior) = (f64x4::splat(self.gamma), f64x4::splat(inverse_prior));
            for (i, four) in starts.chunks_exact(4).enumerate() {
                let rows: [&[f64]; 4] = std::array::from_fn(|k| &sums[four[k] * width..]);
                let sum = |j: usize| {
                    f64x4::splat(end[j]) - f64x4::from(std::array::from_fn(|k| rows[k][j]))
                };
                let (rss, det) = ldl_solve::<P, f64x4>(sum, prior, f64x4::ONE);
                spreads[4 * i..4 * i + 4].copy_from_slice(&(gamma + rss).to_array());
                determinants[4 * i..4 * i + 4].copy_from_slice(&det.to_array());
            }
            done = count - count % 4;
        }
        let rest = spreads[done..].iter_mut().zip(&mut determinants[done..]);
        for ((spread, det), &t) in rest.zip(&starts[done..]) {
            (*spread, *det) = channels(t).fold((1.0, 1.0), |(spread, det), (rss, d)| {
                (spread * (self.gamma + rss), det * d)
            });
        }
        if self.channels == 1 {
            // One channel: no product that could leave the normal range.
            ln_in_place(&mut logs);
        } else {
            sum_ln_many(spreads, |i| {
                channels(starts[i]).map(|(rss, _)| self.gamma + rss)
            });
            sum_ln_many(determinants, |i| channels(starts[i]).map(|(_, det)| det));
        }
        let (ln_spreads, ln_determinants) = logs.split_at(count);
        let terms = ln_spreads.iter().zip(ln_determinants);
        for ((o, &t), (ln_spread, ln_det)) in out.iter_mut().zip(starts).zip(terms) {
            let (term, exponent) = self.by_length[s + 1 - t];
            *o = term - exponent * ln_spread - 0.5 * ln_det;
        }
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
        match self.order {
            1 => self.marginals_order::<1>(sums, s, starts, out),
            2 => self.marginals_order::<2>(sums, s, starts, out),
            3 => self.marginals_order::<3>(sums, s, starts, out),
            4 => self.marginals_order::<4>(sums, s, starts, out),
            5 => self.marginals_order::<5>(sums, s, starts, out),
            6 => self.marginals_order::<6>(sums, s, starts, out),
            7 => self.marginals_order::<7>(sums, s, starts, out),
            _ => self.marginals_order::<8>(sums, s, starts, out),
        }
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

/// The residual sum yy − bᵀG⁻¹b and det G of one channel's segment, whose sums (yy, b, the
/// upper triangle of HᵀH by rows) are `sum(0..)`, G = HᵀH + `inverse_prior`·I, by LDLᵀ:
/// G = L D Lᵀ with L unit lower triangular, det G = Π D, and with c = L⁻¹b the residual sum
/// is yy − Σ c²/D. `T` is f64, or f64x4 for four segments at once.
#[inline(always)]
fn ldl_solve<const P: usize, T>(sum: impl Fn(usize) -> T, inverse_prior: T, one: T) -> (T, T)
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
    }
    (residual_ss, det)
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
