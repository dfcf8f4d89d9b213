//! Clustering nodes: they gather the segments of many demonstrations and group them
//! (`cluster.dbscan`: subgoals from where segments end; `cluster.omm`: action classes).
//!
//! What both share is here: from a feature stream, its segmentation (segments, or change
//! points that cut each demonstration) and the demonstrations' spans (port `trials` of
//! `replay.dataset`, else the gaps of the feature stream, else the whole stream), the pieces
//! of the stream that are one segment of one demonstration.

pub mod dbscan;
pub mod omm;

use std::ops::Range;
use std::path::Path;
use std::sync::Arc;

use segflow::message::{Body, Message};
use segflow::prelude::*;

use crate::batch::{check_width, pick_channels};

/// The three inputs of a clustering node, in input-number order.
pub(crate) const FEATURES: usize = 0;
pub(crate) const SEGMENTATION: usize = 1;
pub(crate) const TRIALS: usize = 2;

/// The input ports of a clustering node.
pub(crate) const INPUTS: &[InputPort] = &[
    InputPort::new(
        "input",
        &[MessageKind::Samples],
        "the feature stream the segments are cut from",
    ),
    InputPort::new(
        "segments",
        &[MessageKind::Segments, MessageKind::ChangePoints],
        "the segmentation: segments, or change points that cut each demonstration into segments",
    ),
    InputPort {
        name: "trials",
        accepts: &[MessageKind::Segments],
        multiple: false,
        required: false,
        doc: "the demonstrations' spans (replay.dataset's `trials`); without it the feature stream's gaps separate demonstrations",
    },
];

/// One demonstration's span on the stream's clock (both ends inclusive).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Demonstration {
    pub start_ns: i64,
    pub end_ns: i64,
    /// Still being recorded: `end_ns` is the latest sample so far.
    pub open: bool,
}

/// One segment of one demonstration, and the feature rows inside it.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Piece {
    /// Index into the demonstrations.
    pub demo: usize,
    pub start_ns: i64,
    /// Time of its last sample.
    pub end_ns: i64,
    pub rows: Range<usize>,
    /// Whether it can change no more: its end is a change point, or its demonstration has
    /// ended and the segmentation has moved past it; and its samples have all arrived.
    pub closed: bool,
}

/// Joins every piece with fewer than `min_rows` rows to the shorter of the pieces it touches
/// (same demonstration, no feature row between them), the earlier on a tie, until it is long
/// enough or touches none: the detector's fragments of one action become one segment.
pub(crate) fn merge_short(mut pieces: Vec<Piece>, min_rows: usize) -> Vec<Piece> {
    let touch = |a: &Piece, b: &Piece| a.demo == b.demo && a.rows.end == b.rows.start;
    loop {
        let neighbour = (0..pieces.len()).find_map(|i| {
            if pieces[i].rows.len() >= min_rows {
                return None;
            }
            let before = (i > 0 && touch(&pieces[i - 1], &pieces[i])).then(|| i - 1);
            let after =
                (i + 1 < pieces.len() && touch(&pieces[i], &pieces[i + 1])).then_some(i + 1);
            match (before, after) {
                (Some(b), Some(a)) if pieces[a].rows.len() < pieces[b].rows.len() => Some(i),
                (Some(b), _) => Some(b),
                (None, Some(_)) => Some(i),
                (None, None) => None,
            }
        });
        // `neighbour` is the first of the two pieces to join.
        let Some(first) = neighbour else {
            return pieces;
        };
        let second = pieces.remove(first + 1);
        let joined = &mut pieces[first];
        joined.end_ns = second.end_ns;
        joined.rows = joined.rows.start..second.rows.end;
        joined.closed &= second.closed;
    }
}

/// Everything a clustering node has been sent.
#[derive(Debug, Default)]
pub(crate) struct Gathered {
    pub node: String,
    pub stream: String,
    pub channels: Option<Arc<[Channel]>>,
    width: Option<usize>,
    pub times: Vec<i64>,
    /// Row-major feature values.
    pub values: Vec<f64>,
    /// Where the feature stream had gaps: (last time before, first time after).
    gaps: Vec<(i64, i64)>,
    trials: Vec<Demonstration>,
    changes: Vec<i64>,
    segments: Vec<(i64, i64)>,
    /// The latest time the segmentation has spoken of: a demonstration that ended before it
    /// will get no more change points (detectors report in time order).
    reach_ns: i64,
    /// Non-finite feature rows left out.
    pub skipped: u64,
}

impl Gathered {
    /// A gatherer for node `node`.
    pub fn new(node: &str) -> Self {
        Gathered {
            node: node.to_owned(),
            reach_ns: i64::MIN,
            ..Gathered::default()
        }
    }

    /// Keeps what a message says; refuses feature rows out of time order.
    pub fn take(&mut self, input: usize, msg: &Message) -> Result<(), NodeError> {
        match (&msg.body, input) {
            (Body::Samples(s), FEATURES) => {
                check_width(&mut self.width, &self.node, s.channels.len())?;
                if self.channels.is_none() {
                    self.channels = Some(s.channels.clone());
                    self.stream = msg.stream.clone();
                }
                for (t, row) in s.rows() {
                    if let Some(&last) = self.times.last()
                        && t <= last
                    {
                        anyhow::bail!(
                            "node `{}`: feature samples must arrive in time order; one at {t} ns follows one at {last} ns",
                            self.node
                        );
                    }
                    if row.iter().all(|v| v.is_finite()) {
                        self.times.push(t);
                        self.values.extend_from_slice(row);
                    } else {
                        self.skipped += 1;
                    }
                }
            }
            (Body::Gap(g), FEATURES) => self.gaps.push((g.from_ns, g.to_ns)),
            (Body::ChangePoint(c), SEGMENTATION) => {
                self.changes.push(c.t_ns);
                self.reach_ns = self.reach_ns.max(c.t_ns);
            }
            (Body::Segment(s), SEGMENTATION) => {
                self.segments.push((s.start_ns, s.end_ns));
                self.reach_ns = self.reach_ns.max(s.end_ns);
            }
            (Body::Segment(s), TRIALS) => self.trials.push(Demonstration {
                start_ns: s.start_ns,
                end_ns: s.end_ns,
                open: false,
            }),
            _ => {}
        }
        Ok(())
    }

    /// Feature columns, one value per channel.
    pub fn width(&self) -> usize {
        self.width.unwrap_or(0)
    }

    /// The feature values of row `i`.
    pub fn row(&self, i: usize) -> &[f64] {
        let w = self.width();
        &self.values[i * w..(i + 1) * w]
    }

    /// The rows with times in `[from, to]`.
    fn rows_between(&self, from: i64, to: i64) -> Range<usize> {
        self.times.partition_point(|&t| t < from)..self.times.partition_point(|&t| t <= to)
    }

    /// The demonstrations known so far: the trials when they are wired, else the stretches
    /// of the feature stream between gaps; then, until the stream has `ended`, the one being
    /// recorded.
    pub fn demonstrations(&self, ended: bool) -> Vec<Demonstration> {
        let mut demos = self.trials.clone();
        if self.trials.is_empty()
            && let (Some(&first), Some(&last)) = (self.times.first(), self.times.last())
        {
            let mut start = first;
            for &(before, after) in &self.gaps {
                if before >= start && before <= last {
                    demos.push(Demonstration {
                        start_ns: start,
                        end_ns: before,
                        open: false,
                    });
                    start = after;
                }
            }
            if ended {
                demos.push(Demonstration {
                    start_ns: start,
                    end_ns: last,
                    open: false,
                });
                return demos;
            }
        }
        let after = demos.last().map_or(i64::MIN, |d| d.end_ns);
        let pending = self.times.partition_point(|&t| t <= after);
        if !ended
            && let (Some(&start_ns), Some(&end_ns)) = (self.times.get(pending), self.times.last())
        {
            demos.push(Demonstration {
                start_ns,
                end_ns,
                open: true,
            });
        }
        demos
    }

    /// The pieces known so far, in time order: segments are clipped to the demonstration
    /// their start falls in; change points cut each demonstration. A piece without feature
    /// rows is left out (it is counted by [`Gathered::empty_pieces`]).
    pub fn pieces(&self, ended: bool) -> Vec<Piece> {
        self.spans(ended)
            .into_iter()
            .filter(|p| !p.rows.is_empty())
            .collect()
    }

    /// How many segments hold no feature row.
    pub fn empty_pieces(&self, ended: bool) -> usize {
        self.spans(ended)
            .iter()
            .filter(|p| p.rows.is_empty())
            .count()
    }

    fn spans(&self, ended: bool) -> Vec<Piece> {
        let demos = self.demonstrations(ended);
        let latest = self.times.last().copied().unwrap_or(i64::MIN);
        let mut pieces = Vec::new();
        let piece = |demo: usize, start_ns: i64, end_ns: i64, closed: bool| Piece {
            demo,
            start_ns,
            end_ns,
            rows: self.rows_between(start_ns, end_ns),
            closed: closed && (ended || latest >= end_ns),
        };
        if self.segments.is_empty() {
            // A detector may report a change twice, or out of order (BOCPD's half-drop rule).
            let mut changes = self.changes.clone();
            changes.sort_unstable();
            changes.dedup();
            for (d, demo) in demos.iter().enumerate() {
                let mut start = demo.start_ns;
                for &c in changes
                    .iter()
                    .filter(|&&c| c > demo.start_ns && c <= demo.end_ns)
                {
                    pieces.push(piece(d, start, c - 1, true));
                    start = c;
                }
                let told = ended || self.reach_ns > demo.end_ns;
                pieces.push(piece(d, start, demo.end_ns, !demo.open && told));
            }
        } else {
            let mut segments = self.segments.clone();
            segments.sort_unstable();
            for (start, end) in segments {
                let Some(d) = demos
                    .iter()
                    .position(|demo| demo.start_ns <= start && start <= demo.end_ns)
                else {
                    continue;
                };
                let demo = &demos[d];
                let end = if demo.open { end } else { end.min(demo.end_ns) };
                pieces.push(piece(d, start, end, true));
            }
        }
        pieces
    }

    /// The first feature row of demonstration `demo`, if it has one.
    pub fn first_row_of(&self, demo: &Demonstration) -> Option<usize> {
        let range = self.rows_between(demo.start_ns, demo.end_ns);
        (!range.is_empty()).then_some(range.start)
    }

    /// The columns the channel patterns name (all of them when `names` is `None`; see
    /// [`pick_channels`]); an unknown name is an error listing the stream's channels.
    pub fn select(&self, names: Option<&[String]>) -> Result<Vec<usize>, NodeError> {
        let channels = self.channels.as_deref().unwrap_or(&[]);
        let Some(patterns) = names else {
            return Ok((0..channels.len()).collect());
        };
        let names: Vec<&str> = channels.iter().map(|c| c.name.as_str()).collect();
        pick_channels(&names, patterns).map_err(|e| {
            anyhow::anyhow!(
                "node `{}`: parameter `channels`: the stream has {e}",
                self.node
            )
        })
    }
}

/// Writes what a clustering node fitted to `path` (its folder made if missing); errors name
/// the node, `what` and the path.
pub(crate) fn write_file(node: &str, path: &Path, text: &str, what: &str) -> Result<(), NodeError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| anyhow::anyhow!("node `{node}`: cannot create {}: {e}", dir.display()))?;
    }
    std::fs::write(path, text).map_err(|e| {
        anyhow::anyhow!(
            "node `{node}`: cannot write {what} to {}: {e}",
            path.display()
        )
    })
}

#[cfg(test)]
mod tests {
    fn piece(demo: usize, rows: Range<usize>) -> Piece {
        Piece {
            demo,
            start_ns: rows.start as i64 * 10,
            end_ns: rows.end as i64 * 10 - 1,
            rows,
            closed: true,
        }
    }

    #[test]
    fn short_pieces_join_the_shorter_neighbour_within_their_demonstration() {
        let rows = |ps: &[Piece]| ps.iter().map(|p| p.rows.clone()).collect::<Vec<_>>();
        // 1 row between 5 and 3 rows: joins the 3; a 2-row piece alone after a hole stays.
        let merged = merge_short(
            vec![
                piece(0, 0..5),
                piece(0, 5..6),
                piece(0, 6..9),
                piece(0, 12..14),
            ],
            3,
        );
        assert_eq!(rows(&merged), vec![0..5, 5..9, 12..14]);
        assert_eq!((merged[1].start_ns, merged[1].end_ns), (50, 89));
        // A tie goes to the earlier piece; two fragments in a row join each other first.
        let tie = merge_short(vec![piece(0, 0..4), piece(0, 4..5), piece(0, 5..9)], 3);
        assert_eq!(rows(&tie), vec![0..5, 5..9]);
        let fragments = merge_short(vec![piece(0, 0..1), piece(0, 1..2), piece(0, 2..8)], 3);
        assert_eq!(rows(&fragments), vec![0..8]);
        // Pieces of two demonstrations never join, even when their rows touch.
        let apart = merge_short(vec![piece(0, 0..5), piece(1, 5..6)], 3);
        assert_eq!(rows(&apart), vec![0..5, 5..6]);
    }

    use super::*;
    use segflow::Samples;
    use segflow::message::{ChangePoint, Gap, Segment};

    fn samples(times: &[i64]) -> Message {
        Message::new(
            "pose",
            Body::Samples(Samples {
                recv_time_ns: 0,
                channels: vec![Channel::new("x", "m")].into(),
                timestamps_ns: times.to_vec(),
                values: times.iter().map(|&t| t as f64).collect(),
            }),
        )
    }

    fn change(t_ns: i64) -> Message {
        Message::new(
            "pose",
            Body::ChangePoint(ChangePoint {
                t_ns,
                index: 0,
                score: 0.0,
                probability: f64::NAN,
            }),
        )
    }

    fn segment(start_ns: i64, end_ns: i64, label: &str) -> Message {
        Message::new(
            "pose",
            Body::Segment(Segment {
                start_ns,
                end_ns,
                start_index: 0,
                end_index: 0,
                label: label.into(),
            }),
        )
    }

    #[test]
    fn change_points_cut_each_demonstration_and_gaps_separate_them() {
        let mut g = Gathered::new("c");
        g.take(FEATURES, &samples(&[0, 10, 20, 30])).unwrap();
        g.take(
            FEATURES,
            &Message::new(
                "pose",
                Body::Gap(Gap {
                    from_ns: 30,
                    to_ns: 100,
                    reason: String::new(),
                }),
            ),
        )
        .unwrap();
        g.take(FEATURES, &samples(&[100, 110, 120])).unwrap();
        for t in [20, 110] {
            g.take(SEGMENTATION, &change(t)).unwrap();
        }
        // Before the end the last demonstration is still being recorded, and its last
        // piece may grow.
        let open = g.demonstrations(false);
        assert_eq!((open.len(), open[1].open), (2, true));
        let pieces = g.pieces(false);
        assert_eq!(
            pieces.iter().map(|p| p.closed).collect::<Vec<_>>(),
            vec![true, true, true, false]
        );
        let pieces = g.pieces(true);
        let spans: Vec<_> = pieces.iter().map(|p| (p.demo, p.rows.clone())).collect();
        assert_eq!(spans, vec![(0, 0..2), (0, 2..4), (1, 4..5), (1, 5..7)]);
        let second = &g.demonstrations(true)[1];
        assert_eq!(
            (second.start_ns, second.end_ns, second.open),
            (100, 120, false)
        );
    }

    #[test]
    fn segments_are_clipped_to_the_trial_they_start_in() {
        let mut g = Gathered::new("c");
        g.take(FEATURES, &samples(&[0, 10, 20, 30, 40, 50]))
            .unwrap();
        g.take(TRIALS, &segment(0, 20, "a")).unwrap();
        g.take(TRIALS, &segment(30, 50, "b")).unwrap();
        g.take(SEGMENTATION, &segment(0, 30, "x")).unwrap();
        g.take(SEGMENTATION, &segment(40, 50, "y")).unwrap();
        let pieces = g.pieces(true);
        assert_eq!(pieces.len(), 2);
        assert_eq!((pieces[0].demo, pieces[0].rows.clone()), (0, 0..3));
        assert_eq!((pieces[1].demo, pieces[1].rows.clone()), (1, 4..6));
    }

    #[test]
    fn out_of_order_features_are_refused_naming_the_node() {
        let mut g = Gathered::new("omm");
        g.take(FEATURES, &samples(&[0, 10])).unwrap();
        let err = g.take(FEATURES, &samples(&[5])).unwrap_err().to_string();
        assert!(
            err.contains("node `omm`") && err.contains("time order"),
            "{err}"
        );
    }
}
