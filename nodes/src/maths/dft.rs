//! Sliding-window DFT magnitudes (paper 001 §5: the ten lowest-frequency coefficients of the
//! audio replace the audio for clustering), one real FFT per window and channel (`realfft`).

use std::f64::consts::PI;
use std::sync::Arc;

use realfft::num_complex::Complex;
use realfft::{RealFftPlanner, RealToComplex};

/// The taper applied to each window before the transform.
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
pub enum Taper {
    /// No taper.
    Rectangular,
    /// Hann (periodic).
    #[default]
    Hann,
    /// Hamming (periodic).
    Hamming,
    /// Blackman (periodic).
    Blackman,
}

impl Taper {
    /// The taper's `len` coefficients.
    pub fn coefficients(self, len: usize) -> Vec<f64> {
        (0..len)
            .map(|i| {
                let phase = 2.0 * PI * i as f64 / len as f64;
                match self {
                    Taper::Rectangular => 1.0,
                    Taper::Hann => 0.5 - 0.5 * phase.cos(),
                    Taper::Hamming => 0.54 - 0.46 * phase.cos(),
                    Taper::Blackman => 0.42 - 0.5 * phase.cos() + 0.08 * (2.0 * phase).cos(),
                }
            })
            .collect()
    }
}

/// Magnitudes of the `keep` lowest DFT coefficients (k = 0 .. keep, unnormalised, as
/// `numpy.fft.rfft` gives them) of every window of `len` samples, one window every `hop`
/// samples, per channel.
pub struct SlidingDft {
    len: usize,
    hop: usize,
    keep: usize,
    taper: Vec<f64>,
    fft: Arc<dyn RealToComplex<f64>>,
    width: usize,
    /// Samples from `start` on; the window is the last `len`. Consumed samples are dropped in
    /// blocks, not one by one.
    times: Vec<i64>,
    values: Vec<f64>,
    start: usize,
    /// Samples to take before the next window is due.
    until_next: usize,
    input: Vec<f64>,
    channel: Vec<f64>,
    spectrum: Vec<Complex<f64>>,
    scratch: Vec<Complex<f64>>,
    out: Vec<f64>,
}

impl SlidingDft {
    /// `len` ≥ 2 samples per window, a window every `hop` ≥ 1 samples, `keep` ≤ len / 2 + 1
    /// coefficients.
    pub fn new(len: usize, hop: usize, keep: usize, taper: Taper) -> Self {
        let fft = RealFftPlanner::<f64>::new().plan_fft_forward(len);
        SlidingDft {
            len,
            hop: hop.max(1),
            keep,
            taper: taper.coefficients(len),
            input: fft.make_input_vec(),
            channel: Vec::with_capacity(len),
            spectrum: fft.make_output_vec(),
            scratch: fft.make_scratch_vec(),
            fft,
            width: 0,
            times: Vec::new(),
            values: Vec::new(),
            start: 0,
            until_next: len,
            out: Vec::new(),
        }
    }

    /// Takes one sample; `emit(t, magnitudes)` when a window is complete, `t` the time of its
    /// middle sample and the magnitudes channel by channel (`keep` each).
    pub fn push(&mut self, t_ns: i64, x: &[f64], emit: &mut impl FnMut(i64, &[f64])) {
        self.width = x.len();
        self.times.push(t_ns);
        self.values.extend_from_slice(x);
        if self.times.len() - self.start > self.len {
            self.start += 1;
        }
        if self.start >= 4096 {
            self.times.drain(..self.start);
            self.values.drain(..self.start * self.width);
            self.start = 0;
        }
        self.until_next -= 1;
        if self.until_next > 0 {
            return;
        }
        self.until_next = self.hop;
        let mut out = std::mem::take(&mut self.out);
        out.clear();
        let mut channel = std::mem::take(&mut self.channel);
        for c in 0..self.width {
            let window = &self.values[self.start * self.width..];
            channel.clear();
            channel.extend(window.iter().skip(c).step_by(self.width));
            let keep = self.keep;
            let spectrum = self.transform(&channel);
            out.extend(spectrum[..keep].iter().map(|z| z.norm()));
        }
        self.channel = channel;
        emit(self.times[self.start + self.len / 2], &out);
        self.out = out;
    }

    /// The DFT of one tapered window of `len` samples (all `len / 2 + 1` coefficients).
    pub fn transform(&mut self, window: &[f64]) -> &[Complex<f64>] {
        for ((input, taper), v) in self.input.iter_mut().zip(&self.taper).zip(window) {
            *input = taper * v;
        }
        // Lengths match by construction: the buffers come from the plan.
        self.fft
            .process_with_scratch(&mut self.input, &mut self.spectrum, &mut self.scratch)
            .expect("buffers made by the plan");
        &self.spectrum
    }

    /// Starts afresh (after a gap): the next window is all new samples.
    pub fn restart(&mut self) {
        self.times.clear();
        self.values.clear();
        self.start = 0;
        self.until_next = self.len;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The DFT by its definition.
    fn naive(x: &[f64], k: usize) -> Complex<f64> {
        x.iter()
            .enumerate()
            .map(|(n, v)| Complex::from_polar(*v, -2.0 * PI * (k * n) as f64 / x.len() as f64))
            .sum()
    }

    #[test]
    fn magnitudes_match_the_definition_window_by_window() {
        let x: Vec<f64> = (0..300)
            .map(|i| (i as f64 * 0.3).sin() + 0.2 * (i as f64 * 1.7).cos() + (i % 7) as f64 * 0.1)
            .collect();
        let (len, hop, keep) = (64, 24, 10);
        let mut dft = SlidingDft::new(len, hop, keep, Taper::Hann);
        let taper = Taper::Hann.coefficients(len);
        let mut windows = 0;
        let mut emit = |t: i64, m: &[f64]| {
            // The window whose middle sample is at t.
            let start = t as usize - len / 2;
            let tapered: Vec<f64> = x[start..start + len]
                .iter()
                .zip(&taper)
                .map(|(a, b)| a * b)
                .collect();
            assert_eq!((start + len - 64) % hop, 0, "a window every hop samples");
            for (k, got) in m.iter().enumerate() {
                let want = naive(&tapered, k).norm();
                assert!(
                    (got - want).abs() < 1e-9 * want.max(1.0),
                    "k {k}: {got} vs {want}"
                );
            }
            windows += 1;
        };
        for (i, v) in x.iter().enumerate() {
            dft.push(i as i64, &[*v], &mut emit);
        }
        assert_eq!(windows, (300 - 64) / 24 + 1);
    }

    proptest::proptest! {
        #[test]
        fn the_transform_is_linear(
            x in proptest::collection::vec(-1e3..1e3f64, 48),
            y in proptest::collection::vec(-1e3..1e3f64, 48),
            a in -10.0..10.0f64,
            b in -10.0..10.0f64,
        ) {
            let mut dft = SlidingDft::new(48, 1, 25, Taper::Blackman);
            let fx = dft.transform(&x).to_vec();
            let fy = dft.transform(&y).to_vec();
            let mix: Vec<f64> = x.iter().zip(&y).map(|(x, y)| a * x + b * y).collect();
            for (k, z) in dft.transform(&mix).iter().enumerate() {
                let want = fx[k] * a + fy[k] * b;
                proptest::prop_assert!((z - want).norm() < 1e-8 * (1.0 + want.norm()));
            }
        }
    }
}
