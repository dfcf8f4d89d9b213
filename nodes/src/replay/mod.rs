//! Sources that play recordings.

pub mod csv;
pub mod dataset;
pub mod mcap;
pub mod trial;
pub mod wav;

use std::time::{Duration, Instant};

use segflow::prelude::*;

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
    /// A batch read but not yet due.
    held: Option<Samples>,
}

impl Pacer {
    /// The batch held back by the last call to [`Pacer::due`], if any.
    pub fn held(&mut self) -> Option<Samples> {
        self.held.take()
    }

    /// At a stop: the samples of the held batch that are due by now (what a live source
    /// would have delivered by this moment); the later ones are dropped with the batch.
    pub fn due_now(&mut self) -> Option<Samples> {
        let mut batch = self.held.take()?;
        let (t0_wall, t0) = self.clock?;
        let played_ns = t0 + t0_wall.elapsed().as_nanos().min(i64::MAX as u128) as i64;
        let due = batch.timestamps_ns.partition_point(|t| *t <= played_ns);
        if due == 0 {
            return None;
        }
        let width = batch.channels.len();
        batch.timestamps_ns.truncate(due);
        batch.values.truncate(due * width);
        Some(batch)
    }

    /// `batch` when it may go now, after waiting up to 50 ms for it (so that a source returns
    /// promptly and a stop request is seen); otherwise it is held and `None` comes back.
    pub fn due(&mut self, pace: Pace, batch: Samples) -> Option<Samples> {
        let (Pace::Recorded, Some(&first), Some(&last)) = (
            pace,
            batch.timestamps_ns.first(),
            batch.timestamps_ns.last(),
        ) else {
            return Some(batch);
        };
        let (t0_wall, t0) = *self.clock.get_or_insert((Instant::now(), first));
        let due = t0_wall + Duration::from_nanos((last - t0).max(0) as u64);
        let now = Instant::now();
        if due > now {
            std::thread::sleep((due - now).min(Duration::from_millis(50)));
        }
        if Instant::now() >= due {
            Some(batch)
        } else {
            self.held = Some(batch);
            None
        }
    }
}
