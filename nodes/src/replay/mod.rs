//! Sources that play recordings.

pub mod csv;
pub mod wav;

use std::time::{Duration, Instant};

/// How fast to play.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Pace {
    /// As fast as the graph consumes (offline processing).
    #[default]
    Fast,
    /// At the speed the file was recorded, following its `t` column (demos, live-like tests).
    Recorded,
}

/// Holds batches back to the recording's own pace.
#[derive(Debug, Default)]
pub(crate) struct Pacer {
    /// Wall-clock instant of the first sample, and its time.
    clock: Option<(Instant, i64)>,
}

impl Pacer {
    /// Whether a batch with these timestamps may go now; waits up to 50 ms for it first, so
    /// that a source returns promptly and a stop request is seen.
    pub fn ready(&mut self, pace: Pace, timestamps_ns: &[i64]) -> bool {
        let (Pace::Recorded, Some(&first), Some(&last)) =
            (pace, timestamps_ns.first(), timestamps_ns.last())
        else {
            return true;
        };
        let (t0_wall, t0) = *self.clock.get_or_insert((Instant::now(), first));
        let due = t0_wall + Duration::from_nanos((last - t0).max(0) as u64);
        let now = Instant::now();
        if due > now {
            std::thread::sleep((due - now).min(Duration::from_millis(50)));
        }
        Instant::now() >= due
    }
}
