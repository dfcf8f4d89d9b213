//! Bayesian online change-point detection (Adams & MacKay 2007; paper 000 eqs. 2–5, 13): the
//! exact run-length posterior under a constant hazard 1/λ, in log space, one sample at a time.

use super::model::{ObservationModel, Sample, logsumexp_slice};

/// When a change is reported.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rule {
    /// Paper 000: the MAP run length falls below half of the previous MAP run length.
    HalfDrop,
    /// The MAP run length falls at all.
    MapDrop,
    /// P(r_t = lag | x_1:t) exceeds `threshold`: the segment that began `lag` samples ago is
    /// believed in. (P(r_t = 0 | x_1:t) itself is always the hazard under a constant hazard,
    /// so a lag of at least 1 is what carries evidence.)
    Probability {
        /// Samples of evidence, ≥ 1.
        lag: usize,
        /// Posterior probability, in (0, 1).
        threshold: f64,
    },
}

/// What one sample did to the posterior.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// The MAP run length after this sample (samples in the current segment).
    pub map_run: usize,
    /// Its posterior probability.
    pub map_probability: f64,
    /// Index (0-based, counting every sample given) of the first sample of a new segment,
    /// when the rule reports a change at this step.
    pub change: Option<u64>,
}

/// The online detector over one model.
#[derive(Debug, Clone)]
pub struct Bocpd<M> {
    model: M,
    channels: usize,
    ln_hazard: f64,
    ln_survive: f64,
    rule: Rule,
    /// Run lengths whose posterior falls below this are dropped (ln); `-inf` keeps all.
    ln_prune: f64,
    // One entry per live run, oldest first: log posterior, length, statistics (run-major).
    log_r: Vec<f64>,
    lens: Vec<usize>,
    stats: Vec<f64>,
    /// Each run's log predictive of the current sample.
    scratch: Vec<f64>,
    /// The last `lags` samples, most recent first.
    past: Vec<f64>,
    seen: u64,
    prev_map: usize,
    log_evidence: f64,
}

impl<M: ObservationModel> Bocpd<M> {
    /// A detector with hazard 1/`lambda` (expected segment length `lambda` > 1 samples) over
    /// `channels` channels. `prune_below` in (0, 1) drops run lengths whose posterior is below
    /// it (the MAP and the newest run are always kept); `None` is exact.
    pub fn new(
        mut model: M,
        channels: usize,
        lambda: f64,
        rule: Rule,
        prune_below: Option<f64>,
    ) -> Self {
        let hazard = 1.0 / lambda;
        model.reserve(64);
        let k = model.stats_len();
        let mut stats = vec![0.0; k];
        model.init(&mut stats);
        let lags = model.lags();
        Bocpd {
            model,
            channels,
            ln_hazard: hazard.ln(),
            ln_survive: (-hazard).ln_1p(),
            rule,
            ln_prune: prune_below.map_or(f64::NEG_INFINITY, f64::ln),
            log_r: vec![0.0],
            lens: vec![0],
            stats,
            scratch: Vec::new(),
            past: vec![0.0; lags * channels],
            seen: 0,
            prev_map: 0,
            log_evidence: 0.0,
        }
    }

    /// log p(x_1:t), the evidence of everything seen.
    pub fn log_evidence(&self) -> f64 {
        self.log_evidence
    }

    /// How many run lengths are live.
    pub fn live_runs(&self) -> usize {
        self.lens.len()
    }

    /// The run-length posterior as `(run length, probability)`, oldest run first.
    pub fn posterior(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        self.lens
            .iter()
            .copied()
            .zip(self.log_r.iter().map(|l| l.exp()))
    }

    /// The longest live run, in samples (how far back a reported change can lie).
    pub fn longest_run(&self) -> usize {
        self.lens.first().copied().unwrap_or(0)
    }

    /// Takes one sample (`channels` values, all finite).
    pub fn step(&mut self, x: &[f64]) -> Step {
        let k = self.model.stats_len();
        let runs = self.lens.len();
        self.model.reserve(self.longest_run() + 1);
        let sample = Sample {
            now: x,
            past: &self.past,
        };
        // Each run's joint with x, then their log-sum-exp and the MAP.
        self.scratch.resize(runs, 0.0);
        self.model
            .predict_update_many(&mut self.stats, sample, &mut self.scratch);
        for (l, lp) in self.log_r.iter_mut().zip(&self.scratch) {
            *l += lp;
        }
        let (norm, max) = logsumexp_slice(&self.log_r);
        let mut map = self.log_r.iter().position(|l| *l == max).unwrap_or(0);
        self.log_evidence += norm;
        let shift = self.ln_survive - norm;
        self.log_r.iter_mut().for_each(|l| *l += shift);
        self.lens.iter_mut().for_each(|l| *l += 1);
        // The change mass is H · Σ = H after normalising: a new run with the prior.
        self.log_r.push(self.ln_hazard);
        self.lens.push(0);
        self.stats.resize((runs + 1) * k, 0.0);
        self.model.init(&mut self.stats[runs * k..]);
        if self.ln_hazard > self.log_r[map] {
            map = runs;
        }
        if self.ln_prune > f64::NEG_INFINITY {
            map = self.prune(k, map);
        }
        self.remember(x);

        let (map_index, map_log) = (map, self.log_r[map]);
        let map_run = self.lens[map_index];
        let t = self.seen;
        self.seen += 1;
        let start_of = |run: usize| (t + 1).saturating_sub(run as u64).min(t);
        let change = match self.rule {
            Rule::HalfDrop if t > 0 && (map_run as f64) < 0.5 * self.prev_map as f64 => {
                Some(start_of(map_run))
            }
            Rule::MapDrop if t > 0 && map_run < self.prev_map => Some(start_of(map_run)),
            Rule::Probability { lag, threshold } => {
                let p: f64 = self
                    .lens
                    .iter()
                    .zip(&self.log_r)
                    .filter(|(len, _)| **len == lag)
                    .map(|(_, l)| l.exp())
                    .sum();
                (p > threshold && t + 1 > lag as u64).then(|| start_of(lag))
            }
            _ => None,
        };
        self.prev_map = map_run;
        Step {
            map_run,
            map_probability: map_log.exp(),
            change,
        }
    }

    /// Drops the improbable runs; returns where the MAP run ended up.
    fn prune(&mut self, k: usize, map: usize) -> usize {
        let newest = self.lens.len() - 1;
        let mut kept = 0;
        let mut new_map = 0;
        for i in 0..self.lens.len() {
            if self.log_r[i] >= self.ln_prune || i == newest || i == map {
                if i == map {
                    new_map = kept;
                }
                self.log_r[kept] = self.log_r[i];
                self.lens[kept] = self.lens[i];
                self.stats.copy_within(i * k..(i + 1) * k, kept * k);
                kept += 1;
            }
        }
        self.log_r.truncate(kept);
        self.lens.truncate(kept);
        self.stats.truncate(kept * k);
        // Renormalise so the kept mass sums to one.
        let (total, _) = logsumexp_slice(&self.log_r);
        self.log_r.iter_mut().for_each(|l| *l -= total);
        new_map
    }

    fn remember(&mut self, x: &[f64]) {
        let c = self.channels;
        if self.past.is_empty() {
            return;
        }
        let keep = self.past.len() - c;
        self.past.copy_within(..keep, c);
        self.past[..c].copy_from_slice(x);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maths::changepoint::known_variance::KnownVariance;
    use crate::maths::changepoint::model::ObservationModel;
    use crate::maths::changepoint::model::testing::segment_marginal;
    use crate::maths::changepoint::testing::fixture;
    use crate::maths::changepoint::zero_mean::ZeroMean;

    fn run<M: ObservationModel>(
        model: M,
        x: &[f64],
        channels: usize,
        lambda: f64,
        rule: Rule,
    ) -> (Bocpd<M>, Vec<Step>) {
        let mut b = Bocpd::new(model, channels, lambda, rule, None);
        let steps = x.chunks(channels).map(|row| b.step(row)).collect();
        (b, steps)
    }

    #[test]
    fn one_dimension_matches_the_oracle() {
        let f = fixture("bocpd_1d");
        let x: Vec<f64> = serde_json::from_value(f["x"].clone()).unwrap();
        let (b, steps) = run(ZeroMean::new(1.0, 0.1, 1), &x, 1, 5.0, Rule::HalfDrop);
        assert!((b.log_evidence() - f["log_evidence"].as_f64().unwrap()).abs() < 1e-9);
        let maps: Vec<usize> = steps.iter().map(|s| s.map_run).collect();
        let expected: Vec<usize> = serde_json::from_value(f["argmax_run_length"].clone()).unwrap();
        assert_eq!(maps, expected);
        let changes: Vec<u64> = steps.iter().filter_map(|s| s.change).collect();
        assert_eq!(changes, [8]);
        // The final posterior, by run length 0, 1, 2, ….
        let final_post: Vec<f64> =
            serde_json::from_value(f["run_length_posterior_final"].clone()).unwrap();
        let mut mine: Vec<(usize, f64)> = b.posterior().collect();
        mine.sort_by_key(|(r, _)| *r);
        for ((r, p), q) in mine.iter().zip(&final_post) {
            assert!((p - q).abs() < 1e-12, "run {r}: {p} vs {q}");
        }
    }

    #[test]
    fn two_independent_channels_match_the_oracle() {
        let f = fixture("bocpd_2d_independent");
        let rows: Vec<Vec<f64>> = serde_json::from_value(f["x"].clone()).unwrap();
        let flat: Vec<f64> = rows.concat();
        let (b, _) = run(ZeroMean::new(1.0, 0.1, 2), &flat, 2, 5.0, Rule::HalfDrop);
        assert!((b.log_evidence() - f["log_evidence"].as_f64().unwrap()).abs() < 1e-9);
    }

    /// The posterior written directly: every run length's predictive as a ratio of closed-form
    /// segment marginals, O(T²) per step, no incremental statistics.
    fn direct_posteriors(
        x: &[f64],
        lambda: f64,
        mut segment: impl FnMut(&[f64]) -> f64,
    ) -> (f64, Vec<Vec<f64>>) {
        let h = 1.0 / lambda;
        let mut post = vec![1.0];
        let mut evidence = 0.0;
        let mut all = Vec::new();
        for t in 0..x.len() {
            let mut next = vec![0.0; t + 2];
            let mut total = 0.0;
            for (r, p) in post.iter().enumerate() {
                let run = &x[t - r..t];
                let with = &x[t - r..=t];
                let pred = (segment(with) - segment(run)).exp();
                next[r + 1] = p * pred * (1.0 - h);
                next[0] += p * pred * h;
                total += p * pred;
            }
            evidence += total.ln();
            next.iter_mut().for_each(|v| *v /= total);
            all.push(next.clone());
            post = next;
        }
        (evidence, all)
    }

    #[test]
    fn agrees_with_the_direct_quadratic_computation() {
        let x: Vec<f64> = (0..40)
            .map(|i| {
                ((i * 37 % 11) as f64 - 5.0) * if i < 20 { 0.1 } else { 0.7 }
                    + if i >= 30 { 1.0 } else { 0.0 }
            })
            .collect();
        let marginal =
            |seg: &[f64]| segment_marginal(&mut KnownVariance::new(0.0, 2.0, 0.3, 1), seg);
        let (evidence, posts) = direct_posteriors(&x, 10.0, marginal);
        let mut b = Bocpd::new(
            KnownVariance::new(0.0, 2.0, 0.3, 1),
            1,
            10.0,
            Rule::HalfDrop,
            None,
        );
        for (t, v) in x.iter().enumerate() {
            b.step(std::slice::from_ref(v));
            for (r, p) in b.posterior() {
                assert!(
                    (p - posts[t][r]).abs() < 1e-10,
                    "t {t} run {r}: {p} vs {}",
                    posts[t][r]
                );
            }
        }
        assert!((b.log_evidence() - evidence).abs() < 1e-9);
    }

    #[test]
    fn pruning_keeps_the_detections_of_the_exact_posterior() {
        use crate::maths::changepoint::testing::piecewise;
        // 6 channels, 3750 samples (30 s at 125 Hz), five changes of scale.
        let x = piecewise(
            &[
                (625, 1.0),
                (625, 3.0),
                (625, 0.7),
                (625, 2.0),
                (625, 0.5),
                (625, 1.5),
            ],
            6,
            5,
        );
        let detect = |prune| {
            let mut b = Bocpd::new(ZeroMean::new(1.0, 1.0, 6), 6, 250.0, Rule::HalfDrop, prune);
            let mut changes = Vec::new();
            let mut most_runs = 0;
            let mut maps = Vec::new();
            for row in x.chunks(6) {
                let step = b.step(row);
                changes.extend(step.change);
                most_runs = most_runs.max(b.live_runs());
                maps.push(step.map_run);
            }
            (changes, most_runs, maps, b.log_evidence())
        };
        let (exact, exact_runs, exact_maps, exact_evidence) = detect(None);
        let (pruned, pruned_runs, pruned_maps, pruned_evidence) = detect(Some(1e-10));
        assert_eq!(pruned, exact);
        assert_eq!(pruned_maps, exact_maps);
        assert_eq!(exact_runs, 3751);
        assert!(pruned_runs < 800, "{pruned_runs} live runs");
        assert!((pruned_evidence - exact_evidence).abs() < 1e-6 * exact_evidence.abs());
        // The five true changes, found within 10 samples each.
        for truth in [625u64, 1250, 1875, 2500, 3125] {
            assert!(
                exact.iter().any(|c| c.abs_diff(truth) <= 10),
                "{truth} not in {exact:?}"
            );
        }
    }
}
