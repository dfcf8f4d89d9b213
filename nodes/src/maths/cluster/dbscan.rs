//! DBSCAN with scikit-learn's exact semantics, so that labels found here can be checked one for
//! one against `sklearn.cluster.DBSCAN(eps, min_samples).fit(X).labels_` (not merely up to a
//! renaming of the clusters).
//!
//! The semantics, as in scikit-learn 1.x (`_dbscan.py` and `_dbscan_inner.pyx`):
//! - the neighbourhood of a point is every point whose Euclidean distance is `<= eps`, the point
//!   itself included; the test is made on the squared distance, summed over the axes in order,
//!   against `eps * eps`, exactly as sklearn's k-d tree does in its leaves;
//! - a point is core when its neighbourhood holds at least `min_samples` points;
//! - points are scanned in index order; each core point not yet labelled starts the next cluster
//!   (numbered from 0), which is grown completely before the scan goes on; a non-core point
//!   takes the label of the first cluster that reaches it, so a border point within `eps` of two
//!   clusters belongs to the lower-numbered one; everything else is noise ([`NOISE`]).
//!
//! Neighbours are found with `kiddo`'s k-d tree for 1 to [`KD_TREE_MAX_DIMS`] axes and by brute
//! force (O(n²)) beyond. Each point's neighbourhood is searched once, in the tree's storage order
//! (neighbouring queries touch the same leaves, which keeps them in cache); the neighbour lists
//! of core points are kept for growing the clusters, up to a fixed budget of
//! [`KEPT_NEIGHBOURS_MAX`] indices, past which core points are searched again instead. So memory
//! stays bounded where sklearn keeps every neighbourhood and can run out when `eps` is large.

use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// The label of a point that belongs to no cluster; the value sklearn uses, so labels can be
/// compared with its `labels_` as they are.
pub const NOISE: i64 = -1;

/// The largest number of axes searched with a k-d tree. kiddo's tree takes its dimension as a
/// compile-time constant, so each supported count is a separate instantiation; beyond this a k-d
/// tree gains little anyway, and brute force (same results, O(n²) time) is used.
pub const KD_TREE_MAX_DIMS: usize = 6;

/// Coordinates above this magnitude go to brute force: squared differences of such values can
/// overflow to infinity, which kiddo's incremental bounds would turn into NaN; brute force
/// computes sklearn's predicate exactly whatever the values.
const KD_TREE_MAX_MAGNITUDE: f64 = 3.273_390_607_896_142e150; // 2^500

/// How much wider than `eps²` the tree is asked to search. kiddo maintains its distance bound
/// to a tree cell incrementally, which can round a few ulps high; the extra width makes sure no
/// point at (or within rounding of) `eps` is pruned, and every candidate is then tested exactly.
const TREE_RADIUS_SLACK: f64 = 1e-12;

/// How many neighbour indices (4 bytes each) the counting pass may keep for growing clusters:
/// 64 MiB, enough for half a million core points of 30 neighbours; beyond it, core points are
/// searched a second time rather than memory growing without limit.
pub const KEPT_NEIGHBOURS_MAX: usize = 1 << 24;

/// The result of a clustering: one entry per input point, in input order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Dbscan {
    /// The cluster of each point, `0..clusters()`, or [`NOISE`]; identical to sklearn's
    /// `labels_`.
    pub labels: Vec<i64>,
    /// Whether each point is a core point (sklearn's `core_sample_indices_`, as a mask), which
    /// callers use to tell a cluster's dense interior from its fringe.
    pub core: Vec<bool>,
}

impl Dbscan {
    /// The number of clusters found, since labels are numbered without gaps.
    pub fn clusters(&self) -> usize {
        self.labels
            .iter()
            .copied()
            .max()
            .map_or(0, |highest| (highest + 1).max(0) as usize)
    }
}

/// Why [`dbscan`] refused its input; each names the offending value so a caller can report it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DbscanError {
    /// Points need at least one axis.
    #[error("dbscan: dims must be at least 1")]
    ZeroDims,
    /// The flat coordinate slice does not split into whole rows.
    #[error("dbscan: {len} coordinates do not make whole points of {dims} dims")]
    Ragged {
        /// Length of the coordinate slice.
        len: usize,
        /// The number of axes asked for.
        dims: usize,
    },
    /// A coordinate is NaN or infinite, for which distances mean nothing.
    #[error("dbscan: point {point} has the non-finite coordinate {value} on axis {axis}")]
    NonFinite {
        /// Index of the point (row).
        point: usize,
        /// Index of the axis (column).
        axis: usize,
        /// The coordinate itself.
        value: f64,
    },
    /// The radius is NaN, infinite or negative.
    #[error("dbscan: eps must be finite and >= 0, got {0}")]
    BadEps(f64),
    /// With `min_samples` 0 every point, even an isolated one, would be core; sklearn refuses it
    /// too.
    #[error("dbscan: min_samples must be at least 1")]
    ZeroMinSamples,
}

/// Clusters the rows of `points` (row-major, `dims` coordinates per point) with sklearn's DBSCAN
/// semantics (see the module documentation). `eps = 0` is accepted (neighbours are then exact
/// duplicates) although sklearn insists on `eps > 0`. No points give an empty result.
///
/// Agreement with sklearn (its default k-d tree) is exact, ties at `eps` included, except when a
/// squared distance lies within about two ulps above `eps²`: sklearn then accepts or rejects the
/// point depending on its tree's layout (a whole node is accepted when the square root of its
/// farthest squared distance rounds to `<= eps`), while this always rejects it. Such distances
/// do not occur on lattices, and practically never with measured data. For fewer than 12 points
/// sklearn's `algorithm="auto"` switches to brute force, which computes distances as
/// `|x|² - 2x·y + |y|²` and may round ties differently.
pub fn dbscan(
    points: &[f64],
    dims: usize,
    eps: f64,
    min_samples: usize,
) -> Result<Dbscan, DbscanError> {
    if dims == 0 {
        return Err(DbscanError::ZeroDims);
    }
    if !points.len().is_multiple_of(dims) {
        return Err(DbscanError::Ragged {
            len: points.len(),
            dims,
        });
    }
    if !eps.is_finite() || eps < 0.0 {
        return Err(DbscanError::BadEps(eps));
    }
    if min_samples == 0 {
        return Err(DbscanError::ZeroMinSamples);
    }
    if let Some(at) = points.iter().position(|x| !x.is_finite()) {
        return Err(DbscanError::NonFinite {
            point: at / dims,
            axis: at % dims,
            value: points[at],
        });
    }
    Ok(cluster(
        points,
        dims,
        eps * eps,
        min_samples,
        KEPT_NEIGHBOURS_MAX,
    ))
}

/// Picks the neighbour search for validated input and clusters; `budget` is how many neighbour
/// indices may be kept (a parameter so tests can check that it changes nothing).
fn cluster(points: &[f64], dims: usize, eps2: f64, min_samples: usize, budget: usize) -> Dbscan {
    let tree_friendly = points.iter().all(|x| x.abs() <= KD_TREE_MAX_MAGNITUDE);
    let from_tree = match (tree_friendly, dims) {
        (false, _) => None,
        (true, 1) => with_tree::<1>(points, eps2, min_samples, budget),
        (true, 2) => with_tree::<2>(points, eps2, min_samples, budget),
        (true, 3) => with_tree::<3>(points, eps2, min_samples, budget),
        (true, 4) => with_tree::<4>(points, eps2, min_samples, budget),
        (true, 5) => with_tree::<5>(points, eps2, min_samples, budget),
        (true, 6) => with_tree::<6>(points, eps2, min_samples, budget),
        (true, _) => None,
    };
    from_tree.unwrap_or_else(|| {
        let brute = BruteForce { points, dims, eps2 };
        let identity: Vec<usize> = (0..points.len() / dims).collect();
        grow(&brute, &identity, min_samples, budget)
    })
}

/// What the clustering needs from a neighbour search, so the k-d tree and brute force share the
/// same cluster-growing code and so give the same labels. Points are named by the search's own
/// numbering, which may differ from the caller's (see [`grow`]).
trait Neighbours {
    /// Calls `found` with the number of every point within `eps` of point `i` (itself
    /// included), in no particular order.
    fn each(&self, i: usize, found: impl FnMut(usize));
}

/// sklearn's reduced Euclidean distance: squared differences summed over the axes in order, the
/// order fixing the rounding so that ties at `eps` come out as sklearn's do.
fn squared_distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).fold(0.0, |sum, (x, y)| {
        let d = x - y;
        sum + d * d
    })
}

/// Exhaustive search, for many axes or extreme coordinates; numbers points as the caller does.
struct BruteForce<'a> {
    points: &'a [f64],
    dims: usize,
    eps2: f64,
}

impl Neighbours for BruteForce<'_> {
    fn each(&self, i: usize, mut found: impl FnMut(usize)) {
        let row = &self.points[i * self.dims..(i + 1) * self.dims];
        for (j, other) in self.points.chunks_exact(self.dims).enumerate() {
            if squared_distance(row, other) <= self.eps2 {
                found(j);
            }
        }
    }
}

/// kiddo's immutable k-d tree over points of `K` axes, the points renumbered in the order the
/// tree stores them.
struct Tree<const K: usize> {
    rows: Vec<[f64; K]>,
    tree: ImmutableKdTree<f64, K>,
    eps2: f64,
    search: f64,
}

impl<const K: usize> Neighbours for Tree<K> {
    fn each(&self, i: usize, mut found: impl FnMut(usize)) {
        let row = &self.rows[i];
        self.tree
            .query(row)
            .within::<SquaredEuclidean<f64>>(self.search)
            .unsorted()
            .visit(|hit| {
                let j = hit.item as usize;
                if squared_distance(row, &self.rows[j]) <= self.eps2 {
                    found(j);
                }
            });
    }
}

/// Clusters with a k-d tree of `K` axes; `None` if kiddo cannot build one (more points than its
/// `u32` item index holds), in which case the caller falls back to brute force.
///
/// The points are renumbered in the first tree's storage order, which is spatially coherent, and
/// the tree rebuilt on them: consecutive searches then touch the same leaves, and labels, core
/// flags and kept neighbour lists are read near each other instead of all over memory, which
/// more than repays the second build.
fn with_tree<const K: usize>(
    points: &[f64],
    eps2: f64,
    min_samples: usize,
    budget: usize,
) -> Option<Dbscan> {
    let rows: Vec<[f64; K]> = points
        .chunks_exact(K)
        .map(|row| std::array::from_fn(|k| row[k]))
        .collect();
    let n = rows.len();
    if n == 0 {
        return Some(Dbscan {
            labels: Vec::new(),
            core: Vec::new(),
        });
    }
    let first = ImmutableKdTree::<f64, K>::new_from_slice(&rows).ok()?;
    let order: Vec<usize> = first.iter().map(|(item, _)| item as usize).collect();
    let mut seen = vec![false; n];
    let permutation = order.len() == n
        && order
            .iter()
            .all(|&i| i < n && !std::mem::replace(&mut seen[i], true));
    let (rows, tree, order) = if permutation {
        let sorted: Vec<[f64; K]> = order.iter().map(|&i| rows[i]).collect();
        let tree = ImmutableKdTree::<f64, K>::new_from_slice(&sorted).ok()?;
        (sorted, tree, order)
    } else {
        (rows, first, (0..n).collect())
    };
    let search = Tree {
        rows,
        tree,
        eps2,
        search: eps2 + eps2 * TREE_RADIUS_SLACK,
    };
    Some(grow(&search, &order, min_samples, budget))
}

/// sklearn's `dbscan_inner`: marks core points, then grows clusters from them, starting them in
/// the caller's index order. `original[i]` is the caller's index of the search's point `i`.
///
/// A point is labelled when first reached rather than when taken off the stack as sklearn does,
/// and the search numbering changes the order in which a cluster is explored; the labels are the
/// same, since a cluster is exactly the core points connected to its first core point plus the
/// points next to them not taken by an earlier cluster, whatever order they are visited in.
fn grow(search: &impl Neighbours, original: &[usize], min_samples: usize, budget: usize) -> Dbscan {
    let n = original.len();
    // Neighbour lists of core points, as ranges into `kept` (empty: not kept, search again).
    let mut kept: Vec<u32> = Vec::new();
    let mut span = vec![0..0; n];
    let keepable = u32::try_from(n).is_ok();
    let mut core = vec![false; n];
    let mut found: Vec<u32> = Vec::new();
    for i in 0..n {
        let keep = keepable && kept.len() < budget;
        let mut count = 0usize;
        found.clear();
        search.each(i, |j| {
            count += 1;
            if keep {
                found.push(j as u32);
            }
        });
        if count >= min_samples {
            core[i] = true;
            if keep && kept.len() + found.len() <= budget {
                span[i] = kept.len()..kept.len() + found.len();
                kept.extend_from_slice(&found);
            }
        }
    }
    let mut searched = vec![0; n];
    for (i, &o) in original.iter().enumerate() {
        searched[o] = i;
    }
    let mut labels = vec![NOISE; n];
    let mut stack = Vec::new();
    let mut cluster = 0i64;
    for &first in &searched {
        if labels[first] != NOISE || !core[first] {
            continue;
        }
        labels[first] = cluster;
        stack.push(first);
        while let Some(i) = stack.pop() {
            let mut reach = |j: usize| {
                if labels[j] == NOISE {
                    labels[j] = cluster;
                    if core[j] {
                        stack.push(j);
                    }
                }
            };
            if span[i].is_empty() {
                search.each(i, reach);
            } else {
                kept[span[i].clone()]
                    .iter()
                    .for_each(|&j| reach(j as usize));
            }
        }
        cluster += 1;
    }
    let mut out = Dbscan {
        labels: vec![NOISE; n],
        core: vec![false; n],
    };
    for (i, &o) in original.iter().enumerate() {
        out.labels[o] = labels[i];
        out.core[o] = core[i];
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic generator (SplitMix64), so tests need no extra crate.
    struct Mix(u64);

    impl Mix {
        fn next(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }

        fn unit(&mut self) -> f64 {
            (self.next() >> 11) as f64 / (1u64 << 53) as f64
        }

        fn below(&mut self, n: u64) -> u64 {
            self.next() % n
        }
    }

    #[test]
    fn sklearn_documentation_example() {
        let x = [1., 2., 2., 2., 2., 3., 8., 7., 8., 8., 25., 80.];
        let out = dbscan(&x, 2, 3.0, 2).unwrap();
        assert_eq!(out.labels, vec![0, 0, 0, 1, 1, -1]);
        assert_eq!(out.core, vec![true, true, true, true, true, false]);
        assert_eq!(out.clusters(), 2);
    }

    #[test]
    fn a_point_exactly_at_eps_is_a_neighbour() {
        // 3-4-5 triangle: the two points are exactly 5 apart.
        let x = [0., 0., 3., 4.];
        assert_eq!(dbscan(&x, 2, 5.0, 2).unwrap().labels, vec![0, 0]);
        assert_eq!(dbscan(&x, 2, 5.0 - 1e-12, 2).unwrap().labels, vec![-1, -1]);
        // Same in 1-D, and through brute force (7-D).
        assert_eq!(dbscan(&[0., 2.5], 1, 2.5, 2).unwrap().labels, vec![0, 0]);
        let mut seven = vec![0.0; 14];
        seven[7] = 3.0;
        seven[13] = 4.0;
        assert_eq!(dbscan(&seven, 7, 5.0, 2).unwrap().labels, vec![0, 0]);
        assert_eq!(dbscan(&seven, 7, 4.999, 2).unwrap().labels, vec![-1, -1]);
    }

    #[test]
    fn a_border_point_goes_to_the_first_cluster_that_reaches_it() {
        // Run A = 0, 0.25, 0.5, 0.75 and run B = 2.25 .. 3.0 are dense (eps 0.75, min_samples
        // 4); 1.5 is exactly eps from the end of each but has only 3 neighbours, so it is a
        // border point of both, and the scan order decides which cluster keeps it.
        let b_first = [1.5, 3.0, 0.0, 2.5, 0.25, 2.25, 0.5, 2.75, 0.75];
        let out = dbscan(&b_first, 1, 0.75, 4).unwrap();
        let mut core = vec![true; 9];
        core[0] = false;
        assert_eq!(out.core, core);
        // Point 1 (3.0, run B) comes first, so B is cluster 0 and keeps the border.
        assert_eq!(out.labels, vec![0, 0, 1, 0, 1, 0, 1, 0, 1]);
        let a_first = [1.5, 0.0, 3.0, 0.25, 2.5, 0.5, 2.25, 0.75, 2.75];
        let out = dbscan(&a_first, 1, 0.75, 4).unwrap();
        // Now point 1 is 0.0 (run A): A is cluster 0 and keeps the border.
        assert_eq!(out.labels, vec![0, 0, 1, 0, 1, 0, 1, 0, 1]);
    }

    #[test]
    fn degenerate_inputs_that_are_still_valid() {
        assert_eq!(dbscan(&[], 3, 1.0, 2).unwrap().labels, Vec::<i64>::new());
        assert_eq!(dbscan(&[], 9, 1.0, 2).unwrap().clusters(), 0);
        assert_eq!(dbscan(&[1.0, 2.0], 2, 0.5, 1).unwrap().labels, vec![0]);
        assert_eq!(dbscan(&[1.0, 2.0], 2, 0.5, 2).unwrap().labels, vec![-1]);
        // eps = 0: only exact duplicates are neighbours.
        let dup = [1.0, 1.0, 2.0, 1.0, 1.0];
        assert_eq!(
            dbscan(&dup, 1, 0.0, 2).unwrap().labels,
            vec![0, 0, -1, 0, 0]
        );
        // Thousands of identical points (more than a k-d tree bucket holds).
        let same = vec![0.25; 3 * 5000];
        let out = dbscan(&same, 3, 0.0, 5000).unwrap();
        assert!(out.labels.iter().all(|&l| l == 0));
        assert!(
            dbscan(&same, 3, 0.0, 5001)
                .unwrap()
                .labels
                .iter()
                .all(|&l| l == NOISE)
        );
        // Huge coordinates go through brute force and still behave.
        let huge = [1e300, -1e300, 1e300];
        assert_eq!(dbscan(&huge, 1, 1.0, 2).unwrap().labels, vec![0, -1, 0]);
        assert_eq!(dbscan(&huge, 1, 1e308, 2).unwrap().labels, vec![0, 0, 0]);
        // An eps whose square overflows takes everything in.
        let far = [0.0, 1e100, -1e100];
        assert_eq!(dbscan(&far, 1, 1e200, 3).unwrap().labels, vec![0, 0, 0]);
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        let ok = [0.0, 1.0, 2.0, 3.0];
        assert_eq!(dbscan(&ok, 0, 1.0, 2), Err(DbscanError::ZeroDims));
        assert_eq!(
            dbscan(&ok, 3, 1.0, 2),
            Err(DbscanError::Ragged { len: 4, dims: 3 })
        );
        assert_eq!(dbscan(&ok, 2, -0.1, 2), Err(DbscanError::BadEps(-0.1)));
        assert!(matches!(dbscan(&ok, 2, f64::NAN, 2), Err(DbscanError::BadEps(e)) if e.is_nan()));
        assert_eq!(
            dbscan(&ok, 2, f64::INFINITY, 2),
            Err(DbscanError::BadEps(f64::INFINITY))
        );
        assert_eq!(dbscan(&ok, 2, 1.0, 0), Err(DbscanError::ZeroMinSamples));
        let nan = [0.0, 1.0, 2.0, f64::NAN];
        assert!(matches!(
            dbscan(&nan, 2, 1.0, 2),
            Err(DbscanError::NonFinite { point: 1, axis: 1, value }) if value.is_nan()
        ));
        let inf = [0.0, f64::NEG_INFINITY, 2.0, 3.0];
        assert_eq!(
            dbscan(&inf, 2, 1.0, 2),
            Err(DbscanError::NonFinite {
                point: 0,
                axis: 1,
                value: f64::NEG_INFINITY
            })
        );
        let message = dbscan(&inf, 2, 1.0, 2).unwrap_err().to_string();
        assert!(
            message.contains("point 0") && message.contains("axis 1"),
            "{message}"
        );
    }

    /// The tree and brute force must agree exactly, ties at eps included: integer lattices make
    /// many distances exactly eps.
    #[test]
    fn tree_matches_brute_force_on_lattices_and_random_points() {
        let mut mix = Mix(7);
        for case in 0..60 {
            let dims = 1 + case % KD_TREE_MAX_DIMS;
            let n = 20 + mix.below(400) as usize;
            let lattice = case % 2 == 0;
            let points: Vec<f64> = (0..n * dims)
                .map(|_| {
                    if lattice {
                        mix.below(8) as f64
                    } else {
                        mix.unit() * 4.0
                    }
                })
                .collect();
            let eps = if lattice {
                [1.0, 2.0, 3.0, 5.0][case % 4]
            } else {
                0.3 + mix.unit()
            };
            let min_samples = 1 + mix.below(12) as usize;
            let fast = dbscan(&points, dims, eps, min_samples).unwrap();
            let identity: Vec<usize> = (0..n).collect();
            let brute = BruteForce {
                points: &points,
                dims,
                eps2: eps * eps,
            };
            let slow = grow(&brute, &identity, min_samples, KEPT_NEIGHBOURS_MAX);
            assert_eq!(fast, slow, "case {case}: dims {dims}, n {n}, eps {eps}");
            // Keeping no, some or all neighbour lists must not change anything.
            for budget in [0, 1, 50, n] {
                let kept = cluster(&points, dims, eps * eps, min_samples, budget);
                assert_eq!(kept, slow, "case {case}, budget {budget}");
            }
        }
    }

    #[test]
    fn matches_scikit_learn_on_the_fixture() {
        let text = include_str!(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../tests/fixtures/dbscan_sklearn.json"
        ));
        let fixture: serde_json::Value = serde_json::from_str(text).unwrap();
        let cases = fixture["cases"].as_array().unwrap();
        assert!(cases.len() >= 20);
        let numbers = |v: &serde_json::Value| -> Vec<f64> {
            v.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        };
        for case in cases {
            let name = case["name"].as_str().unwrap();
            let dims = case["dims"].as_u64().unwrap() as usize;
            let eps = case["eps"].as_f64().unwrap();
            let min_samples = case["min_samples"].as_u64().unwrap() as usize;
            let points: Vec<f64> = case["points"]
                .as_array()
                .unwrap()
                .iter()
                .flat_map(&numbers)
                .collect();
            let expected: Vec<i64> = case["labels"]
                .as_array()
                .unwrap()
                .iter()
                .map(|l| l.as_i64().unwrap())
                .collect();
            let core: Vec<usize> = case["core_indices"]
                .as_array()
                .unwrap()
                .iter()
                .map(|i| i.as_u64().unwrap() as usize)
                .collect();
            assert_eq!(points.len(), expected.len() * dims, "{name}");
            let out = dbscan(&points, dims, eps, min_samples).unwrap();
            assert_eq!(out.labels, expected, "{name}: labels differ from sklearn's");
            let searched_twice = cluster(&points, dims, eps * eps, min_samples, 0);
            assert_eq!(searched_twice, out, "{name}: keeping no neighbour lists");
            let ours: Vec<usize> = (0..out.core.len()).filter(|&i| out.core[i]).collect();
            assert_eq!(ours, core, "{name}: core points differ from sklearn's");
        }
    }

    /// The size the bench uses, as a sanity check of the k-d tree path at scale (an accidental
    /// O(n²) would make this test take minutes instead of a fraction of a second).
    #[test]
    fn hundred_thousand_points_in_three_dims() {
        let mut mix = Mix(11);
        let points = blobs(&mut mix, 100_000);
        let out = dbscan(&points, 3, 0.5, 10).unwrap();
        assert!(out.clusters() >= 10, "{} clusters", out.clusters());
        let noise = out.labels.iter().filter(|&&l| l == NOISE).count();
        assert!(noise > 1000 && noise < 20_000, "{noise} noise points");
    }

    /// Ten Gaussian blobs (sd 1) in a 100-unit cube plus 10 % uniform noise.
    fn blobs(mix: &mut Mix, n: usize) -> Vec<f64> {
        let centres: Vec<[f64; 3]> = (0..10)
            .map(|_| std::array::from_fn(|_| mix.unit() * 100.0))
            .collect();
        let mut points = Vec::with_capacity(3 * n);
        for i in 0..n {
            if i % 10 == 9 {
                points.extend((0..3).map(|_| mix.unit() * 100.0));
            } else {
                let c = centres[mix.below(10) as usize];
                for axis in c {
                    // Box-Muller.
                    let (u, v) = (mix.unit().max(1e-300), mix.unit());
                    points.push(axis + (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos());
                }
            }
        }
        points
    }
}
