//! First-order low-pass filter, exact for any sampling period.

use std::f64::consts::PI;

/// How the filter state starts.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Initial {
    /// At the first sample, so a recording that starts under load shows no artificial rise.
    #[default]
    FirstSample,
    /// At zero, as an analogue filter switched on with the signal.
    Zero,
}

/// `y' = (x - y) / tau` with `tau = 1 / (2 pi f_c)`, discretised exactly per step
/// (`alpha = 1 - exp(-dt / tau)`), so uneven sampling is handled without approximation.
#[derive(Debug, Clone)]
pub struct LowPass {
    tau_s: f64,
    initial: Initial,
    state: Vec<f64>,
    last_t_ns: Option<i64>,
}

impl LowPass {
    /// A filter with cutoff `cutoff_hz` (> 0).
    pub fn new(cutoff_hz: f64, initial: Initial) -> Self {
        LowPass {
            tau_s: 1.0 / (2.0 * PI * cutoff_hz),
            initial,
            state: Vec::new(),
            last_t_ns: None,
        }
    }

    /// The time constant in seconds.
    pub fn tau_s(&self) -> f64 {
        self.tau_s
    }

    /// Filters one sample of every channel in place. A NaN or infinite input passes through
    /// and leaves that channel's state as it was; a timestamp not after the previous one
    /// leaves every state unchanged (no time has passed).
    pub fn step(&mut self, t_ns: i64, values: &mut [f64]) {
        let Some(last) = self.last_t_ns else {
            self.last_t_ns = Some(t_ns);
            self.state = values
                .iter()
                .map(|&x| match self.initial {
                    Initial::FirstSample => x,
                    Initial::Zero => 0.0,
                })
                .collect();
            for (v, s) in values.iter_mut().zip(&self.state) {
                if v.is_finite() {
                    *v = *s;
                }
            }
            return;
        };
        let dt = (t_ns - last) as f64 * 1e-9;
        let alpha = if dt > 0.0 {
            -(-dt / self.tau_s).exp_m1()
        } else {
            0.0
        };
        if dt > 0.0 {
            self.last_t_ns = Some(t_ns);
        }
        if self.state.len() != values.len() {
            self.state.resize(values.len(), 0.0);
        }
        for (v, s) in values.iter_mut().zip(self.state.iter_mut()) {
            if !v.is_finite() {
                continue;
            }
            // A channel whose first samples were not finite starts at its first real value.
            if !s.is_finite() {
                *s = *v;
            }
            *s += alpha * (*v - *s);
            *v = *s;
        }
    }

    /// Filters a sample-major block of `width` channels in place.
    pub fn run(&mut self, timestamps_ns: &[i64], values: &mut [f64], width: usize) {
        for (t, row) in timestamps_ns
            .iter()
            .zip(values.chunks_exact_mut(width.max(1)))
        {
            self.step(*t, row);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_response_is_one_minus_exp() {
        let mut f = LowPass::new(8.0, Initial::Zero);
        let tau = f.tau_s();
        // Uneven sampling on purpose.
        let mut t = 0i64;
        for k in 0..200 {
            let mut v = [1.0];
            f.step(t, &mut v);
            let expected = 1.0 - (-(t as f64 * 1e-9) / tau).exp();
            assert!(
                (v[0] - expected).abs() < 1e-12,
                "k={k} t={t}: {} vs {expected}",
                v[0]
            );
            t += if k % 3 == 0 { 8_000_000 } else { 3_000_000 };
        }
    }

    proptest::proptest! {
        #[test]
        fn the_filter_is_linear(
            x in proptest::collection::vec(-1e3..1e3f64, 30),
            y in proptest::collection::vec(-1e3..1e3f64, 30),
            steps in proptest::collection::vec(1_000_000..20_000_000i64, 30),
            a in -10.0..10.0f64,
            b in -10.0..10.0f64,
        ) {
            let times: Vec<i64> = steps.iter().scan(0, |t, s| { *t += s; Some(*t) }).collect();
            let filtered = |v: &[f64]| {
                let mut f = LowPass::new(5.0, Initial::FirstSample);
                let mut v = v.to_vec();
                f.run(&times, &mut v, 1);
                v
            };
            let mix: Vec<f64> = x.iter().zip(&y).map(|(x, y)| a * x + b * y).collect();
            let (fx, fy) = (filtered(&x), filtered(&y));
            for (k, got) in filtered(&mix).iter().enumerate() {
                let want = a * fx[k] + b * fy[k];
                proptest::prop_assert!((got - want).abs() < 1e-9 * (1.0 + want.abs()));
            }
        }
    }

    #[test]
    fn infinities_pass_through_and_hold_the_state() {
        let mut f = LowPass::new(1.0, Initial::FirstSample);
        let mut v = [f64::INFINITY];
        f.step(0, &mut v);
        assert_eq!(v[0], f64::INFINITY);
        let mut v = [3.0];
        f.step(10_000_000, &mut v);
        assert_eq!(v[0], 3.0, "starts at the first finite value");
        let mut v = [f64::NEG_INFINITY];
        f.step(20_000_000, &mut v);
        assert_eq!(v[0], f64::NEG_INFINITY);
        let mut v = [3.0];
        f.step(30_000_000, &mut v);
        assert_eq!(v[0], 3.0, "the state was held");
    }

    #[test]
    fn nan_holds_state_and_duplicate_time_changes_nothing() {
        let mut f = LowPass::new(1.0, Initial::FirstSample);
        let mut v = [2.0, f64::NAN];
        f.step(0, &mut v);
        assert_eq!(v[0], 2.0);
        assert!(v[1].is_nan());
        let mut v = [4.0, 5.0];
        f.step(0, &mut v);
        assert_eq!(v, [2.0, 5.0]);
    }
}
