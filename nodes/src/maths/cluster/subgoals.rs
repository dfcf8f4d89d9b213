//! From the segments of many demonstrations of one task to an ordered list of subgoals, after
//! Sugawara et al. (§III-C): every demonstration is segmented, the segments' final points are
//! clustered with DBSCAN, the transition probabilities between clusters are counted, and the
//! clusters are put in their most probable order; a later stage joins their centres by S-curves.
//!
//! Counting rules, chosen so that the probabilities describe the order of *places visited*:
//! - noise segments (label [`NOISE`]) are skipped: they say nothing about which subgoal comes
//!   next, and the segments either side of one are taken as consecutive;
//! - consecutive segments of one demonstration in the same cluster (after skipping noise) are
//!   one visit: several segments ending at the same place (a pause, a regrasp) are one subgoal,
//!   and counting them would only inflate a self-transition no ordering can use; so the
//!   diagonal of the matrix is always 0;
//! - `start[c]` is the share of demonstrations (among those with any non-noise segment) whose
//!   first visit is `c`; row `i` of `matrix` is the share of visits to `i` followed by `j`, and
//!   all 0 for a cluster no demonstration ever left.
//!
//! The sequence visits every cluster once, maximising `start[s0] · Π matrix[s_k][s_k+1]`: exactly
//! (Held–Karp dynamic programming over subsets, O(2ⁿ·n²)) for up to [`EXACT_MAX_CLUSTERS`]
//! clusters, greedily (best start, then the most probable unvisited successor) beyond. When every
//! ordering has probability 0 (demonstrations that took different branches), orderings with
//! fewer zero factors win, then the larger product of the others: the limit of additive
//! smoothing as its pseudo-count goes to 0. Ties (products equal to 1e-12 relative) go to the
//! ordering that is lexicographically smallest, i.e. lower cluster numbers first.

use serde::{Deserialize, Serialize};

use super::dbscan::{self, DbscanError, NOISE};

/// Up to this many clusters the most probable sequence is exact; the DP's table then holds
/// 2¹⁶·16 scores (16 MiB) and takes a few tens of milliseconds, and beyond it both double with
/// each cluster, so a greedy walk takes over.
pub const EXACT_MAX_CLUSTERS: usize = 16;

/// Products closer than this (relative) count as ties, so mathematically equal orderings whose
/// rounding differs still fall back to the lower cluster numbers.
const TIE: f64 = 1e-12;

/// How far a probability row may be from summing to 1 in a file that is read back, so files
/// written with rounded or hand-typed decimals still load.
const SUM_TOLERANCE: f64 = 1e-6;

/// One demonstration's segments in time order, as [`Subgoals::from_labelled`] takes them.
#[derive(Debug, Clone, PartialEq)]
pub struct Demonstration {
    /// One row per segment, as many values as there are axes (e.g. the segment's end position
    /// relative to the demonstration's start), row-major like [`dbscan::dbscan`]'s points.
    pub features: Vec<f64>,
    /// The DBSCAN label of each segment (cluster number or [`NOISE`]).
    pub labels: Vec<i64>,
}

/// The subgoals of a task and how demonstrations move between them: what a later node needs to
/// join the subgoals in order, written to and read from a TOML file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Subgoals {
    /// Names of the feature axes (e.g. `["px", "py", "pz"]`), so a reader knows what a centre's
    /// coordinates are.
    pub axes: Vec<String>,
    /// How many demonstrations were counted, so a reader can judge how much the numbers rest on.
    pub demonstrations: usize,
    /// How many segments were noise and so left out.
    pub noise: usize,
    /// One entry per cluster, in cluster order (`subgoal[c].cluster == c`).
    #[serde(rename = "subgoal", default)]
    pub subgoals: Vec<Subgoal>,
    /// Where demonstrations start and go next, and the order made from that.
    pub transitions: Transitions,
}

/// One cluster of segment end points.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Subgoal {
    /// The DBSCAN label, repeated so that a hand-read file is unambiguous.
    pub cluster: usize,
    /// Mean of the members' features: the point to steer to.
    pub centre: Vec<f64>,
    /// Per-axis population standard deviation of the members: how precise the subgoal is.
    pub spread: Vec<f64>,
    /// How many segments (over all demonstrations) ended here.
    pub members: usize,
}

/// The transition statistics between clusters (see the module documentation for the rules).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Transitions {
    /// `start[c]`: P(a demonstration's first subgoal is `c`); sums to 1, or all 0 when no
    /// demonstration had a non-noise segment.
    pub start: Vec<f64>,
    /// `matrix[i][j]`: P(next subgoal is `j` | current is `i`); each row sums to 1, or is all 0
    /// for a cluster never left.
    pub matrix: Vec<Vec<f64>>,
    /// The most probable order of the subgoals. Written with every cluster once; a reader also
    /// accepts a hand-edited subset (distinct clusters), e.g. to skip a subgoal.
    pub sequence: Vec<usize>,
    /// `start[s0] · Π matrix[s_k][s_k+1]` of the sequence as written (0 with no subgoals): how
    /// consistently the demonstrations agree with it.
    pub probability: f64,
}

/// Why subgoals could not be built, written or read; each names the demonstration, segment or
/// file field at fault.
#[derive(Debug, thiserror::Error)]
pub enum SubgoalsError {
    /// Features need at least one axis.
    #[error("subgoals: at least one feature axis is needed")]
    NoAxes,
    /// A demonstration's features do not make one row of `axes` values per label.
    #[error(
        "subgoals: demonstration {demonstration} has {values} feature values for {segments} \
         segments of {axes} axes"
    )]
    Shape {
        /// Index of the demonstration.
        demonstration: usize,
        /// Length of its feature slice.
        values: usize,
        /// Number of labels given (or of whole rows, when there are no labels yet).
        segments: usize,
        /// Number of axes.
        axes: usize,
    },
    /// A feature is NaN or infinite.
    #[error(
        "subgoals: demonstration {demonstration}, segment {segment} has a non-finite value on \
         axis {axis}"
    )]
    NonFinite {
        /// Index of the demonstration.
        demonstration: usize,
        /// Index of the segment within it.
        segment: usize,
        /// Index of the axis.
        axis: usize,
    },
    /// A label below [`NOISE`].
    #[error(
        "subgoals: demonstration {demonstration}, segment {segment} has label {label}; labels \
         are cluster numbers from 0 or -1 for noise"
    )]
    BadLabel {
        /// Index of the demonstration.
        demonstration: usize,
        /// Index of the segment within it.
        segment: usize,
        /// The label given.
        label: i64,
    },
    /// Cluster numbers skip one, so the clusters would not be numbered as DBSCAN numbers them.
    #[error(
        "subgoals: no segment has label {missing} although label {highest} is used; clusters \
         must be numbered 0.. without gaps, as dbscan numbers them"
    )]
    MissingCluster {
        /// The first unused cluster number.
        missing: usize,
        /// The highest cluster number used.
        highest: u64,
    },
    /// Clustering the end points failed.
    #[error(transparent)]
    Dbscan(#[from] DbscanError),
    /// The file is not TOML of the expected shape (the message gives the line and the key).
    #[error("subgoals file: {0}")]
    Parse(#[from] toml::de::Error),
    /// The subgoals could not be written as TOML.
    #[error("subgoals file: cannot write: {0}")]
    Write(#[from] toml::ser::Error),
    /// The file parsed but a field's value is inconsistent.
    #[error("subgoals file: `{field}` {problem}")]
    Field {
        /// Path of the field, e.g. `subgoal[2].centre` or `transitions.matrix[1]`.
        field: String,
        /// What is wrong with it.
        problem: String,
    },
}

/// The comment heading a written file, since TOML written by serde carries none and a person
/// reading the file needs to know what the numbers mean.
const HEADER: &str = "\
# segflow subgoals: DBSCAN clusters of the segments' end points over all demonstrations.
# subgoal: centre = mean of the members, spread = per-axis population std, members = segments.
# transitions: start[c] = P(first subgoal = c); matrix[i][j] = P(next = j | current = i)
# (noise skipped, repeats of one cluster counted once); sequence = the most probable order of
# all subgoals; probability = start[s0] * product of matrix[s_k][s_k+1] along it.
";

impl Subgoals {
    /// Builds the subgoals from segments already clustered (e.g. with [`dbscan::dbscan`] over the
    /// end points of all demonstrations together), for callers that choose their own clustering.
    pub fn from_labelled(
        axes: Vec<String>,
        demonstrations: &[Demonstration],
    ) -> Result<Self, SubgoalsError> {
        let dims = axes.len();
        if dims == 0 {
            return Err(SubgoalsError::NoAxes);
        }
        let mut used: Vec<i64> = Vec::new();
        for (d, demo) in demonstrations.iter().enumerate() {
            check_features(d, &demo.features, demo.labels.len(), dims)?;
            for (s, &label) in demo.labels.iter().enumerate() {
                if label < NOISE {
                    return Err(SubgoalsError::BadLabel {
                        demonstration: d,
                        segment: s,
                        label,
                    });
                }
                if label >= 0 {
                    used.push(label);
                }
            }
        }
        // Checked on the distinct labels, not by counting into a table indexed by label, so
        // that a wild label is an error rather than a huge allocation.
        used.sort_unstable();
        used.dedup();
        if let Some(missing) = (0..used.len()).find(|&c| used[c] != c as i64) {
            return Err(SubgoalsError::MissingCluster {
                missing,
                highest: used[used.len() - 1] as u64,
            });
        }
        let n = used.len();

        let mut members = vec![0usize; n];
        let mut sums = vec![vec![0.0; dims]; n];
        let mut noise = 0;
        let mut start_counts = vec![0usize; n];
        let mut counts = vec![vec![0usize; n]; n];
        for demo in demonstrations {
            let mut previous: Option<usize> = None;
            for (row, &label) in demo.features.chunks_exact(dims).zip(&demo.labels) {
                if label == NOISE {
                    noise += 1;
                    continue;
                }
                let c = label as usize;
                members[c] += 1;
                for (sum, x) in sums[c].iter_mut().zip(row) {
                    *sum += x;
                }
                match previous {
                    None => start_counts[c] += 1,
                    Some(p) if p != c => counts[p][c] += 1,
                    Some(_) => {}
                }
                previous = Some(c);
            }
        }
        let centres: Vec<Vec<f64>> = sums
            .iter()
            .zip(&members)
            .map(|(sum, &m)| sum.iter().map(|s| s / m as f64).collect())
            .collect();
        let mut squares = vec![vec![0.0; dims]; n];
        for demo in demonstrations {
            for (row, &label) in demo.features.chunks_exact(dims).zip(&demo.labels) {
                if label != NOISE {
                    let c = label as usize;
                    for ((sq, x), mean) in squares[c].iter_mut().zip(row).zip(&centres[c]) {
                        *sq += (x - mean) * (x - mean);
                    }
                }
            }
        }
        let subgoals = centres
            .into_iter()
            .zip(squares)
            .zip(&members)
            .enumerate()
            .map(|(cluster, ((centre, sq), &m))| Subgoal {
                cluster,
                centre,
                spread: sq.iter().map(|s| (s / m as f64).sqrt()).collect(),
                members: m,
            })
            .collect();

        let start = shares(&start_counts);
        let matrix: Vec<Vec<f64>> = counts.iter().map(|row| shares(row)).collect();
        let sequence = most_probable_sequence(&start, &matrix);
        let probability = sequence_probability(&start, &matrix, &sequence);
        Ok(Subgoals {
            axes,
            demonstrations: demonstrations.len(),
            noise,
            subgoals,
            transitions: Transitions {
                start,
                matrix,
                sequence,
                probability,
            },
        })
    }

    /// Clusters the segment end points of all demonstrations together with DBSCAN (`eps`,
    /// `min_samples` as in [`dbscan::dbscan`]) and builds the subgoals from the labels: the
    /// paper's procedure in one call. `demonstrations[d]` holds demonstration `d`'s segments'
    /// features in time order, row-major with `axes.len()` values per segment.
    pub fn from_end_points(
        axes: Vec<String>,
        demonstrations: &[Vec<f64>],
        eps: f64,
        min_samples: usize,
    ) -> Result<Self, SubgoalsError> {
        let dims = axes.len();
        if dims == 0 {
            return Err(SubgoalsError::NoAxes);
        }
        for (d, features) in demonstrations.iter().enumerate() {
            check_features(d, features, features.len() / dims, dims)?;
        }
        let all: Vec<f64> = demonstrations.concat();
        let mut labels = dbscan::dbscan(&all, dims, eps, min_samples)?
            .labels
            .into_iter();
        let labelled: Vec<Demonstration> = demonstrations
            .iter()
            .map(|features| Demonstration {
                features: features.clone(),
                labels: labels.by_ref().take(features.len() / dims).collect(),
            })
            .collect();
        Self::from_labelled(axes, &labelled)
    }

    /// The centres in the order of `transitions.sequence`: the points a trajectory is to join.
    /// A sequence entry naming no subgoal is skipped (a validated file has none).
    pub fn ordered_centres(&self) -> Vec<&[f64]> {
        self.transitions
            .sequence
            .iter()
            .filter_map(|&c| self.subgoals.iter().find(|s| s.cluster == c))
            .map(|s| s.centre.as_slice())
            .collect()
    }

    /// Writes the subgoals as TOML, headed by a comment saying what the fields mean.
    pub fn to_toml(&self) -> Result<String, SubgoalsError> {
        Ok(format!("{HEADER}{}", toml::to_string(self)?))
    }

    /// Reads a file written by [`Subgoals::to_toml`] (or by hand) and checks that it is
    /// consistent, so a node reading it can index centres and the matrix without further checks.
    pub fn from_toml_str(text: &str) -> Result<Self, SubgoalsError> {
        let subgoals: Subgoals = toml::from_str(text)?;
        subgoals.validate()?;
        Ok(subgoals)
    }

    /// Checks the invariants [`Subgoals::from_toml_str`] promises: shapes agree with `axes` and
    /// the number of subgoals, values are finite, probabilities lie in [0, 1] and their rows sum
    /// to 1 (or are all 0), and the sequence names distinct existing clusters.
    pub fn validate(&self) -> Result<(), SubgoalsError> {
        let dims = self.axes.len();
        if dims == 0 {
            return Err(field("axes", "is empty; at least one axis is needed"));
        }
        let n = self.subgoals.len();
        for (i, goal) in self.subgoals.iter().enumerate() {
            let at = |name: &str| format!("subgoal[{i}].{name}");
            if goal.cluster != i {
                return Err(field(
                    at("cluster"),
                    format!(
                        "is {}; subgoals must be listed as clusters 0, 1, ...",
                        goal.cluster
                    ),
                ));
            }
            for (name, values) in [("centre", &goal.centre), ("spread", &goal.spread)] {
                if values.len() != dims {
                    return Err(field(
                        at(name),
                        format!("has {} values but `axes` has {dims}", values.len()),
                    ));
                }
                if values.iter().any(|v| !v.is_finite()) {
                    return Err(field(at(name), "has a non-finite value"));
                }
            }
            if goal.spread.iter().any(|&s| s < 0.0) {
                return Err(field(at("spread"), "has a negative value"));
            }
            if goal.members == 0 {
                return Err(field(
                    at("members"),
                    "is 0; a subgoal has at least one segment",
                ));
            }
        }
        let t = &self.transitions;
        check_distribution("transitions.start", &t.start, n)?;
        if t.matrix.len() != n {
            return Err(field(
                "transitions.matrix",
                format!("has {} rows but there are {n} subgoals", t.matrix.len()),
            ));
        }
        for (i, row) in t.matrix.iter().enumerate() {
            check_distribution(&format!("transitions.matrix[{i}]"), row, n)?;
        }
        let mut seen = vec![false; n];
        for &c in &t.sequence {
            match seen.get_mut(c) {
                None => {
                    return Err(field(
                        "transitions.sequence",
                        format!("names cluster {c} but there are {n} subgoals"),
                    ));
                }
                Some(true) => {
                    return Err(field(
                        "transitions.sequence",
                        format!("names cluster {c} twice"),
                    ));
                }
                Some(s) => *s = true,
            }
        }
        if !(0.0..=1.0).contains(&t.probability) {
            return Err(field(
                "transitions.probability",
                format!("is {}; it must lie in [0, 1]", t.probability),
            ));
        }
        Ok(())
    }
}

/// Checks one demonstration's feature slice against its segment count and for finite values.
fn check_features(
    demonstration: usize,
    features: &[f64],
    segments: usize,
    dims: usize,
) -> Result<(), SubgoalsError> {
    if features.len() != segments * dims {
        return Err(SubgoalsError::Shape {
            demonstration,
            values: features.len(),
            segments,
            axes: dims,
        });
    }
    match features.iter().position(|x| !x.is_finite()) {
        Some(at) => Err(SubgoalsError::NonFinite {
            demonstration,
            segment: at / dims,
            axis: at % dims,
        }),
        None => Ok(()),
    }
}

/// A [`SubgoalsError::Field`], shorter to write.
fn field(name: impl Into<String>, problem: impl Into<String>) -> SubgoalsError {
    SubgoalsError::Field {
        field: name.into(),
        problem: problem.into(),
    }
}

/// Checks a probability vector read from a file: length, range, and sum 1 or all zero.
fn check_distribution(name: &str, values: &[f64], n: usize) -> Result<(), SubgoalsError> {
    if values.len() != n {
        return Err(field(
            name,
            format!("has {} values but there are {n} subgoals", values.len()),
        ));
    }
    if let Some(bad) = values.iter().find(|p| !(0.0..=1.0).contains(*p)) {
        return Err(field(
            name,
            format!("has {bad}; probabilities lie in [0, 1]"),
        ));
    }
    let sum: f64 = values.iter().sum();
    if sum != 0.0 && (sum - 1.0).abs() > SUM_TOLERANCE {
        return Err(field(name, format!("sums to {sum}, not 1 (or 0)")));
    }
    Ok(())
}

/// Counts as shares of their total, all 0 when the total is.
fn shares(counts: &[usize]) -> Vec<f64> {
    let total: usize = counts.iter().sum();
    counts
        .iter()
        .map(|&c| {
            if total == 0 {
                0.0
            } else {
                c as f64 / total as f64
            }
        })
        .collect()
}

/// The probability of a sequence; 0 for an empty one, since it follows no demonstration.
fn sequence_probability(start: &[f64], matrix: &[Vec<f64>], sequence: &[usize]) -> f64 {
    match sequence.first() {
        None => 0.0,
        Some(&first) => sequence
            .windows(2)
            .fold(start[first], |p, step| p * matrix[step[0]][step[1]]),
    }
}

/// The score of a partial ordering: fewer zero factors first, then the larger product of the
/// non-zero ones (the limit of vanishing additive smoothing).
#[derive(Debug, Clone, Copy)]
struct Score {
    zeros: u32,
    product: f64,
}

impl Score {
    const ONE: Score = Score {
        zeros: 0,
        product: 1.0,
    };

    fn times(self, p: f64) -> Score {
        if p > 0.0 {
            Score {
                zeros: self.zeros,
                product: self.product * p,
            }
        } else {
            Score {
                zeros: self.zeros + 1,
                product: self.product,
            }
        }
    }

    /// Strictly better, beyond rounding: ties keep the earlier (lower-numbered) candidate.
    fn beats(self, other: Score) -> bool {
        self.zeros < other.zeros
            || (self.zeros == other.zeros && self.product > other.product * (1.0 + TIE))
    }
}

/// The best of `candidates` (ascending) by `score`, the lowest on ties.
fn best_of(
    candidates: impl Iterator<Item = usize>,
    score: impl Fn(usize) -> Score,
) -> (Score, usize) {
    let mut best: Option<(Score, usize)> = None;
    for c in candidates {
        let s = score(c);
        if best.is_none_or(|(b, _)| s.beats(b)) {
            best = Some((s, c));
        }
    }
    best.unwrap_or((Score::ONE, 0))
}

/// The ordering of all clusters maximising `start · Π matrix` (module documentation).
fn most_probable_sequence(start: &[f64], matrix: &[Vec<f64>]) -> Vec<usize> {
    let n = start.len();
    if n == 0 {
        return Vec::new();
    }
    if n > EXACT_MAX_CLUSTERS {
        return greedy_sequence(start, matrix);
    }
    // best[mask * n + v]: the best path that starts at v (in mask) and visits exactly mask.
    let full = (1usize << n) - 1;
    let mut best = vec![Score::ONE; (full + 1) * n];
    let members = |mask: usize| (0..n).filter(move |&u| mask & (1 << u) != 0);
    let step = |best: &[Score], rest: usize, v: usize| {
        best_of(members(rest), |u| best[rest * n + u].times(matrix[v][u]))
    };
    for mask in 1..=full {
        if mask.is_power_of_two() {
            continue;
        }
        for v in members(mask) {
            best[mask * n + v] = step(&best, mask & !(1 << v), v).0;
        }
    }
    let (_, mut v) = best_of(0..n, |v| best[full * n + v].times(start[v]));
    let mut sequence = vec![v];
    let mut mask = full;
    while mask != 1 << v {
        mask &= !(1 << v);
        v = step(&best, mask, v).1;
        sequence.push(v);
    }
    sequence
}

/// Beyond [`EXACT_MAX_CLUSTERS`]: the most probable start, then always the most probable
/// unvisited successor (lowest number on ties); not optimal, but O(n²).
fn greedy_sequence(start: &[f64], matrix: &[Vec<f64>]) -> Vec<usize> {
    let n = start.len();
    let mut visited = vec![false; n];
    let (_, mut v) = best_of(0..n, |c| Score::ONE.times(start[c]));
    let mut sequence = Vec::with_capacity(n);
    loop {
        visited[v] = true;
        sequence.push(v);
        if sequence.len() == n {
            return sequence;
        }
        v = best_of((0..n).filter(|&u| !visited[u]), |u| {
            Score::ONE.times(matrix[v][u])
        })
        .1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn axes(names: &[&str]) -> Vec<String> {
        names.iter().map(|s| s.to_string()).collect()
    }

    fn demo(features: &[f64], labels: &[i64]) -> Demonstration {
        Demonstration {
            features: features.to_vec(),
            labels: labels.to_vec(),
        }
    }

    /// Two demonstrations, worked by hand. Features are 1-D positions.
    /// - A: labels 0, 0, 1, -1, 2 → visits 0, 1, 2 (the repeat of 0 collapses, noise skipped)
    /// - B: labels 1, 0, 2, -1, 2, 1 → visits 1, 0, 2, 1 (2, noise, 2 is one visit)
    ///
    /// start: A starts at 0, B at 1 → [0.5, 0.5, 0].
    /// transitions: 0→1 (A), 1→2 (A), 1→0 (B), 0→2 (B), 2→1 (B):
    ///   row 0: to 1 once, to 2 once → [0, 0.5, 0.5]
    ///   row 1: to 2 once, to 0 once → [0.5, 0, 0.5]
    ///   row 2: to 1 once → [0, 1, 0]
    /// orderings: 0,1,2 = .5·.5·.5 = .125; 0,2,1 = .5·.5·1 = .25; 1,0,2 = .5·.5·.5 = .125;
    ///   1,2,0 = .5·.5·0 = 0; 2,… = 0 (start) → best 0, 2, 1 with 0.25.
    #[test]
    fn two_demonstrations_by_hand() {
        let a = demo(&[1.0, 1.2, 5.0, 9.0, 10.0], &[0, 0, 1, -1, 2]);
        let b = demo(&[5.4, 1.4, 10.5, 3.0, 11.5, 5.2], &[1, 0, 2, -1, 2, 1]);
        let s = Subgoals::from_labelled(axes(&["px"]), &[a, b]).unwrap();
        assert_eq!(s.demonstrations, 2);
        assert_eq!(s.noise, 2);
        assert_eq!(s.subgoals.len(), 3);
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        // cluster 0: 1.0, 1.2, 1.4 → mean 1.2, variance (0.04 + 0 + 0.04) / 3
        assert_eq!(s.subgoals[0].members, 3);
        assert!(close(s.subgoals[0].centre[0], 1.2));
        assert!(close(s.subgoals[0].spread[0], (0.08f64 / 3.0).sqrt()));
        // cluster 1: 5.0, 5.4, 5.2 → mean 5.2; cluster 2: 10, 10.5, 11.5 → mean 32/3
        assert!(close(s.subgoals[1].centre[0], 5.2));
        assert_eq!(s.subgoals[2].members, 3);
        assert!(close(s.subgoals[2].centre[0], 32.0 / 3.0));
        let m: f64 = 32.0 / 3.0;
        let var =
            ((10.0 - m) * (10.0 - m) + (10.5 - m) * (10.5 - m) + (11.5 - m) * (11.5 - m)) / 3.0;
        assert!(close(s.subgoals[2].spread[0], var.sqrt()));
        let t = &s.transitions;
        assert_eq!(t.start, vec![0.5, 0.5, 0.0]);
        assert_eq!(
            t.matrix,
            vec![
                vec![0.0, 0.5, 0.5],
                vec![0.5, 0.0, 0.5],
                vec![0.0, 1.0, 0.0]
            ]
        );
        assert_eq!(t.sequence, vec![0, 2, 1]);
        assert_eq!(t.probability, 0.25);
        assert_eq!(
            s.ordered_centres(),
            vec![
                &s.subgoals[0].centre[..],
                &s.subgoals[2].centre[..],
                &s.subgoals[1].centre[..]
            ]
        );
        s.validate().unwrap();
    }

    /// A tie: 0,1,2 and 0,2,1 both have probability 0.5; the lower numbers come first.
    #[test]
    fn ties_go_to_lower_cluster_numbers() {
        let one = demo(&[0.0, 1.0, 2.0], &[0, 1, 2]);
        let two = demo(&[0.0, 2.0, 1.0, 2.0], &[0, 2, 1, 2]);
        let s = Subgoals::from_labelled(axes(&["x"]), &[one, two]).unwrap();
        assert_eq!(s.transitions.start, vec![1.0, 0.0, 0.0]);
        assert_eq!(
            s.transitions.matrix,
            vec![
                vec![0.0, 0.5, 0.5],
                vec![0.0, 0.0, 1.0],
                vec![0.0, 1.0, 0.0]
            ]
        );
        assert_eq!(s.transitions.sequence, vec![0, 1, 2]);
        assert_eq!(s.transitions.probability, 0.5);
    }

    /// Demonstrations that branch (0→1→3 or 0→2→3): no ordering of all four has a non-zero
    /// probability, so the one with fewest zero factors and then the best rest wins.
    #[test]
    fn branching_demonstrations_still_give_an_order() {
        let one = demo(&[0.0, 1.0, 3.0], &[0, 1, 3]);
        let two = demo(&[0.0, 2.0, 3.0], &[0, 2, 3]);
        let three = demo(&[0.0, 2.0, 3.0], &[0, 2, 3]);
        let s = Subgoals::from_labelled(axes(&["x"]), &[one, two, three]).unwrap();
        // 0,2,3,1: 1 · 2/3 · 1 · 0 → one zero, rest 2/3; 0,1,3,2: one zero, rest 1/3;
        // 0,1,2,3 and 0,2,1,3: one zero each, rest 1/3 and 2/3 → 0,2,1,3 ties 0,2,3,1; lower
        // numbers first gives 0,2,1,3.
        assert_eq!(s.transitions.sequence, vec![0, 2, 1, 3]);
        assert_eq!(s.transitions.probability, 0.0);
        assert_eq!(s.transitions.matrix[3], vec![0.0; 4]);
    }

    #[test]
    fn empty_and_all_noise_inputs() {
        for demos in [
            vec![],
            vec![demo(&[], &[])],
            vec![demo(&[1.0, 2.0, 3.0, 4.0], &[-1, -1])],
        ] {
            let s = Subgoals::from_labelled(axes(&["x", "y"]), &demos).unwrap();
            assert!(s.subgoals.is_empty());
            assert!(s.transitions.start.is_empty());
            assert!(s.transitions.matrix.is_empty());
            assert!(s.transitions.sequence.is_empty());
            assert_eq!(s.transitions.probability, 0.0);
            assert!(s.ordered_centres().is_empty());
            let text = s.to_toml().unwrap();
            assert_eq!(Subgoals::from_toml_str(&text).unwrap(), s, "{text}");
        }
        let s =
            Subgoals::from_labelled(axes(&["x", "y"]), &[demo(&[1.0, 2.0, 3.0, 4.0], &[-1, -1])])
                .unwrap();
        assert_eq!((s.demonstrations, s.noise), (1, 2));
    }

    #[test]
    fn bad_demonstrations_are_errors() {
        let err = |axes_: &[&str], demos: &[Demonstration]| {
            Subgoals::from_labelled(axes(axes_), demos).unwrap_err()
        };
        assert!(matches!(err(&[], &[]), SubgoalsError::NoAxes));
        assert!(matches!(
            err(
                &["x", "y"],
                &[demo(&[0.0, 0.0], &[0]), demo(&[1.0, 2.0, 3.0], &[0])]
            ),
            SubgoalsError::Shape {
                demonstration: 1,
                values: 3,
                segments: 1,
                axes: 2
            }
        ));
        assert!(matches!(
            err(&["x", "y"], &[demo(&[0.0, 0.0, 1.0, f64::NAN], &[0, 0])]),
            SubgoalsError::NonFinite {
                demonstration: 0,
                segment: 1,
                axis: 1
            }
        ));
        assert!(matches!(
            err(&["x"], &[demo(&[0.0, 1.0], &[0, -2])]),
            SubgoalsError::BadLabel {
                demonstration: 0,
                segment: 1,
                label: -2
            }
        ));
        assert!(matches!(
            err(&["x"], &[demo(&[0.0, 1.0], &[0, 2])]),
            SubgoalsError::MissingCluster {
                missing: 1,
                highest: 2
            }
        ));
        assert!(matches!(
            err(&["x"], &[demo(&[0.0, 1.0], &[i64::MAX, 0])]),
            SubgoalsError::MissingCluster { missing: 1, highest } if highest == i64::MAX as u64
        ));
        let message = err(&["x"], &[demo(&[0.0, 1.0], &[0, 2])]).to_string();
        assert!(message.contains("label 1"), "{message}");
    }

    #[test]
    fn from_end_points_clusters_then_counts() {
        // Three demonstrations reach three places (around 0, 10, 20 on x) in the order
        // 10, 0, 20, with a stray segment in one; eps 1 and min_samples 2.
        let a = vec![10.0, 0.0, 0.1, 0.0, 20.0, 0.0];
        let b = vec![10.2, 0.1, 0.3, -0.1, 55.0, 5.0, 19.8, 0.2];
        let c = vec![9.9, -0.2, -0.1, 0.1, 20.1, -0.1];
        let s = Subgoals::from_end_points(axes(&["px", "py"]), &[a, b, c], 1.0, 2).unwrap();
        // DBSCAN numbers clusters by first point: 10 → 0, 0 → 1, 20 → 2; 55 is noise.
        assert_eq!(s.noise, 1);
        assert_eq!(
            s.subgoals.iter().map(|g| g.members).collect::<Vec<_>>(),
            vec![3, 3, 3]
        );
        assert_eq!(s.transitions.start, vec![1.0, 0.0, 0.0]);
        assert_eq!(s.transitions.sequence, vec![0, 1, 2]);
        assert_eq!(s.transitions.probability, 1.0);
        let centres = s.ordered_centres();
        assert!((centres[0][0] - (10.0 + 10.2 + 9.9) / 3.0).abs() < 1e-12);
        assert!((centres[2][1] - (0.0 + 0.2 - 0.1) / 3.0).abs() < 1e-12);
        assert!(matches!(
            Subgoals::from_end_points(axes(&["px", "py"]), &[vec![1.0]], 1.0, 2),
            Err(SubgoalsError::Shape {
                demonstration: 0,
                ..
            })
        ));
        assert!(matches!(
            Subgoals::from_end_points(axes(&["px"]), &[vec![1.0]], -1.0, 2),
            Err(SubgoalsError::Dbscan(DbscanError::BadEps(_)))
        ));
    }

    /// Every permutation by brute force, to check Held–Karp (ties included: lexicographically
    /// first among the best, scores as `Score` ranks them).
    #[test]
    fn held_karp_matches_all_permutations() {
        fn permutations(n: usize) -> Vec<Vec<usize>> {
            if n == 0 {
                return vec![vec![]];
            }
            let mut out = Vec::new();
            for p in permutations(n - 1) {
                for at in 0..=p.len() {
                    let mut q = p.clone();
                    q.insert(at, n - 1);
                    out.push(q);
                }
            }
            out.sort();
            out
        }
        let mut seed = 12345u64;
        let mut next = move |below: u64| {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 33) % below
        };
        for trial in 0..200 {
            let n = 1 + trial % 7;
            // Small integer counts, many zeros, so ties and zero factors are common.
            let start = shares(&(0..n).map(|_| next(3) as usize).collect::<Vec<_>>());
            let matrix: Vec<Vec<f64>> = (0..n)
                .map(|i| {
                    let row: Vec<usize> = (0..n)
                        .map(|j| if i == j { 0 } else { next(3) as usize })
                        .collect();
                    shares(&row)
                })
                .collect();
            let score = |seq: &[usize]| {
                seq.windows(2)
                    .fold(Score::ONE.times(start[seq[0]]), |s, w| {
                        s.times(matrix[w[0]][w[1]])
                    })
            };
            let mut expected: Option<(Score, Vec<usize>)> = None;
            for p in permutations(n) {
                let s = score(&p);
                if expected.as_ref().is_none_or(|(b, _)| s.beats(*b)) {
                    expected = Some((s, p));
                }
            }
            let (_, expected) = expected.unwrap();
            assert_eq!(
                most_probable_sequence(&start, &matrix),
                expected,
                "trial {trial}"
            );
        }
    }

    #[test]
    fn many_clusters_go_greedy() {
        // 20 clusters always visited in the order 19, 18, ..., 0.
        let n = 20usize;
        let labels: Vec<i64> = (0..n as i64).rev().collect();
        let features: Vec<f64> = labels.iter().map(|&l| l as f64).collect();
        let s = Subgoals::from_labelled(axes(&["x"]), &[demo(&features, &labels)]).unwrap();
        assert_eq!(s.transitions.sequence, (0..n).rev().collect::<Vec<_>>());
        assert_eq!(s.transitions.probability, 1.0);
        // Exactly at the limit the DP is used and agrees.
        let labels: Vec<i64> = (0..EXACT_MAX_CLUSTERS as i64).rev().collect();
        let features: Vec<f64> = labels.iter().map(|&l| l as f64).collect();
        let s = Subgoals::from_labelled(axes(&["x"]), &[demo(&features, &labels)]).unwrap();
        assert_eq!(
            s.transitions.sequence,
            (0..EXACT_MAX_CLUSTERS).rev().collect::<Vec<_>>()
        );
    }

    #[test]
    fn toml_round_trip_and_layout() {
        let a = demo(&[0.0, 0.0, 0.0, 1.0, 0.5, 0.25], &[0, 1]);
        let b = demo(&[0.1, 0.0, 0.0, 1.0, 0.4, 0.25], &[0, 1]);
        let s = Subgoals::from_labelled(axes(&["px", "py", "pz"]), &[a, b]).unwrap();
        let text = s.to_toml().unwrap();
        assert!(text.starts_with("# segflow subgoals"), "{text}");
        assert!(text.contains("[[subgoal]]"), "{text}");
        assert!(text.contains("[transitions]"), "{text}");
        assert!(text.contains("axes = [\"px\", \"py\", \"pz\"]"), "{text}");
        assert_eq!(Subgoals::from_toml_str(&text).unwrap(), s);
    }

    fn file_error(text: &str) -> String {
        Subgoals::from_toml_str(text).unwrap_err().to_string()
    }

    const GOOD: &str = r#"
axes = ["px", "py"]
demonstrations = 2
noise = 0

[[subgoal]]
cluster = 0
centre = [0.0, 0.0]
spread = [0.1, 0.1]
members = 2

[[subgoal]]
cluster = 1
centre = [1.0, 0.0]
spread = [0.0, 0.0]
members = 2

[transitions]
start = [1.0, 0.0]
matrix = [[0.0, 1.0], [0.0, 0.0]]
sequence = [0, 1]
probability = 1.0
"#;

    #[test]
    fn reading_names_the_bad_field() {
        let good = Subgoals::from_toml_str(GOOD).unwrap();
        assert_eq!(
            good.ordered_centres(),
            vec![&[0.0, 0.0][..], &[1.0, 0.0][..]]
        );
        // A subset of clusters is accepted in the sequence.
        assert!(
            Subgoals::from_toml_str(&GOOD.replace("sequence = [0, 1]", "sequence = [1]")).is_ok()
        );
        let cases = [
            ("demonstrations = 2\n", "", "demonstrations"),
            ("centre = [1.0, 0.0]", "centre = [1.0]", "subgoal[1].centre"),
            (
                "spread = [0.1, 0.1]",
                "spread = [0.1, -0.1]",
                "subgoal[0].spread",
            ),
            ("cluster = 1", "cluster = 3", "subgoal[1].cluster"),
            (
                "members = 2\n\n[transitions]",
                "members = 0\n\n[transitions]",
                "subgoal[1].members",
            ),
            ("start = [1.0, 0.0]", "start = [1.0]", "transitions.start"),
            (
                "start = [1.0, 0.0]",
                "start = [0.5, 0.0]",
                "transitions.start",
            ),
            (
                "[[0.0, 1.0], [0.0, 0.0]]",
                "[[0.0, 1.0]]",
                "transitions.matrix",
            ),
            (
                "[[0.0, 1.0], [0.0, 0.0]]",
                "[[0.0, 1.0], [0.0, 1.5]]",
                "transitions.matrix[1]",
            ),
            (
                "sequence = [0, 1]",
                "sequence = [0, 0]",
                "transitions.sequence",
            ),
            (
                "sequence = [0, 1]",
                "sequence = [0, 2]",
                "transitions.sequence",
            ),
            (
                "probability = 1.0",
                "probability = 2.0",
                "transitions.probability",
            ),
            ("axes = [\"px\", \"py\"]", "axes = []", "axes"),
            (
                "members = 2\n\n[[subgoal]]",
                "members = \"two\"\n\n[[subgoal]]",
                "members",
            ),
            ("noise = 0", "noise = 0\ncolour = 1", "colour"),
        ];
        for (from, to, name) in cases {
            let text = GOOD.replacen(from, to, 1);
            assert_ne!(text, GOOD, "{from}");
            let message = file_error(&text);
            assert!(message.contains(name), "{name}: {message}");
        }
        assert!(file_error("this is not toml").contains("subgoals file"));
    }
}
