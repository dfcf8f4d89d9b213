//! What a node kind's file imports: `use segflow::prelude::*;`.

pub use crate::message::{Body, Channel, Message, MessageKind, Samples};
pub use crate::node::{Flow, Node, NodeError, Outputs};
pub use crate::params::ParamError;
pub use crate::registry::{BuildContext, DeclaredOutput, InputPort, NodeKind, OutputPort};
