//! Zero-velocity crossing, the baseline of paper 000 §III-A: a change where the time derivative
//! of any channel, low-passed (1 Hz in the paper), crosses a threshold.

use crate::maths::lowpass::{Initial, LowPass};

/// The detector's state over a stream.
#[derive(Debug, Clone)]
pub struct Zvc {
    threshold: f64,
    smooth: LowPass,
    last: Option<(i64, Vec<f64>)>,
    above: Vec<bool>,
    derivative: Vec<f64>,
}

impl Zvc {
    /// Crossings of |dx/dt| = `threshold` (channel units per second) after a low-pass of
    /// `cutoff_hz` on the derivative.
    pub fn new(threshold: f64, cutoff_hz: f64) -> Self {
        Zvc {
            threshold,
            smooth: LowPass::new(cutoff_hz, Initial::FirstSample),
            last: None,
            above: Vec::new(),
            derivative: Vec::new(),
        }
    }

    /// Takes one sample; true when any channel's smoothed speed crossed the threshold (in
    /// either direction) at it. A timestamp not after the previous one is ignored.
    pub fn step(&mut self, t_ns: i64, x: &[f64]) -> bool {
        let Some((t0, x0)) = &mut self.last else {
            self.last = Some((t_ns, x.to_vec()));
            return false;
        };
        let dt = (t_ns - *t0) as f64 * 1e-9;
        if dt <= 0.0 {
            return false;
        }
        self.derivative.clear();
        self.derivative
            .extend(x.iter().zip(x0.iter()).map(|(a, b)| (a - b) / dt));
        *t0 = t_ns;
        x0.copy_from_slice(x);
        self.smooth.step(t_ns, &mut self.derivative);
        let first = self.above.is_empty();
        let mut crossed = false;
        self.above.resize(x.len(), false);
        for (above, v) in self.above.iter_mut().zip(&self.derivative) {
            let now = v.abs() > self.threshold;
            crossed |= !first && now != *above;
            *above = now;
        }
        crossed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ramp_that_starts_and_stops_crosses_twice() {
        // Still for 1 s, moving at 1 unit/s for 2 s, still again; 100 Hz; threshold 0.5/s.
        let mut z = Zvc::new(0.5, 5.0);
        let mut changes = Vec::new();
        for i in 0..500 {
            let t = i as f64 * 0.01;
            let x = (t - 1.0).clamp(0.0, 2.0);
            if z.step((t * 1e9) as i64, &[x, 0.0]) {
                changes.push(t);
            }
        }
        assert_eq!(changes.len(), 2, "{changes:?}");
        // The 5 Hz smoothing delays each crossing by about ln 2 · τ = 22 ms.
        assert!(
            (changes[0] - 1.0).abs() < 0.05 && (changes[1] - 3.0).abs() < 0.05,
            "{changes:?}"
        );
    }
}
