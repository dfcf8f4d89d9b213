//! Driver nodes: sources that read the sensors of the two papers' setups. The protocols are
//! plain code in [`crate::protocol`]; these files add the I/O. A device that vanishes is
//! waited for (reconnection with backoff, then a gap event) so that the graph keeps running.

pub mod audio;
pub mod cyberglove;
pub mod fsr;
pub mod leptrino;
pub mod natnet;
mod serial;

use std::time::{Duration, Instant};

use segflow::message::{Gap, now_ns};

/// How long one read waits, so that `produce` returns promptly for Ctrl-C.
const READ_SLICE: Duration = Duration::from_millis(50);
/// First wait before reopening a lost device; doubled up to the driver's `max_backoff_s`.
const FIRST_BACKOFF: Duration = Duration::from_millis(100);

/// A duration parameter `field` in seconds, in (0, 3600].
pub(crate) fn seconds(field: &str, v: f64) -> Result<Duration, segflow::ParamError> {
    if v.is_finite() && v > 0.0 && v <= 3600.0 {
        Ok(Duration::from_secs_f64(v))
    } else {
        Err(segflow::ParamError::field(
            field,
            format!("must be a time in seconds in (0, 3600], found {v}"),
        ))
    }
}

/// A device that went away, and when to look for it again.
struct Lost {
    reason: String,
    since_ns: i64,
    attempts: u32,
    backoff: Duration,
    next_attempt: Instant,
}

/// Reconnection with exponential backoff, and the gap event that reports the hole.
pub(crate) struct Recovery {
    max_backoff: Duration,
    lost: Option<Lost>,
    recovered: u64,
}

impl Recovery {
    /// Backoff doubling from 100 ms up to `max_backoff`.
    pub fn new(max_backoff: Duration) -> Self {
        Recovery {
            max_backoff,
            lost: None,
            recovered: 0,
        }
    }

    /// Whether the device is away.
    pub fn is_lost(&self) -> bool {
        self.lost.is_some()
    }

    /// The device at `what` went away for `reason`; its last sample was at `since_ns`.
    pub fn lose(&mut self, node: &str, what: &str, reason: String, since_ns: i64) {
        tracing::warn!("{node}: lost {what}: {reason}; reconnecting");
        self.lost = Some(Lost {
            reason,
            since_ns,
            attempts: 0,
            backoff: FIRST_BACKOFF,
            next_attempt: Instant::now() + FIRST_BACKOFF,
        });
    }

    /// Waits up to one read slice for the next attempt; whether to make it now.
    pub fn attempt_due(&mut self) -> bool {
        let lost = self.lost.as_mut().expect("lost");
        let now = Instant::now();
        if now < lost.next_attempt {
            std::thread::sleep((lost.next_attempt - now).min(READ_SLICE));
            return false;
        }
        lost.attempts += 1;
        true
    }

    /// The attempt failed; logged at attempts 1, 2, 4, 8, … so that a long wait stays quiet.
    pub fn failed(&mut self, node: &str, error: &anyhow::Error) {
        let lost = self.lost.as_mut().expect("lost");
        if lost.attempts.is_power_of_two() {
            tracing::warn!(
                "{node}: attempt {} to reconnect failed: {error:#}",
                lost.attempts
            );
        }
        lost.backoff = (lost.backoff * 2).min(self.max_backoff);
        lost.next_attempt = Instant::now() + lost.backoff;
    }

    /// The device at `what` is back: the gap event to send.
    pub fn recovered(&mut self, node: &str, what: &str) -> Gap {
        let lost = self.lost.take().expect("lost");
        self.recovered += 1;
        tracing::info!("{node}: {what} is back after {} attempt(s)", lost.attempts);
        Gap {
            from_ns: lost.since_ns,
            to_ns: now_ns(),
            reason: format!("{what} was lost ({}), then reconnected", lost.reason),
        }
    }

    /// Reconnections so far.
    pub fn recovered_count(&self) -> u64 {
        self.recovered
    }
}

/// Host-clock stamps for samples that arrive in bursts: the last sample of a read gets the
/// receive time, earlier ones are spaced back by the running estimate of the sample period,
/// and stamps always increase.
#[derive(Debug, Default)]
pub(crate) struct Stamper {
    last_ns: Option<i64>,
    period_ns: Option<f64>,
}

impl Stamper {
    /// Stamps for `count` samples completed by a read at `now_ns`.
    pub fn stamps(&mut self, count: usize, now_ns: i64) -> Vec<i64> {
        if count == 0 {
            return Vec::new();
        }
        if let Some(last) = self.last_ns {
            let observed = ((now_ns - last) as f64 / count as f64).max(0.0);
            self.period_ns = Some(match self.period_ns {
                None => observed,
                // A pause (device gone, host busy) says nothing about the rate.
                Some(p) if observed > 10.0 * p => p,
                Some(p) => 0.9 * p + 0.1 * observed,
            });
        }
        let period = self.period_ns.unwrap_or(0.0);
        let mut stamps = Vec::with_capacity(count);
        for k in 0..count {
            let back = (count - 1 - k) as f64 * period;
            let mut t = now_ns - back.round() as i64;
            if let Some(last) = stamps.last().copied().or(self.last_ns) {
                t = t.max(last + 1);
            }
            stamps.push(t);
        }
        self.last_ns = stamps.last().copied();
        stamps
    }

    /// The newest stamp given.
    pub fn last_ns(&self) -> Option<i64> {
        self.last_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_increase_and_spread_bursts_by_the_period() {
        let mut s = Stamper::default();
        assert_eq!(s.stamps(1, 1_000), [1_000]);
        assert_eq!(s.stamps(1, 2_000), [2_000]);
        // A burst of three at 5000: period estimate 0.9·1000 + 0.1·1000 = 1000.
        assert_eq!(s.stamps(3, 5_000), [3_000, 4_000, 5_000]);
        // A long pause does not change the period; stamps never go back.
        assert_eq!(s.stamps(2, 1_000_000), [999_000, 1_000_000]);
        assert_eq!(s.stamps(2, 999_000), [1_000_001, 1_000_002]);
        assert_eq!(s.last_ns(), Some(1_000_002));
    }
}
