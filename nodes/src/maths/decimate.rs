//! Subsampling by an integer factor behind an anti-aliasing low-pass (a windowed-sinc FIR
//! filter, centred so that every kept sample keeps its own time).

use std::f64::consts::PI;

/// Blackman-windowed sinc low-pass with its cutoff at the decimated Nyquist frequency
/// (`0.5 / factor` of the input rate), `2 · half_length + 1` taps, unit gain at DC (one tap
/// of 1 for half_length 0).
pub fn antialias_taps(factor: usize, half_length: usize) -> Vec<f64> {
    if half_length == 0 {
        return vec![1.0];
    }
    let cutoff = 0.5 / factor as f64;
    let n = 2 * half_length + 1;
    let taps: Vec<f64> = (0..n)
        .map(|i| {
            let k = i as f64 - half_length as f64;
            let sinc = if k == 0.0 {
                2.0 * cutoff
            } else {
                (2.0 * PI * cutoff * k).sin() / (PI * k)
            };
            let phase = 2.0 * PI * i as f64 / (n - 1).max(1) as f64;
            sinc * (0.42 - 0.5 * phase.cos() + 0.08 * (2.0 * phase).cos())
        })
        .collect();
    let gain: f64 = taps.iter().sum();
    taps.into_iter().map(|t| t / gain).collect()
}

/// Keeps input samples 0, factor, 2·factor, … of a stream, each the filtered value centred on
/// it. Before the first and after the last sample the input is taken as its edge value, so a
/// recording's ends show no artificial step. Only the kept samples are filtered, a block of
/// input at a time.
#[derive(Debug, Clone)]
pub struct Decimator {
    factor: usize,
    taps: Vec<f64>,
    width: usize,
    /// Input samples (times, values), `half` copies of the first in front; buffer index
    /// `i − dropped` holds the window start of kept input sample `i`.
    times: Vec<i64>,
    values: Vec<f64>,
    dropped: usize,
    /// Input samples seen, and the index of the next one to keep.
    seen: usize,
    next: usize,
    out: Vec<f64>,
}

impl Decimator {
    /// Subsampling by `factor` (1 passes samples through) with `taps` (odd length).
    pub fn new(factor: usize, taps: Vec<f64>) -> Self {
        Decimator {
            factor: factor.max(1),
            taps,
            width: 0,
            times: Vec::new(),
            values: Vec::new(),
            dropped: 0,
            seen: 0,
            next: 0,
            out: Vec::new(),
        }
    }

    /// Input samples per kept one.
    pub fn factor(&self) -> usize {
        self.factor
    }

    fn half(&self) -> usize {
        self.taps.len() / 2
    }

    /// Takes one sample (`width` channels); `emit(t, values)` for each kept sample whose
    /// filter window is now full.
    pub fn push(&mut self, t_ns: i64, x: &[f64], emit: &mut impl FnMut(i64, &[f64])) {
        self.push_block(std::slice::from_ref(&t_ns), x, emit);
    }

    /// [`Decimator::push`] of consecutive samples (`values` row-major, `times.len()` rows).
    pub fn push_block(
        &mut self,
        times: &[i64],
        values: &[f64],
        emit: &mut impl FnMut(i64, &[f64]),
    ) {
        let Some(&first) = times.first() else {
            return;
        };
        if self.seen == 0 {
            // The first sample stands for the unseen past.
            self.width = values.len() / times.len();
            for _ in 0..self.half() {
                self.times.push(first);
                self.values.extend_from_slice(&values[..self.width]);
            }
        }
        self.times.extend_from_slice(times);
        self.values.extend_from_slice(values);
        self.seen += times.len();
        // A kept sample's window ends `half` samples after it.
        while self.next + self.half() < self.seen {
            self.filter_and_emit(emit);
        }
        // Forget what no later window reaches, in blocks.
        let unused = self.next - self.dropped;
        if unused >= 4096 {
            self.times.drain(..unused);
            self.values.drain(..unused * self.width);
            self.dropped = self.next;
        }
    }

    /// End of the stream: the kept samples still waiting for later inputs, the last input
    /// standing for them.
    pub fn flush(&mut self, emit: &mut impl FnMut(i64, &[f64])) {
        let Some(&t) = self.times.last() else {
            return;
        };
        let last = self.values[self.values.len() - self.width..].to_vec();
        for _ in 0..self.half() {
            self.times.push(t);
            self.values.extend_from_slice(&last);
        }
        while self.next < self.seen {
            self.filter_and_emit(emit);
        }
        self.times.clear();
        self.values.clear();
        (self.dropped, self.seen, self.next) = (0, 0, 0);
    }

    fn filter_and_emit(&mut self, emit: &mut impl FnMut(i64, &[f64])) {
        let w = self.width;
        let start = self.next - self.dropped;
        let window = &self.values[start * w..(start + self.taps.len()) * w];
        self.out.clear();
        self.out.resize(w, 0.0);
        if w == 1 {
            self.out[0] = dot(&self.taps, window);
        } else {
            for (tap, row) in self.taps.iter().zip(window.chunks_exact(w)) {
                for (o, v) in self.out.iter_mut().zip(row) {
                    *o += tap * v;
                }
            }
        }
        emit(self.times[start + self.half()], &self.out);
        self.next += self.factor;
    }
}

/// Σ a_i b_i over the shorter length, four products at a time.
fn dot(a: &[f64], b: &[f64]) -> f64 {
    use wide::f64x4;
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut sums = f64x4::ZERO;
    for (x, y) in a.chunks_exact(4).zip(b.chunks_exact(4)) {
        sums += f64x4::from([x[0], x[1], x[2], x[3]]) * f64x4::from([y[0], y[1], y[2], y[3]]);
    }
    let tail = n - n % 4;
    let rest: f64 = a[tail..].iter().zip(&b[tail..]).map(|(x, y)| x * y).sum();
    sums.reduce_add() + rest
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decimate(factor: usize, half: usize, x: &[f64]) -> Vec<(i64, f64)> {
        let mut d = Decimator::new(factor, antialias_taps(factor, half));
        let mut out = Vec::new();
        let mut emit = |t: i64, v: &[f64]| out.push((t, v[0]));
        for (i, v) in x.iter().enumerate() {
            d.push(i as i64 * 1000, &[*v], &mut emit);
        }
        d.flush(&mut emit);
        out
    }

    proptest::proptest! {
        #[test]
        fn the_filter_is_linear(
            x in proptest::collection::vec(-1e3..1e3f64, 40),
            y in proptest::collection::vec(-1e3..1e3f64, 40),
            a in -10.0..10.0f64,
            b in -10.0..10.0f64,
            factor in 1usize..6,
        ) {
            let mix: Vec<f64> = x.iter().zip(&y).map(|(x, y)| a * x + b * y).collect();
            let (fx, fy) = (decimate(factor, 8, &x), decimate(factor, 8, &y));
            for (k, (_, got)) in decimate(factor, 8, &mix).iter().enumerate() {
                let want = a * fx[k].1 + b * fy[k].1;
                proptest::prop_assert!((got - want).abs() < 1e-9 * (1.0 + want.abs()));
            }
        }
    }

    #[test]
    fn keeps_every_factor_th_sample_with_its_own_time() {
        let x = vec![2.5; 103];
        let out = decimate(4, 16, &x);
        let times: Vec<i64> = out.iter().map(|o| o.0).collect();
        let expected: Vec<i64> = (0..103).step_by(4).map(|i| i * 1000).collect();
        assert_eq!(times, expected);
        // Unit gain at DC, edges included.
        assert!(out.iter().all(|(_, v)| (v - 2.5).abs() < 1e-12));
    }

    #[test]
    fn passes_low_frequencies_and_stops_aliases() {
        let tone =
            |f: f64| -> Vec<f64> { (0..4000).map(|i| (2.0 * PI * f * i as f64).sin()).collect() };
        let rms = |v: &[(i64, f64)]| {
            let mid = &v[50..v.len() - 50];
            (mid.iter().map(|(_, x)| x * x).sum::<f64>() / mid.len() as f64).sqrt()
        };
        // Factor 4: the new Nyquist frequency is 0.125 cycles per input sample.
        let pass = rms(&decimate(4, 32, &tone(0.02)));
        let stop = rms(&decimate(4, 32, &tone(0.3)));
        assert!((pass - 0.5f64.sqrt()).abs() < 0.01, "pass band rms {pass}");
        assert!(stop < 1e-3, "stop band rms {stop}");
    }
}
