//! The bimanual bottle task of paper 001 §2: a subject with two data gloves and five
//! fingertip FSRs per hand handles a gravel-filled bottle carrying a contact microphone,
//! following the ten-step sequence with randomised durations, cued by four beeps per event
//! (§4.1). The simulated subject starts each action a reaction time after its cue.
//!
//! Fingertip forces follow the grasps (a ramp on, a modulation while shaking, pulses while
//! twisting the cap, a release); the gloves move between an open and a grasping posture with
//! wrist motion while shaking, twisting and pouring; the microphone hears gravel impacts
//! while shaking, the cap's thread rasping while twisting, gravel flowing while pouring,
//! thumps when the bottle is picked up or put down, a noise floor, and a few recording
//! artefacts (single clipped samples), so that each activity has its own oscillatory
//! character for the AR models.

use std::f64::consts::PI;

use super::{Audio, Demonstrator, Random, SimTrial, Stream};
use crate::dataset::{Cue, Labels, Phase};
use crate::protocol::cyberglove::SENSORS_22;

/// Fingertip sensor rate, Hz.
pub const FSR_RATE: f64 = 100.0;
/// Glove rate, Hz.
pub const GLOVE_RATE: f64 = 50.0;
/// Microphone rate, Hz.
pub const AUDIO_RATE: u32 = 8000;
/// The beeps of a cue start at these offsets before its event, s (three preparatory beeps
/// .1 s long with .2 s pauses, then the main one; paper 001 footnote 4).
const BEEPS: [f64; 4] = [-0.9, -0.6, -0.3, 0.0];
/// Lead-in before the first cue's main beep, and time after the last event, s.
const LEAD_IN: f64 = 1.5;
const TAIL: f64 = 1.5;

/// Which hands hold the bottle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Hands {
    Both,
    Right,
}

/// What the hands are doing over an interval.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Activity {
    /// Reaching and grasping (contact from `grasp` on), lifting.
    PickUp {
        hands: Hands,
        grasp: f64,
    },
    Shake {
        hz: f64,
    },
    Hold {
        hands: Hands,
    },
    /// Placing the bottle (a thump at `place`) and letting go at `release`.
    PutDown {
        hands: Hands,
        place: f64,
        release: f64,
    },
    /// Twisting the cap (open or close), contact from `grasp` to `release`.
    Twist {
        grasp: f64,
        release: f64,
        hz: f64,
    },
    Pour,
    Rest,
}

/// An activity over [from, to).
#[derive(Debug, Clone, Copy)]
struct Span {
    from: f64,
    to: f64,
    what: Activity,
}

/// One trial.
pub fn simulate(who: &Demonstrator, rng: &mut Random) -> SimTrial {
    // The schedule: the randomised durations between the twelve cued events (§2), each
    // event's cue taking 0.9 s of its own before it.
    let eta = |rng: &mut Random| rng.normal(0.0, 0.5);
    let pour_eta = eta(rng);
    let gaps = [
        (2.0 + eta(rng)).max(0.8),       // pick up → start shaking
        (0.7 + eta(rng)).max(0.3),       // shaking
        0.0,                             // end shaking → put down
        2.0,                             // put down, pause
        (1.2 + eta(rng)).max(0.5),       // unscrewing
        1.0,                             // pause
        (2.0 + eta(rng)).max(0.8),       // pick up with the right hand
        (2.0 + 2.0 * pour_eta).max(0.8), // pouring
        0.0,                             // end pouring → put down
        1.0,                             // put down
        (1.2 + eta(rng)).max(0.5),       // fastening
    ];
    let names = [
        "pick up",
        "start shaking",
        "end shaking",
        "put down",
        "start unscrewing",
        "end unscrewing",
        "pick up right",
        "start pouring",
        "end pouring",
        "put down right",
        "start fastening",
        "end fastening",
    ];
    let mut events = vec![LEAD_IN];
    for g in gaps {
        let last = *events.last().expect("one");
        events.push(last + g * who.slowness + 0.9);
    }
    let end = events[11] + TAIL;
    // The subject acts a reaction time after each main beep.
    let acts: Vec<f64> = events
        .iter()
        .map(|e| e + rng.normal(0.3, 0.1 * (1.0 + who.variability)).max(0.08))
        .collect();
    let a = |k: usize| acts[k];
    let jitter = |rng: &mut Random, t: f64| t + rng.normal(0.0, 0.05);
    let spans = vec![
        Span {
            from: 0.0,
            to: a(0),
            what: Activity::Rest,
        },
        Span {
            from: a(0),
            to: a(1),
            what: Activity::PickUp {
                hands: Hands::Both,
                grasp: a(0) + 0.45 * (a(1) - a(0)),
            },
        },
        Span {
            from: a(1),
            to: a(2),
            what: Activity::Shake {
                hz: rng.uniform(3.0, 5.0),
            },
        },
        Span {
            from: a(2),
            to: a(3),
            what: Activity::Hold { hands: Hands::Both },
        },
        Span {
            from: a(3),
            to: a(4),
            what: Activity::PutDown {
                hands: Hands::Both,
                place: a(3) + 0.6,
                release: jitter(rng, a(3) + 0.9),
            },
        },
        Span {
            from: a(4),
            to: a(5),
            what: Activity::Twist {
                grasp: a(4) + 0.15,
                release: jitter(rng, a(5) + 0.2),
                hz: rng.uniform(1.2, 2.0),
            },
        },
        Span {
            from: a(5),
            to: a(6),
            what: Activity::Rest,
        },
        Span {
            from: a(6),
            to: a(7),
            what: Activity::PickUp {
                hands: Hands::Right,
                grasp: a(6) + 0.45 * (a(7) - a(6)),
            },
        },
        Span {
            from: a(7),
            to: a(8),
            what: Activity::Pour,
        },
        Span {
            from: a(8),
            to: a(9),
            what: Activity::Hold {
                hands: Hands::Right,
            },
        },
        Span {
            from: a(9),
            to: a(10),
            what: Activity::PutDown {
                hands: Hands::Right,
                place: a(9) + 0.6,
                release: jitter(rng, a(9) + 0.9),
            },
        },
        Span {
            from: a(10),
            to: a(11),
            what: Activity::Twist {
                grasp: a(10) + 0.15,
                release: jitter(rng, a(11) + 0.2),
                hz: rng.uniform(1.2, 2.0),
            },
        },
        Span {
            from: a(11),
            to: end,
            what: Activity::Rest,
        },
    ];
    let labels = Labels {
        point: Vec::new(),
        cue: names
            .iter()
            .zip(&events)
            .map(|(name, &e)| Cue {
                name: (*name).to_owned(),
                beeps: BEEPS.map(|b| ((e + b) * 1000.0).round() / 1000.0),
            })
            .collect(),
        phase: phases(&spans),
    };
    let fsr = fingertips(&spans, end, who, rng);
    let (left, right) = gloves(&spans, end, rng);
    let audio = microphone(&spans, end, rng);
    SimTrial {
        task: "bimanual_bottle".into(),
        demonstrator: who.name.clone(),
        streams: vec![fsr, left, right],
        audio: vec![audio],
        labels,
    }
}

/// The action classes over the trial, one phase per span (ms-rounded like the cues), the
/// ground truth of action classes: the activity and, where it matters, which hands hold the
/// bottle. Opening and fastening the cap are one class (`twist`): the same motion.
fn phases(spans: &[Span]) -> Vec<Phase> {
    let ms = |t: f64| (t * 1000.0).round() / 1000.0;
    spans
        .iter()
        .filter(|s| ms(s.from) < ms(s.to))
        .map(|s| Phase {
            start: ms(s.from),
            end: ms(s.to),
            name: s.what.class().to_owned(),
        })
        .collect()
}

impl Activity {
    /// The action class this activity is labelled with.
    fn class(&self) -> &'static str {
        match self {
            Activity::Rest => "rest",
            Activity::PickUp {
                hands: Hands::Both, ..
            } => "pick up",
            Activity::PickUp { .. } => "pick up right",
            Activity::Shake { .. } => "shake",
            Activity::Hold { hands: Hands::Both } => "hold",
            Activity::Hold { .. } => "hold right",
            Activity::PutDown {
                hands: Hands::Both, ..
            } => "put down",
            Activity::PutDown { .. } => "put down right",
            Activity::Twist { .. } => "twist",
            Activity::Pour => "pour",
        }
    }
}

/// The span at time `t`.
fn at(spans: &[Span], t: f64) -> &Span {
    spans
        .iter()
        .find(|s| t < s.to)
        .unwrap_or_else(|| spans.last().expect("spans"))
}

/// How firmly each hand holds the bottle at `t` (0 = not touching, 1 = a steady grip),
/// before the activity's modulation.
fn grip(span: &Span, t: f64) -> (f64, f64) {
    let on = |from: f64| ((t - from) / 0.12).clamp(0.0, 1.0);
    let off = |at: f64| ((at - t) / 0.08).clamp(0.0, 1.0);
    let both = |g: f64| (g, g);
    match span.what {
        Activity::Rest => (0.0, 0.0),
        Activity::PickUp { hands, grasp } => {
            let g = if t < grasp { 0.0 } else { on(grasp) };
            match hands {
                Hands::Both => both(g),
                Hands::Right => (0.0, g),
            }
        }
        Activity::Shake { .. } => both(1.0),
        Activity::Hold { hands } | Activity::PutDown { hands, .. } => {
            let g = match span.what {
                Activity::PutDown { release, .. } if t >= release => 0.0,
                Activity::PutDown { release, .. } => off(release),
                _ => 1.0,
            };
            match hands {
                Hands::Both => both(g),
                Hands::Right => (0.0, g),
            }
        }
        Activity::Twist { grasp, release, .. } => {
            if t < grasp || t >= release {
                (0.0, 0.0)
            } else {
                both(on(grasp).min(off(release)))
            }
        }
        Activity::Pour => (0.0, 1.0),
    }
}

/// The phase of a cyclic activity at `t`, 0..2π.
fn phase(span: &Span, hz: f64, t: f64) -> f64 {
    2.0 * PI * hz * (t - span.from)
}

/// `fsr`: five fingertips per hand, N (thumb to little finger, left then right).
fn fingertips(spans: &[Span], end: f64, who: &Demonstrator, rng: &mut Random) -> Stream {
    let fingers = ["thumb", "index", "middle", "ring", "little"];
    let headers: Vec<String> = ["left", "right"]
        .iter()
        .flat_map(|h| fingers.iter().map(move |f| format!("{h}_{f}[N]")))
        .collect();
    let headers: Vec<&str> = headers.iter().map(String::as_str).collect();
    let mut s = Stream::new("fsr", &headers, 3);
    // Each finger's share of the grip differs per trial; the little finger bears little.
    let share: Vec<f64> = (0..10)
        .map(|k| {
            let base = [3.0, 2.5, 2.2, 1.6, 0.8][k % 5];
            rng.vary(base * who.force, 0.25)
        })
        .collect();
    let n = (end * FSR_RATE) as usize;
    let mut row = [0.0; 10];
    for i in 0..n {
        let t = i as f64 / FSR_RATE;
        let span = at(spans, t);
        let (l, r) = grip(span, t);
        let modulation = |hand: usize, finger: usize| match span.what {
            Activity::Shake { hz } => 1.0 + 0.35 * phase(span, hz, t).sin(),
            // The right thumb and index turn the cap: pulses per twist.
            Activity::Twist { hz, .. } if hand == 1 && finger < 2 => {
                1.0 + 0.8 * phase(span, hz, t).sin().max(0.0)
            }
            Activity::Pour if hand == 1 => 1.2,
            _ => 1.0,
        };
        for k in 0..10 {
            let (hand, finger) = (k / 5, k % 5);
            let g = if hand == 0 { l } else { r };
            let f = g * share[k] * modulation(hand, finger) + rng.normal(0.0, 0.02);
            row[k] = f.max(0.0);
        }
        s.push(t, &row);
    }
    s
}

/// `glove_left` and `glove_right`: the 22 sensors as joint angles, rad.
fn gloves(spans: &[Span], end: f64, rng: &mut Random) -> (Stream, Stream) {
    let headers: Vec<String> = SENSORS_22.iter().map(|n| format!("{n}[rad]")).collect();
    let headers: Vec<&str> = headers.iter().map(String::as_str).collect();
    let mut streams = [
        Stream::new("glove_left", &headers, 3),
        Stream::new("glove_right", &headers, 3),
    ];
    // Open and grasping postures per hand: flexion joints bend, abductions close a little.
    let posture = |rng: &mut Random, grasping: bool| -> Vec<f64> {
        SENSORS_22
            .iter()
            .map(|name| {
                let flexion = name.ends_with("mpj")
                    || name.ends_with("pij")
                    || name.ends_with("dij")
                    || name.ends_with("_ij");
                let v = match (flexion, grasping) {
                    (true, false) => 0.25,
                    (true, true) => 0.95,
                    (false, false) => 0.15,
                    (false, true) => 0.05,
                };
                v + rng.normal(0.0, 0.08)
            })
            .collect()
    };
    let open = [posture(rng, false), posture(rng, false)];
    let closed = [posture(rng, true), posture(rng, true)];
    let wrist_pitch = SENSORS_22
        .iter()
        .position(|n| *n == "wrist_pitch")
        .expect("named");
    let wrist_yaw = SENSORS_22
        .iter()
        .position(|n| *n == "wrist_yaw")
        .expect("named");
    let n = (end * GLOVE_RATE) as usize;
    for i in 0..n {
        let t = i as f64 / GLOVE_RATE;
        let span = at(spans, t);
        // The hand closes a little before the fingertips touch, and opens after release.
        let (l, r) = grip(span, t + 0.1);
        for (hand, g) in [l, r].into_iter().enumerate() {
            let mut row: Vec<f64> = (0..22)
                .map(|k| open[hand][k] + (closed[hand][k] - open[hand][k]) * g)
                .collect();
            match span.what {
                Activity::Shake { hz } => row[wrist_pitch] += 0.3 * phase(span, hz, t).sin(),
                Activity::Twist { hz, .. } if hand == 1 => {
                    row[wrist_yaw] += 0.45 * g * phase(span, hz, t).sin();
                }
                Activity::Pour if hand == 1 => {
                    let s = ((t - span.from) / (span.to - span.from)).clamp(0.0, 1.0);
                    row[wrist_pitch] += 0.9 * (PI * s).sin();
                }
                _ => {}
            }
            for v in &mut row {
                *v += rng.normal(0.0, 0.008);
            }
            streams[hand].push(t, &row);
        }
    }
    let [left, right] = streams;
    (left, right)
}

/// A two-pole resonance (the bottle and its gravel ring at their own frequencies).
struct Resonator {
    a1: f64,
    a2: f64,
    y1: f64,
    y2: f64,
}

impl Resonator {
    fn new(hz: f64, radius: f64) -> Self {
        let w = 2.0 * PI * hz / f64::from(AUDIO_RATE);
        Resonator {
            a1: 2.0 * radius * w.cos(),
            a2: -radius * radius,
            y1: 0.0,
            y2: 0.0,
        }
    }

    fn next(&mut self, x: f64) -> f64 {
        let y = x + self.a1 * self.y1 + self.a2 * self.y2;
        self.y2 = self.y1;
        self.y1 = y;
        y
    }
}

/// `audio`: the contact microphone.
fn microphone(spans: &[Span], end: f64, rng: &mut Random) -> Audio {
    let rate = f64::from(AUDIO_RATE);
    let n = (end * rate) as usize;
    let mut gravel = Resonator::new(rng.uniform(1100.0, 1500.0), 0.93);
    let mut thread = Resonator::new(rng.uniform(2300.0, 2900.0), 0.97);
    let mut flow = Resonator::new(rng.uniform(500.0, 700.0), 0.8);
    let mut body = Resonator::new(rng.uniform(150.0, 250.0), 0.995);
    let mut samples = Vec::with_capacity(n);
    let mut impact = 0.0f64; // decaying envelope of the last gravel impact
    let mut thump_at = Vec::new();
    for s in spans {
        match s.what {
            Activity::PickUp { grasp, .. } => thump_at.push(grasp + 0.3),
            Activity::PutDown { place, .. } => thump_at.push(place),
            _ => {}
        }
    }
    let mut next_thump = 0;
    let mut last_cycle = 0.0;
    for i in 0..n {
        let t = i as f64 / rate;
        let span = at(spans, t);
        let mut x = rng.normal(0.0, 0.003);
        // Gravel hits the wall at each reversal of a shake.
        let mut excite_gravel = 0.0;
        let mut excite_thread = 0.0;
        let mut excite_flow = 0.0;
        match span.what {
            Activity::Shake { hz } => {
                let cycle = (2.0 * phase(span, hz, t) / (2.0 * PI)).floor();
                if cycle != last_cycle {
                    impact = rng.uniform(0.6, 1.0);
                    last_cycle = cycle;
                }
                excite_gravel = impact * rng.normal(0.0, 0.25);
            }
            // The thread rasps while the cap turns (half of each cycle): clicks.
            Activity::Twist { grasp, release, hz }
                if t >= grasp
                    && t < release
                    && phase(span, hz, t).sin() > 0.0
                    && rng.uniform(0.0, 1.0) < 70.0 / rate =>
            {
                excite_thread = rng.uniform(0.5, 1.0) * 0.25;
            }
            Activity::Pour => {
                let s = ((t - span.from) / (span.to - span.from)).clamp(0.0, 1.0);
                excite_flow = (PI * s).sin().powi(2) * rng.normal(0.0, 0.06);
            }
            _ => {}
        }
        impact *= (-1.0 / (0.03 * rate)).exp();
        let mut excite_body = 0.0;
        if next_thump < thump_at.len() && t >= thump_at[next_thump] {
            excite_body = rng.uniform(0.15, 0.3);
            next_thump += 1;
        }
        x += 0.4 * gravel.next(excite_gravel)
            + 0.4 * thread.next(excite_thread)
            + 0.15 * flow.next(excite_flow)
            + 0.1 * body.next(excite_body);
        samples.push(x.clamp(-0.95, 0.95) as f32);
    }
    // A few recording artefacts: single clipped samples.
    for _ in 0..(rng.uniform(1.0, 3.99) as usize) {
        let k = rng.uniform(0.0, n as f64) as usize;
        if let Some(s) = samples.get_mut(k) {
            *s = if rng.uniform(0.0, 1.0) < 0.5 {
                1.0
            } else {
                -1.0
            };
        }
    }
    Audio {
        name: "audio".into(),
        rate: AUDIO_RATE,
        start: 0.0,
        samples,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn twelve_cues_and_signals_that_follow_them() {
        let who = Demonstrator::preset("A").unwrap();
        let sim = simulate(&who, &mut Random::new(2, 0));
        assert_eq!(sim.labels.cue.len(), 12);
        let main: Vec<f64> = sim.labels.cue.iter().map(|c| c.beeps[3]).collect();
        assert!(
            main.windows(2).all(|w| w[1] - w[0] >= 0.9 - 1e-9),
            "{main:?}"
        );
        let end = main[11] + TAIL;
        assert!((20.0..40.0).contains(&end), "about 30 s: {end}");
        let fsr = &sim.streams[0];
        let force_at = |t: f64| fsr.row((t * FSR_RATE) as usize).to_vec();
        // Before the first cue: nobody touches anything.
        assert!(force_at(0.5).iter().all(|f| *f < 0.2));
        // While shaking (just before the end-shaking cue): both hands hold.
        let shaking = force_at(main[2] - 0.05);
        assert!(shaking[..5].iter().sum::<f64>() > 2.0 && shaking[5..].iter().sum::<f64>() > 2.0);
        // While pouring: the right hand only.
        let pouring = force_at(main[8] - 0.05);
        assert!(pouring[..5].iter().all(|f| *f < 0.2), "{pouring:?}");
        assert!(pouring[5..].iter().sum::<f64>() > 2.0);
        // The microphone is loudest while shaking, quiet while resting.
        let audio = &sim.audio[0];
        let rms = |from: f64, to: f64| {
            let r = f64::from(audio.rate);
            let xs = &audio.samples[(from * r) as usize..(to * r) as usize];
            (xs.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>() / xs.len() as f64).sqrt()
        };
        let quiet = rms(0.1, 0.9);
        assert!(rms(main[2] - 0.5, main[2]) > 5.0 * quiet, "{quiet}");
        assert_eq!(sim.streams[1].channels.len(), 22);
    }
}
