//! Change-point detector nodes: thin adapters over [`crate::maths::changepoint`].

pub mod bocpd;
pub mod fearnhead;
pub mod pelt;
pub mod zvc;

use segflow::message::{Body, ChangePoint, Samples};
use segflow::prelude::*;

pub(crate) use crate::batch::check_width;

/// The samples of a stream kept for offline work. Samples with a non-finite value are left
/// out and counted (a model cannot score them); indices still count them, so reported change
/// points point into the stream as it was sent.
#[derive(Debug, Default)]
pub(crate) struct Recorded {
    pub channels: Option<usize>,
    pub stream: String,
    /// Row-major finite samples.
    pub values: Vec<f64>,
    pub timestamps_ns: Vec<i64>,
    /// Stream index of each kept sample.
    pub indices: Vec<u64>,
    pub seen: u64,
    pub skipped: u64,
    /// Kept-sample positions where the stream had a gap: a run ends there, and nothing is
    /// segmented across it.
    pub breaks: Vec<usize>,
}

impl Recorded {
    /// A gap arrived: the samples after it start a new run.
    pub fn mark_gap(&mut self) {
        let at = self.len();
        if at > 0 && self.breaks.last() != Some(&at) {
            self.breaks.push(at);
        }
    }

    /// The kept samples between gaps, in order; empty runs left out.
    pub fn runs(&self) -> Vec<std::ops::Range<usize>> {
        let mut starts = vec![0];
        starts.extend(&self.breaks);
        starts.push(self.len());
        starts
            .windows(2)
            .filter(|w| w[0] < w[1])
            .map(|w| w[0]..w[1])
            .collect()
    }

    /// Keeps the finite rows of a batch; refuses a change of channel count.
    pub fn push(&mut self, node: &str, stream: &str, s: &Samples) -> Result<(), NodeError> {
        let width = s.channels.len();
        check_width(&mut self.channels, node, width)?;
        if self.stream.is_empty() {
            self.stream = stream.to_owned();
        }
        for (t, row) in s.rows() {
            if row.iter().all(|v| v.is_finite()) {
                self.values.extend_from_slice(row);
                self.timestamps_ns.push(t);
                self.indices.push(self.seen);
            } else {
                self.skipped += 1;
            }
            self.seen += 1;
        }
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.timestamps_ns.len()
    }
}

/// Settings that thin a detector's change points, shared by every detector kind (flattened
/// into its parameters).
#[derive(
    Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub struct ThinParams {
    /// Drop a change point less than this many seconds after the last one kept (or after the
    /// stream's start): no segment is shorter; default 0 (keep all).
    #[serde(default)]
    #[schemars(range(min = 0.0))]
    pub min_segment_s: f64,
    /// Change points each less than this many seconds after the one before are one change
    /// point, dated at the first (the burst a contact makes); default 0 (no merging).
    #[serde(default)]
    #[schemars(range(min = 0.0))]
    pub merge_s: f64,
}

impl ThinParams {
    /// Refuses what the schema cannot say: a NaN or infinite duration.
    pub fn check(&self) -> Result<(), ParamError> {
        check_seconds("min_segment_s", self.min_segment_s, true)?;
        check_seconds("merge_s", self.merge_s, true)
    }
}

/// Refuses a duration `field` = `v` that is NaN, infinite, negative, or 0 unless `zero_ok`:
/// what the schema's ranges do not say (infinity passes a lower bound).
pub(crate) fn check_seconds(field: &str, v: f64, zero_ok: bool) -> Result<(), ParamError> {
    let (ok, expected) = if zero_ok {
        (v >= 0.0, "0 or more")
    } else {
        (v > 0.0, "more than 0")
    };
    if v.is_finite() && ok {
        return Ok(());
    }
    Err(ParamError::field(
        field,
        format!("{v} is not a duration in seconds (finite, {expected})"),
    ))
}

/// Applies [`ThinParams`] to change points in time order; online, so it suits every
/// detector: a change point is decided when it comes.
#[derive(Debug, Clone)]
pub(crate) struct Thinning {
    min_segment_ns: i64,
    merge_ns: i64,
    start_ns: Option<i64>,
    last_kept_ns: Option<i64>,
    last_seen_ns: Option<i64>,
    /// Change points dropped.
    dropped: u64,
}

impl Thinning {
    pub fn new(params: &ThinParams) -> Self {
        Thinning {
            min_segment_ns: (params.min_segment_s * 1e9).round() as i64,
            merge_ns: (params.merge_s * 1e9).round() as i64,
            start_ns: None,
            last_kept_ns: None,
            last_seen_ns: None,
            dropped: 0,
        }
    }

    /// The stream (or a run after a gap) starts at `t_ns`: the first segment is measured
    /// from here, and no burst continues across.
    pub fn start(&mut self, t_ns: i64) {
        self.start_ns = Some(t_ns);
        self.last_kept_ns = None;
        self.last_seen_ns = None;
    }

    /// Whether the change point at `t_ns` is kept.
    pub fn admit(&mut self, t_ns: i64) -> bool {
        let in_burst = self
            .last_seen_ns
            .is_some_and(|seen| t_ns - seen < self.merge_ns);
        self.last_seen_ns = Some(t_ns);
        let since = self.last_kept_ns.or(self.start_ns);
        let too_soon = since.is_some_and(|kept| t_ns - kept < self.min_segment_ns);
        if in_burst || too_soon {
            self.dropped += 1;
            return false;
        }
        self.last_kept_ns = Some(t_ns);
        true
    }

    /// The summary's note on dropped change points.
    pub fn note(&self) -> String {
        if self.dropped == 0 {
            String::new()
        } else {
            format!(
                "; too close to another, dropped: {} (min_segment_s, merge_s)",
                self.dropped
            )
        }
    }
}

/// A change-point message.
pub(crate) fn change(stream: &str, t_ns: i64, index: u64, score: f64, probability: f64) -> Message {
    Message::new(
        stream,
        Body::ChangePoint(ChangePoint {
            t_ns,
            index,
            score,
            probability,
        }),
    )
}

/// The summary's note on left-out samples.
pub(crate) fn skipped_note(skipped: u64) -> String {
    if skipped == 0 {
        String::new()
    } else {
        format!("; {skipped} samples with NaN or infinite values left out")
    }
}

#[cfg(test)]
mod tests {
    use segflow::message::{Body, ChangePoint, Samples};
    use segflow::{BuildContext, Channel, Message, MessageKind, Outputs};

    fn batch(width: usize, rows: usize) -> Message {
        let channels: Vec<Channel> = (0..width)
            .map(|c| Channel::new(format!("c{c}"), ""))
            .collect();
        Message::new(
            "s",
            Body::Samples(Samples {
                recv_time_ns: 0,
                channels: channels.into(),
                timestamps_ns: (0..rows as i64).collect(),
                values: (0..rows * width).map(|i| (i % 7) as f64).collect(),
            }),
        )
    }

    /// A level that steps between 0 and 4 at `at` (s), 6 s long at `rate` Hz, with a
    /// deterministic ripple; in batches of `per_batch` samples.
    fn steps(rate: f64, per_batch: usize, at: &[f64]) -> Vec<Message> {
        let n = (6.0 * rate) as usize;
        let values: Vec<f64> = (0..n)
            .map(|i| {
                let t = i as f64 / rate;
                let level = 4.0 * (at.iter().filter(|s| t >= **s).count() % 2) as f64;
                level + 0.3 * (((i * 7919) % 101) as f64 / 101.0 - 0.5)
            })
            .collect();
        let channels: std::sync::Arc<[Channel]> = vec![Channel::new("x", "")].into();
        (0..n)
            .step_by(per_batch)
            .map(|start| {
                let end = (start + per_batch).min(n);
                Message::new(
                    "s",
                    Body::Samples(Samples {
                        recv_time_ns: 0,
                        channels: channels.clone(),
                        timestamps_ns: (start..end)
                            .map(|i| (i as f64 / rate * 1e9).round() as i64)
                            .collect(),
                        values: values[start..end].to_vec(),
                    }),
                )
            })
            .collect()
    }

    /// A detector node `det` of the registry, with outputs that collect.
    fn detector(kind: &str, params: &str) -> (Box<dyn segflow::Node>, Outputs) {
        let info = crate::registry().get(kind).unwrap().clone();
        let ctx = BuildContext {
            node_id: "det".into(),
            graph: "g".into(),
            inputs: vec![MessageKind::Samples],
            sources: Vec::new(),
            bus: None,
        };
        let node = info.build(toml::from_str(params).unwrap(), &ctx).unwrap();
        (node, Outputs::collecting(info.outputs))
    }

    /// The change times (s) a detector finds in `input`, and its summary.
    fn change_times(kind: &str, params: &str, input: Vec<Message>) -> (Vec<f64>, String) {
        let (found, summary) = changes(kind, params, input);
        (
            found.iter().map(|c| c.t_ns as f64 * 1e-9).collect(),
            summary,
        )
    }

    /// The change points a detector finds in `input`, and its summary.
    fn changes(kind: &str, params: &str, input: Vec<Message>) -> (Vec<ChangePoint>, String) {
        let (mut node, mut out) = detector(kind, params);
        for m in input {
            node.process(0, m, &mut out).unwrap();
        }
        node.finish(&mut out).unwrap();
        let found = out
            .take(0)
            .into_iter()
            .filter_map(|m| match m.body {
                Body::ChangePoint(c) => Some(c),
                _ => None,
            })
            .collect();
        (found, node.summary().unwrap_or_default())
    }

    #[test]
    fn settings_in_seconds_find_the_same_changes_at_any_rate_and_batching() {
        for (kind, params) in [
            (
                "changepoint.bocpd",
                "model = \"normal_gamma\"\nsegment_s = 2.0",
            ),
            (
                "changepoint.fearnhead",
                "model = \"normal_gamma\"\nsegment_s = 2.0\nprune_nats = 20.0",
            ),
        ] {
            let (slow, _) = change_times(kind, params, steps(100.0, 64, &[2.0, 4.0]));
            let (fast, _) = change_times(kind, params, steps(1000.0, 64, &[2.0, 4.0]));
            let (one_by_one, _) = change_times(kind, params, steps(100.0, 1, &[2.0, 4.0]));
            assert_eq!(slow, one_by_one, "{kind}: batching changed the result");
            let near = |times: &[f64], t: f64| times.iter().any(|c| (c - t).abs() < 0.05);
            for times in [&slow, &fast] {
                assert!(near(times, 2.0) && near(times, 4.0), "{kind}: {times:?}");
            }
            assert_eq!(slow.len(), fast.len(), "{kind}: {slow:?} against {fast:?}");
        }
    }

    #[test]
    fn a_minimum_segment_duration_and_a_merge_thin_what_the_detectors_find() {
        let at = [2.0, 2.4, 4.0];
        for (kind, params) in [
            ("changepoint.bocpd", "segment_s = 2.0"),
            ("changepoint.fearnhead", "segment_s = 2.0"),
            ("changepoint.pelt", "penalty = \"bic\""),
        ] {
            let (all, _) = change_times(kind, params, steps(100.0, 64, &at));
            assert_eq!(all.len(), 3, "{kind}: {all:?}");
            for thin in ["min_segment_s = 1.0", "merge_s = 0.5"] {
                let (thinned, summary) =
                    change_times(kind, &format!("{params}\n{thin}"), steps(100.0, 64, &at));
                assert_eq!(thinned, [all[0], all[2]], "{kind}, {thin}");
                assert!(
                    summary.contains("too close to another, dropped: 1"),
                    "{summary}"
                );
            }
        }
    }

    #[test]
    fn the_first_seconds_set_each_channels_scale_online() {
        let scaled = |factor: f64| {
            let mut input = steps(100.0, 64, &[2.0, 4.0]);
            for m in &mut input {
                if let Body::Samples(s) = &mut m.body {
                    s.values
                        .iter_mut()
                        .for_each(|v| *v = *v * factor + 3.0 * factor);
                }
            }
            input
        };
        let params = "segment_s = 2.0\nstandardize_s = 1.0";
        let (unit, _) = changes("changepoint.bocpd", params, scaled(1.0));
        let (kilo, _) = changes("changepoint.bocpd", params, scaled(1000.0));
        assert_eq!(unit.len(), 2, "{unit:?}");
        for (a, b) in unit.iter().zip(&kilo) {
            assert_eq!((a.t_ns, a.score), (b.t_ns, b.score));
            assert!(
                (a.probability - b.probability).abs() < 1e-9,
                "{unit:?} against {kilo:?}"
            );
        }
        // The same as standardising by hand with the first second's (101 samples') scales.
        let mut by_hand = scaled(1000.0);
        let first: Vec<f64> = by_hand
            .iter()
            .flat_map(|m| match &m.body {
                Body::Samples(s) => s.values.clone(),
                _ => Vec::new(),
            })
            .take(101)
            .collect();
        let scales = crate::maths::changepoint::channel_scales(&first, 1);
        for m in &mut by_hand {
            if let Body::Samples(s) = &mut m.body {
                crate::maths::changepoint::apply_scales(&mut s.values, &scales);
            }
        }
        let (manual, _) = changes("changepoint.bocpd", "segment_s = 2.0", by_hand);
        assert_eq!(kilo, manual);
        // Without it, the prior is not the channel's: the posteriors differ.
        let (fixed, _) = changes("changepoint.bocpd", "segment_s = 2.0", scaled(1000.0));
        assert_ne!(fixed, manual);
    }

    #[test]
    fn every_detector_refuses_a_stream_that_changes_its_channels() {
        for (kind, params) in [
            ("changepoint.bocpd", ""),
            ("changepoint.fearnhead", ""),
            ("changepoint.pelt", ""),
            ("changepoint.zvc", "threshold = 1.0"),
        ] {
            let (mut node, mut out) = detector(kind, params);
            node.process(0, batch(2, 10), &mut out).unwrap();
            let err = node.process(0, batch(3, 10), &mut out).unwrap_err();
            let text = format!("{err:#}");
            assert!(
                text.contains("node `det`") && text.contains("from 2 to 3 channels"),
                "{kind}: {text}"
            );
        }
    }
}

#[cfg(test)]
mod thinning_tests {
    use super::*;

    const S: i64 = 1_000_000_000;

    fn kept(params: ThinParams, times_s: &[f64]) -> Vec<f64> {
        let mut thin = Thinning::new(&params);
        thin.start(0);
        times_s
            .iter()
            .copied()
            .filter(|t| thin.admit((t * S as f64) as i64))
            .collect()
    }

    #[test]
    fn a_minimum_segment_counts_from_the_last_kept_change_and_the_start() {
        let params = ThinParams {
            min_segment_s: 1.0,
            merge_s: 0.0,
        };
        assert_eq!(kept(params, &[0.5, 1.2, 1.9, 2.3, 4.0]), [1.2, 2.3, 4.0]);
    }

    #[test]
    fn a_burst_of_close_changes_is_one_change_at_its_first() {
        let params = ThinParams {
            min_segment_s: 0.0,
            merge_s: 0.3,
        };
        // 1.0, 1.2, 1.4, 1.6 is one burst (each within 0.3 s of the one before).
        assert_eq!(
            kept(params, &[1.0, 1.2, 1.4, 1.6, 2.0, 3.0]),
            [1.0, 2.0, 3.0]
        );
    }

    #[test]
    fn nothing_is_dropped_by_default_and_bad_durations_are_refused() {
        assert_eq!(
            kept(ThinParams::default(), &[0.0, 0.001, 0.002]),
            [0.0, 0.001, 0.002]
        );
        let bad = ThinParams {
            min_segment_s: f64::NAN,
            merge_s: 0.0,
        };
        let err = bad.check().unwrap_err();
        assert!(format!("{err:?}").contains("min_segment_s"), "{err:?}");
    }
}
