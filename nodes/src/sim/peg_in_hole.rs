//! `sim.peg_in_hole`: a simulated peg-in-hole demonstration (paper 000), its force/torque
//! and pose streams.

use segflow::OutputPort;

use super::{SimSource, Task};

/// The task marker.
pub struct Marker;

impl Task for Marker {
    const TASK: &'static str = "peg_in_hole";
    const KIND: &'static str = "sim.peg_in_hole";
    const SUMMARY: &'static str = "Simulated peg-in-hole demonstrations (paper 000): five primitives, four contact events, ft and pose streams.";
    const OUTPUTS: &'static [OutputPort] = &super::TOOL_OUTPUTS;
}

/// The `sim.peg_in_hole` node.
pub type PegInHoleNode = SimSource<Marker>;
