//! Scoring detected change points against ground truth, by the two papers' protocols.
//!
//! - Paper 000 §III-A, Fig. 9 ([`score_points`]): a labelled point is detected when a change
//!   point falls in its window; further change points in the same window, and change points
//!   outside every window, are false positives. Detection rate per point, false positives per
//!   labelled point, precision, recall and F-score follow.
//! - Paper 001 §4.2, Fig. 3 ([`score_cues`]): for cue i, the change point nearest the main beep
//!   c_i4 within [c_i3, (c_i4 + c_(i+1),1)/2] gives the timing error (none there: undetected);
//!   the borders within [c_i3, (c_i4 + c_(i+1),3)/2] are counted. The last cue's windows end
//!   halfway to the end of the trial.

use crate::dataset::{Cue, Point};

/// One trial scored by paper 000's protocol.
#[derive(Debug, Clone, PartialEq)]
pub struct PointScore {
    /// Per labelled point, in order: whether a change point fell in its window.
    pub detected: Vec<bool>,
    /// Change points that detected nothing (extra in a window, or outside every window).
    pub false_positives: usize,
}

impl PointScore {
    /// Labelled points detected.
    pub fn true_positives(&self) -> usize {
        self.detected.iter().filter(|d| **d).count()
    }
}

/// Scores change points `detections` (trial times, s) against `points`. A change point inside
/// several windows detects the earliest-starting one not yet detected.
pub fn score_points(points: &[Point], detections: &[f64]) -> PointScore {
    let mut detected = vec![false; points.len()];
    let mut order: Vec<usize> = (0..points.len()).collect();
    order.sort_by(|&a, &b| {
        (points[a].t - points[a].before).total_cmp(&(points[b].t - points[b].before))
    });
    let mut sorted = detections.to_vec();
    sorted.sort_by(f64::total_cmp);
    let mut false_positives = 0;
    for &t in &sorted {
        let hit = order.iter().copied().find(|&k| {
            let p = &points[k];
            !detected[k] && t >= p.t - p.before && t <= p.t + p.after
        });
        match hit {
            Some(k) => detected[k] = true,
            None => false_positives += 1,
        }
    }
    PointScore {
        detected,
        false_positives,
    }
}

/// Paper 000's summary of several trials with the same labelled points.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PointSummary {
    /// Per labelled point: the fraction of trials in which it was detected.
    pub detection_rate: Vec<f64>,
    /// False positives per labelled point (paper 000: "per the number of segmentation points").
    pub false_positives_per_point: f64,
    /// Detected points / all detections.
    pub precision: f64,
    /// Detected points / labelled points.
    pub recall: f64,
    /// Harmonic mean of precision and recall.
    pub f_score: f64,
}

/// Pools trial scores: counts are summed over trials, then the rates taken.
pub fn summarise_points(scores: &[PointScore]) -> PointSummary {
    let points = scores.iter().map(|s| s.detected.len()).max().unwrap_or(0);
    let detection_rate = (0..points)
        .map(|k| {
            let (hit, seen) =
                scores
                    .iter()
                    .fold((0usize, 0usize), |(h, n), s| match s.detected.get(k) {
                        Some(&d) => (h + usize::from(d), n + 1),
                        None => (h, n),
                    });
            ratio(hit, seen)
        })
        .collect();
    let labelled: usize = scores.iter().map(|s| s.detected.len()).sum();
    let tp: usize = scores.iter().map(PointScore::true_positives).sum();
    let fp: usize = scores.iter().map(|s| s.false_positives).sum();
    let precision = ratio(tp, tp + fp);
    let recall = ratio(tp, labelled);
    let f_score = if precision + recall > 0.0 {
        2.0 * precision * recall / (precision + recall)
    } else {
        0.0
    };
    PointSummary {
        detection_rate,
        false_positives_per_point: ratio(fp, labelled),
        precision,
        recall,
        f_score,
    }
}

fn ratio(a: usize, b: usize) -> f64 {
    if b == 0 { 0.0 } else { a as f64 / b as f64 }
}

/// One cue scored by paper 001's protocol.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CueScore {
    /// The cue's name.
    pub name: String,
    /// |change point − c_i4| for the nearest change point in the timing window, s; `None`
    /// when the window holds none (the cue is undetected).
    pub timing_error: Option<f64>,
    /// Change points in the wider window.
    pub borders: usize,
}

/// Scores change points against the cues of a trial that ends at `end` (s).
pub fn score_cues(cues: &[Cue], detections: &[f64], end: f64) -> Vec<CueScore> {
    cues.iter()
        .enumerate()
        .map(|(i, cue)| {
            let [_, _, c3, c4] = cue.beeps;
            let (next1, next3) = cues
                .get(i + 1)
                .map_or((end, end), |n| (n.beeps[0], n.beeps[2]));
            let timing = (c3, (c4 + next1) / 2.0);
            let count = (c3, (c4 + next3) / 2.0);
            let timing_error = detections
                .iter()
                .filter(|&&t| t >= timing.0 && t <= timing.1)
                .map(|t| (t - c4).abs())
                .min_by(f64::total_cmp);
            let borders = detections
                .iter()
                .filter(|&&t| t >= count.0 && t <= count.1)
                .count();
            CueScore {
                name: cue.name.clone(),
                timing_error,
                borders,
            }
        })
        .collect()
}

/// Paper 001's summary of one cue over trials (Figs. 4 and 5).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CueSummary {
    /// The cue's name.
    pub name: String,
    /// Mean timing error over the trials in which it was detected, s (`None`: never).
    pub mean_timing_error: Option<f64>,
    /// Mean number of borders in its window.
    pub mean_borders: f64,
    /// Fraction of trials in which it went undetected.
    pub undetected: f64,
}

/// Pools per-trial cue scores cue by cue (cues matched by position).
pub fn summarise_cues(trials: &[Vec<CueScore>]) -> Vec<CueSummary> {
    let cues = trials.iter().map(Vec::len).max().unwrap_or(0);
    (0..cues)
        .map(|k| {
            let scores: Vec<&CueScore> = trials.iter().filter_map(|t| t.get(k)).collect();
            let errors: Vec<f64> = scores.iter().filter_map(|s| s.timing_error).collect();
            CueSummary {
                name: scores[0].name.clone(),
                mean_timing_error: (!errors.is_empty())
                    .then(|| errors.iter().sum::<f64>() / errors.len() as f64),
                mean_borders: scores.iter().map(|s| s.borders as f64).sum::<f64>()
                    / scores.len() as f64,
                undetected: ratio(
                    scores.iter().filter(|s| s.timing_error.is_none()).count(),
                    scores.len(),
                ),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(t: f64, w: f64) -> Point {
        Point {
            name: format!("p{t}"),
            t,
            before: w,
            after: w,
        }
    }

    #[test]
    fn paper_000_counts_one_hit_per_window_and_everything_else_as_false_positives() {
        let points = [point(1.0, 0.04), point(2.0, 0.04), point(3.0, 0.1)];
        // Two in the first window (one is a false positive), none in the second, one at the
        // edge of the third, one far away.
        let s = score_points(&points, &[5.0, 0.97, 1.02, 3.1]);
        assert_eq!(s.detected, [true, false, true]);
        assert_eq!(s.false_positives, 2);
        let other = score_points(&points, &[1.0, 2.0, 3.0]);
        let sum = summarise_points(&[s, other]);
        assert_eq!(sum.detection_rate, [1.0, 0.5, 1.0]);
        // 5 of 6 points detected; 2 false positives among 7 detections.
        assert!((sum.recall - 5.0 / 6.0).abs() < 1e-12);
        assert!((sum.precision - 5.0 / 7.0).abs() < 1e-12);
        assert!((sum.false_positives_per_point - 2.0 / 6.0).abs() < 1e-12);
        let f = 2.0 * (5.0 / 7.0) * (5.0 / 6.0) / (5.0 / 7.0 + 5.0 / 6.0);
        assert!((sum.f_score - f).abs() < 1e-12);
        // Nothing detected: zeros, not NaN.
        let none = summarise_points(&[score_points(&points, &[])]);
        assert_eq!((none.precision, none.recall, none.f_score), (0.0, 0.0, 0.0));
    }

    #[test]
    fn overlapping_windows_take_one_detection_each() {
        let points = [point(1.0, 0.1), point(1.1, 0.1)];
        let s = score_points(&points, &[1.05, 1.08]);
        assert_eq!((s.detected, s.false_positives), (vec![true, true], 0));
    }

    #[test]
    fn paper_001_windows_around_each_cue() {
        let cue = |name: &str, c1: f64| Cue {
            name: name.into(),
            beeps: [c1, c1 + 0.3, c1 + 0.6, c1 + 0.9],
        };
        let cues = [cue("a", 1.0), cue("b", 4.0)];
        // Cue a: c3 = 1.6, c4 = 1.9; timing window [1.6, (1.9 + 4.0)/2 = 2.95], count window
        // [1.6, (1.9 + 4.6)/2 = 3.25]. Cue b: c4 = 4.9, windows end at (4.9 + 8)/2 = 6.45.
        let s = score_cues(&cues, &[1.5, 2.2, 3.0, 3.2, 7.0], 8.0);
        assert_eq!(
            s[0].timing_error.map(|e| (e * 1e9).round() / 1e9),
            Some(0.3)
        );
        assert_eq!(s[0].borders, 3);
        assert_eq!((s[1].timing_error, s[1].borders), (None, 0));
        let sum = summarise_cues(&[s.clone(), s]);
        assert_eq!(sum[1].undetected, 1.0);
        assert_eq!(sum[0].mean_borders, 3.0);
    }
}
