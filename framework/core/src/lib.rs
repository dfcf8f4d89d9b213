//! segflow's core: what a node and a graph are, without any transport.
//!
//! The message model and its wire encoding, the node contract (ports, parameters, the stop
//! signal), the registry of node kinds and the graph stages (text → spec → checked graph →
//! deployment) with their diagnostics. It knows no sensor, no algorithm and no network: node
//! crates depend on this crate alone, so they build and test without Zenoh. The runtime that
//! moves messages between nodes is `segflow-runtime`.

pub mod bus;
pub mod diagnostic;
pub mod files;
pub mod graph;
pub mod message;
pub mod node;
pub mod params;
pub mod prelude;
pub mod registry;
pub mod suggest;
pub mod wire;

pub use message::{Body, Channel, Message, MessageKind, Samples};
pub use node::{Flow, Node, NodeError, Outputs, StopSignal};
pub use params::{ParamError, ParamSchema};
pub use registry::{BuildContext, InputPort, NodeKind, OutputPort, Registry};
