//! Zero-mean Normal with unknown precision, Gamma(a0, b0) prior (rate b0): the Student-t
//! predictive of paper 000 eqs. 7–11, used on the time derivative of force/torque.

use super::model::{
    HalfStepGammaTable, LN_2PI, LN_PI, ObservationModel, Sample, predict_one, sum_ln_many,
};

/// The model over `channels` independent channels.
#[derive(Debug, Clone)]
pub struct ZeroMean {
    a0: f64,
    b0: f64,
    channels: usize,
    half_step: HalfStepGammaTable,
}

impl ZeroMean {
    /// Prior shape `a0` and rate `b0` of the precision, both positive.
    pub fn new(a0: f64, b0: f64, channels: usize) -> Self {
        ZeroMean {
            a0,
            b0,
            channels,
            half_step: HalfStepGammaTable::new(a0),
        }
    }
}

// Statistics: [n, S = Σ_d ln(2 b_d), b_1 … b_D].
impl ObservationModel for ZeroMean {
    fn stats_len(&self) -> usize {
        2 + self.channels
    }

    fn reserve(&mut self, len: usize) {
        self.half_step.reserve(len);
    }

    fn init(&self, stats: &mut [f64]) {
        stats[0] = 0.0;
        stats[1] = self.channels as f64 * (2.0 * self.b0).ln();
        stats[2..].fill(self.b0);
    }

    #[inline]
    fn predict_update(&self, stats: &mut [f64], x: Sample<'_>) -> f64 {
        predict_one(self, stats, x)
    }

    fn predict_update_many(&self, stats: &mut [f64], x: Sample<'_>, out: &mut [f64]) {
        let k = self.stats_len();
        // Products of (2b + x²), their logarithms four at a time, then the predictives.
        for (st, o) in stats.chunks_exact(k).zip(out.iter_mut()) {
            *o = st[2..]
                .iter()
                .zip(x.now)
                .map(|(b, v)| 2.0 * b + v * v)
                .product();
        }
        sum_ln_many(out, |i| {
            stats[i * k + 2..(i + 1) * k]
                .iter()
                .zip(x.now)
                .map(|(b, v)| 2.0 * b + v * v)
        });
        let d = self.channels as f64;
        for (st, o) in stats.chunks_exact_mut(k).zip(out.iter_mut()) {
            let n = st[0] as usize;
            let a = self.a0 + n as f64 / 2.0;
            let (s, grown) = (st[1], *o);
            *o = d * self.half_step.get(n) - 0.5 * d * LN_PI - 0.5 * s - (a + 0.5) * (grown - s);
            for (b, v) in st[2..].iter_mut().zip(x.now) {
                *b += 0.5 * v * v;
            }
            st[0] += 1.0;
            st[1] = grown;
        }
    }

    fn log_marginal(&self, stats: &[f64]) -> f64 {
        let n = stats[0];
        let d = self.channels as f64;
        let sum_ln_b = stats[1] - d * std::f64::consts::LN_2;
        let an = self.a0 + n / 2.0;
        d * (self.a0 * self.b0.ln() - libm::lgamma(self.a0) + libm::lgamma(an) - n / 2.0 * LN_2PI)
            - an * sum_ln_b
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maths::changepoint::model::testing::chain_and_marginal;
    use crate::maths::changepoint::testing::fixture;

    #[test]
    fn matches_the_oracle_and_the_chain_rule() {
        let f = fixture("zmg");
        let x: Vec<f64> = serde_json::from_value(f["x"].clone()).unwrap();
        let mut m = ZeroMean::new(1.0, 0.1, 1);
        let (chain, closed) = chain_and_marginal(&mut m, &x, 1);
        let expected = f["log_evidence"].as_f64().unwrap();
        assert!((closed - expected).abs() < 1e-10, "{closed} vs {expected}");
        assert!((chain - closed).abs() < 1e-10, "{chain} vs {closed}");
        let mut stats = vec![0.0; m.stats_len()];
        m.init(&mut stats);
        let first = m.predict_update(
            &mut stats,
            Sample {
                now: &x[..1],
                past: &[],
            },
        );
        assert!((first - f["log_pred_first"].as_f64().unwrap()).abs() < 1e-12);
    }

    #[test]
    fn channels_multiply() {
        let rows = [0.3, -1.0, 0.1, 2.0, -0.4, 0.5];
        let (two, _) = chain_and_marginal(&mut ZeroMean::new(1.0, 20.0, 2), &rows, 2);
        let a: Vec<f64> = rows.iter().step_by(2).copied().collect();
        let b: Vec<f64> = rows.iter().skip(1).step_by(2).copied().collect();
        let (ca, _) = chain_and_marginal(&mut ZeroMean::new(1.0, 20.0, 1), &a, 1);
        let (cb, _) = chain_and_marginal(&mut ZeroMean::new(1.0, 20.0, 1), &b, 1);
        assert!((two - ca - cb).abs() < 1e-12);
    }
}
