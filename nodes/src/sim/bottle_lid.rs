//! `sim.bottle_lid`: a simulated bottle-lid demonstration (paper 000), its force/torque
//! and pose streams.

use segflow::OutputPort;

use super::{SimSource, Task};

/// The task marker.
pub struct Marker;

impl Task for Marker {
    const TASK: &'static str = "bottle_lid";
    const KIND: &'static str = "sim.bottle_lid";
    const SUMMARY: &'static str = "Simulated bottle-lid opening with an opener (paper 000): five primitives, four contact events, ft and pose streams.";
    const OUTPUTS: &'static [OutputPort] = &super::TOOL_OUTPUTS;
}

/// The `sim.bottle_lid` node.
pub type BottleLidNode = SimSource<Marker>;
