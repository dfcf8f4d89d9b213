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
    /// By segment length n: the part of the log marginal that depends on n alone, and the
    /// posterior shape a0 + n/2.
    by_length: Vec<(f64, f64)>,
}

impl ZeroMean {
    /// Prior shape `a0` and rate `b0` of the precision, both positive.
    pub fn new(a0: f64, b0: f64, channels: usize) -> Self {
        ZeroMean {
            a0,
            b0,
            channels,
            half_step: HalfStepGammaTable::new(a0),
            by_length: Vec::new(),
        }
    }

    /// [`ObservationModel::predict_update_many`] with `D` channels (0: as many as the model
    /// has).
    fn predict_update_runs<const D: usize>(
        &self,
        stats: &mut [f64],
        x: Sample<'_>,
        out: &mut [f64],
    ) {
        let d = if D == 0 { self.channels } else { D };
        let k = 2 + d;
        let x = &x.now[..d];
        // Products of (2b + x²), their logarithms four at a time, then the predictives.
        for (st, o) in stats.chunks_exact(k).zip(out.iter_mut()) {
            *o = st[2..k]
                .iter()
                .zip(x)
                .map(|(b, v)| 2.0 * b + v * v)
                .product();
        }
        sum_ln_many(out, |i| {
            stats[i * k + 2..(i + 1) * k]
                .iter()
                .zip(x)
                .map(|(b, v)| 2.0 * b + v * v)
        });
        let df = d as f64;
        let constant = -0.5 * df * LN_PI;
        for (st, o) in stats.chunks_exact_mut(k).zip(out.iter_mut()) {
            let n = st[0];
            let a = self.a0 + 0.5 * n;
            let (s, grown) = (st[1], *o);
            *o = df * self.half_step.get(n as usize) + constant - 0.5 * s - (a + 0.5) * (grown - s);
            for (b, v) in st[2..k].iter_mut().zip(x) {
                *b += 0.5 * v * v;
            }
            st[0] += 1.0;
            st[1] = grown;
        }
    }

    /// The log marginal of a segment of `n` samples, less a_n Σ_d ln b_d.
    fn length_term(&self, n: f64) -> f64 {
        let an = self.a0 + n / 2.0;
        self.channels as f64
            * (self.a0 * self.b0.ln() - libm::lgamma(self.a0) + libm::lgamma(an) - n / 2.0 * LN_2PI)
    }
}

// Statistics: [n, S = Σ_d ln(2 b_d), b_1 … b_D].
impl ObservationModel for ZeroMean {
    fn stats_len(&self) -> usize {
        2 + self.channels
    }

    fn reserve(&mut self, len: usize) {
        self.half_step.reserve(len);
        while self.by_length.len() <= len {
            let n = self.by_length.len() as f64;
            self.by_length
                .push((self.length_term(n), self.a0 + n / 2.0));
        }
    }

    // Σx² per channel: sums of positive numbers, so the differences lose little.
    fn additive_len(&self) -> usize {
        self.channels
    }

    fn additive(&self, x: Sample<'_>, out: &mut [f64]) {
        for (o, v) in out.iter_mut().zip(x.now) {
            *o = v * v;
        }
    }

    fn marginals_ending_at(&self, sums: &[f64], s: usize, starts: &[usize], out: &mut [f64]) {
        let d = self.channels;
        let end = &sums[(s + 1) * d..(s + 2) * d];
        let row = |t: usize| &sums[t * d..(t + 1) * d];
        let b = |e: &f64, start: &f64| self.b0 + 0.5 * (e - start);
        // Π_d b_d of each segment, their logarithms four at a time.
        if d == 1 {
            for (o, &t) in out.iter_mut().zip(starts) {
                *o = b(&end[0], &sums[t]);
            }
        } else {
            for (o, &t) in out.iter_mut().zip(starts) {
                *o = end.iter().zip(row(t)).map(|(e, st)| b(e, st)).product();
            }
        }
        sum_ln_many(out, |i| {
            end.iter().zip(row(starts[i])).map(|(e, st)| b(e, st))
        });
        for (o, &t) in out.iter_mut().zip(starts) {
            let (term, shape) = self.by_length[s + 1 - t];
            *o = term - shape * *o;
        }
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
        // The common channel counts as constants, so that the per-run loops unroll.
        match self.channels {
            1 => self.predict_update_runs::<1>(stats, x, out),
            2 => self.predict_update_runs::<2>(stats, x, out),
            3 => self.predict_update_runs::<3>(stats, x, out),
            6 => self.predict_update_runs::<6>(stats, x, out),
            _ => self.predict_update_runs::<0>(stats, x, out),
        }
    }

    fn log_marginal(&self, stats: &[f64]) -> f64 {
        let n = stats[0];
        let d = self.channels as f64;
        let sum_ln_b = stats[1] - d * std::f64::consts::LN_2;
        self.length_term(n) - (self.a0 + n / 2.0) * sum_ln_b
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
