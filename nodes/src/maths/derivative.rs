//! Time derivative per channel from the timestamps, by a least-squares polynomial fit over a
//! window of samples around each one, on the real (uneven) sample times. The backward
//! difference, the three-point central difference and Savitzky-Golay are three windows of the
//! same fit: exact for polynomials up to the fit's order whatever the sampling.

use std::collections::VecDeque;

use nalgebra::{DMatrix, DVector};

/// Which samples around sample i the fit uses, and its polynomial order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    /// Samples before i.
    pub before: usize,
    /// Samples after i (the output lags the input by this many samples).
    pub after: usize,
    /// Polynomial order, at least 1; at least `order + 1` samples are fitted.
    pub order: usize,
}

impl Window {
    /// `(x_i − x_{i−1}) / (t_i − t_{i−1})`: no lag, exact for straight lines.
    pub const BACKWARD: Window = Window {
        before: 1,
        after: 0,
        order: 1,
    };
    /// The parabola through samples i − 1, i, i + 1: one sample of lag, exact for parabolas.
    pub const CENTRAL: Window = Window {
        before: 1,
        after: 1,
        order: 2,
    };

    /// Savitzky-Golay: `half_width` samples on each side, polynomial of `order`.
    pub fn savitzky_golay(half_width: usize, order: usize) -> Window {
        Window {
            before: half_width,
            after: half_width,
            order,
        }
    }
}

/// The derivative of a stream, one sample at a time. A run of samples ends at a gap longer
/// than `max_gap_ns` (no window spans it) or at [`Derivative::flush`]; at the ends of a run
/// the window is shifted inwards so that every sample still gets `order + 1` points. A run
/// too short for that gives NaN; a non-finite value gives NaN in its channel wherever it is in
/// the window; a timestamp not after the previous one is dropped and counted.
#[derive(Debug, Clone)]
pub struct Derivative {
    window: Window,
    max_gap_ns: i64,
    width: usize,
    /// The samples of the current run that an output still needs.
    times: VecDeque<i64>,
    values: VecDeque<f64>,
    /// Run index of `times[0]`, of the next sample to emit, and the run's length so far.
    first: usize,
    next: usize,
    len: usize,
    dropped: u64,
    out: Vec<f64>,
}

impl Derivative {
    /// A differentiator of `window`; runs break at gaps over `max_gap_ns`.
    pub fn new(window: Window, max_gap_ns: i64) -> Self {
        Derivative {
            window,
            max_gap_ns,
            width: 0,
            times: VecDeque::new(),
            values: VecDeque::new(),
            first: 0,
            next: 0,
            len: 0,
            dropped: 0,
            out: Vec::new(),
        }
    }

    /// Samples dropped because their time was not after the previous one.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Takes one sample of every channel; `emit(t, derivatives)` is called for each sample
    /// whose window is complete, in order (units per second).
    pub fn push(&mut self, t_ns: i64, x: &[f64], emit: &mut impl FnMut(i64, &[f64])) {
        if let Some(&last) = self.times.back() {
            if t_ns <= last {
                self.dropped += 1;
                return;
            }
            if t_ns - last > self.max_gap_ns || x.len() != self.width {
                self.flush(emit);
            }
        }
        self.width = x.len();
        self.times.push_back(t_ns);
        self.values.extend(x);
        self.len += 1;
        self.emit_ready(false, emit);
    }

    /// Ends the current run: emits its pending samples.
    pub fn flush(&mut self, emit: &mut impl FnMut(i64, &[f64])) {
        self.emit_ready(true, emit);
        self.times.clear();
        self.values.clear();
        (self.first, self.next, self.len) = (0, 0, 0);
    }

    fn emit_ready(&mut self, ending: bool, emit: &mut impl FnMut(i64, &[f64])) {
        let Window {
            before,
            after,
            order,
        } = self.window;
        while self.next < self.len {
            let i = self.next;
            let mut left = i.saturating_sub(before);
            let mut right = (i + after).max(left + order);
            if ending {
                right = right.min(self.len - 1);
                left = left.min(right.saturating_sub(order));
            } else if right >= self.len {
                break;
            }
            self.derivative_at(i, left, right);
            emit(self.times[i - self.first], &self.out);
            self.next += 1;
            // Keep what later windows (shifted inwards at the end) may still reach.
            let keep_from = self.next.saturating_sub(before + order);
            while self.first < keep_from {
                self.times.pop_front();
                self.values.drain(..self.width);
                self.first += 1;
            }
        }
    }

    /// The fit's slope at sample `i` over samples `left..=right` (run indices) into `out`.
    fn derivative_at(&mut self, i: usize, left: usize, right: usize) {
        self.out.clear();
        let weights = (right - left >= self.window.order)
            .then(|| {
                let t_i = self.times[i - self.first];
                let times =
                    (left..right + 1).map(|k| (self.times[k - self.first] - t_i) as f64 * 1e-9);
                slope_weights(times, self.window.order)
            })
            .flatten();
        let Some(weights) = weights else {
            self.out.resize(self.width, f64::NAN);
            return;
        };
        for c in 0..self.width {
            let values = (left..=right).map(|k| self.values[(k - self.first) * self.width + c]);
            let slope = if values.clone().all(f64::is_finite) {
                values.zip(&weights).map(|(v, w)| w * v).sum()
            } else {
                f64::NAN
            };
            self.out.push(slope);
        }
    }
}

/// Weights `w` such that `Σ w_k x_k` is the slope at τ = 0 of the least-squares polynomial of
/// `order` through the points `(τ_k, x_k)` (τ in seconds); `None` when the points do not
/// determine it (repeated times).
fn slope_weights(
    taus: impl ExactSizeIterator<Item = f64> + Clone,
    order: usize,
) -> Option<Vec<f64>> {
    // Times scaled to about [−1, 1] keep the normal equations well conditioned.
    let scale = taus.clone().fold(0.0f64, |m, t| m.max(t.abs()));
    if scale == 0.0 {
        return None;
    }
    let n = taus.len();
    let vandermonde = DMatrix::from_fn(n, order + 1, |_, _| 0.0);
    let vandermonde = taus.enumerate().fold(vandermonde, |mut v, (k, t)| {
        let u = t / scale;
        let mut power = 1.0;
        for j in 0..=order {
            v[(k, j)] = power;
            power *= u;
        }
        v
    });
    let normal = vandermonde.transpose() * &vandermonde;
    let mut unit = DVector::zeros(order + 1);
    unit[1] = 1.0;
    let z = normal.lu().solve(&unit)?;
    let weights = &vandermonde * z / scale;
    weights
        .iter()
        .all(|w| w.is_finite())
        .then(|| weights.iter().copied().collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(window: Window, times: &[i64], x: impl Fn(f64) -> f64) -> Vec<(i64, f64)> {
        let mut d = Derivative::new(window, i64::MAX);
        let mut out = Vec::new();
        let mut emit = |t: i64, v: &[f64]| out.push((t, v[0]));
        for &t in times {
            d.push(t, &[x(t as f64 * 1e-9)], &mut emit);
        }
        d.flush(&mut emit);
        out
    }

    /// Uneven sample times, 2 to 11 ms apart.
    fn uneven(n: usize) -> Vec<i64> {
        (0..n as i64)
            .scan(0i64, |t, k| {
                *t += 2_000_000 + (k * 7919 % 10) * 1_000_000;
                Some(*t)
            })
            .collect()
    }

    #[test]
    fn each_window_is_exact_for_polynomials_of_its_order() {
        let times = uneven(40);
        type Function = fn(f64) -> f64;
        let cases: [(Window, Function, Function); 3] = [
            (Window::BACKWARD, |t| 3.0 * t - 1.0, |_| 3.0),
            (Window::CENTRAL, |t| 2.0 * t * t - t, |t| 4.0 * t - 1.0),
            (
                Window::savitzky_golay(3, 3),
                |t| t * t * t - 2.0 * t,
                |t| 3.0 * t * t - 2.0,
            ),
        ];
        for (window, x, dx) in cases {
            let out = run(window, &times, x);
            assert_eq!(out.len(), times.len(), "{window:?}: every sample comes out");
            for ((t, v), t_in) in out.iter().zip(&times) {
                assert_eq!(t, t_in);
                let expected = dx(*t as f64 * 1e-9);
                assert!(
                    (v - expected).abs() < 1e-6,
                    "{window:?} at {t}: {v} vs {expected}"
                );
            }
        }
    }

    proptest::proptest! {
        #[test]
        fn savitzky_golay_is_exact_for_cubics_on_any_sampling(
            c in proptest::collection::vec(-5.0..5.0f64, 4),
            steps in proptest::collection::vec(1_000_000..20_000_000i64, 25),
        ) {
            let times: Vec<i64> = steps.iter().scan(0, |t, s| { *t += s; Some(*t) }).collect();
            let x = |t: f64| c[0] + c[1] * t + c[2] * t * t + c[3] * t * t * t;
            let dx = |t: f64| c[1] + 2.0 * c[2] * t + 3.0 * c[3] * t * t;
            let out = run(Window::savitzky_golay(2, 3), &times, x);
            proptest::prop_assert_eq!(out.len(), times.len());
            for (t, v) in out {
                let want = dx(t as f64 * 1e-9);
                proptest::prop_assert!((v - want).abs() < 1e-6 * (1.0 + want.abs()), "{} vs {}", v, want);
            }
        }
    }

    #[test]
    fn backward_is_the_plain_difference() {
        let out = run(Window::BACKWARD, &[0, 10_000_000, 30_000_000], |t| t * t);
        let d1 = (0.01f64.powi(2) - 0.0) / 0.01;
        let d2 = (0.03f64.powi(2) - 0.01f64.powi(2)) / 0.02;
        // The first sample has no past: the run's first window is shifted to samples 0 and 1.
        assert!((out[0].1 - d1).abs() < 1e-12 && (out[1].1 - d1).abs() < 1e-12);
        assert!((out[2].1 - d2).abs() < 1e-12);
    }

    #[test]
    fn out_of_order_samples_are_dropped_and_gaps_split_runs() {
        let mut d = Derivative::new(Window::BACKWARD, 50_000_000);
        let mut out = Vec::new();
        let mut emit = |t: i64, v: &[f64]| out.push((t, v.to_vec()));
        for (t, x) in [(0, 0.0), (10, 1.0), (5, 9.0), (10, 9.0), (20, 2.0)] {
            d.push(
                t * 1_000_000,
                &[x, if t == 10 { f64::INFINITY } else { f64::NAN }],
                &mut emit,
            );
        }
        // A 1 s gap: the next run starts afresh, its first sample alone until the second.
        d.push(1_020_000_000, &[100.0, 1.0], &mut emit);
        d.push(1_030_000_000, &[101.0, 2.0], &mut emit);
        d.flush(&mut emit);
        assert_eq!(d.dropped(), 2);
        let slopes: Vec<f64> = out.iter().map(|(_, v)| v[0]).collect();
        assert_eq!(slopes, [100.0, 100.0, 100.0, 100.0, 100.0]);
        assert!(out[..3].iter().all(|(_, v)| v[1].is_nan()));
        assert_eq!(out[4].1[1], 100.0);
    }

    #[test]
    fn a_run_too_short_for_the_fit_is_nan() {
        let out = run(Window::CENTRAL, &[0, 1_000_000], |t| t);
        assert_eq!(out.len(), 2);
        assert!(out.iter().all(|(_, v)| v.is_nan()));
    }
}
