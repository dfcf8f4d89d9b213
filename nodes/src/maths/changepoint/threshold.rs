//! The contact threshold models of paper 001 §3.2.1: per hand, "contact" or "no contact", with
//! likelihood p_o^n where n counts the samples on the wrong side of the threshold γ. A joint
//! model fixes the state of every hand (four for two hands: lr, Lr, lR, LR).

use super::model::{ObservationModel, Sample};

/// One joint contact pattern over `contact.len()` hands. The channels are split evenly into
/// hands, in order; a hand is in contact at a sample when any of its channels exceeds γ.
#[derive(Debug, Clone)]
pub struct Threshold {
    gamma: f64,
    ln_p_o: f64,
    contact: Vec<bool>,
    per_hand: usize,
}

impl Threshold {
    /// Pattern `contact` (one flag per hand) over `channels` channels; `p_o` in (0, 1).
    pub fn new(gamma: f64, p_o: f64, contact: Vec<bool>, channels: usize) -> Self {
        let per_hand = (channels / contact.len().max(1)).max(1);
        Threshold {
            gamma,
            ln_p_o: p_o.ln(),
            contact,
            per_hand,
        }
    }

    /// Every joint pattern of `hands` hands, in binary order (no contact first), named like
    /// the paper: lower case no contact, upper case contact (`lr`, `Lr`, `lR`, `LR`).
    pub fn all(gamma: f64, p_o: f64, hands: usize, channels: usize) -> Vec<(String, Threshold)> {
        (0..1usize << hands)
            .map(|bits| {
                let contact: Vec<bool> = (0..hands).map(|h| bits >> h & 1 == 1).collect();
                (
                    pattern_name(&contact),
                    Threshold::new(gamma, p_o, contact, channels),
                )
            })
            .collect()
    }

    /// The contact flag of each hand.
    pub fn contact(&self) -> &[bool] {
        &self.contact
    }
}

/// `lR`-style name of a pattern: for two hands l/r, otherwise h1, H1, h2, H2, ….
pub fn pattern_name(contact: &[bool]) -> String {
    if contact.len() == 2 {
        let l = if contact[0] { 'L' } else { 'l' };
        let r = if contact[1] { 'R' } else { 'r' };
        return format!("{l}{r}");
    }
    contact
        .iter()
        .enumerate()
        .map(|(i, c)| format!("{}{}", if *c { 'H' } else { 'h' }, i + 1))
        .collect()
}

/// The contact flags of a pattern name of `hands` hands ([`pattern_name`] read back), or
/// `None` when `name` is not one.
pub fn parse_pattern(name: &str, hands: usize) -> Option<Vec<bool>> {
    (0..1usize << hands)
        .map(|bits| {
            (0..hands)
                .map(|h| bits >> h & 1 == 1)
                .collect::<Vec<bool>>()
        })
        .find(|contact| pattern_name(contact) == name)
}

// Statistics: [number of (sample, hand) pairs that do not fit].
impl ObservationModel for Threshold {
    fn stats_len(&self) -> usize {
        1
    }

    fn init(&self, stats: &mut [f64]) {
        stats[0] = 0.0;
    }

    #[inline]
    fn predict_update(&self, stats: &mut [f64], x: Sample<'_>) -> f64 {
        let misfits = self.misfits(x);
        stats[0] += misfits;
        misfits * self.ln_p_o
    }

    fn log_marginal(&self, stats: &[f64]) -> f64 {
        stats[0] * self.ln_p_o
    }

    // Counts add up exactly.
    fn additive_len(&self) -> usize {
        1
    }

    fn additive(&self, x: Sample<'_>, out: &mut [f64]) {
        out[0] = self.misfits(x);
    }

    fn marginals_ending_at(&self, sums: &[f64], s: usize, starts: &[usize], out: &mut [f64]) {
        let end = sums[s + 1];
        for (o, &t) in out.iter_mut().zip(starts) {
            *o = (end - sums[t]) * self.ln_p_o;
        }
    }
}

impl Threshold {
    /// Hands of sample `x` on the wrong side of γ for this pattern.
    fn misfits(&self, x: Sample<'_>) -> f64 {
        self.contact
            .iter()
            .zip(x.now.chunks(self.per_hand))
            .filter(|(contact, hand)| hand.iter().any(|v| *v > self.gamma) != **contact)
            .count() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maths::changepoint::model::testing::chain_and_marginal;

    #[test]
    fn counts_samples_on_the_wrong_side() {
        // Left hand (channel 0) touches in 2 of 4 samples, right (channel 1) in 3.
        let rows = [50.0, 0.0, 10.0, 45.0, 60.0, 41.0, 0.0, 90.0];
        let p_o: f64 = 0.1;
        let models = Threshold::all(40.0, p_o, 2, 2);
        let names: Vec<&str> = models.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["lr", "Lr", "lR", "LR"]);
        for (name, m) in &models {
            assert_eq!(parse_pattern(name, 2).as_deref(), Some(m.contact()));
        }
        assert_eq!(parse_pattern("h1H2H3", 3), Some(vec![false, true, true]));
        assert_eq!(parse_pattern("ar2", 2), None);
        let expected = [2.0 + 3.0, 2.0 + 3.0, 2.0 + 1.0, 2.0 + 1.0];
        for ((_, mut m), misfits) in models.into_iter().zip(expected) {
            let (chain, closed) = chain_and_marginal(&mut m, &rows, 2);
            assert!((closed - misfits * p_o.ln()).abs() < 1e-12);
            assert!((chain - closed).abs() < 1e-12);
        }
    }
}
