//! Change-point detection: observation models behind one trait ([`model::ObservationModel`]),
//! online BOCPD ([`bocpd`]), exact offline Fearnhead segmentation ([`fearnhead`]) and the
//! zero-velocity-crossing baseline ([`zvc`]).

pub mod autoregressive;
pub mod bocpd;
pub mod choice;
pub mod fearnhead;
pub mod known_variance;
pub mod model;
pub mod normal_gamma;
pub mod threshold;
pub mod zero_mean;
pub mod zvc;

/// Standardises each channel of row-major `data` to zero mean and unit variance (a constant
/// channel is only centred), as TCPDBench and offline use expect.
pub fn standardize(data: &mut [f64], channels: usize) {
    let scales = channel_scales(data, channels);
    apply_scales(data, &scales);
}

/// Each channel's (mean, standard deviation) over row-major `data` (1 for a constant
/// channel, 0 and 1 with no data).
pub fn channel_scales(data: &[f64], channels: usize) -> Vec<(f64, f64)> {
    let n = data.len() / channels.max(1);
    (0..channels)
        .map(|c| {
            if n == 0 {
                return (0.0, 1.0);
            }
            let column = || data.iter().skip(c).step_by(channels);
            let mean = column().sum::<f64>() / n as f64;
            let var = column().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n as f64;
            (mean, if var > 0.0 { var.sqrt() } else { 1.0 })
        })
        .collect()
}

/// (v − mean) / sd for every value of row-major `data`, one (mean, sd) per channel.
pub fn apply_scales(data: &mut [f64], scales: &[(f64, f64)]) {
    for row in data.chunks_exact_mut(scales.len().max(1)) {
        for (v, (mean, sd)) in row.iter_mut().zip(scales) {
            *v = (*v - mean) / sd;
        }
    }
}

#[cfg(test)]
pub(crate) mod testing {
    /// Deterministic standard-normal numbers (xorshift64* and Box–Muller), for test signals.
    pub(crate) struct Noise(u64);

    impl Noise {
        pub(crate) fn new(seed: u64) -> Self {
            Noise(seed.max(1))
        }

        fn uniform(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            ((self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }

        pub(crate) fn normal(&mut self) -> f64 {
            let (u, v) = (self.uniform(), self.uniform());
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        }
    }

    /// `segments` of (length, standard deviation) of zero-mean noise, `channels` wide.
    pub(crate) fn piecewise(segments: &[(usize, f64)], channels: usize, seed: u64) -> Vec<f64> {
        let mut noise = Noise::new(seed);
        segments
            .iter()
            .flat_map(|&(len, sd)| (0..len * channels).map(move |_| sd))
            .map(|sd| sd * noise.normal())
            .collect()
    }

    /// One entry of the oracle's fixtures (`tests/fixtures/oracle.json`, written by
    /// ../shared/oracle/oracle.py from the papers' formulas).
    pub(crate) fn fixture(name: &str) -> serde_json::Value {
        let all: serde_json::Value =
            serde_json::from_str(include_str!("../../../../tests/fixtures/oracle.json")).unwrap();
        all[name].clone()
    }
}
