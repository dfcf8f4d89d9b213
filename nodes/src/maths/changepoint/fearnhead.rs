//! Exact offline segmentation (Fearnhead 2006) with a geometric segment-length prior
//! g(l) = p(1−p)^(l−1) and a set of models with prior weights: the log evidence, the MAP
//! segmentation with the model of each segment (the Viterbi form of Fearnhead & Liu 2007), and
//! the posterior probability of a change before each sample.
//!
//! The MAP and the evidence come from one forward sweep over candidate segment starts (the
//! same shape as BOCPD's run lengths); the change probabilities need the backward recursion
//! Q(t) too, which is the O(n²) part that pruning skips.

use super::model::{NEGLIGIBLE, ObservationModel, Sample, logsumexp, logsumexp_slice};

/// The result of a segmentation.
#[derive(Debug, Clone, PartialEq)]
pub struct Segmentation {
    /// Index of the first sample of every segment but the first, ascending.
    pub changes: Vec<usize>,
    /// The model (index into the model set) of each segment, `changes.len() + 1` of them.
    pub models: Vec<usize>,
    /// log of the joint density of the data and the MAP segmentation (with its models).
    pub log_map: f64,
    /// log p(data) summed over every segmentation and model (approximate when pruned).
    pub log_evidence: f64,
    /// P(a segment starts at sample s | data) for every s (0 at s = 0); `None` when pruned.
    pub change_probability: Option<Vec<f64>>,
    /// The most candidate segment starts alive at once (the input's length when exact).
    pub peak_candidates: usize,
}

/// The segmenter's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fearnhead {
    /// Geometric parameter p (1 / expected segment length), in (0, 1).
    pub p: f64,
    /// Drop a candidate segment start once its best path is this many nats (ln) behind the
    /// best path that ends a segment at the current sample; `None` is exact.
    pub prune_nats: Option<f64>,
}

/// The samples, and how to see one with its lags.
struct Input<'a> {
    data: &'a [f64],
    channels: usize,
    context: usize,
    lags: usize,
}

impl Input<'_> {
    /// Segmented sample `s` (after the context), its lags most recent first, zeros before
    /// the data.
    fn sample<'p>(&'p self, past: &'p mut [f64], s: usize) -> Sample<'p> {
        let (c, row) = (self.channels, s + self.context);
        for (k, lag) in past.chunks_exact_mut(c).enumerate() {
            match row.checked_sub(k + 1) {
                Some(i) => lag.copy_from_slice(&self.data[i * c..(i + 1) * c]),
                None => lag.fill(0.0),
            }
        }
        Sample {
            now: &self.data[row * c..(row + 1) * c],
            past,
        }
    }
}

/// The geometric segment-length prior in log space, its two logarithms taken once.
#[derive(Debug, Clone, Copy)]
struct Lengths {
    ln_p: f64,
    ln_q: f64,
}

impl Lengths {
    fn new(p: f64) -> Self {
        Lengths {
            ln_p: p.ln(),
            ln_q: (-p).ln_1p(),
        }
    }

    /// ln g(len) = ln p + (len − 1) ln(1 − p).
    #[inline]
    fn ln_g(&self, len: usize) -> f64 {
        self.ln_p + (len as f64 - 1.0) * self.ln_q
    }

    /// ln(1 − G): a last segment of `len` samples has no change in its `len − 1` gaps.
    #[inline]
    fn ln_survive(&self, len: usize) -> f64 {
        (len as f64 - 1.0) * self.ln_q
    }
}

impl Fearnhead {
    /// Segments `data` (`channels` values per sample, all finite) under `models` with prior
    /// weights `weights` (normalised here; empty means uniform).
    pub fn segment<M: ObservationModel>(
        &self,
        models: &mut [M],
        weights: &[f64],
        data: &[f64],
        channels: usize,
    ) -> Segmentation {
        self.segment_with_context(models, weights, data, channels, 0)
    }

    /// [`Fearnhead::segment`] of `data` after its first `context` samples, which serve only
    /// as the lags of the first samples (an AR model then needs no zeros). Indices in the
    /// result count from the first segmented sample.
    pub fn segment_with_context<M: ObservationModel>(
        &self,
        models: &mut [M],
        weights: &[f64],
        data: &[f64],
        channels: usize,
        context: usize,
    ) -> Segmentation {
        let n = (data.len() / channels.max(1)).saturating_sub(context);
        if n == 0 || models.is_empty() {
            return Segmentation {
                changes: Vec::new(),
                models: Vec::new(),
                log_map: 0.0,
                log_evidence: 0.0,
                change_probability: (n == 0).then(Vec::new),
                peak_candidates: 0,
            };
        }
        let ln_w = normalised_log_weights(weights, models.len());
        for m in models.iter_mut() {
            m.reserve(n + 1);
        }
        let lags = models.iter().map(|m| m.lags()).max().unwrap_or(0);
        let input = Input {
            data,
            channels,
            context,
            lags,
        };
        // Exact runs keep every segment's log marginal for the backward pass when it fits.
        let mut table = (self.prune_nats.is_none() && n * (n + 1) / 2 <= TABLE_LIMIT)
            .then(|| Vec::with_capacity(n * (n + 1) / 2));
        let (forward, log_evidence) = self.forward(models, &ln_w, &input, n, table.as_mut());
        let change_probability = self.prune_nats.is_none().then(|| {
            let q = match &table {
                Some(t) => self.backward_from_table(t, n),
                None => self.backward(models, &ln_w, &input, n),
            };
            (0..n)
                .map(|s| {
                    if s == 0 {
                        0.0
                    } else {
                        (forward.alpha[s] + q[s] - q[0]).exp()
                    }
                })
                .collect()
        });
        let (changes, seg_models) = forward.trace();
        Segmentation {
            changes,
            models: seg_models,
            log_map: forward.best,
            log_evidence,
            change_probability,
            peak_candidates: forward.peak,
        }
    }

    /// One pass over the samples, extending every live candidate segment by one sample.
    fn forward<M: ObservationModel>(
        &self,
        models: &[M],
        ln_w: &[f64],
        input: &Input<'_>,
        n: usize,
        mut table: Option<&mut Vec<f64>>,
    ) -> (Forward, f64) {
        let lengths = Lengths::new(self.p);
        let q = models.len();
        let ks: Vec<usize> = models.iter().map(|m| m.stats_len()).collect();
        let mut fwd = Forward {
            f: vec![f64::NEG_INFINITY; n + 1],
            alpha: vec![f64::NEG_INFINITY; n + 1],
            from: vec![(0, 0); n + 1],
            best: f64::NEG_INFINITY,
            last: (0, 0),
            peak: 0,
        };
        fwd.f[0] = 0.0;
        fwd.alpha[0] = 0.0;
        // Live candidates: start, per-model accumulated log marginal; per model, every
        // candidate's statistics back to back and this sample's log predictives.
        let mut starts: Vec<usize> = Vec::new();
        let mut acc: Vec<f64> = Vec::new();
        let mut stats: Vec<Vec<f64>> = vec![Vec::new(); q];
        let mut lps: Vec<Vec<f64>> = vec![Vec::new(); q];
        let mut past = vec![0.0; input.lags * input.channels];
        // Per candidate, the best path through it so far (only kept when pruning), and its
        // term of the evidence.
        let mut paths: Vec<f64> = Vec::new();
        let mut terms: Vec<f64> = Vec::new();
        let mut log_evidence = f64::NEG_INFINITY;
        for s in 0..n {
            starts.push(s);
            fwd.peak = fwd.peak.max(starts.len());
            acc.extend(std::iter::repeat_n(0.0, q));
            let sample = input.sample(&mut past, s);
            for (((m, k), st), lp) in models.iter().zip(&ks).zip(&mut stats).zip(&mut lps) {
                let base = st.len();
                st.resize(base + k, 0.0);
                m.init(&mut st[base..]);
                lp.resize(starts.len(), 0.0);
                m.predict_update_many(st, sample, lp);
            }
            let last = s + 1 == n;
            paths.clear();
            terms.clear();
            // Every candidate segment, extended by sample s, offered to the best path and to
            // the evidence of "a segment ends at s" (or of the whole input at the last sample).
            let mut best = (f64::NEG_INFINITY, (0, 0));
            for (c, &j) in starts.iter().enumerate() {
                let accs = &mut acc[c * q..(c + 1) * q];
                let mut seg_best = (f64::NEG_INFINITY, 0);
                for (model, a) in accs.iter_mut().enumerate() {
                    *a += lps[model][c];
                    let v = ln_w[model] + *a;
                    if v > seg_best.0 {
                        seg_best = (v, model);
                    }
                }
                let seg_sum = if q == 1 {
                    seg_best.0
                } else {
                    logsumexp(accs.iter().zip(ln_w).map(|(a, w)| a + w))
                };
                if let Some(t) = table.as_deref_mut() {
                    t.push(seg_sum);
                }
                let tail = if last {
                    lengths.ln_survive(n - j)
                } else {
                    lengths.ln_g(s + 1 - j)
                };
                let path = fwd.f[j] + seg_best.0;
                if path + tail > best.0 {
                    best = (path + tail, (j, seg_best.1));
                }
                terms.push(fwd.alpha[j] + seg_sum + tail);
                if self.prune_nats.is_some() {
                    paths.push(path);
                }
            }
            let (evidence, _) = logsumexp_slice(&terms);
            if last {
                fwd.best = best.0;
                fwd.last = best.1;
                log_evidence = evidence;
                continue;
            }
            // A segment ends at s: the next one starts at s + 1.
            fwd.f[s + 1] = best.0;
            fwd.from[s + 1] = best.1;
            fwd.alpha[s + 1] = evidence;
            if let Some(nats) = self.prune_nats {
                let floor = fwd.f[s + 1] - nats;
                let mut kept = 0;
                for c in 0..starts.len() {
                    if paths[c] >= floor {
                        starts[kept] = starts[c];
                        acc.copy_within(c * q..(c + 1) * q, kept * q);
                        for (st, k) in stats.iter_mut().zip(&ks) {
                            st.copy_within(c * k..(c + 1) * k, kept * k);
                        }
                        kept += 1;
                    }
                }
                starts.truncate(kept);
                acc.truncate(kept * q);
                for (st, k) in stats.iter_mut().zip(&ks) {
                    st.truncate(kept * k);
                }
            }
        }
        (fwd, log_evidence)
    }

    /// [`Fearnhead::backward`] from the segment marginals the forward pass kept: column s
    /// (segments ending at s) holds starts 0..=s at s(s+1)/2 + t. Columns are taken from the
    /// last: once column s + 1 and all after it are in, Q(s + 1) is complete, and column s adds
    /// one term to every row's running log-sum-exp, in memory order.
    fn backward_from_table(&self, table: &[f64], n: usize) -> Vec<f64> {
        let lengths = Lengths::new(self.p);
        // Per row t: (largest term so far, sum of e^(term − largest)).
        let mut rows = vec![(f64::NEG_INFINITY, 0.0f64); n];
        let mut big_q = vec![0.0; n + 1];
        for s in (0..n).rev() {
            let after = if s + 1 < n {
                let (max, sum) = rows[s + 1];
                big_q[s + 1] = max + sum.ln();
                big_q[s + 1]
            } else {
                0.0
            };
            let column = &table[s * (s + 1) / 2..s * (s + 1) / 2 + s + 1];
            for (t, (seg, row)) in column.iter().zip(rows.iter_mut()).enumerate() {
                let term = if s + 1 < n {
                    seg + after + lengths.ln_g(s + 1 - t)
                } else {
                    seg + lengths.ln_survive(n - t)
                };
                if term > row.0 {
                    row.1 = row.1 * (row.0 - term).exp() + 1.0;
                    row.0 = term;
                } else if term - row.0 > NEGLIGIBLE {
                    row.1 += (term - row.0).exp();
                }
            }
        }
        big_q[0] = rows[0].0 + rows[0].1.ln();
        big_q.truncate(n);
        big_q
    }

    /// Q(t) = log p(data[t..] | a segment starts at t), for t in 0..n.
    fn backward<M: ObservationModel>(
        &self,
        models: &[M],
        ln_w: &[f64],
        input: &Input<'_>,
        n: usize,
    ) -> Vec<f64> {
        let lengths = Lengths::new(self.p);
        let q = models.len();
        let mut big_q = vec![0.0; n + 1];
        let mut stats: Vec<Vec<f64>> = models.iter().map(|m| vec![0.0; m.stats_len()]).collect();
        let mut acc = vec![0.0; q];
        let mut past = vec![0.0; input.lags * input.channels];
        let mut terms = Vec::with_capacity(n);
        for t in (0..n).rev() {
            for (m, st) in models.iter().zip(stats.iter_mut()) {
                m.init(st);
            }
            acc.fill(0.0);
            terms.clear();
            for s in t..n {
                let sample = input.sample(&mut past, s);
                for (j, (m, st)) in models.iter().zip(stats.iter_mut()).enumerate() {
                    acc[j] += m.predict_update(st, sample);
                }
                let seg = logsumexp((0..q).map(|j| ln_w[j] + acc[j]));
                terms.push(if s + 1 < n {
                    seg + big_q[s + 1] + lengths.ln_g(s + 1 - t)
                } else {
                    seg + lengths.ln_survive(n - t)
                });
            }
            big_q[t] = logsumexp_slice(&terms).0;
        }
        big_q.truncate(n);
        big_q
    }
}

/// Most segment marginals kept between the two exact passes (16 M, 128 MB: n ≈ 5600).
const TABLE_LIMIT: usize = 16 << 20;

fn normalised_log_weights(weights: &[f64], models: usize) -> Vec<f64> {
    if weights.len() != models {
        return vec![-(models as f64).ln(); models];
    }
    let total: f64 = weights.iter().sum();
    weights.iter().map(|w| (w / total).ln()).collect()
}

struct Forward {
    /// Best log joint of data[..s] with a segment ending at s − 1.
    f: Vec<f64>,
    /// log p(data[..s], a segment ends at s − 1).
    alpha: Vec<f64>,
    /// For each s: where the segment ending at s − 1 started, and its model.
    from: Vec<(usize, usize)>,
    best: f64,
    last: (usize, usize),
    peak: usize,
}

impl Forward {
    fn trace(&self) -> (Vec<usize>, Vec<usize>) {
        let (mut start, mut model) = self.last;
        let mut changes = Vec::new();
        let mut models = vec![model];
        while start > 0 {
            changes.push(start);
            (start, model) = self.from[start];
            models.push(model);
        }
        changes.reverse();
        models.reverse();
        (changes, models)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maths::changepoint::autoregressive::Autoregressive;
    use crate::maths::changepoint::bocpd::{Bocpd, Rule};
    use crate::maths::changepoint::testing::fixture;
    use crate::maths::changepoint::zero_mean::ZeroMean;

    fn exact(p: f64) -> Fearnhead {
        Fearnhead {
            p,
            prune_nats: None,
        }
    }

    #[test]
    fn matches_the_oracle() {
        let f = fixture("fearnhead_1d");
        let x: Vec<f64> = serde_json::from_value(f["x"].clone()).unwrap();
        let seg = exact(0.2).segment(&mut [ZeroMean::new(1.0, 0.1, 1)], &[], &x, 1);
        assert!((seg.log_evidence - f["log_Q1"].as_f64().unwrap()).abs() < 1e-9);
        assert!((seg.log_map - f["map_log_joint"].as_f64().unwrap()).abs() < 1e-9);
        assert_eq!(seg.changes, [8]);
        // BOCPD with hazard H gives the same evidence as Fearnhead with p = H.
        let mut b = Bocpd::new(ZeroMean::new(1.0, 0.1, 1), 1, 5.0, Rule::HalfDrop, None);
        x.iter().for_each(|v| {
            b.step(std::slice::from_ref(v));
        });
        assert!((b.log_evidence() - seg.log_evidence).abs() < 1e-9);
    }

    #[test]
    fn ar1_matches_the_oracle() {
        let f = fixture("fearnhead_ar1");
        let series: Vec<f64> = serde_json::from_value(f["series"].clone()).unwrap();
        // The oracle segments series[1..], the first lag taken from series[0].
        let seg = exact(0.1).segment_with_context(
            &mut [Autoregressive::new(1, 2.0, 0.2, 1.0, 1)],
            &[],
            &series,
            1,
            1,
        );
        assert!(
            (seg.log_evidence - f["log_Q1"].as_f64().unwrap()).abs() < 1e-9,
            "{}",
            seg.log_evidence
        );
        assert!(seg.changes.is_empty());
    }

    /// Every segmentation of `x` and every model of each segment, by enumeration.
    fn brute_force(
        x: &[f64],
        p: f64,
        models: &mut [ZeroMean],
        weights: &[f64],
    ) -> (f64, f64, Vec<usize>, Vec<f64>) {
        use crate::maths::changepoint::model::testing::segment_marginal;
        let n = x.len();
        let total_w: f64 = weights.iter().sum();
        let ln_w: Vec<f64> = weights.iter().map(|w| (w / total_w).ln()).collect();
        let segment = |models: &mut [ZeroMean], a: usize, b: usize| -> Vec<f64> {
            models
                .iter_mut()
                .map(|m| segment_marginal(m, &x[a..b]))
                .collect()
        };
        let mut total = f64::NEG_INFINITY;
        let mut best = (f64::NEG_INFINITY, Vec::new());
        let mut with_change = vec![f64::NEG_INFINITY; n];
        for mask in 0..1u32 << (n - 1) {
            let changes: Vec<usize> = (1..n).filter(|i| mask >> (i - 1) & 1 == 1).collect();
            let mut bounds = vec![0];
            bounds.extend(&changes);
            bounds.push(n);
            let k = changes.len() as f64;
            let mut sum = k * p.ln() + (n as f64 - 1.0 - k) * (-p).ln_1p();
            let mut max = sum;
            for w in bounds.windows(2) {
                let per_model = segment(models, w[0], w[1]);
                sum += logsumexp(per_model.iter().zip(&ln_w).map(|(l, w)| l + w));
                max += per_model
                    .iter()
                    .zip(&ln_w)
                    .map(|(l, w)| l + w)
                    .fold(f64::NEG_INFINITY, f64::max);
            }
            total = logsumexp([total, sum].into_iter());
            for &c in &changes {
                with_change[c] = logsumexp([with_change[c], sum].into_iter());
            }
            if max > best.0 {
                best = (max, changes);
            }
        }
        let probs = with_change.iter().map(|l| (l - total).exp()).collect();
        (total, best.0, best.1, probs)
    }

    #[test]
    fn equals_brute_force_over_every_segmentation() {
        let x = [
            0.1, -0.3, 0.2, 2.1, -1.8, 2.5, -2.2, 0.05, -0.15, 0.25, 1.9, -2.4,
        ];
        for n in [1, 2, 5, 12] {
            let mut models = [ZeroMean::new(1.0, 0.1, 1), ZeroMean::new(2.0, 3.0, 1)];
            // Unequal prior weights, so that they are checked too.
            let weights = [3.0, 1.0];
            let (total, map, changes, probs) = brute_force(&x[..n], 0.25, &mut models, &weights);
            let seg = exact(0.25).segment(&mut models, &weights, &x[..n], 1);
            assert!(
                (seg.log_evidence - total).abs() < 1e-9,
                "n {n}: {} vs {total}",
                seg.log_evidence
            );
            assert!((seg.log_map - map).abs() < 1e-9, "n {n}");
            assert_eq!(seg.changes, changes, "n {n}");
            for (s, (a, b)) in seg
                .change_probability
                .unwrap()
                .iter()
                .zip(&probs)
                .enumerate()
            {
                let b = if s == 0 { 0.0 } else { *b };
                assert!((a - b).abs() < 1e-9, "n {n}, s {s}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn pruned_and_exact_give_the_same_map_up_to_3000_samples() {
        use crate::maths::changepoint::testing::piecewise;
        let cases: [&[(usize, f64)]; 3] = [
            &[(60, 1.0), (40, 3.0), (80, 0.5)],
            &[(400, 1.0), (300, 4.0), (500, 0.7), (300, 2.0)],
            &[(700, 1.0), (500, 3.0), (600, 0.5), (400, 2.0), (800, 1.5)],
        ];
        for (i, case) in cases.iter().enumerate() {
            let x = piecewise(case, 2, 11 + i as u64);
            let n = x.len() / 2;
            let mut models = [ZeroMean::new(1.0, 1.0, 2)];
            let lambda = 1.0 / 300.0;
            let full = exact(lambda).segment(&mut models, &[], &x, 2);
            let pruned = Fearnhead {
                p: lambda,
                prune_nats: Some(20.0),
            }
            .segment(&mut models, &[], &x, 2);
            assert_eq!(pruned.changes, full.changes, "{n} samples");
            assert!((pruned.log_map - full.log_map).abs() < 1e-9);
            assert!((pruned.log_evidence - full.log_evidence).abs() < 1e-6);
            assert_eq!(
                full.changes.len(),
                case.len() - 1,
                "{n} samples: {:?}",
                full.changes
            );
        }
    }
}
