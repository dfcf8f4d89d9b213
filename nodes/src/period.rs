//! Durations in seconds become sample counts from the input's own sample period, so that one
//! graph serves a 100 Hz motion capture and a 16 kHz microphone alike.

use segflow::prelude::*;

/// Intervals the sample period is taken from: the median of the stream's first ones, so one
/// late sample does not set it, and the same whatever the batching.
pub(crate) const PERIOD_INTERVALS: usize = 16;

/// The sample period in seconds: the median of the first [`PERIOD_INTERVALS`] positive
/// intervals of `timestamps_ns`; `None` with fewer than two distinct times.
pub(crate) fn sample_period_s(timestamps_ns: &[i64]) -> Option<f64> {
    let mut intervals: Vec<i64> = timestamps_ns
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| *d > 0)
        .take(PERIOD_INTERVALS)
        .collect();
    if intervals.is_empty() {
        return None;
    }
    intervals.sort_unstable();
    Some(intervals[intervals.len() / 2] as f64 * 1e-9)
}

/// `seconds` as a whole number of samples of `period_s` (nearest, at least `min`).
pub(crate) fn samples_in(seconds: f64, period_s: f64, min: usize) -> usize {
    ((seconds / period_s).round() as usize).max(min)
}

/// `x` to six significant digits, for messages (a period of 1e6 ns shows as 0.001 s).
pub(crate) fn shown(x: f64) -> f64 {
    format!("{x:.5e}").parse().unwrap_or(x)
}

/// A part of a node that is made from the input's sample period: the messages that arrive
/// before the first intervals are known are held, then run through it in order.
pub(crate) enum ByPeriod<T> {
    Learning { held: Vec<Message>, times: Vec<i64> },
    Ready(T),
}

impl<T> ByPeriod<T> {
    /// Waits for the period.
    pub fn learning() -> Self {
        ByPeriod::Learning {
            held: Vec::new(),
            times: Vec::new(),
        }
    }

    /// Made already (the settings need no period).
    pub fn ready(part: T) -> Self {
        ByPeriod::Ready(part)
    }

    /// Runs `msg` through the part, making it first with `make(period)` once enough times are
    /// seen; until then the message is held.
    pub fn process(
        &mut self,
        msg: Message,
        make: impl FnOnce(f64) -> Result<T, NodeError>,
        mut run: impl FnMut(&mut T, Message) -> Result<(), NodeError>,
    ) -> Result<(), NodeError> {
        let period = match self {
            ByPeriod::Ready(part) => return run(part, msg),
            ByPeriod::Learning { held, times } => {
                if let Body::Samples(s) = &msg.body {
                    times.extend_from_slice(&s.timestamps_ns[..s.len().min(PERIOD_INTERVALS + 1)]);
                }
                held.push(msg);
                match sample_period_s(times) {
                    Some(p) if times.len() > PERIOD_INTERVALS => p,
                    _ => return Ok(()),
                }
            }
        };
        self.settle(period, make, run)
    }

    /// At the end of the input: makes the part from whatever period was seen (`None` with
    /// fewer than two distinct times) and runs the held messages through it.
    pub fn finish(
        &mut self,
        make: impl FnOnce(Option<f64>) -> Result<T, NodeError>,
        run: impl FnMut(&mut T, Message) -> Result<(), NodeError>,
    ) -> Result<(), NodeError> {
        match self {
            ByPeriod::Ready(_) => Ok(()),
            ByPeriod::Learning { times, .. } => {
                let period = sample_period_s(times);
                self.settle(period, make, run)
            }
        }
    }

    /// The part, once made.
    pub fn part(&self) -> Option<&T> {
        match self {
            ByPeriod::Ready(part) => Some(part),
            ByPeriod::Learning { .. } => None,
        }
    }

    /// The part, once made.
    pub fn part_mut(&mut self) -> Option<&mut T> {
        match self {
            ByPeriod::Ready(part) => Some(part),
            ByPeriod::Learning { .. } => None,
        }
    }

    fn settle<P>(
        &mut self,
        period: P,
        make: impl FnOnce(P) -> Result<T, NodeError>,
        mut run: impl FnMut(&mut T, Message) -> Result<(), NodeError>,
    ) -> Result<(), NodeError> {
        let held = match std::mem::replace(self, ByPeriod::Ready(make(period)?)) {
            ByPeriod::Learning { held, .. } => held,
            ByPeriod::Ready(_) => Vec::new(),
        };
        let ByPeriod::Ready(part) = self else {
            unreachable!("just made")
        };
        held.into_iter().try_for_each(|m| run(part, m))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn samples(times: std::ops::Range<i64>) -> Message {
        let times: Vec<i64> = times.map(|i| i * 10_000_000).collect();
        let n = times.len();
        Message::new(
            "x",
            Body::Samples(Samples {
                recv_time_ns: 0,
                channels: vec![Channel::new("a", "")].into(),
                timestamps_ns: times,
                values: vec![0.0; n],
            }),
        )
    }

    #[test]
    fn the_period_is_the_median_of_the_first_intervals() {
        let mut t: Vec<i64> = (0..40).map(|i| i * 10_000_000).collect();
        t[3] += 7_000_000; // one late sample
        assert_eq!(sample_period_s(&t), Some(0.01));
        assert_eq!(sample_period_s(&[5]), None);
        assert_eq!(sample_period_s(&[5, 5, 5]), None);
    }

    #[test]
    fn holds_messages_until_the_period_is_known_then_runs_them_in_order() {
        let mut gate: ByPeriod<(f64, Vec<usize>)> = ByPeriod::learning();
        let run = |part: &mut (f64, Vec<usize>), m: Message| {
            part.1.push(match &m.body {
                Body::Samples(s) => s.len(),
                _ => 0,
            });
            Ok(())
        };
        gate.process(samples(0..5), |p| Ok((p, vec![])), run)
            .unwrap();
        assert!(matches!(gate, ByPeriod::Learning { .. }));
        gate.process(samples(5..30), |p| Ok((p, vec![])), run)
            .unwrap();
        gate.process(samples(30..32), |_| unreachable!(), run)
            .unwrap();
        let ByPeriod::Ready((period, sizes)) = &gate else {
            panic!("made after 17 times")
        };
        assert!((period - 0.01).abs() < 1e-12);
        assert_eq!(sizes, &[5, 25, 2]);
    }

    #[test]
    fn a_short_input_makes_the_part_at_its_end() {
        let mut gate: ByPeriod<Option<f64>> = ByPeriod::learning();
        let mut count = 0;
        gate.process(samples(0..3), |p| Ok(Some(p)), |_, _| Ok(()))
            .unwrap();
        gate.finish(Ok, |_, _| {
            count += 1;
            Ok(())
        })
        .unwrap();
        assert_eq!(gate.part().copied(), Some(Some(0.01)));
        assert_eq!(count, 1);
    }
}
