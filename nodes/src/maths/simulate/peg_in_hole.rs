//! Peg-in-hole (paper 000 §III-A, Figs. 6 and 8): five primitives separated by four contact
//! events. (a) the peg moves near the hole, free; 1: it touches the table; (b) it explores
//! the surface toward the hole, pressed down, with friction; 2: its tip reaches the hole and
//! is released; (c) it drops into the hole; 3: it is caught by the hole's wall (horizontal
//! constraint); (d) it is pushed down along the wall, with friction; 4: it reaches the bottom
//! (vertical constraint); (e) it is held pressed in.

use nalgebra::Vector3;

use super::tool::{Plane, Sensors, Waypoint, demonstrate, labelled_trial};
use super::{Demonstrator, Random, SimTrial};

/// Tolerance of a labelled point: 10 steps of 8 ms (paper 000 §III-A), centred.
const WINDOW: f64 = 0.04;

/// One trial.
pub fn simulate(who: &Demonstrator, rng: &mut Random) -> SimTrial {
    let spread = who.variability;
    let slow = |rng: &mut Random, s: f64| rng.vary(s * who.slowness, spread);
    // Hole at the origin, radius 6 mm for the tip, 25 mm deep; its far wall stops the tip
    // 2 mm past the centre (the peg's own radius).
    let hole_radius = 0.006;
    let wall = rng.uniform(0.0015, 0.0025);
    let depth = rng.vary(0.025, 0.05);
    // How hard the hand presses: the target lies this far beyond the surface.
    let press = rng.vary(0.008 * who.force, spread);
    let side = rng.vary(0.006 * who.force, spread);
    let start = Vector3::new(
        rng.uniform(-0.09, -0.06),
        rng.uniform(-0.02, 0.02),
        rng.uniform(0.07, 0.1),
    );
    let explore_from = -hole_radius - rng.uniform(0.008, 0.02);
    let y = rng.normal(0.0, 0.001);
    let tilt = |rng: &mut Random| {
        Vector3::new(
            rng.normal(0.0, 0.02),
            rng.normal(0.0, 0.02),
            rng.normal(0.0, 0.05),
        )
    };
    let w = |p: Vector3<f64>, attitude: Vector3<f64>, duration: f64| Waypoint {
        p,
        attitude,
        duration,
    };
    let path = [
        w(start, tilt(rng), 0.0),
        // (a) to just above the surface near the hole.
        w(
            Vector3::new(explore_from, y, 0.004),
            tilt(rng),
            slow(rng, 1.4),
        ),
        // Down onto the table, pressing.
        w(
            Vector3::new(explore_from, y, -press),
            tilt(rng),
            slow(rng, 0.7),
        ),
        // (b) along the surface toward and past the hole's centre.
        w(
            Vector3::new(wall + side, y, -press),
            tilt(rng),
            slow(rng, 1.6),
        ),
        // (c, d) down the hole, pushed against its wall.
        w(
            Vector3::new(wall + side, y, -depth - press),
            tilt(rng),
            slow(rng, 1.4),
        ),
        // (e) held at the bottom.
        w(
            Vector3::new(wall + side, y, -depth - press),
            tilt(rng),
            slow(rng, 1.0),
        ),
    ];
    let outside_hole = move |p: &Vector3<f64>| (p.x * p.x + p.y * p.y).sqrt() > hole_radius;
    let in_hole = move |p: &Vector3<f64>| (p.x * p.x + p.y * p.y).sqrt() <= hole_radius;
    let mut table = Plane::new("table", Vector3::z(), 0.0, Box::new(outside_hole));
    table.friction = rng.vary(0.35, 0.1);
    let mut wall_plane = Plane::new(
        "wall",
        -Vector3::x(),
        -wall,
        Box::new(move |p: &Vector3<f64>| p.z < -0.001),
    );
    wall_plane.friction = rng.vary(0.25, 0.1);
    let bottom = Plane::new("bottom", Vector3::z(), -depth, Box::new(in_hole));
    let rec = demonstrate(
        &path,
        &[table, wall_plane, bottom],
        &Sensors::default(),
        rng,
    );
    let e = &rec.events;
    let points = [
        ("1 contact with the table", e.touched("table"), WINDOW),
        ("2 tip over the hole, released", e.left("table"), WINDOW),
        ("3 caught by the wall", e.touched("wall"), WINDOW),
        ("4 bottom reached", e.touched("bottom"), WINDOW),
    ];
    labelled_trial("peg_in_hole", who, rec, points)
}
