//! Streams with their own rates and clocks brought onto one clock and one grid of times.

use std::collections::VecDeque;

/// A stream's clock against the host clock, from (sensor time, host receive time) pairs: the
/// pattern of the Lab Streaming Layer. A receive time is the sensor time plus the clock offset
/// plus a transport delay that is never negative, so within each window the smallest
/// difference is the best estimate of the offset (NTP's minimum-delay rule); a least-squares
/// line through the recent window minima follows a drifting clock.
#[derive(Debug, Clone)]
pub struct ClockOffset {
    window_ns: i64,
    /// The open window: its first sensor time and its best (sensor time, offset).
    open: Option<(i64, (i64, i64))>,
    minima: VecDeque<(i64, i64)>,
    /// offset(t) = a + b · (t − t_ref), in ns.
    line: Option<(i64, f64, f64)>,
}

/// Window minima kept for the line (a minute of 2 s windows).
const KEPT_MINIMA: usize = 32;

impl ClockOffset {
    /// Windows of `window_ns` sensor time (LSL measures every 2 s).
    pub fn new(window_ns: i64) -> Self {
        ClockOffset {
            window_ns: window_ns.max(1),
            open: None,
            minima: VecDeque::new(),
            line: None,
        }
    }

    /// One observation: the sensor time of a sample and the host time it arrived.
    pub fn observe(&mut self, sensor_ns: i64, host_ns: i64) {
        let offset = host_ns - sensor_ns;
        match &mut self.open {
            Some((start, best)) if sensor_ns - *start < self.window_ns => {
                if offset < best.1 {
                    *best = (sensor_ns, offset);
                }
            }
            _ => {
                if let Some((_, best)) = self.open.take() {
                    self.close(best);
                }
                self.open = Some((sensor_ns, (sensor_ns, offset)));
            }
        }
    }

    fn close(&mut self, best: (i64, i64)) {
        self.minima.push_back(best);
        if self.minima.len() > KEPT_MINIMA {
            self.minima.pop_front();
        }
        let t_ref = self.minima[0].0;
        let n = self.minima.len() as f64;
        let (st, so) = self.minima.iter().fold((0.0, 0.0), |(st, so), (t, o)| {
            (st + (t - t_ref) as f64, so + *o as f64)
        });
        let (mt, mo) = (st / n, so / n);
        let (sxy, sxx) = self.minima.iter().fold((0.0, 0.0), |(sxy, sxx), (t, o)| {
            let dt = (t - t_ref) as f64 - mt;
            (sxy + dt * (*o as f64 - mo), sxx + dt * dt)
        });
        let slope = if sxx > 0.0 { sxy / sxx } else { 0.0 };
        self.line = Some((t_ref, mo - slope * mt, slope));
    }

    /// The estimated offset at sensor time `sensor_ns` (host = sensor + offset): the line
    /// once a window has closed, the open window's minimum before that, 0 with no data.
    pub fn offset_at(&self, sensor_ns: i64) -> i64 {
        match (self.line, self.open) {
            (Some((t_ref, a, b)), _) => (a + b * (sensor_ns - t_ref) as f64).round() as i64,
            (None, Some((_, (_, offset)))) => offset,
            (None, None) => 0,
        }
    }
}

/// How a stream's value at a grid time comes from its samples.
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
pub enum Resample {
    /// Linear interpolation between the samples on either side.
    #[default]
    Linear,
    /// The last sample at or before the grid time (sample-and-hold).
    Hold,
}

/// One input stream's recent samples on the common clock.
#[derive(Debug, Clone, Default)]
struct Track {
    width: Option<usize>,
    times: VecDeque<i64>,
    values: VecDeque<f64>,
}

/// Several streams resampled onto one grid: `t0 + k · period`, from the latest first sample
/// of all streams to the earliest last one (every output row has every stream). Between two
/// samples more than `max_gap_ns` apart a stream's values are NaN, not interpolated.
#[derive(Debug, Clone)]
pub struct Aligner {
    tracks: Vec<Track>,
    period_ns: i64,
    max_gap_ns: i64,
    method: Resample,
    next: Option<i64>,
    dropped: u64,
    row: Vec<f64>,
}

impl Aligner {
    /// `streams` inputs onto a grid of `period_ns`.
    pub fn new(streams: usize, period_ns: i64, max_gap_ns: i64, method: Resample) -> Self {
        Aligner {
            tracks: vec![Track::default(); streams],
            period_ns: period_ns.max(1),
            max_gap_ns,
            method,
            next: None,
            dropped: 0,
            row: Vec::new(),
        }
    }

    /// Samples dropped because their time was not after the previous one of their stream.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// The channel count of `stream` once it has sent a sample.
    pub fn width(&self, stream: usize) -> Option<usize> {
        self.tracks[stream].width
    }

    /// One sample of `stream` at `t_ns` on the common clock.
    pub fn push(&mut self, stream: usize, t_ns: i64, x: &[f64]) {
        let track = &mut self.tracks[stream];
        if track.times.back().is_some_and(|&last| t_ns <= last) {
            self.dropped += 1;
            return;
        }
        track.width.get_or_insert(x.len());
        track.times.push_back(t_ns);
        track.values.extend(x);
    }

    /// Emits `(t, row)` for every grid time that every stream now covers; `row` holds the
    /// streams' channels in input order.
    pub fn drain(&mut self, emit: &mut impl FnMut(i64, &[f64])) {
        let Some(start) = self
            .tracks
            .iter()
            .map(|t| t.times.front().copied())
            .try_fold(i64::MIN, |m, first| first.map(|f| m.max(f)))
        else {
            return;
        };
        let mut t = *self.next.get_or_insert(start);
        loop {
            // Covered: a sample at or after t (a stream that ended before t never will be).
            let covered = self
                .tracks
                .iter()
                .all(|track| track.times.back().is_some_and(|&last| last >= t));
            if !covered {
                break;
            }
            self.row.clear();
            for track in &mut self.tracks {
                sample_at(track, t, self.method, self.max_gap_ns, &mut self.row);
            }
            emit(t, &self.row);
            t += self.period_ns;
            self.next = Some(t);
        }
    }
}

/// Appends the track's values at `t` (covered: its last sample is at or after `t`) to `row`
/// and forgets the samples no later grid time needs.
fn sample_at(track: &mut Track, t: i64, method: Resample, max_gap_ns: i64, row: &mut Vec<f64>) {
    let w = track.width.unwrap_or(0);
    // The first sample after t (or at t), and the one before it.
    let after = track.times.partition_point(|&s| s < t);
    let at = |i: usize| track.values.range(i * w..(i + 1) * w);
    if track.times[after] == t {
        row.extend(at(after));
    } else if after == 0 || track.times[after] - track.times[after - 1] > max_gap_ns {
        row.extend(std::iter::repeat_n(f64::NAN, w));
    } else {
        let (t0, t1) = (track.times[after - 1], track.times[after]);
        match method {
            Resample::Hold => row.extend(at(after - 1)),
            Resample::Linear => {
                let f = (t - t0) as f64 / (t1 - t0) as f64;
                row.extend(at(after - 1).zip(at(after)).map(|(a, b)| a + f * (b - a)));
            }
        }
    }
    let keep_from = after.saturating_sub(1);
    track.times.drain(..keep_from);
    track.values.drain(..keep_from * w);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_minimum_delay_follows_a_drifting_clock() {
        // Sensor clock 5 ms behind the host and drifting 100 ppm; delays of 1 to 20 ms, the
        // smallest (1 ms) once per window.
        let mut clock = ClockOffset::new(2_000_000_000);
        for k in 0..3000i64 {
            let sensor = k * 10_000_000;
            let true_offset = 5_000_000 + sensor / 10_000;
            let delay = if k % 50 == 7 {
                1_000_000
            } else {
                1_000_000 + (k * 7_919 % 19 + 1) * 1_000_000
            };
            clock.observe(sensor, sensor + true_offset + delay);
        }
        for sensor in [5_000_000_000i64, 20_000_000_000, 29_000_000_000] {
            let want = 5_000_000 + sensor / 10_000 + 1_000_000;
            let got = clock.offset_at(sensor);
            assert!((got - want).abs() < 100_000, "at {sensor}: {got} vs {want}");
        }
    }

    #[test]
    fn two_rates_on_one_grid() {
        // 125 Hz ramp and 100 Hz ramp, the second starting later; a 10 ms grid.
        let mut a = Aligner::new(2, 10_000_000, 50_000_000, Resample::Linear);
        for k in 0..60i64 {
            a.push(0, k * 8_000_000, &[k as f64 * 8.0]);
        }
        for k in 0..40i64 {
            let t = 3_000_000 + k * 10_000_000;
            a.push(1, t, &[t as f64 * 1e-6, -1.0]);
        }
        let mut rows = Vec::new();
        a.drain(&mut |t, r: &[f64]| rows.push((t, r.to_vec())));
        // From the later first sample (3 ms) to the earlier last one (min(472, 393) ms).
        assert_eq!(rows.first().unwrap().0, 3_000_000);
        assert_eq!(rows.last().unwrap().0, 393_000_000);
        assert_eq!(rows.len(), 40);
        for (t, r) in &rows {
            let ms = *t as f64 * 1e-6;
            assert!((r[0] - ms).abs() < 1e-9, "ramp in ms at {ms}: {}", r[0]);
            assert!((r[1] - ms).abs() < 1e-9 && r[2] == -1.0);
        }
    }

    #[test]
    fn hold_takes_the_last_sample_and_gaps_are_nan() {
        let mut a = Aligner::new(1, 10_000_000, 25_000_000, Resample::Hold);
        for (t, x) in [(0, 1.0), (20, 2.0), (60, 3.0), (70, 4.0)] {
            a.push(0, t * 1_000_000, &[x]);
        }
        a.push(0, 65_000_000, &[9.0]);
        let mut rows = Vec::new();
        a.drain(&mut |t, r: &[f64]| rows.push((t / 1_000_000, r[0])));
        let got: Vec<String> = rows.iter().map(|(t, v)| format!("{t}:{v}")).collect();
        // 65 ms was out of order (after 70): dropped. 20 to 60 ms is a gap over 25 ms.
        assert_eq!(
            got,
            [
                "0:1", "10:1", "20:2", "30:NaN", "40:NaN", "50:NaN", "60:3", "70:4"
            ]
        );
        assert_eq!(a.dropped(), 1);
    }
}
