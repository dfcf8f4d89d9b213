//! Bayesian AR(p) segments (paper 001 §3.2.2): y = Hβ + ε with the p previous values as the
//! regressors, β | σ² ~ N(0, σ² δ² I), σ² ~ IG(ν/2, γ/2) (Fearnhead's parametrisation, the
//! reference's §4.3). The lags at a segment's start come from before it, across the change.

use super::model::{HalfStepGammaTable, LN_PI, ObservationModel, Sample};

/// AR(`order`) over `channels` independent channels.
#[derive(Debug, Clone)]
pub struct Autoregressive {
    order: usize,
    nu: f64,
    gamma: f64,
    delta_sq: f64,
    channels: usize,
    half_step: HalfStepGammaTable,
}

impl Autoregressive {
    /// Order 1 to 3 (any positive order works); prior `nu`, `gamma`, coefficient scale `delta`.
    pub fn new(order: usize, nu: f64, gamma: f64, delta: f64, channels: usize) -> Self {
        Autoregressive {
            order,
            nu,
            gamma,
            delta_sq: delta * delta,
            channels,
            half_step: HalfStepGammaTable::new(nu / 2.0),
        }
    }

    fn per_channel(&self) -> usize {
        let p = self.order;
        p * p + p + 1
    }
}

// Statistics: [n, then per channel: M = (HᵀH + D⁻¹)⁻¹ (p×p), b = Hᵀy (p), yᵀy]. M is kept up
// to date by Sherman–Morrison, so a step costs O(p²) per channel; |M| is needed only by the
// closed-form marginal, which takes it from M.
impl ObservationModel for Autoregressive {
    fn stats_len(&self) -> usize {
        1 + self.channels * self.per_channel()
    }

    fn lags(&self) -> usize {
        self.order
    }

    fn reserve(&mut self, len: usize) {
        self.half_step.reserve(len);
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

    #[inline]
    fn predict_update(&self, stats: &mut [f64], x: Sample<'_>) -> f64 {
        const MAX: usize = 8;
        let p = self.order;
        let n = stats[0] as usize;
        let dof = self.nu + n as f64;
        let c = self.half_step.get(n);
        let width = self.per_channel();
        let mut lp = 0.0;
        for (c_idx, ch) in stats[1..].chunks_exact_mut(width).enumerate() {
            let y = x.now[c_idx];
            let mut h = [0.0; MAX];
            for (k, hk) in h.iter_mut().enumerate().take(p) {
                *hk = x.past[k * self.channels + c_idx];
            }
            let (m, rest) = ch.split_at_mut(p * p);
            let (b, tail) = rest.split_at_mut(p);
            let mut mh = [0.0; MAX];
            let mut mb = [0.0; MAX];
            for i in 0..p {
                for j in 0..p {
                    mh[i] += m[i * p + j] * h[j];
                    mb[i] += m[i * p + j] * b[j];
                }
            }
            let q: f64 = (0..p).map(|i| h[i] * mh[i]).sum();
            let mean: f64 = (0..p).map(|i| mh[i] * b[i]).sum();
            let y_p_y = tail[0] - (0..p).map(|i| b[i] * mb[i]).sum::<f64>();
            // dof · scale² of the Student-t predictive.
            let w = (self.gamma + y_p_y) * (1.0 + q);
            let r = y - mean;
            // −½ ln(πw) − ((dof+1)/2) ln(1 + r²/w), with two logarithms.
            lp += c - 0.5 * LN_PI + 0.5 * dof * w.ln() - 0.5 * (dof + 1.0) * (w + r * r).ln();
            for i in 0..p {
                for j in 0..p {
                    m[i * p + j] -= mh[i] * mh[j] / (1.0 + q);
                }
                b[i] += h[i] * y;
            }
            tail[0] += y * y;
        }
        stats[0] += 1.0;
        lp
    }

    fn log_marginal(&self, stats: &[f64]) -> f64 {
        let p = self.order;
        let n = stats[0];
        stats[1..]
            .chunks_exact(self.per_channel())
            .map(|ch| {
                let (m, rest) = ch.split_at(p * p);
                let (b, tail) = rest.split_at(p);
                let b_m_b: f64 = (0..p)
                    .map(|i| (0..p).map(|j| b[i] * m[i * p + j] * b[j]).sum::<f64>())
                    .sum();
                let y_p_y = tail[0] - b_m_b;
                -n / 2.0 * LN_PI + self.nu / 2.0 * self.gamma.ln()
                    - (n + self.nu) / 2.0 * (self.gamma + y_p_y).ln()
                    + 0.5 * (ln_det(m, p) - p as f64 * self.delta_sq.ln())
                    + libm::lgamma((n + self.nu) / 2.0)
                    - libm::lgamma(self.nu / 2.0)
            })
            .sum()
    }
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
