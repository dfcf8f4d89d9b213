//! segflow: a plugin-based dataflow framework for multimodal sensor processing.
//!
//! This crate knows no sensor and no algorithm. It holds the message model and its wire
//! encoding, the node contract, the registry of node kinds, the graph stages
//! (text → spec → checked graph → deployment), the Zenoh runtime and the CLI plumbing.

pub mod diagnostic;
pub mod external;
pub mod graph;
pub mod message;
pub mod node;
pub mod params;
pub mod peers;
pub mod registry;
pub mod suggest;
pub mod wire;

pub use message::{Body, Channel, Message, MessageKind, Samples};
pub use node::{Flow, Node, NodeError, Outputs};
pub use params::{ParamError, ParamSchema};
pub use registry::{BuildContext, InputPort, NodeKind, OutputPort, Registry};
pub mod cli;
pub mod runtime;
pub mod status;
pub mod transport;
