//! A hand-held tool on a 6-axis F/T sensor (paper 000 §II-A): a point mass at the tool tip
//! pulled by the hand's impedance toward a minimum-jerk path through waypoints, against plane
//! contacts that are springs with damping and Coulomb friction. The sensor between handle and
//! tool reads the hand's force and the contact's moment about the sensor; the motion capture
//! reads the tool's pose. Everything is integrated at 1 kHz and sampled every 8 ms.
//!
//! At a contact onset the tool's mass on the stiff, lightly damped contact gives a fast change
//! of 0.5–1 N within some 30 ms (paper 000 Fig. 4 shows about 0.5 N), followed by the slower
//! rise of the hand's pressing force.

use nalgebra::Vector3;

use super::{Demonstrator, Random, SimTrial, Stream, Tremor, min_jerk, min_jerk_rate};
use crate::dataset::{Labels, Point};

/// Integration step, s.
const DT: f64 = 0.001;
/// Sensor and motion-capture sample period (paper 000: 8 ms).
pub const SAMPLE: f64 = 0.008;
/// Tool mass beyond the hand, kg.
const MASS: f64 = 0.3;
/// Hand stiffness, N/m, and damping ratio (a relaxed, compliant grip).
const HAND_STIFFNESS: f64 = 400.0;
const HAND_DAMPING_RATIO: f64 = 0.7;
/// Friction regularisation: below this sliding speed friction fades in, m/s.
const STICTION_SPEED: f64 = 0.002;

/// Where a plane applies.
pub type Region = Box<dyn Fn(&Vector3<f64>) -> bool>;

/// A plane contact: the free side is `normal · p ≥ offset`; inside `region` a tip that
/// penetrates feels a spring-damper force along the normal and friction against sliding.
pub struct Plane {
    /// Name, for the events.
    pub name: &'static str,
    /// Unit normal pointing to the free side.
    pub normal: Vector3<f64>,
    /// Offset along the normal.
    pub offset: f64,
    /// Where the plane exists.
    pub region: Region,
    /// N/m.
    pub stiffness: f64,
    /// Damping ratio of the contact with the tool's mass.
    pub damping_ratio: f64,
    /// Coulomb friction coefficient.
    pub friction: f64,
    /// The contact gives way when its normal force exceeds this, N (a lid popping open).
    pub breaks_at: Option<f64>,
    /// After giving way, its stiffness fades to zero over this many seconds (rubbing).
    pub release_s: f64,
    /// Planes of the same group give way together.
    pub group: u32,
}

impl Plane {
    /// A plane with the usual contact constants.
    pub fn new(name: &'static str, normal: Vector3<f64>, offset: f64, region: Region) -> Self {
        Plane {
            name,
            normal: normal.normalize(),
            offset,
            region,
            stiffness: 6000.0,
            damping_ratio: 0.12,
            friction: 0.3,
            breaks_at: None,
            release_s: 0.0,
            group: 0,
        }
    }
}

/// A point the hand moves the tip to, in `duration` seconds, and the tool's attitude there.
#[derive(Debug, Clone, Copy)]
pub struct Waypoint {
    /// Tip position, m.
    pub p: Vector3<f64>,
    /// Roll, pitch, yaw at the waypoint, rad.
    pub attitude: Vector3<f64>,
    /// Time to get there from the previous one, s.
    pub duration: f64,
}

/// When each plane first touched, and when it gave way or was left.
#[derive(Debug, Clone, Default)]
pub struct Events {
    /// (plane, time of first contact).
    pub touched: Vec<(&'static str, f64)>,
    /// (plane, time it gave way).
    pub broke: Vec<(&'static str, f64)>,
    /// (plane, time the tip last left it while it still existed elsewhere).
    pub left: Vec<(&'static str, f64)>,
}

impl Events {
    /// First contact with `plane`.
    pub fn touched(&self, plane: &str) -> Option<f64> {
        self.touched.iter().find(|(n, _)| *n == plane).map(|e| e.1)
    }
    /// When `plane` gave way.
    pub fn broke(&self, plane: &str) -> Option<f64> {
        self.broke.iter().find(|(n, _)| *n == plane).map(|e| e.1)
    }
    /// The first time the tip left `plane` after touching it.
    pub fn left(&self, plane: &str) -> Option<f64> {
        self.left.iter().find(|(n, _)| *n == plane).map(|e| e.1)
    }
}

/// What the sensors of one simulated demonstration read.
pub struct Recording {
    /// `ft`: fx[N] … mz[Nm].
    pub ft: Stream,
    /// `pose`: px[m] … yaw[rad].
    pub pose: Stream,
    /// Contact events, the ground truth.
    pub events: Events,
}

/// Sensor noise and the tip's lever arm from the sensor.
pub struct Sensors {
    /// Force noise, N (standard deviation).
    pub force_noise: f64,
    /// Moment noise, N·m.
    pub moment_noise: f64,
    /// Position noise of the motion capture, m.
    pub position_noise: f64,
    /// Attitude noise, rad.
    pub attitude_noise: f64,
    /// From the sensor to the tool tip, m.
    pub lever: Vector3<f64>,
}

impl Default for Sensors {
    fn default() -> Self {
        Sensors {
            force_noise: 0.03,
            moment_noise: 0.0015,
            position_noise: 0.0001,
            attitude_noise: 0.0005,
            lever: Vector3::new(0.0, 0.0, -0.1),
        }
    }
}

/// The hand's target at time `t` along the waypoints: position, velocity, attitude.
fn target(path: &[Waypoint], t: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
    let mut start = 0.0;
    for pair in path.windows(2) {
        let (from, to) = (pair[0], pair[1]);
        if t < start + to.duration {
            let s = (t - start) / to.duration;
            let k = min_jerk(s);
            let rate = min_jerk_rate(s) / to.duration;
            return (
                from.p + (to.p - from.p) * k,
                (to.p - from.p) * rate,
                from.attitude + (to.attitude - from.attitude) * k,
            );
        }
        start += to.duration;
    }
    let last = path.last().expect("a path");
    (last.p, Vector3::zeros(), last.attitude)
}

/// Total time along the path.
pub fn path_duration(path: &[Waypoint]) -> f64 {
    path.iter().skip(1).map(|w| w.duration).sum()
}

/// Integrates the demonstration along `path` against `planes` and samples the sensors.
pub fn demonstrate(
    path: &[Waypoint],
    planes: &[Plane],
    sensors: &Sensors,
    rng: &mut Random,
) -> Recording {
    let hand_damping = 2.0 * HAND_DAMPING_RATIO * (HAND_STIFFNESS * MASS).sqrt();
    let end = path_duration(path) + 0.5;
    let mut p = path[0].p;
    let mut v = Vector3::zeros();
    let mut tremor = [0; 3].map(|_| Tremor::new(9.0, 0.0002, DT));
    let mut touching = vec![false; planes.len()];
    let mut broken: Vec<Option<f64>> = vec![None; planes.len()];
    let mut events = Events::default();
    let mut ft = Stream::new(
        "ft",
        &["fx[N]", "fy[N]", "fz[N]", "mx[Nm]", "my[Nm]", "mz[Nm]"],
        4,
    );
    let mut pose = Stream::new(
        "pose",
        &[
            "px[m]",
            "py[m]",
            "pz[m]",
            "roll[rad]",
            "pitch[rad]",
            "yaw[rad]",
        ],
        5,
    );
    let steps_per_sample = (SAMPLE / DT).round() as usize;
    let steps = (end / DT).ceil() as usize;
    for step in 0..steps {
        let t = step as f64 * DT;
        let (pd, vd, attitude) = target(path, t);
        let shake = Vector3::new(
            tremor[0].next(rng),
            tremor[1].next(rng),
            tremor[2].next(rng),
        );
        let hand = (pd + shake - p) * HAND_STIFFNESS + (vd - v) * hand_damping;
        let mut contact = Vector3::zeros();
        for (i, plane) in planes.iter().enumerate() {
            let fade = match broken[i] {
                Some(at) if plane.release_s > 0.0 => (1.0 - (t - at) / plane.release_s).max(0.0),
                Some(_) => 0.0,
                None => 1.0,
            };
            let depth = plane.offset - plane.normal.dot(&p);
            let inside = fade > 0.0 && depth > 0.0 && (plane.region)(&p);
            let normal_force = if inside {
                let k = plane.stiffness * fade;
                let c = 2.0 * plane.damping_ratio * (plane.stiffness * MASS).sqrt() * fade;
                (k * depth - c * plane.normal.dot(&v)).max(0.0)
            } else {
                0.0
            };
            if normal_force > 0.0 && !touching[i] {
                touching[i] = true;
                if events.touched(plane.name).is_none() {
                    events.touched.push((plane.name, t));
                }
            } else if normal_force == 0.0 && touching[i] && depth <= 0.0 {
                touching[i] = false;
                if events.left(plane.name).is_none() {
                    events.left.push((plane.name, t));
                }
            } else if touching[i] && !(plane.region)(&p) && events.left(plane.name).is_none() {
                // Slid off its edge (the peg over the hole).
                touching[i] = false;
                events.left.push((plane.name, t));
            }
            if let Some(limit) = plane.breaks_at
                && broken[i].is_none()
                && normal_force > limit
            {
                for (j, other) in planes.iter().enumerate() {
                    if other.group == plane.group && broken[j].is_none() {
                        broken[j] = Some(t);
                        events.broke.push((other.name, t));
                    }
                }
            }
            let tangential = v - plane.normal * plane.normal.dot(&v);
            let speed = tangential.norm();
            let friction = if speed > 1e-9 {
                -tangential / speed
                    * (plane.friction * normal_force * (speed / STICTION_SPEED).tanh())
            } else {
                Vector3::zeros()
            };
            contact += plane.normal * normal_force + friction;
        }
        v += (hand + contact) / MASS * DT;
        p += v * DT;
        if step % steps_per_sample == 0 {
            // The sensor carries the hand's force on the tool, and the moment of the contact
            // force at the tip about the sensor (opposite sign: the hand balances it).
            let moment = -sensors.lever.cross(&contact);
            let mut row = [0.0; 6];
            for k in 0..3 {
                row[k] = hand[k] + rng.normal(0.0, sensors.force_noise);
                row[3 + k] = moment[k] + rng.normal(0.0, sensors.moment_noise);
            }
            ft.push(t, &row);
            let mut row = [0.0; 6];
            for k in 0..3 {
                row[k] = p[k] + rng.normal(0.0, sensors.position_noise);
                row[3 + k] = attitude[k] + rng.normal(0.0, sensors.attitude_noise);
            }
            pose.push(t, &row);
        }
    }
    Recording { ft, pose, events }
}

/// A tool-task trial: the recording's streams and its labelled points, each a name, the
/// event's time (to the integration step) and the half-width of its window.
pub fn labelled_trial(
    task: &str,
    who: &Demonstrator,
    rec: Recording,
    points: [(&str, Option<f64>, f64); 4],
) -> SimTrial {
    let point = points
        .into_iter()
        .map(|(name, t, window)| Point {
            name: name.to_owned(),
            t: t.map_or(f64::NAN, |t| (t * 1000.0).round() / 1000.0),
            before: window,
            after: window,
        })
        .collect();
    SimTrial {
        task: task.to_owned(),
        demonstrator: who.name.clone(),
        streams: vec![rec.ft, rec.pose],
        audio: Vec::new(),
        labels: Labels {
            point,
            ..Labels::default()
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Pressing onto a table: the force settles at stiffness × how far the target is below
    /// the surface, after an onset transient of some tenths of a newton.
    #[test]
    fn pressing_on_a_table_settles_at_the_hand_force_with_an_onset_fluctuation() {
        let mut rng = Random::new(3, 0);
        let at = |z: f64, duration: f64| Waypoint {
            p: Vector3::new(0.0, 0.0, z),
            attitude: Vector3::zeros(),
            duration,
        };
        let path = [at(0.02, 0.0), at(-0.01, 1.0), at(-0.01, 1.0)];
        let table = Plane::new("table", Vector3::z(), 0.0, Box::new(|_| true));
        let rec = demonstrate(&path, &[table], &Sensors::default(), &mut rng);
        let touch = rec.events.touched("table").expect("touches");
        assert!((0.4..0.9).contains(&touch), "{touch}");
        // Settled: the hand pushes down 400 N/m × ~1 cm; the sensor reads it as fz < 0.
        let last = rec.ft.row(rec.ft.times.len() - 1);
        assert!((last[2] + 4.0).abs() < 0.3, "{last:?}");
        // The moment of a vertical force at a tip straight below the sensor is zero.
        assert!(last[3].abs() < 0.01 && last[4].abs() < 0.01);
        // The onset: within 60 ms of contact the force swings by more than the noise.
        let i0 = (touch / SAMPLE) as usize;
        let window: Vec<f64> = (i0..i0 + 8).map(|i| rec.ft.row(i)[2]).collect();
        let swing = window.iter().cloned().fold(f64::MIN, f64::max)
            - window.iter().cloned().fold(f64::MAX, f64::min);
        assert!(swing > 0.3, "{window:?}");
    }
}
