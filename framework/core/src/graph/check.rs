//! Stage 2: a [`GraphSpec`] against the registry to a checked [`Graph`]: kinds known,
//! parameters valid, ports resolved, message kinds agreeing, no cycles, every node feeding a
//! sink. Every problem is reported with its place in the file.

use std::collections::{BTreeMap, HashMap};

use petgraph::graph::{DiGraph, NodeIndex};
use serde::{Deserialize, Serialize};

use super::spec::{GraphSpec, ParsedGraph, QueuePolicy, SpanMap};
use crate::diagnostic::{Diagnostic, LoadError, Span};
use crate::message::MessageKind;
use crate::registry::{BuildContext, DeclaredOutput, KindInfo, Registry};
use crate::suggest::closest;

/// A checked graph, nodes in topological order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Graph {
    /// Graph name.
    pub name: String,
    /// Free text.
    pub description: String,
    /// Zenoh settings per machine, as written.
    pub zenoh: toml::Table,
    /// What to do when a remote node vanishes.
    pub on_peer_loss: super::spec::PeerLoss,
    /// Nodes, each after all of its producers.
    pub nodes: Vec<CheckedNode>,
}

/// A node whose kind, parameters and inputs are known to be valid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckedNode {
    /// Node id.
    pub id: String,
    /// Kind name.
    pub kind: String,
    /// The machine named in the file, if any.
    pub machine: Option<String>,
    /// Parameters (wirings removed).
    pub params: toml::Table,
    /// Wired inputs, numbered as [`crate::node::Node::process`] sees them.
    pub inputs: Vec<Wire>,
    /// Output ports in port order; none for a sink.
    pub outputs: Vec<DeclaredOutput>,
}

/// One edge, seen from its consumer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Wire {
    /// The consumer's input port.
    pub port: String,
    /// Producer node id.
    pub from_node: String,
    /// Producer output port.
    pub from_port: String,
    /// What the producer sends.
    pub kind: MessageKind,
    /// Queue capacity in messages.
    pub queue_size: usize,
    /// Queue policy.
    pub queue_policy: QueuePolicy,
}

impl Graph {
    /// The node with id `id`.
    pub fn node(&self, id: &str) -> Option<&CheckedNode> {
        self.nodes.iter().find(|n| n.id == id)
    }
}

struct PendingWire {
    port: String,
    target: String,
    span: Option<Span>,
    queue_size: usize,
    queue_policy: QueuePolicy,
}

/// Whether to verify that machines exchanging data can reach each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Links {
    /// From the graph's `[zenoh.<machine>]` endpoints.
    #[default]
    Verify,
    /// Not at all: the endpoints come from a Zenoh configuration file.
    Trust,
}

/// Checks a parsed graph against `registry`.
pub fn check(parsed: ParsedGraph, registry: &Registry) -> Result<Graph, LoadError> {
    check_with(parsed, registry, Links::Verify)
}

/// [`check`], choosing whether links between machines are verified.
pub fn check_with(
    parsed: ParsedGraph,
    registry: &Registry,
    links: Links,
) -> Result<Graph, LoadError> {
    let ParsedGraph {
        spec,
        sources,
        spans,
    } = parsed;
    let mut diags = Vec::new();
    let mut nodes: Vec<(CheckedNode, &KindInfo, Vec<PendingWire>)> = Vec::new();

    // Nodes with a problem already reported are not built, so one mistake gives one message.
    let mut faulty: std::collections::HashSet<String> = std::collections::HashSet::new();
    let mut unknown_outputs: std::collections::HashSet<String> = std::collections::HashSet::new();
    for node in &spec.nodes {
        let reported = diags.len();
        let base = format!("nodes.{}", node.id);
        let Some(info) = registry.get(&node.kind) else {
            diags.push(
                Diagnostic::new(
                    format!("node `{}`: unknown node kind `{}`", node.id, node.kind),
                    spans.value(&format!("{base}.kind")),
                )
                .expected("a registered kind (`segflow nodes` lists them)")
                .did_you_mean(registry.closest(&node.kind)),
            );
            continue;
        };
        let mut params = toml::Table::new();
        let mut wires = Vec::new();
        // Names suggested for misspelt keys: their absence is the same mistake, not another.
        let mut suggested: Vec<&str> = Vec::new();
        for (key, value) in &node.fields {
            let path = format!("{base}.{key}");
            if let Some(port) = info.input(key) {
                parse_wiring(
                    &spec,
                    &spans,
                    &path,
                    port.name,
                    port.multiple,
                    value,
                    &mut wires,
                    &mut diags,
                );
            } else if let Some(doc) = info.params.get(key) {
                if let Some(v) = value.as_float().or(value.as_integer().map(|i| i as f64))
                    && let Err(expected) = doc.check_range(v)
                {
                    diags.push(
                        Diagnostic::new(
                            format!(
                                "node `{}`: parameter `{key}` = {value} is out of range",
                                node.id
                            ),
                            spans.value(&path),
                        )
                        .expected(expected),
                    );
                }
                params.insert(key.clone(), value.clone());
            } else {
                let candidates: Vec<&str> = info
                    .params
                    .names()
                    .chain(info.inputs.iter().map(|p| p.name))
                    .collect();
                let suggestion = closest(key, candidates.iter().copied());
                suggested.extend(suggestion);
                diags.push(
                    Diagnostic::new(
                        format!(
                            "node `{}` ({}): unknown parameter `{key}`",
                            node.id, info.kind
                        ),
                        spans.key(&path),
                    )
                    .expected(if candidates.is_empty() {
                        format!("no parameters: {} takes none", info.kind)
                    } else {
                        format!("one of: {}", candidates.join(", "))
                    })
                    .did_you_mean(suggestion),
                );
            }
        }
        for doc in info.params.params.iter().filter(|p| p.default.is_none()) {
            if !node.fields.contains_key(&doc.name) && !suggested.contains(&doc.name.as_str()) {
                diags.push(
                    Diagnostic::new(
                        format!(
                            "node `{}` ({}): missing parameter `{}`",
                            node.id, info.kind, doc.name
                        ),
                        spans.node(&node.id),
                    )
                    .expected(format!("`{} = ...`: {}", doc.name, doc.description))
                    .help(format!(
                        "add `{} = <{}>` to [nodes.{}]",
                        doc.name, doc.type_name, node.id
                    )),
                );
            }
        }
        for port in info.inputs.iter().filter(|p| p.required) {
            if !node.fields.contains_key(port.name) && !suggested.contains(&port.name) {
                diags.push(
                    Diagnostic::new(
                        format!(
                            "node `{}` ({}): input `{}` is not wired",
                            node.id, info.kind, port.name
                        ),
                        spans.node(&node.id),
                    )
                    .expected(format!(
                        "`{} = \"<node>.<port>\"` carrying {}",
                        port.name,
                        port.accepts_text()
                    )),
                );
            }
        }
        if diags.len() > reported {
            faulty.insert(node.id.clone());
        }
        let outputs = info.outputs_for(&params).unwrap_or_else(|| {
            // Wirings to its outputs cannot be checked; its parameter error will be reported.
            unknown_outputs.insert(node.id.clone());
            Vec::new()
        });
        nodes.push((
            CheckedNode {
                id: node.id.clone(),
                kind: node.kind.clone(),
                machine: node.machine.clone(),
                params,
                inputs: Vec::new(),
                outputs,
            },
            info,
            wires,
        ));
    }

    // Resolve wirings now that every node's kind is known.
    let kinds: HashMap<&str, (&KindInfo, &[DeclaredOutput])> = nodes
        .iter()
        .map(|(n, k, _)| (n.id.as_str(), (*k, n.outputs.as_slice())))
        .collect();
    let ids: Vec<&str> = spec.nodes.iter().map(|n| n.id.as_str()).collect();
    let mut resolved: Vec<Vec<Wire>> = Vec::new();
    for (node, info, pending) in &nodes {
        let reported = diags.len();
        let mut inputs = Vec::new();
        for w in pending {
            let Some((from_node, from_port)) = w.target.split_once('.') else {
                diags.push(
                    Diagnostic::new(
                        format!(
                            "node `{}`: input `{}` = \"{}\" is not a wiring",
                            node.id, w.port, w.target
                        ),
                        w.span.clone(),
                    )
                    .expected("\"<node>.<port>\", e.g. \"ft.out\""),
                );
                continue;
            };
            let Some((producer, outputs)) = kinds.get(from_node) else {
                if !ids.contains(&from_node) {
                    diags.push(
                        Diagnostic::new(format!("node `{}`: input `{}` names node `{from_node}`, which the graph does not have", node.id, w.port), w.span.clone())
                            .expected(format!("one of: {}", ids.join(", ")))
                            .did_you_mean(closest(from_node, ids.iter().copied())),
                    );
                }
                continue;
            };
            if unknown_outputs.contains(from_node) {
                continue;
            }
            let Some(out) = outputs.iter().find(|o| o.port == from_port) else {
                let outs: Vec<&str> = outputs.iter().map(|o| o.port.as_str()).collect();
                diags.push(
                    Diagnostic::new(
                        format!("node `{}`: input `{}` names port `{from_port}` of `{from_node}` ({}), which has no such output", node.id, w.port, producer.kind),
                        w.span.clone(),
                    )
                    .expected(if outs.is_empty() {
                        format!("nothing: {} is a sink and has no outputs", producer.kind)
                    } else {
                        format!("one of: {}", outs.iter().map(|o| format!("{from_node}.{o}")).collect::<Vec<_>>().join(", "))
                    })
                    .did_you_mean(closest(from_port, outs.iter().copied()).map(|o| format!("{from_node}.{o}")).as_deref()),
                );
                continue;
            };
            let port = info
                .input(&w.port)
                .expect("pending wires name declared ports");
            if !port.accepts(out.kind) {
                diags.push(
                    Diagnostic::new(
                        format!(
                            "node `{}`: input `{}` accepts {}, but `{from_node}.{from_port}` ({}) carries {}",
                            node.id, w.port, port.accepts_text(), producer.kind, out.kind
                        ),
                        w.span.clone(),
                    )
                    .expected(format!("an output carrying {}", port.accepts_text())),
                );
                continue;
            }
            inputs.push(Wire {
                port: w.port.clone(),
                from_node: from_node.to_owned(),
                from_port: from_port.to_owned(),
                kind: out.kind,
                queue_size: w.queue_size,
                queue_policy: w.queue_policy,
            });
        }
        // Number inputs in port declaration order, then list order.
        inputs.sort_by_key(|w| info.inputs.iter().position(|p| p.name == w.port));
        if diags.len() > reported {
            faulty.insert(node.id.clone());
        }
        resolved.push(inputs);
    }
    for ((node, info, _), inputs) in nodes.iter_mut().zip(resolved) {
        node.inputs = inputs;
        if faulty.contains(&node.id) {
            continue;
        }
        let ctx = BuildContext {
            node_id: node.id.clone(),
            graph: spec.name.clone(),
            inputs: node.inputs.iter().map(|w| w.kind).collect(),
        };
        let base = format!("nodes.{}", node.id);
        if let Err(e) = info.build(node.params.clone(), &ctx) {
            let span = e
                .field
                .as_ref()
                .and_then(|f| spans.value(&format!("{base}.{f}")))
                .or(spans.node(&node.id));
            let what = e
                .field
                .as_ref()
                .map(|f| format!("parameter `{f}`: "))
                .unwrap_or_default();
            diags.push(Diagnostic::new(
                format!("node `{}` ({}): {what}{}", node.id, info.kind, e.message),
                span,
            ));
        }
    }

    if diags.is_empty() {
        structure(&nodes, &spans, &mut diags);
    }
    if diags.is_empty() && links == Links::Verify {
        let placed: Vec<(&str, Option<&str>, Vec<&str>)> = nodes
            .iter()
            .map(|(n, _, _)| {
                let producers = n.inputs.iter().map(|w| w.from_node.as_str()).collect();
                (n.id.as_str(), n.machine.as_deref(), producers)
            })
            .collect();
        super::links::check_links(&placed, &spec.zenoh, &spans, &mut diags);
    }
    if !diags.is_empty() {
        return Err(LoadError {
            sources,
            diagnostics: diags,
        });
    }
    let order = topological(&nodes);
    let mut by_id: BTreeMap<String, CheckedNode> = nodes
        .into_iter()
        .map(|(n, _, _)| (n.id.clone(), n))
        .collect();
    Ok(Graph {
        name: spec.name,
        description: spec.description,
        zenoh: spec.zenoh,
        on_peer_loss: spec.on_peer_loss,
        nodes: order.iter().filter_map(|id| by_id.remove(id)).collect(),
    })
}

#[allow(clippy::too_many_arguments)]
fn parse_wiring(
    spec: &GraphSpec,
    spans: &SpanMap,
    path: &str,
    port: &str,
    multiple: bool,
    value: &toml::Value,
    out: &mut Vec<PendingWire>,
    diags: &mut Vec<Diagnostic>,
) {
    let one = |v: &toml::Value,
               path: &str,
               out: &mut Vec<PendingWire>,
               diags: &mut Vec<Diagnostic>| {
        let mut wire = PendingWire {
            port: port.to_owned(),
            target: String::new(),
            span: spans.value(path),
            queue_size: spec.queue_size,
            queue_policy: spec.queue_policy,
        };
        match v {
            toml::Value::String(s) => wire.target = s.clone(),
            toml::Value::Table(t) => {
                for (k, v) in t {
                    let kpath = format!("{path}.{k}");
                    match (k.as_str(), v) {
                        ("from", toml::Value::String(s)) => {
                            wire.target = s.clone();
                            wire.span = spans.value(&kpath);
                        }
                        ("queue_size", toml::Value::Integer(n)) if (1..=1_048_576).contains(n) => {
                            wire.queue_size = *n as usize
                        }
                        ("queue_policy", toml::Value::String(p)) if p == "block" => {
                            wire.queue_policy = QueuePolicy::Block
                        }
                        ("queue_policy", toml::Value::String(p)) if p == "drop_oldest" => {
                            wire.queue_policy = QueuePolicy::DropOldest
                        }
                        ("from" | "queue_size" | "queue_policy", other) => {
                            let expected = match k.as_str() {
                                "from" => "a string \"<node>.<port>\"",
                                "queue_size" => "an integer from 1 to 1048576",
                                _ => "\"block\" or \"drop_oldest\"",
                            };
                            diags.push(
                                Diagnostic::new(
                                    format!("wiring `{k}` = {other} is not valid"),
                                    spans.value(&kpath),
                                )
                                .expected(expected),
                            );
                        }
                        _ => diags.push(
                            Diagnostic::new(
                                format!("unknown wiring option `{k}`"),
                                spans.key(&kpath),
                            )
                            .expected("`from`, `queue_size` or `queue_policy`")
                            .did_you_mean(closest(k, ["from", "queue_size", "queue_policy"])),
                        ),
                    }
                }
                if wire.target.is_empty() {
                    diags.push(
                        Diagnostic::new(
                            format!("wiring of `{port}` has no `from`"),
                            spans.value(path),
                        )
                        .expected("`from = \"<node>.<port>\"`"),
                    );
                    return;
                }
            }
            other => {
                diags.push(
                    Diagnostic::new(format!("input `{port}` must name a producer, found a {}", other.type_str()), spans.value(path))
                        .expected("\"<node>.<port>\" or { from = \"<node>.<port>\", queue_size = N, queue_policy = \"block\" }"),
                );
                return;
            }
        }
        out.push(wire);
    };
    match value {
        toml::Value::Array(items) if multiple => {
            for (i, item) in items.iter().enumerate() {
                one(item, &format!("{path}[{i}]"), out, diags);
            }
        }
        toml::Value::Array(_) => diags.push(
            Diagnostic::new(
                format!("input `{port}` takes one wiring, found a list"),
                spans.value(path),
            )
            .expected("a single \"<node>.<port>\""),
        ),
        v => one(v, path, out, diags),
    }
}

/// Cycles and nodes whose output reaches no sink.
/// The wiring as petgraph; node weights are positions in `nodes`.
fn dag(nodes: &[(CheckedNode, &KindInfo, Vec<PendingWire>)]) -> DiGraph<usize, ()> {
    let mut g: DiGraph<usize, ()> = DiGraph::new();
    let index: HashMap<&str, NodeIndex> = nodes
        .iter()
        .enumerate()
        .map(|(i, (n, _, _))| (n.id.as_str(), g.add_node(i)))
        .collect();
    for (n, _, _) in nodes {
        for w in &n.inputs {
            g.add_edge(index[w.from_node.as_str()], index[n.id.as_str()], ());
        }
    }
    g
}

fn structure(
    nodes: &[(CheckedNode, &KindInfo, Vec<PendingWire>)],
    spans: &SpanMap,
    diags: &mut Vec<Diagnostic>,
) {
    let g = dag(nodes);
    for scc in petgraph::algo::tarjan_scc(&g) {
        let self_loop = scc.len() == 1 && g.contains_edge(scc[0], scc[0]);
        if scc.len() > 1 || self_loop {
            let mut ids: Vec<&str> = scc.iter().map(|i| nodes[g[*i]].0.id.as_str()).collect();
            ids.reverse();
            let first = ids[0];
            ids.push(first);
            diags.push(
                Diagnostic::new(format!("the graph has a cycle: {}", ids.join(" -> ")), spans.node(first))
                    .expected("a graph without cycles (data flows from sources to sinks)")
                    .help("feedback loops are not supported; break the cycle by removing one of its wirings"),
            );
        }
    }
    if !diags.is_empty() {
        return;
    }
    let sinks: Vec<NodeIndex> = nodes
        .iter()
        .enumerate()
        .filter(|(_, (n, _, _))| n.outputs.is_empty())
        .map(|(i, _)| NodeIndex::new(i))
        .collect();
    if sinks.is_empty() {
        diags.push(
            Diagnostic::new(
                "the graph has no sink, so nothing it computes would be kept",
                None,
            )
            .expected("at least one sink node, e.g. kind = \"sink.csv\""),
        );
        return;
    }
    let reversed = petgraph::visit::Reversed(&g);
    let mut reaches = vec![false; nodes.len()];
    for s in sinks {
        let mut dfs = petgraph::visit::Dfs::new(reversed, s);
        while let Some(i) = dfs.next(reversed) {
            reaches[i.index()] = true;
        }
    }
    for ((n, k, _), ok) in nodes.iter().zip(reaches) {
        if !ok {
            let port = n.outputs.first().map(|o| o.port.as_str()).unwrap_or("out");
            diags.push(
                Diagnostic::new(
                    format!(
                        "node `{}` ({}) has no path to a sink: its output would be lost",
                        n.id, k.kind
                    ),
                    spans.node(&n.id),
                )
                .expected("every node to feed a sink, directly or through other nodes")
                .help(format!(
                    "wire `{}.{port}` into a sink such as sink.csv, or remove the node",
                    n.id
                )),
            );
        }
    }
}

fn topological(nodes: &[(CheckedNode, &KindInfo, Vec<PendingWire>)]) -> Vec<String> {
    let g = dag(nodes);
    petgraph::algo::toposort(&g, None)
        .map(|order| {
            order
                .into_iter()
                .map(|i| nodes[g[i]].0.id.clone())
                .collect()
        })
        .unwrap_or_else(|_| nodes.iter().map(|(n, _, _)| n.id.clone()).collect())
}
