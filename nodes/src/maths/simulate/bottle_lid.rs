//! Bottle-lid opening with a bottle opener (paper 000 §III-A, Figs. 4, 7 and 8): (a) the
//! opener moves to the lid, free; 1: it touches the lid's top (the 0.5 N fluctuation, then
//! the slower rise of Fig. 4); (b) it slides to engage its protrusion; 2: the protrusion meets
//! the lid's edge; (c) pressed against top and edge; 3: lifting, the protrusion catches under
//! the lid's rim; (d) lifted against the rim's strong friction until the lid gives; 4: the lid
//! opens and is released, rubbing against the bottle for a while (a wider window, 25 steps);
//! (e) the opener moves away, free.

use nalgebra::Vector3;

use super::tool::{Plane, Sensors, Waypoint, demonstrate, labelled_trial};
use super::{Demonstrator, Random, SimTrial};

/// Tolerance of points 1–3: 10 steps of 8 ms; of point 4: 25 steps (paper 000 §III-A).
const WINDOW: f64 = 0.04;
const WINDOW_OPEN: f64 = 0.1;
/// How long the opened lid rubs against the bottle, s.
const RELEASE: f64 = 0.2;

/// One trial.
pub fn simulate(who: &Demonstrator, rng: &mut Random) -> SimTrial {
    let spread = who.variability;
    let slow = |rng: &mut Random, s: f64| rng.vary(s * who.slowness, spread);
    // The lid's top is z = 0; its edge stops the protrusion at x = 0; under the rim the
    // protrusion has `clearance` before it catches.
    let clearance = rng.uniform(0.0005, 0.001);
    let press = rng.vary(0.007 * who.force, spread);
    let push = rng.vary(0.008 * who.force, spread);
    // The lid gives way at this lifting force, N.
    let holding = rng.vary(6.0 * who.force.sqrt(), 0.15);
    let start = Vector3::new(
        rng.uniform(-0.08, -0.05),
        rng.uniform(-0.02, 0.02),
        rng.uniform(0.06, 0.09),
    );
    let y = rng.normal(0.0, 0.001);
    let from = -rng.uniform(0.008, 0.015);
    let lean = rng.normal(0.0, 0.03);
    let attitude = |pitch: f64, rng: &mut Random| {
        Vector3::new(rng.normal(0.0, 0.02), lean + pitch, rng.normal(0.0, 0.04))
    };
    let w = |p: Vector3<f64>, attitude: Vector3<f64>, duration: f64| Waypoint {
        p,
        attitude,
        duration,
    };
    // Lifting aims well above the catch: the hand pulls until the lid gives.
    let lift = clearance + holding / 400.0 * 1.6;
    let path = [
        w(start, attitude(0.0, rng), 0.0),
        // (a) to just above the lid, then down onto its top.
        w(
            Vector3::new(from, y, 0.004),
            attitude(0.0, rng),
            slow(rng, 1.3),
        ),
        w(
            Vector3::new(from, y, -press),
            attitude(0.0, rng),
            slow(rng, 0.6),
        ),
        // (b) slide to the edge, pushing into it (c).
        w(
            Vector3::new(push, y, -press),
            attitude(0.05, rng),
            slow(rng, 1.1),
        ),
        w(
            Vector3::new(push, y, -press),
            attitude(0.05, rng),
            slow(rng, 0.5),
        ),
        // (d) lever up: the protrusion catches under the rim and is held until the lid
        // gives; (e) the lid is off and the opener rises freely.
        w(
            Vector3::new(push, y, lift),
            attitude(0.35, rng),
            slow(rng, 1.6),
        ),
        w(
            Vector3::new(push - 0.01, y, 0.05),
            attitude(0.4, rng),
            slow(rng, 1.0),
        ),
    ];
    let near_edge = move |p: &Vector3<f64>| p.x > -0.002 && p.z < 0.02;
    let mut top = Plane::new("top", Vector3::z(), 0.0, Box::new(|p| p.z > -0.004));
    top.friction = rng.vary(0.3, 0.1);
    top.group = 1;
    let mut edge = Plane::new(
        "edge",
        -Vector3::x(),
        0.0,
        Box::new(|p: &Vector3<f64>| p.z < 0.004),
    );
    edge.friction = rng.vary(0.3, 0.1);
    edge.group = 1;
    let mut rim = Plane::new("rim", -Vector3::z(), -clearance, Box::new(near_edge));
    rim.friction = rng.vary(0.8, 0.1);
    rim.breaks_at = Some(holding);
    rim.release_s = RELEASE;
    rim.group = 1;
    let sensors = Sensors {
        // The opener's tip sits ahead of and below the sensor: lifting shows as a moment.
        lever: Vector3::new(0.08, 0.0, -0.03),
        ..Sensors::default()
    };
    let rec = demonstrate(&path, &[top, edge, rim], &sensors, rng);
    let e = &rec.events;
    let points = [
        ("1 contact with the lid", e.touched("top"), WINDOW),
        ("2 protrusion meets the edge", e.touched("edge"), WINDOW),
        ("3 caught under the rim", e.touched("rim"), WINDOW),
        // The lid gives, then rubs free over the release time: the middle of it.
        (
            "4 lid opens",
            e.broke("rim").map(|t| t + RELEASE / 2.0),
            WINDOW_OPEN,
        ),
    ];
    labelled_trial("bottle_lid", who, rec, points)
}
