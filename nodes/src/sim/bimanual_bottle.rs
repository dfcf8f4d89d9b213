//! `sim.bimanual_bottle`: a simulated run of paper 001's ten-step bottle sequence, with both
//! hands' fingertip forces and gloves and the bottle's contact microphone.

use segflow::{MessageKind, OutputPort};

use super::{SimSource, Task};

/// The task marker.
pub struct Marker;

impl Task for Marker {
    const TASK: &'static str = "bimanual_bottle";
    const KIND: &'static str = "sim.bimanual_bottle";
    const SUMMARY: &'static str = "Simulated bimanual bottle sequence (paper 001): fingertip FSRs, two gloves and contact-microphone audio, cued.";
    const OUTPUTS: &'static [OutputPort] = &[
        OutputPort {
            name: "fsr",
            kind: MessageKind::Samples,
            doc: "left_thumb[N]..right_little[N] at 100 Hz",
        },
        OutputPort {
            name: "glove_left",
            kind: MessageKind::Samples,
            doc: "the 22 glove sensors of the left hand, rad, 50 Hz",
        },
        OutputPort {
            name: "glove_right",
            kind: MessageKind::Samples,
            doc: "the 22 glove sensors of the right hand, rad, 50 Hz",
        },
        OutputPort {
            name: "audio",
            kind: MessageKind::Samples,
            doc: "the contact microphone, 8 kHz, full scale 1",
        },
    ];
}

/// The `sim.bimanual_bottle` node.
pub type BimanualBottleNode = SimSource<Marker>;
