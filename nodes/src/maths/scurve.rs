//! Jerk-limited (double-S) trajectories through waypoints, sampled at a fixed period: how the
//! subgoals found in a demonstration become a robot's target trajectory (Sugawara et al.,
//! §III-C: the primitives' final points "connected by an S-curve acceleration/deceleration").
//!
//! The robot comes to rest at every waypoint: each leg is a straight line travelled
//! rest-to-rest, so every subgoal is reached exactly and no corner is cut. Blending through the
//! waypoints would be faster but would leave the path the demonstration marked. A leg follows
//! the seven-phase double-S profile of Biagiotti & Melchiorri (*Trajectory Planning for
//! Automatic Machines and Robots*, §3.4) with zero boundary velocities, solved in closed form
//! in each of its four cases, and samples evaluate its polynomials exactly, so no sample
//! breaks a limit through integration error.

use thiserror::Error;

/// The most samples [`Path::sample`] makes, so that a tiny period or a huge distance fails
/// with an error rather than exhausting memory.
pub const MAX_SAMPLES: usize = 100_000_000;

/// Samples this close to the end (as a fraction of the period) merge into the final one, so
/// that rounding of `i · dt` never leaves a near-duplicate sample just before it.
const END_MERGE: f64 = 1e-9;

/// How fast one axis (or, derived, the path along a leg) may move.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisLimits {
    /// Largest |velocity|.
    pub velocity: f64,
    /// Largest |acceleration|.
    pub acceleration: f64,
    /// Largest |jerk|.
    pub jerk: f64,
}

/// The axes' limits: one set shared by every axis, or one set per axis for robots whose joints
/// or axes differ.
#[derive(Debug, Clone, PartialEq)]
pub enum Limits {
    /// The same limits on every axis.
    Uniform(AxisLimits),
    /// The limits of each axis in turn (as many as the waypoints have coordinates).
    PerAxis(Vec<AxisLimits>),
}

impl Limits {
    fn axis(&self, axis: usize) -> AxisLimits {
        match self {
            Limits::Uniform(limits) => *limits,
            Limits::PerAxis(limits) => limits[axis],
        }
    }

    /// The limits along unit direction `u`: the largest path velocity, acceleration and jerk
    /// whose components stay within every moving axis's own limits.
    fn along(&self, u: &[f64]) -> AxisLimits {
        let unbounded = AxisLimits {
            velocity: f64::INFINITY,
            acceleration: f64::INFINITY,
            jerk: f64::INFINITY,
        };
        u.iter()
            .enumerate()
            .filter(|(_, c)| **c != 0.0)
            .fold(unbounded, |bound, (axis, c)| {
                let limits = self.axis(axis);
                AxisLimits {
                    velocity: bound.velocity.min(limits.velocity / c.abs()),
                    acceleration: bound.acceleration.min(limits.acceleration / c.abs()),
                    jerk: bound.jerk.min(limits.jerk / c.abs()),
                }
            })
    }
}

/// Why no trajectory could be planned or sampled.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ScurveError {
    /// There is nothing to move to.
    #[error("a trajectory needs at least one waypoint")]
    NoWaypoints,
    /// The waypoints have no coordinates.
    #[error("the waypoints have no coordinates; at least one axis is needed")]
    NoAxes,
    /// A waypoint's dimension differs from the first's.
    #[error("waypoint {waypoint} has {found} coordinates but waypoint 0 has {expected}")]
    Ragged {
        /// The offending waypoint.
        waypoint: usize,
        /// Its number of coordinates.
        found: usize,
        /// The first waypoint's number of coordinates.
        expected: usize,
    },
    /// A coordinate is NaN or infinite.
    #[error("coordinate {axis} of waypoint {waypoint} is {value}, not a finite number")]
    NonFinite {
        /// The offending waypoint.
        waypoint: usize,
        /// The offending coordinate.
        axis: usize,
        /// Its value.
        value: f64,
    },
    /// Per-axis limits do not match the waypoints' dimension.
    #[error("{found} per-axis limits were given for waypoints of {expected} coordinates")]
    LimitCount {
        /// Limits given.
        found: usize,
        /// Coordinates per waypoint.
        expected: usize,
    },
    /// A limit is not a positive finite number.
    #[error("the {quantity} limit of axis {axis} is {value}; it must be finite and above 0")]
    BadLimit {
        /// The axis it limits.
        axis: usize,
        /// "velocity", "acceleration" or "jerk".
        quantity: &'static str,
        /// Its value.
        value: f64,
    },
    /// The dwell time is negative or not finite.
    #[error("the dwell time is {0}; it must be finite and at least 0")]
    BadDwell(f64),
    /// The sample period is not a positive finite number.
    #[error("the sample period is {0}; it must be finite and above 0")]
    BadPeriod(f64),
    /// A leg's length or timing does not fit in an f64.
    #[error("leg {leg} (waypoint {leg} to {next}) is too long to time in f64", next = leg + 1)]
    Overflow {
        /// The offending leg.
        leg: usize,
    },
    /// Sampling would make more than [`MAX_SAMPLES`] samples.
    #[error(
        "sampling a trajectory of duration {duration} every {dt} would make more than {MAX_SAMPLES} samples"
    )]
    TooManySamples {
        /// The trajectory's duration.
        duration: f64,
        /// The sample period asked for.
        dt: f64,
    },
}

/// A rest-to-rest double-S motion over a path length: jerk ±`jerk` for `jerk_time`, constant
/// acceleration in between, `accel_time` to speed up, `cruise_time` at `peak_velocity`, and the
/// mirror image to stop. Kept so callers can see which limits a leg reached.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Profile {
    /// Distance travelled.
    pub length: f64,
    /// Jerk magnitude used.
    pub jerk: f64,
    /// Duration of each of the four jerk phases.
    pub jerk_time: f64,
    /// Duration of the speeding up (and of the slowing down), its jerk phases included.
    pub accel_time: f64,
    /// Duration at constant velocity (0 when the velocity limit is not reached).
    pub cruise_time: f64,
    /// Top speed (the velocity limit when `cruise_time > 0`).
    pub peak_velocity: f64,
    /// Top |acceleration| (below the limit when the leg is too short to reach it).
    pub peak_acceleration: f64,
}

impl Profile {
    /// A leg that does not move (its waypoints coincide).
    const STILL: Profile = Profile {
        length: 0.0,
        jerk: 0.0,
        jerk_time: 0.0,
        accel_time: 0.0,
        cruise_time: 0.0,
        peak_velocity: 0.0,
        peak_acceleration: 0.0,
    };

    /// The time-optimal profile over `length > 0` within `limits` (Biagiotti & Melchiorri
    /// §3.4 with v0 = v1 = 0, where the reduced cases have exact solutions).
    fn new(length: f64, limits: AxisLimits) -> Profile {
        let AxisLimits {
            velocity: v,
            acceleration: a,
            jerk: j,
        } = limits;
        // Speeding up to `v`: with a constant-acceleration phase if `a` is reached on the way
        // (v·j ≥ a², written as a ratio so large limits do not overflow), else jerk only.
        let (tj_v, ta_v) = if v / a >= a / j {
            (a / j, a / j + v / a)
        } else {
            let tj = (v / j).sqrt();
            (tj, 2.0 * tj)
        };
        let (jerk_time, accel_time, cruise_time) = if length >= v * ta_v {
            (tj_v, ta_v, length / v - ta_v)
        } else {
            // The velocity limit is not reached. The acceleration limit is if the distance is
            // at least that of a triangular acceleration to `a` and back, 2·a³/j².
            let tj_a = a / j;
            if length >= 2.0 * a * tj_a * tj_a {
                // length = a·(Ta − Tj)·Ta.
                let ta = 0.5 * (tj_a + (tj_a * tj_a + 4.0 * length / a).sqrt());
                (tj_a, ta, 0.0)
            } else {
                // length = 2·j·Tj³.
                let tj = (length / (2.0 * j)).cbrt();
                (tj, 2.0 * tj, 0.0)
            }
        };
        Profile {
            length,
            jerk: j,
            jerk_time,
            accel_time,
            cruise_time,
            peak_velocity: j * jerk_time * (accel_time - jerk_time),
            peak_acceleration: j * jerk_time,
        }
    }

    /// Time from rest to rest.
    pub fn duration(&self) -> f64 {
        2.0 * self.accel_time + self.cruise_time
    }

    /// Distance, velocity and acceleration along the path `t` after the start: at rest at 0
    /// before it and at `length` after the end, so one call serves any time.
    pub fn at(&self, t: f64) -> (f64, f64, f64) {
        let total = self.duration();
        if t <= 0.0 {
            (0.0, 0.0, 0.0)
        } else if t >= total {
            (self.length, 0.0, 0.0)
        } else if t < self.accel_time {
            self.speeding_up(t)
        } else if t < self.accel_time + self.cruise_time {
            let v = self.peak_velocity;
            (
                0.5 * v * self.accel_time + v * (t - self.accel_time),
                v,
                0.0,
            )
        } else {
            // Slowing down mirrors speeding up in time, so it ends exactly on `length`.
            let (s, v, a) = self.speeding_up(total - t);
            (self.length - s, v, -a)
        }
    }

    /// The first `accel_time` of the motion, `0 ≤ t ≤ accel_time`; its last jerk phase is
    /// written from its end, mirroring the first, so both meet `peak_velocity` exactly.
    fn speeding_up(&self, t: f64) -> (f64, f64, f64) {
        let (j, tj, ta) = (self.jerk, self.jerk_time, self.accel_time);
        let (vp, ap) = (self.peak_velocity, self.peak_acceleration);
        if t < tj {
            (j * t * t * t / 6.0, 0.5 * j * t * t, j * t)
        } else if t <= ta - tj {
            let tau = t - tj;
            let v_start = 0.5 * j * tj * tj;
            (
                j * tj * tj * tj / 6.0 + v_start * tau + 0.5 * ap * tau * tau,
                v_start + ap * tau,
                ap,
            )
        } else {
            let tau = ta - t;
            (
                0.5 * vp * ta - vp * tau + j * tau * tau * tau / 6.0,
                vp - 0.5 * j * tau * tau,
                j * tau,
            )
        }
    }
}

/// One leg, from waypoint `k` to `k + 1`, placed on the trajectory's clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Leg {
    /// When the leg starts moving.
    pub start: f64,
    /// Its motion along the straight line.
    pub profile: Profile,
    /// How long the robot then rests at the leg's end (0 for the last leg).
    pub dwell: f64,
}

/// The analytic trajectory through the waypoints, ready to be sampled at any period.
#[derive(Debug, Clone, PartialEq)]
pub struct Path {
    dims: usize,
    /// Waypoints, row-major.
    waypoints: Vec<f64>,
    /// Each leg's unit direction, row-major (zeros for a leg that does not move).
    directions: Vec<f64>,
    legs: Vec<Leg>,
    duration: f64,
}

impl Path {
    /// Plans the legs between consecutive `waypoints` (each of the same dimension), resting
    /// `dwell` at every interior waypoint. Coinciding consecutive waypoints make a leg that
    /// takes no time (only its dwell).
    pub fn plan<W: AsRef<[f64]>>(
        waypoints: &[W],
        limits: &Limits,
        dwell: f64,
    ) -> Result<Path, ScurveError> {
        let dims = waypoints
            .first()
            .ok_or(ScurveError::NoWaypoints)?
            .as_ref()
            .len();
        if dims == 0 {
            return Err(ScurveError::NoAxes);
        }
        let mut flat = Vec::with_capacity(waypoints.len() * dims);
        for (waypoint, point) in waypoints.iter().enumerate() {
            let point = point.as_ref();
            if point.len() != dims {
                return Err(ScurveError::Ragged {
                    waypoint,
                    found: point.len(),
                    expected: dims,
                });
            }
            if let Some((axis, &value)) = point.iter().enumerate().find(|(_, c)| !c.is_finite()) {
                return Err(ScurveError::NonFinite {
                    waypoint,
                    axis,
                    value,
                });
            }
            flat.extend_from_slice(point);
        }
        if let Limits::PerAxis(per_axis) = limits
            && per_axis.len() != dims
        {
            return Err(ScurveError::LimitCount {
                found: per_axis.len(),
                expected: dims,
            });
        }
        for axis in 0..dims {
            let l = limits.axis(axis);
            for (quantity, value) in [
                ("velocity", l.velocity),
                ("acceleration", l.acceleration),
                ("jerk", l.jerk),
            ] {
                if !(value.is_finite() && value > 0.0) {
                    return Err(ScurveError::BadLimit {
                        axis,
                        quantity,
                        value,
                    });
                }
            }
        }
        if !(dwell.is_finite() && dwell >= 0.0) {
            return Err(ScurveError::BadDwell(dwell));
        }

        let count = waypoints.len() - 1;
        let mut legs = Vec::with_capacity(count);
        let mut directions = Vec::with_capacity(count * dims);
        let mut start = 0.0;
        for leg in 0..count {
            let from = &flat[leg * dims..(leg + 1) * dims];
            let to = &flat[(leg + 1) * dims..(leg + 2) * dims];
            // hypot keeps the squares of large coordinates from overflowing.
            let length = from
                .iter()
                .zip(to)
                .fold(0.0_f64, |norm, (x, y)| norm.hypot(y - x));
            if !length.is_finite() {
                return Err(ScurveError::Overflow { leg });
            }
            let profile = if length > 0.0 {
                let u: Vec<f64> = from.iter().zip(to).map(|(x, y)| (y - x) / length).collect();
                directions.extend_from_slice(&u);
                Profile::new(length, limits.along(&u))
            } else {
                directions.resize(directions.len() + dims, 0.0);
                Profile::STILL
            };
            let dwell = if leg + 1 < count { dwell } else { 0.0 };
            legs.push(Leg {
                start,
                profile,
                dwell,
            });
            start += profile.duration() + dwell;
            if !start.is_finite() {
                return Err(ScurveError::Overflow { leg });
            }
        }
        Ok(Path {
            dims,
            waypoints: flat,
            directions,
            legs,
            duration: start,
        })
    }

    /// The legs in order (one fewer than the waypoints), with their timings.
    pub fn legs(&self) -> &[Leg] {
        &self.legs
    }

    /// Time from the first waypoint to arrival at the last.
    pub fn duration(&self) -> f64 {
        self.duration
    }

    /// The trajectory at times `0, dt, 2·dt, …` and at exactly [`Path::duration`], so it
    /// always ends on the last waypoint (a sample within 1e-9·dt of the end merges into it).
    pub fn sample(&self, dt: f64) -> Result<Trajectory, ScurveError> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(ScurveError::BadPeriod(dt));
        }
        let estimate = (self.duration / dt).ceil() + 1.0;
        if estimate > MAX_SAMPLES as f64 {
            return Err(ScurveError::TooManySamples {
                duration: self.duration,
                dt,
            });
        }
        let capacity = estimate as usize;
        let mut out = Trajectory {
            dims: self.dims,
            time: Vec::with_capacity(capacity),
            leg: Vec::with_capacity(capacity),
            position: Vec::with_capacity(capacity * self.dims),
            velocity: Vec::with_capacity(capacity * self.dims),
            acceleration: Vec::with_capacity(capacity * self.dims),
        };
        let end = self.duration - END_MERGE * dt;
        let mut leg = 0;
        for i in 0_u64.. {
            let t = i as f64 * dt;
            if t >= end {
                break;
            }
            while leg + 1 < self.legs.len() && t >= self.legs[leg + 1].start {
                leg += 1;
            }
            self.push(&mut out, t, leg);
        }
        self.push(&mut out, self.duration, self.legs.len().saturating_sub(1));
        Ok(out)
    }

    /// Appends the state at time `t`, which leg `leg` covers (past its motion it rests at its
    /// end, which is where the final sample lands exactly).
    fn push(&self, out: &mut Trajectory, t: f64, leg: usize) {
        let d = self.dims;
        let from = &self.waypoints[leg * d..(leg + 1) * d];
        out.time.push(t);
        out.leg.push(leg);
        let Some(l) = self.legs.get(leg) else {
            // A single waypoint: the robot stays there.
            out.position.extend_from_slice(from);
            out.velocity.resize(out.velocity.len() + d, 0.0);
            out.acceleration.resize(out.acceleration.len() + d, 0.0);
            return;
        };
        let local = if t >= self.duration {
            f64::INFINITY
        } else {
            t - l.start
        };
        let (s, v, a) = l.profile.at(local);
        let to = &self.waypoints[(leg + 1) * d..(leg + 2) * d];
        let u = &self.directions[leg * d..(leg + 1) * d];
        // Interpolating between the two ends lands exactly on either at the leg's limits.
        let lambda = if s >= l.profile.length {
            1.0
        } else {
            s / l.profile.length
        };
        for axis in 0..d {
            out.position
                .push((1.0 - lambda) * from[axis] + lambda * to[axis]);
            out.velocity.push(v * u[axis]);
            out.acceleration.push(a * u[axis]);
        }
    }
}

/// A sampled trajectory, one row per sample, the per-axis values row-major so a long
/// trajectory is a handful of allocations.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// Coordinates per waypoint.
    pub dims: usize,
    /// Sample times, from 0 to the path's duration.
    pub time: Vec<f64>,
    /// The leg (from waypoint k to k + 1) each sample belongs to, a rest at its end included;
    /// 0 throughout for a single waypoint.
    pub leg: Vec<usize>,
    /// Positions, `dims` per sample.
    pub position: Vec<f64>,
    /// Velocities, `dims` per sample.
    pub velocity: Vec<f64>,
    /// Accelerations, `dims` per sample.
    pub acceleration: Vec<f64>,
}

/// One sample of a [`Trajectory`], its rows gathered.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample<'a> {
    /// Its time.
    pub time: f64,
    /// Its leg.
    pub leg: usize,
    /// Its position.
    pub position: &'a [f64],
    /// Its velocity.
    pub velocity: &'a [f64],
    /// Its acceleration.
    pub acceleration: &'a [f64],
}

impl Trajectory {
    /// The samples in time order, for callers that want one sample's values together.
    pub fn samples(&self) -> impl ExactSizeIterator<Item = Sample<'_>> + '_ {
        let d = self.dims;
        (0..self.time.len()).map(move |i| Sample {
            time: self.time[i],
            leg: self.leg[i],
            position: &self.position[i * d..(i + 1) * d],
            velocity: &self.velocity[i * d..(i + 1) * d],
            acceleration: &self.acceleration[i * d..(i + 1) * d],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn limits(velocity: f64, acceleration: f64, jerk: f64) -> AxisLimits {
        AxisLimits {
            velocity,
            acceleration,
            jerk,
        }
    }

    fn one_leg(length: f64, l: AxisLimits) -> Profile {
        Path::plan(&[[0.0], [length]], &Limits::Uniform(l), 0.0)
            .unwrap()
            .legs()[0]
            .profile
    }

    fn close(found: f64, expected: f64, tolerance: f64) {
        assert!(
            (found - expected).abs() <= tolerance,
            "{found} is not {expected} ± {tolerance}"
        );
    }

    /// Every property a sampled trajectory must have: it starts and ends exactly on the
    /// waypoints at rest, stays within every axis's limits (jerk by finite differences), its
    /// positions integrate its velocities, and it is at rest at the end of every leg.
    fn check(waypoints: &[Vec<f64>], limits: &Limits, dwell: f64, dt: f64) -> (Path, Trajectory) {
        let path = Path::plan(waypoints, limits, dwell).unwrap();
        let out = path.sample(dt).unwrap();
        let d = waypoints[0].len();
        let samples: Vec<Sample> = out.samples().collect();
        let (first, last) = (samples[0], samples[samples.len() - 1]);
        assert_eq!(first.time, 0.0);
        assert_eq!(first.position, &waypoints[0][..]);
        assert_eq!(last.time, path.duration());
        assert_eq!(last.position, &waypoints[waypoints.len() - 1][..]);
        for s in [first, last] {
            assert!(s.velocity.iter().chain(s.acceleration).all(|x| *x == 0.0));
        }
        // Rounding blurs each sample's time within a leg by about an ulp of the clock (taken
        // generously as 1e-12 of it), and each position by an ulp of the largest coordinate.
        let blur = 1e-12 * path.duration().max(1.0);
        let scale = waypoints
            .iter()
            .flatten()
            .fold(1.0_f64, |m, x| m.max(x.abs()));
        for s in &samples {
            for axis in 0..d {
                let l = limits.axis(axis);
                assert!(s.velocity[axis].abs() <= l.velocity * (1.0 + 1e-9));
                assert!(s.acceleration[axis].abs() <= l.acceleration * (1.0 + 1e-9));
            }
            // Rest-to-rest: from rest, speed grows at most as J·τ²/2 and |a| as J·τ, where τ
            // is the time since the leg's start or until its end.
            if let Some(leg) = path.legs().get(s.leg) {
                let p = leg.profile;
                let tau = (s.time - leg.start).min(leg.start + p.duration() - s.time);
                let speed = s.velocity.iter().fold(0.0_f64, |n, v| n.hypot(*v));
                let accel = s.acceleration.iter().fold(0.0_f64, |n, a| n.hypot(*a));
                // A sample on a leg's boundary (τ = 0 up to rounding) may carry the rounding
                // residue of the profile there, bounded by the same blur.
                let tau = tau.max(0.0) * (1.0 + 1e-9) + blur;
                assert!(speed <= 0.5 * p.jerk * tau * tau, "{s:?}");
                assert!(accel <= p.jerk * tau, "{s:?}");
            }
        }
        for pair in samples.windows(2) {
            let (s0, s1) = (pair[0], pair[1]);
            let h = s1.time - s0.time;
            assert!(h > 0.0 && s1.leg >= s0.leg);
            for axis in 0..d {
                let j = limits.axis(axis).jerk;
                let da = s1.acceleration[axis] - s0.acceleration[axis];
                assert!(
                    da.abs() <= j * (h * (1.0 + 1e-6) + 2.0 * blur),
                    "jerk {} over {j} at {}",
                    da / h,
                    s0.time
                );
                // The trapezoid rule's error is at most h³/12 · max|v″| = h³/12 · J.
                let dp = s1.position[axis] - s0.position[axis];
                let trapezoid = 0.5 * (s0.velocity[axis] + s1.velocity[axis]) * h;
                assert!(
                    (dp - trapezoid).abs()
                        <= j * h * (h * h / 12.0 * (1.0 + 1e-6) + blur) + 1e-12 * scale,
                    "position {dp} but velocity integrates to {trapezoid} at {}",
                    s0.time
                );
            }
        }
        (path, out)
    }

    #[test]
    fn textbook_case_reaches_velocity_and_acceleration() {
        // Biagiotti & Melchiorri's Example 3.9 limits (v_max 5, a_max 10, j_max 30, 10 long)
        // from rest: Tj = a/j = 1/3, Ta = Tj + v/a = 5/6 (the book's Td = 0.8333),
        // Tv = h/v − Ta = 7/6, T = 17/6.
        let p = one_leg(10.0, limits(5.0, 10.0, 30.0));
        close(p.jerk_time, 1.0 / 3.0, 1e-12);
        close(p.accel_time, 5.0 / 6.0, 1e-12);
        close(p.cruise_time, 7.0 / 6.0, 1e-12);
        close(p.duration(), 17.0 / 6.0, 1e-9);
        close(p.peak_velocity, 5.0, 1e-12);
        close(p.peak_acceleration, 10.0, 1e-12);
        // At the end of the first jerk phase: s = j·Tj³/6, v = j·Tj²/2, a = j·Tj.
        let (s, v, a) = p.at(1.0 / 3.0);
        close(s, 30.0 / 27.0 / 6.0, 1e-12);
        close(v, 5.0 / 3.0, 1e-12);
        close(a, 10.0, 1e-12);
        // Cruising from Ta, having covered v·Ta/2, and halfway at T/2.
        let (s, v, a) = p.at(5.0 / 6.0);
        close(s, 25.0 / 12.0, 1e-12);
        close(v, 5.0, 1e-12);
        assert_eq!(a, 0.0);
        close(p.at(17.0 / 12.0).0, 5.0, 1e-12);
        let (s, v, a) = p.at(17.0 / 6.0 - 1.0 / 3.0);
        close(s, 10.0 - 30.0 / 27.0 / 6.0, 1e-12);
        close(v, 5.0 / 3.0, 1e-12);
        close(a, -10.0, 1e-12);
        check(
            &[vec![0.0], vec![10.0]],
            &Limits::Uniform(limits(5.0, 10.0, 30.0)),
            0.0,
            1e-3,
        );
    }

    #[test]
    fn short_leg_reaches_acceleration_only() {
        // 3 long: a = 10 is reached (2·a³/j² = 2.22 ≤ 3) but not v = 5 (v·Ta = 4.17 > 3):
        // Tj = 1/3, Ta = (Tj + √(Tj² + 4h/a))/2.
        let p = one_leg(3.0, limits(5.0, 10.0, 30.0));
        close(p.jerk_time, 1.0 / 3.0, 1e-12);
        close(p.accel_time, 0.7391854679105889, 1e-12);
        assert_eq!(p.cruise_time, 0.0);
        close(p.duration(), 1.4783709358211778, 1e-9);
        close(p.peak_velocity, 4.058521345772556, 1e-12);
        close(p.peak_acceleration, 10.0, 1e-12);
        check(
            &[vec![0.0], vec![3.0]],
            &Limits::Uniform(limits(5.0, 10.0, 30.0)),
            0.0,
            1e-3,
        );
    }

    #[test]
    fn shorter_leg_reaches_neither() {
        // 1 long: jerk phases only, h = 2·j·Tj³, so Tj = (1/60)^⅓ and T = 4·Tj.
        let p = one_leg(1.0, limits(5.0, 10.0, 30.0));
        close(p.jerk_time, 0.2554364774645177, 1e-12);
        close(p.accel_time, 2.0 * 0.2554364774645177, 1e-12);
        close(p.duration(), 1.0217459098580708, 1e-9);
        close(p.peak_velocity, 1.9574338205844317, 1e-12);
        close(p.peak_acceleration, 7.663094323935531, 1e-12);
        check(
            &[vec![0.0], vec![1.0]],
            &Limits::Uniform(limits(5.0, 10.0, 30.0)),
            0.0,
            1e-3,
        );
    }

    #[test]
    fn slow_leg_reaches_velocity_only() {
        // v·j = 60 < a² = 100: v = 2 is reached with jerk alone, Tj = √(v/j), Ta = 2·Tj,
        // T = h/v + Ta.
        let p = one_leg(10.0, limits(2.0, 10.0, 30.0));
        close(p.jerk_time, 0.2581988897471611, 1e-12);
        close(p.duration(), 5.516397779494322, 1e-9);
        close(p.peak_velocity, 2.0, 1e-12);
        close(p.peak_acceleration, 30.0 * 0.2581988897471611, 1e-12);
        check(
            &[vec![0.0], vec![10.0]],
            &Limits::Uniform(limits(2.0, 10.0, 30.0)),
            0.0,
            1e-3,
        );
    }

    #[test]
    fn the_slowest_axis_binds() {
        // Direction (0.6, 0.8): y's limits (1 / 0.8 along the path) bind before x's.
        let per_axis = Limits::PerAxis(vec![limits(10.0, 10.0, 100.0), limits(1.0, 2.0, 5.0)]);
        let waypoints = [vec![0.0, 0.0], vec![30.0, 40.0]];
        let (path, out) = check(&waypoints, &per_axis, 0.0, 1e-3);
        let p = path.legs()[0].profile;
        close(p.peak_velocity, 1.0 / 0.8, 1e-12);
        close(p.peak_acceleration, 2.0 / 0.8, 1e-12);
        close(p.jerk, 5.0 / 0.8, 1e-12);
        let max = |values: &[f64], axis: usize| {
            values
                .iter()
                .skip(axis)
                .step_by(2)
                .fold(0.0_f64, |m, v| m.max(v.abs()))
        };
        close(max(&out.velocity, 1), 1.0, 1e-12);
        close(max(&out.velocity, 0), 0.75, 1e-12);
        close(max(&out.acceleration, 1), 2.0, 1e-12);
        // A leg along x alone ignores y's limits.
        let along_x = Path::plan(&[[0.0, 0.0], [30.0, 0.0]], &per_axis, 0.0).unwrap();
        close(along_x.legs()[0].profile.peak_velocity, 10.0, 1e-12);
    }

    #[test]
    fn rests_and_dwells_at_every_waypoint() {
        let uniform = Limits::Uniform(limits(1.0, 2.0, 10.0));
        let waypoints = [vec![0.0], vec![0.0], vec![1.0], vec![-1.0]];
        let (path, out) = check(&waypoints, &uniform, 0.25, 1e-3);
        let legs = path.legs();
        assert_eq!(legs.len(), 3);
        assert_eq!(legs[0].profile.duration(), 0.0);
        assert_eq!(
            (legs[0].dwell, legs[1].dwell, legs[2].dwell),
            (0.25, 0.25, 0.0)
        );
        close(legs[1].start, 0.25, 0.0);
        close(legs[2].start, 0.5 + legs[1].profile.duration(), 1e-12);
        close(
            path.duration(),
            0.5 + legs[1].profile.duration() + legs[2].profile.duration(),
            1e-12,
        );
        for s in out.samples() {
            if s.time < 0.25 {
                assert_eq!((s.leg, s.position[0], s.velocity[0]), (0, 0.0, 0.0));
            }
            if s.time >= legs[2].start - 0.25 && s.time < legs[2].start {
                assert_eq!((s.leg, s.position[0], s.velocity[0]), (1, 1.0, 0.0));
            }
        }
    }

    #[test]
    fn ends_exactly_on_the_last_waypoint_off_the_grid() {
        let uniform = Limits::Uniform(limits(5.0, 10.0, 30.0));
        let path = Path::plan(&[[0.0], [10.0]], &uniform, 0.0).unwrap();
        let out = path.sample(0.1).unwrap();
        // T = 17/6 is no multiple of 0.1: 29 grid samples (0 … 2.8) and the end.
        assert_eq!(out.time.len(), 30);
        close(out.time[28], 2.8, 1e-12);
        assert_eq!(out.time[29], path.duration());
        close(out.time[29], 17.0 / 6.0, 1e-12);
        assert_eq!((out.position[29], out.velocity[29]), (10.0, 0.0));
        // A period dividing T ends on the grid without a duplicate.
        let out = path.sample(path.duration() / 100.0).unwrap();
        assert_eq!(out.time.len(), 101);
        assert_eq!(out.position[100], 10.0);
    }

    #[test]
    fn a_single_waypoint_is_one_sample() {
        let uniform = Limits::Uniform(limits(1.0, 1.0, 1.0));
        let path = Path::plan(&[[1.0, 2.0]], &uniform, 0.5).unwrap();
        assert!(path.legs().is_empty());
        assert_eq!(path.duration(), 0.0);
        let out = path.sample(0.01).unwrap();
        assert_eq!(out.time, vec![0.0]);
        assert_eq!(out.leg, vec![0]);
        assert_eq!(out.position, vec![1.0, 2.0]);
        assert_eq!(out.velocity, vec![0.0, 0.0]);
    }

    #[test]
    fn bad_input_is_an_error() {
        let ok = limits(1.0, 1.0, 1.0);
        let uniform = Limits::Uniform(ok);
        let no_points: [[f64; 1]; 0] = [];
        assert_eq!(
            Path::plan(&no_points, &uniform, 0.0),
            Err(ScurveError::NoWaypoints)
        );
        let empty: [&[f64]; 1] = [&[]];
        assert_eq!(Path::plan(&empty, &uniform, 0.0), Err(ScurveError::NoAxes));
        let ragged = [vec![0.0, 1.0], vec![0.0]];
        assert_eq!(
            Path::plan(&ragged, &uniform, 0.0),
            Err(ScurveError::Ragged {
                waypoint: 1,
                found: 1,
                expected: 2
            })
        );
        for value in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let err = Path::plan(&[[0.0, 0.0], [1.0, value]], &uniform, 0.0).unwrap_err();
            assert!(matches!(
                err,
                ScurveError::NonFinite {
                    waypoint: 1,
                    axis: 1,
                    ..
                }
            ));
        }
        assert_eq!(
            Path::plan(&[[0.0, 0.0]], &Limits::PerAxis(vec![ok]), 0.0),
            Err(ScurveError::LimitCount {
                found: 1,
                expected: 2
            })
        );
        for value in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            for (quantity, bad) in [
                ("velocity", limits(value, 1.0, 1.0)),
                ("acceleration", limits(1.0, value, 1.0)),
                ("jerk", limits(1.0, 1.0, value)),
            ] {
                let per_axis = Limits::PerAxis(vec![ok, bad]);
                let err = Path::plan(&[[0.0, 0.0]], &per_axis, 0.0).unwrap_err();
                assert!(
                    matches!(err, ScurveError::BadLimit { axis: 1, quantity: q, .. } if q == quantity),
                    "{err}"
                );
                let err = Path::plan(&[[0.0]], &Limits::Uniform(bad), 0.0).unwrap_err();
                assert!(matches!(err, ScurveError::BadLimit { axis: 0, .. }));
            }
            if value != 0.0 {
                assert!(matches!(
                    Path::plan(&[[0.0]], &uniform, value),
                    Err(ScurveError::BadDwell(_))
                ));
            }
            let path = Path::plan(&[[0.0]], &uniform, 0.0).unwrap();
            assert!(matches!(path.sample(value), Err(ScurveError::BadPeriod(_))));
        }
        assert_eq!(
            Path::plan(&[[-1e308], [1e308]], &uniform, 0.0),
            Err(ScurveError::Overflow { leg: 0 })
        );
        let long = Path::plan(&[[0.0], [1e6]], &uniform, 0.0).unwrap();
        let err = long.sample(1e-3).unwrap_err();
        assert!(matches!(err, ScurveError::TooManySamples { dt: 1e-3, .. }));
        assert!(err.to_string().contains("1000002"), "{err}");
        assert!(long.sample(1.0).is_ok());
        // Errors are messages, not panics, even for a limit too tiny to time a leg.
        let crawl = Limits::Uniform(limits(1e-300, 1.0, 1.0));
        assert!(matches!(
            Path::plan(&[[0.0], [1e300]], &crawl, 0.0),
            Err(ScurveError::Overflow { leg: 0 })
        ));
    }

    /// Log-uniform in [lo, hi], so random cases span orders of magnitude.
    fn log_uniform(lo: f64, hi: f64) -> impl Strategy<Value = f64> {
        (lo.ln()..hi.ln()).prop_map(f64::exp)
    }

    proptest! {
        /// Each of the four cases, its length picked inside that case's range of distances.
        #[test]
        fn every_case_keeps_the_limits(
            v in log_uniform(0.1, 10.0),
            a in log_uniform(0.1, 10.0),
            ratio in log_uniform(1.1, 10.0),
            case in 0..4_usize,
            fraction in 0.05..0.95_f64,
        ) {
            // Cases 0 and 2 need v·j ≥ a² (a is reached on the way to v), case 1 the opposite.
            let j = if case == 1 { a * a / v / ratio } else { a * a / v * ratio };
            let ta_v = if v * j >= a * a { a / j + v / a } else { 2.0 * (v / j).sqrt() };
            let (to_v, to_a) = (v * ta_v, 2.0 * a * a * a / (j * j));
            let length = match case {
                0 | 1 => to_v * (1.0 + 5.0 * fraction),
                2 => to_a + fraction * (to_v - to_a),
                _ => fraction * to_v.min(to_a),
            };
            let l = limits(v, a, j);
            let p = one_leg(length, l);
            let reached = |peak: f64, limit: f64| (peak - limit).abs() <= 1e-9 * limit;
            let (reaches_v, reaches_a) = [(true, true), (true, false), (false, true), (false, false)][case];
            prop_assert_eq!(reached(p.peak_velocity, v), reaches_v);
            prop_assert_eq!(reached(p.peak_acceleration, a), reaches_a);
            prop_assert_eq!(p.cruise_time > 0.0, reaches_v);
            // Speeding up and slowing down each cover v_peak·Ta/2, cruising v_peak·Tv.
            close(p.peak_velocity * (p.accel_time + p.cruise_time), length, 1e-9 * length);
            check(&[vec![0.0], vec![length]], &Limits::Uniform(l), 0.0, p.duration() / 3000.0);
        }

        /// Random waypoints (repeats included) in 1 to 3 dimensions, per-axis limits, dwell.
        #[test]
        fn random_paths_keep_the_limits(
            dims in 1..=3_usize,
            raw in prop::collection::vec(prop::collection::vec(-3..=3_i32, 3), 2..6),
            axes in prop::collection::vec((log_uniform(0.1, 10.0), log_uniform(0.1, 10.0), log_uniform(0.1, 100.0)), 3),
            dwell in prop_oneof![Just(0.0), 0.0..0.5_f64],
            uniform in any::<bool>(),
        ) {
            let waypoints: Vec<Vec<f64>> = raw.iter().map(|w| w[..dims].iter().map(|c| *c as f64 * 0.7).collect()).collect();
            let per_axis: Vec<AxisLimits> = axes[..dims].iter().map(|&(v, a, j)| limits(v, a, j)).collect();
            let limits = if uniform { Limits::Uniform(per_axis[0]) } else { Limits::PerAxis(per_axis) };
            let duration = Path::plan(&waypoints, &limits, dwell).unwrap().duration();
            let dt = if duration > 0.0 { duration / 3000.0 } else { 0.01 };
            check(&waypoints, &limits, dwell, dt);
        }
    }
}
