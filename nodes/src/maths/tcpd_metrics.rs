//! The evaluation metrics of TCPDBench (van den Burg & Williams 2020, `metrics.py`): F1 with a
//! margin and the covering metric, over several annotators. Change points are 0-based indices
//! of the first sample of a new segment; index 0 counts as a change point in every set.

use std::collections::BTreeSet;

/// The annotations that `prediction` matches: each annotated point, in ascending order, takes
/// the closest prediction within `margin` that no earlier point took.
fn true_positives(
    annotated: &BTreeSet<usize>,
    predicted: &BTreeSet<usize>,
    margin: usize,
) -> usize {
    let mut free = predicted.clone();
    let mut hits = 0;
    for &tau in annotated {
        let closest = free
            .range(tau.saturating_sub(margin)..=tau + margin)
            .min_by_key(|x| (x.abs_diff(tau), **x))
            .copied();
        if let Some(x) = closest {
            free.remove(&x);
            hits += 1;
        }
    }
    hits
}

fn with_zero(points: &[usize]) -> BTreeSet<usize> {
    points.iter().copied().chain([0]).collect()
}

/// F1 (α = ½) of `predictions` against every annotator's change points: precision against
/// the union of the annotations, recall averaged over the annotators.
pub fn f_measure(annotators: &[Vec<usize>], predictions: &[usize], margin: usize) -> f64 {
    let x = with_zero(predictions);
    let sets: Vec<BTreeSet<usize>> = annotators.iter().map(|a| with_zero(a)).collect();
    let union: BTreeSet<usize> = sets.iter().flatten().copied().collect();
    let precision = true_positives(&union, &x, margin) as f64 / x.len() as f64;
    let recall = sets
        .iter()
        .map(|t| true_positives(t, &x, margin) as f64 / t.len() as f64)
        .sum::<f64>()
        / sets.len() as f64;
    if precision + recall == 0.0 {
        return 0.0;
    }
    precision * recall / (0.5 * recall + 0.5 * precision)
}

/// The segments `[start, end)` that change points cut `0..n` into.
fn partition(points: &[usize], n: usize) -> Vec<(usize, usize)> {
    let mut cuts: Vec<usize> = points
        .iter()
        .copied()
        .filter(|p| *p > 0 && *p < n)
        .collect();
    cuts.sort_unstable();
    cuts.dedup();
    let mut bounds = vec![0];
    bounds.extend(cuts);
    bounds.push(n);
    bounds.windows(2).map(|w| (w[0], w[1])).collect()
}

fn jaccard(a: (usize, usize), b: (usize, usize)) -> f64 {
    let inter = a.1.min(b.1).saturating_sub(a.0.max(b.0));
    let union = (a.1 - a.0) + (b.1 - b.0) - inter;
    inter as f64 / union as f64
}

/// Covering (Arbeláez et al. 2010, eq. 8) of `predictions` for a series of `n` samples,
/// averaged over the annotators.
pub fn covering(annotators: &[Vec<usize>], predictions: &[usize], n: usize) -> f64 {
    let predicted = partition(predictions, n);
    let per_annotator = annotators.iter().map(|a| {
        partition(a, n)
            .iter()
            .map(|&r| {
                (r.1 - r.0) as f64 * predicted.iter().map(|&p| jaccard(r, p)).fold(0.0, f64::max)
            })
            .sum::<f64>()
            / n as f64
    });
    per_annotator.sum::<f64>() / annotators.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    // The doctests of TCPDBench's metrics.py.
    #[test]
    fn f_measure_matches_tcpdbench() {
        let a = [vec![10, 20], vec![11, 20], vec![10], vec![0, 5]];
        assert_eq!(f_measure(&a, &[10, 20], 5), 1.0);
        let b = [vec![], vec![10], vec![50]];
        assert!((f_measure(&b, &[10], 5) - 0.9090909090909091).abs() < 1e-15);
        assert!((f_measure(&b, &[], 5) - 0.8).abs() < 1e-15);
    }

    #[test]
    fn covering_matches_tcpdbench() {
        let a = [vec![10, 20], vec![10], vec![0, 5]];
        assert!((covering(&a, &[10, 20], 45) - 0.7962962962962963).abs() < 1e-15);
        let b = [vec![], vec![10], vec![40]];
        assert!((covering(&b, &[10], 45) - 0.7954144620811286).abs() < 1e-15);
        assert!((covering(&b, &[], 45) - 0.8189300411522634).abs() < 1e-15);
    }
}
