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
/// recording's ends show no artificial step. One output per `factor` inputs: only the kept
/// samples are filtered.
#[derive(Debug, Clone)]
pub struct Decimator {
    factor: usize,
    taps: Vec<f64>,
    width: usize,
    /// Input samples (times, values) from `start` on; the window is the last `taps.len()`,
    /// padded at the start. Consumed samples are dropped in blocks, not one by one.
    times: Vec<i64>,
    values: Vec<f64>,
    start: usize,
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
            start: 0,
            seen: 0,
            next: 0,
            out: Vec::new(),
        }
    }

    fn half(&self) -> usize {
        self.taps.len() / 2
    }

    /// Takes one sample (`width` channels); `emit(t, values)` for each kept sample whose
    /// filter window is now full.
    pub fn push(&mut self, t_ns: i64, x: &[f64], emit: &mut impl FnMut(i64, &[f64])) {
        if self.seen == 0 {
            // The first sample stands for the unseen past.
            self.width = x.len();
            for _ in 0..self.half() {
                self.append(t_ns, x);
            }
        }
        self.append(t_ns, x);
        self.seen += 1;
        // The window now ends at input seen − 1 and is centred on seen − 1 − half.
        if self.seen > self.half() && self.seen - 1 - self.half() == self.next {
            self.filter_and_emit(emit);
        }
    }

    fn append(&mut self, t_ns: i64, x: &[f64]) {
        self.times.push(t_ns);
        self.values.extend_from_slice(x);
        if self.times.len() - self.start > self.taps.len() {
            self.start += 1;
        }
        if self.start >= 4096 {
            self.times.drain(..self.start);
            self.values.drain(..self.start * self.width);
            self.start = 0;
        }
    }

    /// End of the stream: the kept samples still waiting for later inputs, the last input
    /// standing for them.
    pub fn flush(&mut self, emit: &mut impl FnMut(i64, &[f64])) {
        let Some(&t) = self.times.last() else {
            return;
        };
        let last = self.values[self.values.len() - self.width..].to_vec();
        let mut padded = self.seen;
        while self.next < self.seen {
            self.append(t, &last);
            padded += 1;
            if padded > self.half() && padded - 1 - self.half() == self.next {
                self.filter_and_emit(emit);
            }
        }
        self.times.clear();
        self.values.clear();
        (self.start, self.seen, self.next) = (0, 0, 0);
    }

    fn filter_and_emit(&mut self, emit: &mut impl FnMut(i64, &[f64])) {
        let w = self.width;
        let window = &self.values[self.start * w..];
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
        emit(self.times[self.start + self.half()], &self.out);
        self.next += self.factor;
    }
}

/// Σ a_i b_i over the shorter length, in four independent sums so that the products pipeline
/// (and vectorise) instead of waiting on one running total.
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut sums = [0.0; 4];
    for (x, y) in a.chunks_exact(4).zip(b.chunks_exact(4)) {
        for k in 0..4 {
            sums[k] += x[k] * y[k];
        }
    }
    let tail = n - n % 4;
    let rest: f64 = a[tail..].iter().zip(&b[tail..]).map(|(x, y)| x * y).sum();
    (sums[0] + sums[1]) + (sums[2] + sums[3]) + rest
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
