//! How well cluster labels agree with ground-truth classes: the adjusted Rand index and the
//! normalised mutual information computed as scikit-learn computes them (so segflow's scores
//! can be compared with published ones), and purity. All three read one contingency table.

use std::collections::HashMap;
use std::hash::Hash;

use thiserror::Error;

/// Why two labelings cannot be scored.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ScoreError {
    /// The labelings do not label the same samples.
    #[error("{predicted} predicted labels but {truth} true labels; each sample needs one of each")]
    LengthMismatch {
        /// Predicted labels given.
        predicted: usize,
        /// True labels given.
        truth: usize,
    },
    /// There is nothing to score.
    #[error("no samples to score")]
    Empty,
}

/// How many samples each (cluster, class) pair holds, kept sparse so that many singleton
/// clusters cost memory in proportion to the samples, not to clusters × classes.
#[derive(Debug, Clone, PartialEq)]
pub struct Contingency {
    /// Non-zero cells `(cluster, class, count)`, sorted.
    cells: Vec<(usize, usize, u64)>,
    /// Samples per cluster, clusters numbered in order of first appearance.
    cluster_sizes: Vec<u64>,
    /// Samples per class, classes numbered in order of first appearance.
    class_sizes: Vec<u64>,
    samples: u64,
}

/// Numbers each distinct label in order of first appearance.
fn number<L: Hash + Eq>(labels: &[L]) -> (Vec<usize>, usize) {
    let mut ids = HashMap::new();
    let numbered = labels
        .iter()
        .map(|label| {
            let next = ids.len();
            *ids.entry(label).or_insert(next)
        })
        .collect();
    (numbered, ids.len())
}

/// The entropy in nats of a labeling whose labels have these sizes (each ≥ 1).
fn entropy(sizes: &[u64], samples: u64) -> f64 {
    // scikit-learn's `_entropy`, term by term: −Σ (n_i/N)·(ln n_i − ln N).
    if sizes.len() == 1 {
        return 0.0;
    }
    let n = samples as f64;
    -sizes
        .iter()
        .map(|&size| (size as f64 / n) * ((size as f64).ln() - n.ln()))
        .sum::<f64>()
}

impl Contingency {
    /// Cross-tabulates `predicted` clusters against `truth` classes, sample by sample. Labels
    /// of any hashable type are accepted, so clusters can be ids and classes names.
    pub fn new<P: Hash + Eq, T: Hash + Eq>(
        predicted: &[P],
        truth: &[T],
    ) -> Result<Contingency, ScoreError> {
        if predicted.len() != truth.len() {
            return Err(ScoreError::LengthMismatch {
                predicted: predicted.len(),
                truth: truth.len(),
            });
        }
        if predicted.is_empty() {
            return Err(ScoreError::Empty);
        }
        let (clusters, cluster_count) = number(predicted);
        let (classes, class_count) = number(truth);
        let mut cluster_sizes = vec![0; cluster_count];
        let mut class_sizes = vec![0; class_count];
        let mut counts: HashMap<(usize, usize), u64> = HashMap::new();
        for (&cluster, &class) in clusters.iter().zip(&classes) {
            cluster_sizes[cluster] += 1;
            class_sizes[class] += 1;
            *counts.entry((cluster, class)).or_insert(0) += 1;
        }
        let mut cells: Vec<(usize, usize, u64)> =
            counts.into_iter().map(|((k, c), n)| (k, c, n)).collect();
        cells.sort_unstable();
        Ok(Contingency {
            cells,
            cluster_sizes,
            class_sizes,
            samples: predicted.len() as u64,
        })
    }

    /// The non-zero cells `(cluster, class, count)`, sorted by cluster then class; clusters
    /// and classes are numbered in order of first appearance.
    pub fn cells(&self) -> &[(usize, usize, u64)] {
        &self.cells
    }

    /// Samples per cluster.
    pub fn cluster_sizes(&self) -> &[u64] {
        &self.cluster_sizes
    }

    /// Samples per class.
    pub fn class_sizes(&self) -> &[u64] {
        &self.class_sizes
    }

    /// Samples tabulated.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// Hubert & Arabie's adjusted Rand index: pair agreement corrected for chance, 1 for
    /// identical partitions, about 0 for random ones, down to −0.5. As
    /// `sklearn.metrics.adjusted_rand_score`, from the pair confusion matrix in exact
    /// integers (exact up to about 3·10⁹ samples), and 1.0 when no pair disagrees (both one
    /// cluster, or both all singletons).
    pub fn adjusted_rand_index(&self) -> f64 {
        let square_sum = |values: &mut dyn Iterator<Item = u64>| -> i128 {
            values.map(|v| i128::from(v) * i128::from(v)).sum()
        };
        let n = i128::from(self.samples);
        let both = square_sum(&mut self.cells.iter().map(|c| c.2));
        // Ordered pairs: together in both, in the cluster only, in the class only, neither.
        let tp = both - n;
        let fp = square_sum(&mut self.cluster_sizes.iter().copied()) - both;
        let fn_ = square_sum(&mut self.class_sizes.iter().copied()) - both;
        let tn = n * n - fp - fn_ - both;
        if fp == 0 && fn_ == 0 {
            return 1.0;
        }
        // As Python evaluates it: the integer numerator and denominator each rounded once.
        2.0 * (tp * tn - fn_ * fp) as f64 / ((tp + fn_) * (fn_ + tn) + (tp + fp) * (fp + tn)) as f64
    }

    /// Mutual information over the arithmetic mean of the two entropies (natural log), as
    /// `sklearn.metrics.normalized_mutual_info_score` with its default
    /// `average_method='arithmetic'`: 1.0 when both labelings have one label, 0.0 when only
    /// one does.
    pub fn normalized_mutual_info(&self) -> f64 {
        let (clusters, classes) = (self.cluster_sizes.len(), self.class_sizes.len());
        if clusters == 1 && classes == 1 {
            return 1.0;
        }
        if clusters == 1 || classes == 1 {
            return 0.0;
        }
        let n = self.samples as f64;
        let log_n = n.ln();
        // scikit-learn's `mutual_info_score` term by term, terms under f64::EPSILON dropped.
        let mi = self
            .cells
            .iter()
            .map(|&(cluster, class, count)| {
                let p = count as f64 / n;
                let sizes =
                    u128::from(self.cluster_sizes[cluster]) * u128::from(self.class_sizes[class]);
                let outer = sizes as f64;
                let term = p * ((count as f64).ln() - log_n) + p * (-outer.ln() + log_n + log_n);
                if term.abs() < f64::EPSILON { 0.0 } else { term }
            })
            .sum::<f64>()
            .max(0.0);
        if mi == 0.0 {
            return 0.0;
        }
        let mean_entropy = 0.5
            * (entropy(&self.class_sizes, self.samples)
                + entropy(&self.cluster_sizes, self.samples));
        mi / mean_entropy
    }

    /// The share of samples that belong to their cluster's most common class: 1 when every
    /// cluster is pure, however many clusters there are (so read it beside the other two).
    pub fn purity(&self) -> f64 {
        let mut best = vec![0_u64; self.cluster_sizes.len()];
        for &(cluster, _, count) in &self.cells {
            best[cluster] = best[cluster].max(count);
        }
        best.iter().sum::<u64>() as f64 / self.samples as f64
    }
}

/// [`Contingency::adjusted_rand_index`] of two labelings of the same samples.
pub fn adjusted_rand_index<P: Hash + Eq, T: Hash + Eq>(
    predicted: &[P],
    truth: &[T],
) -> Result<f64, ScoreError> {
    Ok(Contingency::new(predicted, truth)?.adjusted_rand_index())
}

/// [`Contingency::normalized_mutual_info`] of two labelings of the same samples.
pub fn normalized_mutual_info<P: Hash + Eq, T: Hash + Eq>(
    predicted: &[P],
    truth: &[T],
) -> Result<f64, ScoreError> {
    Ok(Contingency::new(predicted, truth)?.normalized_mutual_info())
}

/// [`Contingency::purity`] of two labelings of the same samples.
pub fn purity<P: Hash + Eq, T: Hash + Eq>(predicted: &[P], truth: &[T]) -> Result<f64, ScoreError> {
    Ok(Contingency::new(predicted, truth)?.purity())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(found: f64, expected: f64) {
        assert!(
            (found - expected).abs() <= 1e-12,
            "{found} is not {expected}"
        );
    }

    #[test]
    fn hand_worked_scores() {
        // Clusters {a,a,b}, {b,c,c}: cells 2,1 / 1,2 over classes a, b, c (a: 2, b: 2, c: 2).
        let predicted = [0_i64, 0, 0, 1, 1, 1];
        let truth = ["a", "a", "b", "b", "c", "c"];
        let table = Contingency::new(&predicted, &truth).unwrap();
        assert_eq!(table.cells(), &[(0, 0, 2), (0, 1, 1), (1, 1, 1), (1, 2, 2)]);
        assert_eq!(table.cluster_sizes(), &[3, 3]);
        assert_eq!(table.class_sizes(), &[2, 2, 2]);
        assert_eq!(table.samples(), 6);
        close(table.purity(), 4.0 / 6.0);
        // Unordered pairs: Σ C(n_ij, 2) = 2, clusters 3 + 3 = 6, classes 3, of C(6, 2) = 15;
        // expected 6·3/15 = 1.2, so ARI = (2 − 1.2) / ((6 + 3)/2 − 1.2) = 0.8 / 3.3.
        close(table.adjusted_rand_index(), 0.8 / 3.3);
        // MI = Σ p_ij ln(p_ij / (p_i p_j)) = 2·(2/6)·ln 2 + 2·(1/6)·ln 1 = (2/3) ln 2, over
        // the mean of H(classes) = ln 3 and H(clusters) = ln 2.
        let mi = 2.0 / 3.0 * 2.0_f64.ln();
        close(
            table.normalized_mutual_info(),
            mi / (0.5 * (3.0_f64.ln() + 2.0_f64.ln())),
        );
    }

    #[test]
    fn scikit_learn_special_cases() {
        // Perfect agreement up to renaming.
        let truth = ["x", "x", "y", "z"];
        assert_eq!(adjusted_rand_index(&[4_i64, 4, -1, 9], &truth), Ok(1.0));
        assert_eq!(normalized_mutual_info(&[4_i64, 4, -1, 9], &truth), Ok(1.0));
        // Worse than chance, sklearn's docstring example.
        assert_eq!(
            adjusted_rand_index(&[0_i64, 1, 0, 1], &[0, 0, 1, 1]),
            Ok(-0.5)
        );
        // One cluster each, and all singletons each: no pair disagrees.
        let one = ["a"; 5];
        assert_eq!(adjusted_rand_index(&[7_i64; 5], &one), Ok(1.0));
        assert_eq!(normalized_mutual_info(&[7_i64; 5], &one), Ok(1.0));
        assert_eq!(
            adjusted_rand_index(&[0_i64, 1, 2, 3], &["a", "b", "c", "d"]),
            Ok(1.0)
        );
        // One side a single label, the other not: no information.
        assert_eq!(
            adjusted_rand_index(&[0_i64, 0, 0, 0], &[0, 1, 2, 3]),
            Ok(0.0)
        );
        assert_eq!(
            normalized_mutual_info(&[0_i64, 0, 0, 0], &[0, 1, 2, 3]),
            Ok(0.0)
        );
        assert_eq!(
            normalized_mutual_info(&[0_i64, 1, 2, 3], &one[..4]),
            Ok(0.0)
        );
        // Singletons are pure, whatever the classes.
        assert_eq!(purity(&[0_i64, 1, 2, 3], &[0, 0, 1, 1]), Ok(1.0));
        // A single sample.
        assert_eq!(adjusted_rand_index(&[3_i64], &["a"]), Ok(1.0));
        assert_eq!(normalized_mutual_info(&[3_i64], &["a"]), Ok(1.0));
        assert_eq!(purity(&[3_i64], &["a"]), Ok(1.0));
    }

    #[test]
    fn bad_input_is_an_error() {
        let err = Contingency::new(&[0_i64, 1], &["a"]).unwrap_err();
        assert_eq!(
            err,
            ScoreError::LengthMismatch {
                predicted: 2,
                truth: 1
            }
        );
        assert!(
            err.to_string()
                .contains("2 predicted labels but 1 true labels")
        );
        let none: [i64; 0] = [];
        let no_truth: [&str; 0] = [];
        assert_eq!(
            adjusted_rand_index(&none, &no_truth),
            Err(ScoreError::Empty)
        );
        assert_eq!(
            normalized_mutual_info(&none, &no_truth),
            Err(ScoreError::Empty)
        );
        assert_eq!(purity(&none, &no_truth), Err(ScoreError::Empty));
    }

    #[test]
    fn agrees_with_scikit_learn() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../tests/fixtures/class_scores_sklearn.json"
        );
        let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
        let fixture: serde_json::Value = serde_json::from_str(&text).unwrap();
        let cases = fixture["cases"].as_array().unwrap();
        assert!(cases.len() >= 10);
        for (i, case) in cases.iter().enumerate() {
            let predicted: Vec<i64> = case["predicted"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_i64().unwrap())
                .collect();
            let truth: Vec<&str> = case["truth"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_str().unwrap())
                .collect();
            let table = Contingency::new(&predicted, &truth).unwrap();
            for (name, found) in [
                ("adjusted_rand", table.adjusted_rand_index()),
                ("normalized_mutual_info", table.normalized_mutual_info()),
                ("purity", table.purity()),
            ] {
                let expected = case[name].as_f64().unwrap();
                assert!(
                    (found - expected).abs() <= 1e-12,
                    "case {i} {name}: {found}, scikit-learn {expected}"
                );
            }
        }
    }
}
