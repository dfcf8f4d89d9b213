//! Normal with unknown mean and known variance σ², prior N(μ0, σ0²) on the mean: the baseline
//! model of paper 000 (eqs. 14–16).

use super::model::{LN_2PI, ObservationModel, Sample};

/// The model over `channels` independent channels.
#[derive(Debug, Clone)]
pub struct KnownVariance {
    mu0: f64,
    sigma0_sq: f64,
    sigma_sq: f64,
    channels: usize,
}

impl KnownVariance {
    /// Prior mean `mu0` and variance `sigma0_sq` of the mean; noise variance `sigma_sq`.
    pub fn new(mu0: f64, sigma0_sq: f64, sigma_sq: f64, channels: usize) -> Self {
        KnownVariance {
            mu0,
            sigma0_sq,
            sigma_sq,
            channels,
        }
    }
}

// Statistics: [n, Σ_d Σ_i (x − μ0)², s_1 … s_D with s_d = Σ_i (x_d − μ0)]. The posterior
// precision λ_n = 1/σ0² + n/σ² depends on n only, so it is shared by the channels.
impl ObservationModel for KnownVariance {
    fn stats_len(&self) -> usize {
        2 + self.channels
    }

    fn init(&self, stats: &mut [f64]) {
        stats.fill(0.0);
    }

    #[inline]
    fn predict_update(&self, stats: &mut [f64], x: Sample<'_>) -> f64 {
        let n = stats[0];
        let precision = 1.0 / self.sigma0_sq + n / self.sigma_sq;
        let variance = 1.0 / precision + self.sigma_sq;
        let (head, sums) = stats.split_at_mut(2);
        let mut squares = 0.0;
        let mut dev_sq = 0.0;
        for (s, v) in sums.iter_mut().zip(x.now) {
            let d = v - self.mu0;
            let mean = *s / self.sigma_sq / precision;
            dev_sq += (d - mean) * (d - mean);
            squares += d * d;
            *s += d;
        }
        head[0] += 1.0;
        head[1] += squares;
        -0.5 * (self.channels as f64 * (LN_2PI + variance.ln()) + dev_sq / variance)
    }

    fn log_marginal(&self, stats: &[f64]) -> f64 {
        let n = stats[0];
        let (s2, s02) = (self.sigma_sq, self.sigma0_sq);
        let sum_sq_of_sums: f64 = stats[2..].iter().map(|s| s * s).sum();
        self.channels as f64 * (-n / 2.0 * (LN_2PI + s2.ln()) - 0.5 * (n * s02 / s2).ln_1p())
            - stats[1] / (2.0 * s2)
            + s02 * sum_sq_of_sums / (2.0 * s2 * (s2 + n * s02))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maths::changepoint::model::testing::chain_and_marginal;
    use crate::maths::changepoint::testing::fixture;

    #[test]
    fn matches_the_oracle_and_the_chain_rule() {
        let f = fixture("kvg");
        let x: Vec<f64> = serde_json::from_value(f["x"].clone()).unwrap();
        let (chain, closed) = chain_and_marginal(&mut KnownVariance::new(0.0, 4.0, 0.5, 1), &x, 1);
        let expected = f["log_evidence"].as_f64().unwrap();
        assert!((closed - expected).abs() < 1e-10, "{closed} vs {expected}");
        assert!((chain - closed).abs() < 1e-10, "{chain} vs {closed}");
    }

    #[test]
    fn two_channels_agree_with_the_chain_rule() {
        let rows = [0.3, -1.0, 0.1, 2.0, -0.4, 0.5, 1.5, 1.0];
        let (chain, closed) =
            chain_and_marginal(&mut KnownVariance::new(0.2, 1.5, 0.7, 2), &rows, 2);
        assert!((chain - closed).abs() < 1e-10);
    }
}
