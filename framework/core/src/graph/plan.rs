//! Stage 3: a checked [`Graph`] to a [`Deployment`]: every node placed on a machine and every
//! edge given its Zenoh key.

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use super::check::{CheckedNode, Graph};
use super::spec::QueuePolicy;
use crate::message::MessageKind;

/// The machine of nodes that name none.
pub const DEFAULT_MACHINE: &str = "default";

/// The key an output port publishes on: `segflow/<graph>/<node>/<port>`.
pub fn output_key(graph: &str, node: &str, port: &str) -> String {
    format!("segflow/{graph}/{node}/{port}")
}

/// What to run where.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Deployment {
    /// Graph name.
    pub graph: String,
    /// One entry per machine, the default machine first.
    pub machines: Vec<MachinePlan>,
    /// Every edge.
    pub edges: Vec<PlannedEdge>,
    /// What to do when a remote node vanishes.
    pub on_peer_loss: super::spec::PeerLoss,
}

/// The share of one machine.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MachinePlan {
    /// Machine name.
    pub name: String,
    /// Its nodes, each after its local producers.
    pub nodes: Vec<PlannedNode>,
    /// `[zenoh.<machine>]` from the graph, if any.
    pub zenoh: toml::Table,
}

/// A node ready to run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlannedNode {
    /// Node id.
    pub id: String,
    /// Kind name.
    pub kind: String,
    /// Parameters.
    pub params: toml::Table,
    /// Inputs in input-number order.
    pub inputs: Vec<PlannedInput>,
    /// Outputs in port order.
    pub outputs: Vec<PlannedOutput>,
}

/// A subscription.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlannedInput {
    /// Input port.
    pub port: String,
    /// Zenoh key subscribed to.
    pub key: String,
    /// Producer as `node.port`.
    pub from: String,
    /// What the producer sends.
    pub kind: MessageKind,
    /// Queue capacity.
    pub queue_size: usize,
    /// Queue policy.
    pub queue_policy: QueuePolicy,
}

/// How a publisher behaves when the network cannot keep up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Congestion {
    /// Wait: some consumer must see everything.
    Block,
    /// Drop: every consumer prefers fresh data.
    Drop,
}

/// A publication.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlannedOutput {
    /// Output port.
    pub port: String,
    /// What it carries.
    pub kind: MessageKind,
    /// Zenoh key published on.
    pub key: String,
    /// Congestion control.
    pub congestion: Congestion,
}

/// An edge and the machines at its two ends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlannedEdge {
    /// Zenoh key.
    pub key: String,
    /// Producer `node.port`.
    pub from: String,
    /// Consumer `node.port`.
    pub to: String,
    /// Producer's machine.
    pub from_machine: String,
    /// Consumer's machine.
    pub to_machine: String,
}

impl PlannedEdge {
    /// Whether the edge leaves its producer's machine.
    pub fn crosses_machines(&self) -> bool {
        self.from_machine != self.to_machine
    }
}

impl Deployment {
    /// The plan of machine `name`.
    pub fn machine(&self, name: &str) -> Option<&MachinePlan> {
        self.machines.iter().find(|m| m.name == name)
    }

    /// The node with id `id`, on whichever machine.
    pub fn node(&self, id: &str) -> Option<&PlannedNode> {
        self.machines
            .iter()
            .flat_map(|m| &m.nodes)
            .find(|n| n.id == id)
    }

    /// All machine names.
    pub fn machine_names(&self) -> Vec<&str> {
        self.machines.iter().map(|m| m.name.as_str()).collect()
    }
}

/// Places the nodes and names the keys, in time linear in the nodes and wirings.
pub fn plan(graph: &Graph) -> Deployment {
    let machine_of: HashMap<&str, &str> = graph
        .nodes
        .iter()
        .map(|n| {
            (
                n.id.as_str(),
                n.machine.as_deref().unwrap_or(DEFAULT_MACHINE),
            )
        })
        .collect();
    let mut consumers: HashMap<&str, Vec<QueuePolicy>> = HashMap::new();
    for w in graph.nodes.iter().flat_map(|n| &n.inputs) {
        consumers
            .entry(&w.from_node)
            .or_default()
            .push(w.queue_policy);
    }
    let mut machines: Vec<MachinePlan> = Vec::new();
    let mut edges = Vec::new();
    for node in &graph.nodes {
        let machine = machine_of[node.id.as_str()].to_owned();
        edges.extend(node.inputs.iter().map(|w| PlannedEdge {
            key: output_key(&graph.name, &w.from_node, &w.from_port),
            from: format!("{}.{}", w.from_node, w.from_port),
            to: format!("{}.{}", node.id, w.port),
            from_machine: machine_of[w.from_node.as_str()].to_owned(),
            to_machine: machine.clone(),
        }));
        let congestion = congestion(consumers.get(node.id.as_str()).map_or(&[], Vec::as_slice));
        let planned = planned_node(graph, node, congestion);
        match machines.iter_mut().find(|m| m.name == machine) {
            Some(m) => m.nodes.push(planned),
            None => machines.push(MachinePlan {
                zenoh: graph
                    .zenoh
                    .get(&machine)
                    .and_then(|v| v.as_table())
                    .cloned()
                    .unwrap_or_default(),
                name: machine,
                nodes: vec![planned],
            }),
        }
    }
    machines.sort_by_key(|m| m.name != DEFAULT_MACHINE);
    Deployment {
        graph: graph.name.clone(),
        machines,
        edges,
        on_peer_loss: graph.on_peer_loss,
    }
}

/// A node with the keys it subscribes to and publishes on.
fn planned_node(graph: &Graph, node: &CheckedNode, congestion: Congestion) -> PlannedNode {
    PlannedNode {
        id: node.id.clone(),
        kind: node.kind.clone(),
        params: node.params.clone(),
        inputs: node
            .inputs
            .iter()
            .map(|w| PlannedInput {
                port: w.port.clone(),
                key: output_key(&graph.name, &w.from_node, &w.from_port),
                from: format!("{}.{}", w.from_node, w.from_port),
                kind: w.kind,
                queue_size: w.queue_size,
                queue_policy: w.queue_policy,
            })
            .collect(),
        outputs: node
            .outputs
            .iter()
            .map(|o| PlannedOutput {
                port: o.port.clone(),
                kind: o.kind,
                key: output_key(&graph.name, &node.id, &o.port),
                congestion,
            })
            .collect(),
    }
}

/// A publisher may drop only when every consumer of the node drops its oldest anyway.
fn congestion(consumers: &[QueuePolicy]) -> Congestion {
    if consumers.iter().all(|p| *p == QueuePolicy::DropOldest) && !consumers.is_empty() {
        Congestion::Drop
    } else {
        Congestion::Block
    }
}
