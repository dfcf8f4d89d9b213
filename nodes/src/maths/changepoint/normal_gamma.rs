//! Normal with unknown mean and variance, Normal-Gamma(μ0, κ0, a0, b0) prior: the general
//! default, and the model TCPDBench's bocpd uses.

use super::model::{
    HalfStepGammaTable, LN_2PI, LN_PI, ObservationModel, Sample, predict_one, sum_ln_many,
};

/// The model over `channels` independent channels.
#[derive(Debug, Clone)]
pub struct NormalGamma {
    mu0: f64,
    k0: f64,
    a0: f64,
    b0: f64,
    channels: usize,
    half_step: HalfStepGammaTable,
    /// ln(1 + 1/κ_n) by n: the predictive scale's factor, shared like `half_step`.
    ln_kappa_ratio: Vec<f64>,
}

impl NormalGamma {
    /// Prior mean `mu0` with pseudo-count `k0`; precision Gamma(shape `a0`, rate `b0`).
    pub fn new(mu0: f64, k0: f64, a0: f64, b0: f64, channels: usize) -> Self {
        let mut model = NormalGamma {
            mu0,
            k0,
            a0,
            b0,
            channels,
            half_step: HalfStepGammaTable::new(a0),
            ln_kappa_ratio: Vec::new(),
        };
        model.reserve(64);
        model
    }
}

// Statistics: [n, S = Σ_d ln(2 β_d), (μ_d, β_d) per channel]; κ_n = κ0 + n and α_n = a0 + n/2
// depend on n only. With ν s² = 2β(κ+1)/κ the Student-t predictive has the same shape as the
// zero-mean model's, so one logarithm serves every channel.
impl ObservationModel for NormalGamma {
    fn stats_len(&self) -> usize {
        2 + 2 * self.channels
    }

    fn reserve(&mut self, len: usize) {
        self.half_step.reserve(len);
        while self.ln_kappa_ratio.len() <= len {
            let kappa = self.k0 + self.ln_kappa_ratio.len() as f64;
            self.ln_kappa_ratio.push((1.0 / kappa).ln_1p());
        }
    }

    fn init(&self, stats: &mut [f64]) {
        stats[0] = 0.0;
        stats[1] = self.channels as f64 * (2.0 * self.b0).ln();
        for pair in stats[2..].chunks_exact_mut(2) {
            pair[0] = self.mu0;
            pair[1] = self.b0;
        }
    }

    #[inline]
    fn predict_update(&self, stats: &mut [f64], x: Sample<'_>) -> f64 {
        predict_one(self, stats, x)
    }

    fn predict_update_many(&self, stats: &mut [f64], x: Sample<'_>, out: &mut [f64]) {
        let k = self.stats_len();
        for (st, o) in stats.chunks_exact(k).zip(out.iter_mut()) {
            *o = grown(self.k0, st, x.now).product();
        }
        sum_ln_many(out, |i| grown(self.k0, &stats[i * k..(i + 1) * k], x.now));
        let d = self.channels as f64;
        for (st, o) in stats.chunks_exact_mut(k).zip(out.iter_mut()) {
            let n = st[0] as usize;
            let kappa = self.k0 + n as f64;
            let alpha = self.a0 + n as f64 / 2.0;
            let (s, grown) = (st[1], *o);
            *o = d * self.half_step.get(n)
                - 0.5 * d * (LN_PI + self.ln_kappa_ratio[n])
                - 0.5 * s
                - (alpha + 0.5) * (grown - s);
            let step = 1.0 / (kappa + 1.0);
            let shrink = 0.5 * kappa * step;
            for (p, v) in st[2..].chunks_exact_mut(2).zip(x.now) {
                let r = v - p[0];
                p[1] += shrink * r * r;
                p[0] += r * step;
            }
            st[0] += 1.0;
            st[1] = grown;
        }
    }

    fn log_marginal(&self, stats: &[f64]) -> f64 {
        let n = stats[0];
        let d = self.channels as f64;
        let (kappa, alpha) = (self.k0 + n, self.a0 + n / 2.0);
        let sum_ln_b = stats[1] - d * std::f64::consts::LN_2;
        d * (libm::lgamma(alpha) - libm::lgamma(self.a0)
            + self.a0 * self.b0.ln()
            + 0.5 * (self.k0 / kappa).ln()
            - n / 2.0 * LN_2PI)
            - alpha * sum_ln_b
    }
}

/// 2β' of every channel of one segment after `now`: the factors of the predictive's product.
fn grown<'a>(k0: f64, st: &'a [f64], now: &'a [f64]) -> impl Iterator<Item = f64> + 'a {
    let kappa = k0 + st[0];
    let shrink = 0.5 * kappa / (kappa + 1.0);
    st[2..]
        .chunks_exact(2)
        .zip(now)
        .map(move |(p, v)| 2.0 * (p[1] + shrink * (v - p[0]) * (v - p[0])))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maths::changepoint::model::testing::chain_and_marginal;

    /// The Normal-Gamma evidence by direct integration over the mean, for one channel: with
    /// κ0 → the same as a Student-t chain, checked here against the textbook closed form
    /// written independently (Murphy 2007, eq. 95).
    fn textbook(x: &[f64], mu0: f64, k0: f64, a0: f64, b0: f64) -> f64 {
        let n = x.len() as f64;
        let mean = x.iter().sum::<f64>() / n;
        let ss: f64 = x.iter().map(|v| (v - mean) * (v - mean)).sum();
        let kn = k0 + n;
        let an = a0 + n / 2.0;
        let bn = b0 + 0.5 * ss + k0 * n * (mean - mu0).powi(2) / (2.0 * kn);
        libm::lgamma(an) - libm::lgamma(a0) + a0 * b0.ln() - an * bn.ln() + 0.5 * (k0 / kn).ln()
            - n / 2.0 * LN_2PI
    }

    #[test]
    fn chain_rule_closed_form_and_textbook_agree() {
        let x = [0.1, -0.3, 0.2, 0.05, -0.15, 0.25, -0.1, 0.3, 2.1, -1.8, 2.5];
        let (chain, closed) =
            chain_and_marginal(&mut NormalGamma::new(0.5, 2.0, 1.5, 0.7, 1), &x, 1);
        assert!((chain - closed).abs() < 1e-10, "{chain} vs {closed}");
        let book = textbook(&x, 0.5, 2.0, 1.5, 0.7);
        assert!((closed - book).abs() < 1e-10, "{closed} vs {book}");
    }

    #[test]
    fn channels_multiply() {
        let rows = [0.3, -1.0, 0.1, 2.0, -0.4, 0.5, 0.9, 0.2];
        let (two, closed) =
            chain_and_marginal(&mut NormalGamma::new(0.0, 1.0, 1.0, 1.0, 2), &rows, 2);
        let a: Vec<f64> = rows.iter().step_by(2).copied().collect();
        let b: Vec<f64> = rows.iter().skip(1).step_by(2).copied().collect();
        assert!(
            (two - textbook(&a, 0.0, 1.0, 1.0, 1.0) - textbook(&b, 0.0, 1.0, 1.0, 1.0)).abs()
                < 1e-10
        );
        assert!((two - closed).abs() < 1e-10);
    }
}
