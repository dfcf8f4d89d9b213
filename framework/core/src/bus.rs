//! Raw access to the transport, for nodes that bridge to systems outside segflow (ROS 2
//! topics): byte payloads on keys that are not the graph's. The runtime provides a bus to the
//! nodes it runs; where nothing runs (checking a graph, a test that drives a node by hand) there
//! is none, and such a node says so when it starts.

use std::fmt;
use std::sync::Arc;

/// One payload that arrived, with what the sender attached to it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawSample {
    /// The key it was put on.
    pub key: String,
    /// The bytes.
    pub payload: Vec<u8>,
    /// The sender's attachment, if any (ROS 2's rmw_zenoh sends one with every message).
    pub attachment: Option<Vec<u8>>,
}

/// Called with every payload that arrives on a subscription, on the transport's thread.
pub type Deliver = Box<dyn Fn(RawSample) + Send + Sync>;

/// Puts payloads on one key.
pub trait RawPublisher: Send {
    /// Puts `payload` (with `attachment`); waits when the network is congested.
    fn put(&mut self, payload: Vec<u8>, attachment: Option<Vec<u8>>) -> Result<(), String>;
    /// Whether anybody subscribes to the key now.
    fn has_subscribers(&self) -> bool;
}

/// The transport as a bridging node sees it. What it returns lives until dropped.
pub trait Bus: Send + Sync {
    /// Calls `deliver` with every payload put on keys matching `key` (a key expression).
    fn subscribe(&self, key: &str, deliver: Deliver) -> Result<Box<dyn Send>, String>;
    /// A publisher on `key`.
    fn publisher(&self, key: &str) -> Result<Box<dyn RawPublisher>, String>;
    /// Announces `key` as a liveliness token (how ROS 2 graphs discover their peers).
    fn declare_token(&self, key: &str) -> Result<Box<dyn Send>, String>;
    /// The transport session's id, as other systems print it (32 hex digits for Zenoh).
    fn session_id(&self) -> String;
}

/// A shared [`Bus`], as the build context carries it.
#[derive(Clone)]
pub struct BusHandle(pub Arc<dyn Bus>);

impl fmt::Debug for BusHandle {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "BusHandle(session {})", self.0.session_id())
    }
}
