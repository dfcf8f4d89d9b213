//! Exact offline segmentation (Fearnhead 2006) with a geometric segment-length prior
//! g(l) = p(1−p)^(l−1) and a set of models with prior weights: the log evidence, the MAP
//! segmentation with the model of each segment (the Viterbi form of Fearnhead & Liu 2007), and
//! the posterior probability of a change before each sample.
//!
//! The MAP and the evidence come from one forward sweep over candidate segment starts (the
//! same shape as BOCPD's run lengths); the change probabilities need a backward pass too,
//! which is the O(n²) part that pruning skips. An exact run touches all n²/2 segments, so its
//! cost is per segment: a closed form from running sums where every model has one (zero-mean,
//! threshold, AR), vectorised log-sum-exps that skip negligible terms, and a backward pass over
//! the forward pass's normalised shares (one multiply-add per segment that is not negligible)
//! instead of the log-space recursion for Q(t).

use wide::f64x4;

use super::model::{
    NEGLIGIBLE, ObservationModel, Sample, logsumexp, logsumexp_slice, max_of, normalise_exp,
};

/// The result of a segmentation.
#[derive(Debug, Clone, PartialEq)]
pub struct Segmentation {
    /// Index of the first sample of every segment but the first, ascending.
    pub changes: Vec<usize>,
    /// The model (index into the model set) of each segment, `changes.len() + 1` of them.
    pub models: Vec<usize>,
    /// log of the joint density of the data and the MAP segmentation (with its models).
    pub log_map: f64,
    /// log p(data) summed over every segmentation and model; NaN when pruned (a pruned run
    /// finds the MAP only).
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
        self.search()
            .run(models, weights, data, channels, context, TABLE_LIMIT)
    }

    fn search(&self) -> Search {
        Search {
            lengths: Lengths::new(self.p),
            prune_nats: self.prune_nats,
        }
    }
}

/// PELT (Killick, Fearnhead & Eckley 2012) over the same models: the segmentation that
/// maximises Σ ln p(segment) − `penalty` × changes, each segment's cost its model's log
/// marginal (the best of the listed models, each with its prior weight). PELT drops a
/// candidate start once its path is `margin` behind the best (its K): 0 is exact for costs
/// that a split never makes better, but a log marginal can gain up to about k/2 · ln n
/// nats from a split (k parameters), so that is the margin to give. It is the MAP recursion
/// of [`Fearnhead`] with ln p = −penalty, ln(1 − p) = 0 and pruning at `margin` nats.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pelt {
    /// Nats a change costs, > 0.
    pub penalty: f64,
    /// PELT's K, nats ≥ 0.
    pub margin: f64,
}

impl Pelt {
    /// Segments `data` (`channels` values per sample, all finite) under `models` with prior
    /// weights `weights`; the result has the MAP fields only (no evidence, no probabilities).
    pub fn segment<M: ObservationModel>(
        &self,
        models: &mut [M],
        weights: &[f64],
        data: &[f64],
        channels: usize,
    ) -> Segmentation {
        Search {
            lengths: Lengths {
                ln_p: -self.penalty,
                ln_q: 0.0,
            },
            prune_nats: Some(self.margin),
        }
        .run(models, weights, data, channels, 0, TABLE_LIMIT)
    }
}

/// The recursions, for a segment-length prior (or a penalty) and a pruning rule.
struct Search {
    lengths: Lengths,
    prune_nats: Option<f64>,
}

impl Search {
    /// [`Fearnhead::segment_with_context`] keeping at most `table_limit` shares
    /// between the passes.
    fn run<M: ObservationModel>(
        &self,
        models: &mut [M],
        weights: &[f64],
        data: &[f64],
        channels: usize,
        context: usize,
        table_limit: usize,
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
        let exact = self.prune_nats.is_none();
        // Models with additive statistics take every candidate segment's marginal in closed
        // form from running sums. Exact runs keep the shares the backward pass needs while
        // they fit (reading them back is cheaper than computing them again).
        let sums: Option<Vec<Vec<f64>>> = models
            .iter()
            .all(|m| m.additive_len() > 0)
            .then(|| models.iter().map(|m| running_sums(m, &input, n)).collect());
        let mut table = exact.then(|| Table::new(n, table_limit));
        let (forward, log_evidence) =
            self.forward(models, &ln_w, &input, n, sums.as_deref(), table.as_mut());
        let table = table.filter(|t| !t.full);
        let change_probability = exact.then(|| {
            let lengths = self.lengths;
            let columns = match (&table, &sums) {
                (Some(table), _) => Some(Columns::Kept(table)),
                (None, Some(sums)) => Some(Columns::FromSums(Box::new(Recomputed {
                    models,
                    sums,
                    ln_w: &ln_w,
                    alpha: (0..n)
                        .map(|t| forward.alpha[t] - t as f64 * lengths.ln_q)
                        .collect(),
                    lengths,
                    all_starts: (0..n).collect(),
                    acc: vec![Vec::new(); models.len()],
                    weighed: Weighed::default(),
                    shares: Vec::new(),
                }))),
                (None, None) => None,
            };
            let mut p = match columns {
                Some(columns) => probabilities_by_columns(columns, n),
                None => {
                    let q = self.backward(models, &ln_w, &input, n);
                    (0..n)
                        .map(|s| (forward.alpha[s] + q[s] - q[0]).exp())
                        .collect()
                }
            };
            // No change before the first sample, by convention.
            p[0] = 0.0;
            p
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
        sums: Option<&[Vec<f64>]>,
        mut table: Option<&mut Table>,
    ) -> (Forward, f64) {
        let lengths = self.lengths;
        let exact = self.prune_nats.is_none();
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
        // Live candidate starts; per model, every candidate's statistics back to back, this
        // sample's log predictives and the log marginal so far (one slice each, so the hot
        // loops run over plain slices).
        let mut starts: Vec<usize> = Vec::new();
        let mut stats: Vec<Vec<f64>> = vec![Vec::new(); q];
        let mut lps: Vec<Vec<f64>> = vec![Vec::new(); q];
        let mut acc: Vec<Vec<f64>> = vec![Vec::new(); q];
        let mut weighed = Weighed::default();
        let mut past = vec![0.0; input.lags * input.channels];
        let mut terms: Vec<f64> = Vec::new();
        let mut keep: Vec<bool> = Vec::new();
        let mut paths: Vec<f64> = Vec::new();
        let mut born = Born::default();
        let mut log_evidence = f64::NEG_INFINITY;
        for s in 0..n {
            starts.push(s);
            born.push(&fwd, s, lengths.ln_q);
            fwd.peak = fwd.peak.max(starts.len());
            if let Some(sums) = sums {
                marginals_from_sums(models, sums, s, &starts, &mut acc);
            } else {
                let sample = input.sample(&mut past, s);
                for (m, model) in models.iter().enumerate() {
                    let base = stats[m].len();
                    stats[m].resize(base + ks[m], 0.0);
                    model.init(&mut stats[m][base..]);
                    lps[m].resize(starts.len(), 0.0);
                    model.predict_update_many(&mut stats[m], sample, &mut lps[m]);
                    acc[m].push(0.0);
                    acc[m].iter_mut().zip(&lps[m]).for_each(|(a, lp)| *a += lp);
                }
            }
            let (best, sum, model) = weighed.weigh(&acc, ln_w, exact);
            // Every candidate segment, extended by sample s, offered to the best path and to
            // the evidence of "a segment ends at s" (or of the whole input at the last sample).
            // Its length prior is ln g(s + 1 − j) = ln p + (s − j) ln q, or ln(1 − G) without
            // the ln p for a last segment.
            let last = s + 1 == n;
            let head = if last { 0.0 } else { lengths.ln_p } + s as f64 * lengths.ln_q;
            paths.clear();
            paths.extend(born.f.iter().zip(best).map(|(f, b)| f + b));
            let top = max_of(&paths);
            let at = paths.iter().position(|p| *p == top).unwrap_or(0);
            let best_path = top + head;
            // Exact runs: the terms become each candidate's share of the evidence.
            let evidence = if exact {
                terms.clear();
                terms.extend(born.alpha.iter().zip(sum).map(|(a, sum)| a + sum + head));
                normalise_exp(&mut terms)
            } else {
                f64::NAN
            };
            if let Some(t) = table.as_deref_mut() {
                // Exact: candidate c starts at c. Only the band of starts between the first
                // and the last share that is not negligible is kept.
                let floor = NEGLIGIBLE.exp();
                let lo = terms.iter().position(|w| *w > floor).unwrap_or(0);
                let hi = terms.iter().rposition(|w| *w > floor).map_or(lo, |i| i + 1);
                t.push_column(lo, &terms[lo..hi]);
            }
            let from = (starts[at], model.map_or(0, |m| m[at]));
            if last {
                fwd.best = best_path;
                fwd.last = from;
                log_evidence = evidence;
                continue;
            }
            // A segment ends at s: the next one starts at s + 1.
            fwd.f[s + 1] = best_path;
            fwd.from[s + 1] = from;
            fwd.alpha[s + 1] = evidence;
            if let Some(nats) = self.prune_nats {
                let floor = best_path - nats;
                keep.clear();
                keep.extend(starts.iter().zip(best).map(|(&j, b)| fwd.f[j] + b >= floor));
                let mut kept = 0;
                for (c, keep) in keep.iter().enumerate() {
                    if *keep && kept == c {
                        kept += 1;
                    } else if *keep {
                        starts[kept] = starts[c];
                        born.f[kept] = born.f[c];
                        born.alpha[kept] = born.alpha[c];
                        // From running sums, a candidate's start is all there is to keep.
                        if sums.is_none() {
                            for m in 0..q {
                                acc[m][kept] = acc[m][c];
                                let k = ks[m];
                                stats[m].copy_within(c * k..(c + 1) * k, kept * k);
                            }
                        }
                        kept += 1;
                    }
                }
                starts.truncate(kept);
                born.f.truncate(kept);
                born.alpha.truncate(kept);
                for m in 0..q {
                    acc[m].truncate(kept);
                    stats[m].truncate(kept * ks[m]);
                }
            }
        }
        (fwd, log_evidence)
    }

    /// Q(t) = log p(data[t..] | a segment starts at t), for t in 0..n, each segment's
    /// marginal computed again (the forward pass could not keep them all).
    fn backward<M: ObservationModel>(
        &self,
        models: &[M],
        ln_w: &[f64],
        input: &Input<'_>,
        n: usize,
    ) -> Vec<f64> {
        let lengths = self.lengths;
        let ln_g: Vec<f64> = (1..=n).map(|len| lengths.ln_g(len)).collect();
        let mut big_q = vec![0.0; n + 1];
        big_q[n] = -lengths.ln_p;
        let mut terms = Vec::with_capacity(n);
        for t in (0..n).rev() {
            weighted_marginals(models, ln_w, input, t, n, &mut terms);
            for ((term, after), g) in terms.iter_mut().zip(&big_q[t + 1..]).zip(&ln_g) {
                *term += after + g;
            }
            big_q[t] = logsumexp_slice(&terms).0;
        }
        big_q.truncate(n);
        big_q
    }
}

/// Row i: the model's additive numbers summed over the first i segmented samples.
fn running_sums<M: ObservationModel>(model: &M, input: &Input<'_>, n: usize) -> Vec<f64> {
    let k = model.additive_len();
    let mut sums = vec![0.0; (n + 1) * k];
    let mut past = vec![0.0; input.lags * input.channels];
    for i in 0..n {
        let (done, next) = sums.split_at_mut((i + 1) * k);
        model.additive(input.sample(&mut past, i), &mut next[..k]);
        for (v, before) in next[..k].iter_mut().zip(&done[i * k..]) {
            *v += before;
        }
    }
    sums
}

/// The weighted log marginal of data[start..=s] under the models, for s = start..n, into
/// `out`.
fn weighted_marginals<M: ObservationModel>(
    models: &[M],
    ln_w: &[f64],
    input: &Input<'_>,
    start: usize,
    n: usize,
    out: &mut Vec<f64>,
) {
    let mut stats: Vec<Vec<f64>> = models.iter().map(|m| vec![0.0; m.stats_len()]).collect();
    for (m, st) in models.iter().zip(stats.iter_mut()) {
        m.init(st);
    }
    let mut acc = vec![0.0; models.len()];
    let mut past = vec![0.0; input.lags * input.channels];
    out.clear();
    for s in start..n {
        let sample = input.sample(&mut past, s);
        for ((m, st), a) in models.iter().zip(stats.iter_mut()).zip(acc.iter_mut()) {
            *a += m.predict_update(st, sample);
        }
        out.push(logsumexp(acc.iter().zip(ln_w).map(|(a, w)| a + w)));
    }
}

/// Per live candidate, what the paths into its start bring: f and alpha at the start j, less
/// j ln q so that a segment's length prior ln p + (s − j) ln q adds the same to every
/// candidate (one vectorised sum per sample, no per-candidate length).
#[derive(Default)]
struct Born {
    f: Vec<f64>,
    alpha: Vec<f64>,
}

impl Born {
    fn push(&mut self, fwd: &Forward, j: usize, ln_q: f64) {
        let shift = j as f64 * ln_q;
        self.f.push(fwd.f[j] - shift);
        self.alpha.push(fwd.alpha[j] - shift);
    }
}

/// Per candidate segment, its log marginal under the models weighed by their prior weights:
/// the best model's term and which model that is (for the MAP), and the sum (for the
/// evidence).
#[derive(Default)]
struct Weighed {
    best: Vec<f64>,
    model: Vec<usize>,
    sum: Vec<f64>,
}

impl Weighed {
    /// `acc[m][c]`: candidate c's log marginal under model m. Returns the best, the sum (when
    /// `with_sum`; empty otherwise) and which model is best (`None`: there is only one).
    fn weigh<'a>(
        &'a mut self,
        acc: &'a [Vec<f64>],
        ln_w: &[f64],
        with_sum: bool,
    ) -> (&'a [f64], &'a [f64], Option<&'a [usize]>) {
        if acc.len() == 1 {
            // One model's weighted marginal is its marginal (its weight is 1).
            return (&acc[0], &acc[0], None);
        }
        let count = acc[0].len();
        self.best.clear();
        self.best.extend(acc[0].iter().map(|a| a + ln_w[0]));
        self.model.clear();
        self.model.resize(count, 0);
        for (m, (acc_m, w)) in acc.iter().zip(ln_w).enumerate().skip(1) {
            for (c, a) in acc_m.iter().enumerate() {
                if a + w > self.best[c] {
                    self.best[c] = a + w;
                    self.model[c] = m;
                }
            }
        }
        self.sum.clear();
        if !with_sum {
            return (&self.best, &self.sum, Some(&self.model));
        }
        // The sum as best + ln Σ e^(term − best), four candidates at a time.
        self.sum.resize(count, 0.0);
        let lane = |values: &[f64], c: usize| {
            f64x4::from(std::array::from_fn::<f64, 4, _>(|i| values[c + i]))
        };
        let whole = count - count % 4;
        for c in (0..whole).step_by(4) {
            let best = lane(&self.best, c);
            let mut total = f64x4::ZERO;
            for (acc_m, w) in acc.iter().zip(ln_w) {
                total += (lane(acc_m, c) + f64x4::splat(*w) - best).exp();
            }
            self.sum[c..c + 4].copy_from_slice(&(best + total.ln()).to_array());
        }
        for c in whole..count {
            let best = self.best[c];
            let total: f64 = acc
                .iter()
                .zip(ln_w)
                .map(|(a, w)| (a[c] + w - best).exp())
                .sum();
            self.sum[c] = best + total.ln();
        }
        (&self.best, &self.sum, Some(&self.model))
    }
}

/// Every model's log marginal of the segments from `starts` to `s` into `acc`.
fn marginals_from_sums<M: ObservationModel>(
    models: &[M],
    sums: &[Vec<f64>],
    s: usize,
    starts: &[usize],
    acc: &mut [Vec<f64>],
) {
    for acc in acc.iter_mut() {
        acc.resize(starts.len(), 0.0);
    }
    M::marginals_ending_at_together(models, sums, s, starts, acc);
}

/// P(a segment starts at t | data) for every t, from the shares a column at a time, the last
/// first. The segment data[t..=s] is in the partition with probability
/// P(a segment starts at s + 1 | data) × share(t, s): the share, the forward pass's
/// P(the segment ending at s started at t | data[..=s], one ends at s), does not depend on
/// the data after s once a segment starts at s + 1. So once columns s + 1.. are in, P(s + 1)
/// is complete, and column s adds P(s + 1) × share to every start t <= s: no logarithms,
/// no exponentials.
fn probabilities_by_columns<M: ObservationModel>(
    mut columns: Columns<'_, M>,
    n: usize,
) -> Vec<f64> {
    // P(n) = 1: the data ends there.
    let mut p = vec![0.0; n + 1];
    p[n] = 1.0;
    for s in (0..n).rev() {
        let next = p[s + 1];
        let (lo, shares) = columns.column(s);
        for (p, share) in p[lo..lo + shares.len()].iter_mut().zip(shares) {
            *p += next * share;
        }
    }
    p.truncate(n);
    p
}

/// Where the backward pass finds column s: the share of every start t <= s in the evidence
/// that a segment ends at s.
enum Columns<'a, M> {
    /// Kept by the forward pass.
    Kept(&'a Table),
    /// Computed again from the running sums, for inputs whose table would not fit.
    FromSums(Box<Recomputed<'a, M>>),
}

/// What computing the columns again takes.
struct Recomputed<'a, M> {
    models: &'a [M],
    sums: &'a [Vec<f64>],
    ln_w: &'a [f64],
    /// alpha(t) − t ln q, as [`Born`] holds it.
    alpha: Vec<f64>,
    lengths: Lengths,
    /// 0..n, every start a column can have.
    all_starts: Vec<usize>,
    acc: Vec<Vec<f64>>,
    weighed: Weighed,
    shares: Vec<f64>,
}

impl<M: ObservationModel> Columns<'_, M> {
    /// Column s from start `lo` on (the starts before it, and any after the slice, are
    /// negligible).
    fn column(&mut self, s: usize) -> (usize, &[f64]) {
        match self {
            Columns::Kept(table) => table.column(s),
            Columns::FromSums(recomputed) => {
                let Recomputed {
                    models,
                    sums,
                    ln_w,
                    alpha,
                    lengths,
                    all_starts,
                    acc,
                    weighed,
                    shares,
                } = recomputed.as_mut();
                marginals_from_sums(models, sums, s, &all_starts[..=s], acc);
                let sum = weighed.weigh(acc, ln_w, true).1;
                let last = s + 1 == alpha.len();
                let head = if last { 0.0 } else { lengths.ln_p } + s as f64 * lengths.ln_q;
                shares.clear();
                shares.extend(alpha.iter().zip(sum).map(|(a, sum)| a + sum + head));
                normalise_exp(shares);
                (0, shares)
            }
        }
    }
}

/// The shares the backward pass needs, kept by the forward pass: per column s (the segments
/// ending at s), the band of starts whose shares are not negligible. Its size depends on the
/// data: far below n²/2 when the changes are clear, n²/2 for an input without any.
struct Table {
    values: Vec<f64>,
    /// Per column: where its band starts in `values`, and its first start.
    columns: Vec<(usize, usize)>,
    limit: usize,
    /// More than `limit` values were offered: the backward pass cannot use the table.
    full: bool,
}

impl Table {
    fn new(n: usize, limit: usize) -> Self {
        // Address space only: pages are touched (and zeroed) as the bands fill them.
        let values = Vec::with_capacity((n * (n + 1) / 2).min(limit));
        advise_huge_pages(&values);
        Table {
            values,
            columns: Vec::with_capacity(n),
            limit,
            full: false,
        }
    }

    fn push_column(&mut self, lo: usize, band: &[f64]) {
        if self.full || self.values.len() + band.len() > self.limit {
            self.full = true;
            self.values = Vec::new();
            return;
        }
        self.columns.push((self.values.len(), lo));
        self.values.extend_from_slice(band);
    }

    fn column(&self, s: usize) -> (usize, &[f64]) {
        let (at, lo) = self.columns[s];
        let end = self.columns.get(s + 1).map_or(self.values.len(), |c| c.0);
        (lo, &self.values[at..end])
    }
}

/// Asks Linux to back a large buffer with 2 MB pages: a table of tens of megabytes otherwise
/// costs one page fault per 4 kB, as much as a sixth of an exact run's time.
fn advise_huge_pages(buffer: &Vec<f64>) {
    #[cfg(target_os = "linux")]
    {
        const PAGE: usize = 4096;
        let start = buffer.as_ptr() as usize;
        let end = start + buffer.capacity() * size_of::<f64>();
        let (from, to) = (start.next_multiple_of(PAGE), end / PAGE * PAGE);
        if to > from {
            // SAFETY: advice on pages of an allocation this process owns; it changes how they
            // are backed, never their contents, and a refusal changes nothing.
            unsafe {
                libc::madvise(from as *mut libc::c_void, to - from, libc::MADV_HUGEPAGE);
            }
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = buffer;
}

/// Most shares kept between the two exact passes (16 M, 128 MB): every segment of an input up
/// to n ≈ 5600, the bands of non-negligible ones of much longer inputs.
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

    /// (length, standard deviation) of the segments of three test inputs, up to 3000 samples.
    const PIECES: [&[(usize, f64)]; 3] = [
        &[(60, 1.0), (40, 3.0), (80, 0.5)],
        &[(400, 1.0), (300, 4.0), (500, 0.7), (300, 2.0)],
        &[(700, 1.0), (500, 3.0), (600, 0.5), (400, 2.0), (800, 1.5)],
    ];

    #[test]
    fn pruned_and_exact_give_the_same_map_up_to_3000_samples() {
        use crate::maths::changepoint::testing::piecewise;
        for (i, case) in PIECES.iter().enumerate() {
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
            assert!(
                pruned.log_evidence.is_nan(),
                "a pruned run finds the MAP only"
            );
            assert_eq!(
                full.changes.len(),
                case.len() - 1,
                "{n} samples: {:?}",
                full.changes
            );
        }
    }

    #[test]
    fn pelt_pruning_keeps_the_optimum_of_the_penalised_recursion() {
        use crate::maths::changepoint::normal_gamma::NormalGamma;
        use crate::maths::changepoint::testing::piecewise;
        for (i, case) in PIECES.iter().enumerate() {
            let x = piecewise(case, 2, 31 + i as u64);
            let n = (x.len() / 2) as f64;
            let penalty = 2.0 * n.ln();
            let unpruned = Search {
                lengths: Lengths {
                    ln_p: -penalty,
                    ln_q: 0.0,
                },
                prune_nats: Some(f64::INFINITY),
            };
            let mut zero_mean = [ZeroMean::new(1.0, 1.0, 2)];
            let mut normal = [NormalGamma::new(0.0, 1.0, 1.0, 1.0, 2)];
            // Two parameters (the precisions of two channels): k/2 · ln n.
            let pelt = Pelt {
                penalty,
                margin: n.ln(),
            };
            let by_pelt = pelt.segment(&mut zero_mean, &[], &x, 2);
            let full = unpruned.run(&mut zero_mean, &[], &x, 2, 0, TABLE_LIMIT);
            assert_eq!(by_pelt.changes, full.changes, "case {i}");
            assert!((by_pelt.log_map - full.log_map).abs() < 1e-9);
            assert_eq!(
                by_pelt.changes.len(),
                case.len() - 1,
                "{:?}",
                by_pelt.changes
            );
            assert!(
                by_pelt.peak_candidates < full.peak_candidates,
                "PELT pruned nothing"
            );
            let by_pelt = pelt.segment(&mut normal, &[], &x, 2);
            let full = unpruned.run(&mut normal, &[], &x, 2, 0, TABLE_LIMIT);
            assert_eq!(by_pelt.changes, full.changes, "case {i}, normal-gamma");
        }
    }

    /// A model without its running sums: the exact pass then updates sample by sample.
    struct Sequential<M>(M);

    impl<M: ObservationModel> ObservationModel for Sequential<M> {
        fn stats_len(&self) -> usize {
            self.0.stats_len()
        }
        fn lags(&self) -> usize {
            self.0.lags()
        }
        fn reserve(&mut self, len: usize) {
            self.0.reserve(len)
        }
        fn init(&self, stats: &mut [f64]) {
            self.0.init(stats)
        }
        fn predict_update(&self, stats: &mut [f64], x: Sample<'_>) -> f64 {
            self.0.predict_update(stats, x)
        }
        fn predict_update_many(&self, stats: &mut [f64], x: Sample<'_>, out: &mut [f64]) {
            self.0.predict_update_many(stats, x, out)
        }
        fn log_marginal(&self, stats: &[f64]) -> f64 {
            self.0.log_marginal(stats)
        }
    }

    fn assert_same(a: &Segmentation, b: &Segmentation) {
        assert_eq!(a.changes, b.changes);
        assert_eq!(a.models, b.models);
        assert!((a.log_map - b.log_map).abs() < 1e-9);
        assert!((a.log_evidence - b.log_evidence).abs() < 1e-9);
        let (pa, pb) = (a.change_probability.as_ref(), b.change_probability.as_ref());
        for (x, y) in pa.unwrap().iter().zip(pb.unwrap()) {
            assert!((x - y).abs() < 1e-9, "{x} vs {y}");
        }
    }

    #[test]
    fn without_the_table_the_backward_pass_computes_the_same() {
        use crate::maths::changepoint::testing::piecewise;
        let x = piecewise(&[(120, 1.0), (80, 3.0), (100, 0.5)], 1, 3);
        let f = exact(1.0 / 100.0);
        // Running sums (zero-mean) and sample-by-sample updates (AR) for the columns.
        let zero_mean = || [ZeroMean::new(1.0, 1.0, 1), ZeroMean::new(2.0, 4.0, 1)];
        let with = f.segment(&mut zero_mean(), &[1.0, 3.0], &x, 1);
        let without = f.search().run(&mut zero_mean(), &[1.0, 3.0], &x, 1, 0, 0);
        assert_same(&with, &without);
        let ar = || [1, 2].map(|p| Autoregressive::new(p, 2.0, 0.2, 1.0, 1));
        let with = f.segment(&mut ar(), &[], &x, 1);
        let without = f.search().run(&mut ar(), &[], &x, 1, 0, 0);
        assert_same(&with, &without);
        assert!(with.change_probability.unwrap().iter().any(|p| *p > 0.5));
    }

    #[test]
    fn running_sums_give_what_the_updates_give() {
        use crate::maths::changepoint::testing::piecewise;
        use crate::maths::changepoint::threshold::Threshold;
        let x = piecewise(&[(150, 1.0), (100, 4.0), (200, 0.5)], 2, 5);
        let f = exact(1.0 / 100.0);
        let zero_mean = || [ZeroMean::new(1.0, 1.0, 2), ZeroMean::new(3.0, 8.0, 2)];
        let by_sums = f.segment(&mut zero_mean(), &[2.0, 1.0], &x, 2);
        let by_updates = f.segment(&mut zero_mean().map(Sequential), &[2.0, 1.0], &x, 2);
        assert_same(&by_sums, &by_updates);
        assert!(!by_sums.changes.is_empty());
        // AR(1..3) on two channels and on one (four segments at a time), each segment's
        // first lags from before it; exact and pruned.
        let pruned = Fearnhead {
            prune_nats: Some(20.0),
            ..f
        };
        for (channels, x) in [(2, &x[..]), (1, &x[..x.len() / 2])] {
            let ar = || [1, 2, 3].map(|p| Autoregressive::new(p, 2.0, 0.2, 0.8, channels));
            let by_sums = f.segment(&mut ar(), &[], x, channels);
            assert_same(
                &by_sums,
                &f.segment(&mut ar().map(Sequential), &[], x, channels),
            );
            assert!(!by_sums.changes.is_empty());
            let by_sums = pruned.segment(&mut ar(), &[], x, channels);
            let by_updates = pruned.segment(&mut ar().map(Sequential), &[], x, channels);
            assert_eq!(by_sums.changes, by_updates.changes);
            assert_eq!(by_sums.models, by_updates.models);
            assert!((by_sums.log_map - by_updates.log_map).abs() < 1e-9);
        }
        // Contact patterns of two hands, one channel each: left touches from sample 100 to
        // 300, right from 200 to 400, with a few samples on the wrong side of γ.
        let touch: Vec<f64> = (0..450)
            .flat_map(|i| {
                let near = |on: bool| if on != (i % 37 == 0) { 5.0 } else { 0.2 };
                [near((100..300).contains(&i)), near((200..400).contains(&i))]
            })
            .collect();
        let patterns = || Threshold::all(1.5, 0.2, 2, 2).into_iter().map(|(_, m)| m);
        let by_sums = f.segment(&mut patterns().collect::<Vec<_>>(), &[], &touch, 2);
        let mut updates: Vec<_> = patterns().map(Sequential).collect();
        assert_same(&by_sums, &f.segment(&mut updates, &[], &touch, 2));
        assert_eq!(by_sums.changes, [100, 200, 300, 400]);
    }
}
