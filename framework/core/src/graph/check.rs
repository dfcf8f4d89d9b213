//! Stage 2: a [`GraphSpec`] against the registry to a checked [`Graph`]: kinds known,
//! parameters valid, ports resolved, message kinds agreeing, no cycles, every node feeding a
//! sink. Every problem is reported with its place in the file.

use std::collections::{BTreeMap, HashMap, HashSet};

use petgraph::graph::{DiGraph, NodeIndex};
use serde::{Deserialize, Serialize};

use super::spec::{GraphSpec, KindSwap, NodeSpec, ParsedGraph, QueuePolicy, SpanMap};
use crate::diagnostic::{Diagnostic, LoadError, Span};
use crate::message::MessageKind;
use crate::registry::{BuildContext, DeclaredOutput, InputPort, KindInfo, Registry};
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

/// A wiring as written, before the node it names is known to exist.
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
    let mut checker = Checker {
        spec: &spec,
        spans: &spans,
        diags: Vec::new(),
        faulty: HashSet::new(),
        unknown_outputs: HashSet::new(),
    };
    let mut drafts: Vec<Draft> = spec
        .nodes
        .iter()
        .filter_map(|node| checker.node(node, registry))
        .collect();
    // Wirings are resolved once every node's kind is known.
    let resolved = checker.resolve(&drafts);
    for (draft, inputs) in drafts.iter_mut().zip(resolved) {
        draft.node.inputs = inputs;
        checker.build(draft);
    }
    let mut diags = checker.diags;
    let nodes: Vec<CheckedNode> = drafts.into_iter().map(|d| d.node).collect();
    if diags.is_empty() {
        structure(&nodes, &spans, &mut diags);
    }
    if diags.is_empty() {
        super::files::check_files(&nodes, registry, &spans, &mut diags);
    }
    if diags.is_empty() && links == Links::Verify {
        super::links::check_links(&nodes, &spec.zenoh, &spans, &mut diags);
    }
    if !diags.is_empty() {
        return Err(LoadError {
            sources,
            diagnostics: diags,
        });
    }
    let order = topological(&nodes);
    let mut by_id: BTreeMap<String, CheckedNode> =
        nodes.into_iter().map(|n| (n.id.clone(), n)).collect();
    Ok(Graph {
        name: spec.name,
        description: spec.description,
        zenoh: spec.zenoh,
        on_peer_loss: spec.on_peer_loss,
        nodes: order.iter().filter_map(|id| by_id.remove(id)).collect(),
    })
}

/// The keys a node of kind `info` takes besides `kind` and `machine`: its parameters, then its
/// input ports.
fn accepted_keys(info: &KindInfo) -> Vec<&str> {
    info.params
        .names()
        .chain(info.inputs.iter().map(|p| p.name))
        .collect()
}

/// A node whose own table is checked, its wirings not yet resolved.
struct Draft<'r> {
    node: CheckedNode,
    info: &'r KindInfo,
    pending: Vec<PendingWire>,
}

/// A node's table split by its kind into parameters and wirings.
struct Fields<'r> {
    params: toml::Table,
    wires: Vec<PendingWire>,
    /// Names suggested for misspelt keys: their absence is the same mistake, not another.
    suggested: Vec<&'r str>,
}

/// What a wiring may name: the nodes of a known kind, and (for messages) every node id.
struct Producers<'p> {
    known: HashMap<&'p str, &'p Draft<'p>>,
    ids: Vec<&'p str>,
}

/// What the phases of a check share: the graph, and the problems found so far.
struct Checker<'a> {
    spec: &'a GraphSpec,
    spans: &'a SpanMap,
    diags: Vec<Diagnostic>,
    /// Nodes with a problem already reported are not built, so one mistake gives one message.
    faulty: HashSet<String>,
    /// Nodes whose parameters name their outputs but do not parse: wirings to them cannot be
    /// checked, and their parameter error is reported instead.
    unknown_outputs: HashSet<String>,
}

impl Checker<'_> {
    /// A node's kind and its own table; `None` when the kind is unknown.
    fn node<'r>(&mut self, node: &NodeSpec, registry: &'r Registry) -> Option<Draft<'r>> {
        let Some(info) = registry.get(&node.kind) else {
            self.diags.push(
                Diagnostic::new(
                    format!("node `{}`: unknown node kind `{}`", node.id, node.kind),
                    self.spans.value(&format!("nodes.{}.kind", node.id)),
                )
                .expected("a registered kind (`segflow nodes` lists them)")
                .did_you_mean(registry.closest(&node.kind)),
            );
            return None;
        };
        let reported = self.diags.len();
        let fields = self.fields(node, info);
        self.missing(node, info, &fields.suggested);
        if self.diags.len() > reported {
            self.faulty.insert(node.id.clone());
        }
        let outputs = info.outputs_for(&fields.params).unwrap_or_else(|| {
            self.unknown_outputs.insert(node.id.clone());
            Vec::new()
        });
        Some(Draft {
            node: CheckedNode {
                id: node.id.clone(),
                kind: node.kind.clone(),
                machine: node.machine.clone(),
                params: fields.params,
                inputs: Vec::new(),
                outputs,
            },
            info,
            pending: fields.wires,
        })
    }

    /// Each key of the node's table as an input wiring, a parameter, or a mistake.
    fn fields<'r>(&mut self, node: &NodeSpec, info: &'r KindInfo) -> Fields<'r> {
        let mut fields = Fields {
            params: toml::Table::new(),
            wires: Vec::new(),
            suggested: Vec::new(),
        };
        let mut leftovers = Vec::new();
        for (key, value) in &node.fields {
            let path = format!("nodes.{}.{key}", node.id);
            if let Some(port) = info.input(key) {
                let wires = self.wirings(&path, port, value);
                fields.wires.extend(wires);
            } else if let Some(doc) = info.params.get(key) {
                if let Some(refusal) = doc.refuse(value) {
                    self.diags.push(
                        Diagnostic::new(
                            format!("node `{}`: parameter `{key}` {}", node.id, refusal.problem),
                            self.spans.value(&path),
                        )
                        .expected(refusal.expected),
                    );
                }
                fields.params.insert(key.clone(), value.clone());
            } else if node.swapped.as_ref().is_some_and(|s| s.kept.contains(key)) {
                leftovers.push(key.as_str());
            } else {
                let suggestion = self.unknown_parameter(node, info, key, &path);
                fields.suggested.extend(suggestion);
            }
        }
        if let Some(swap) = &node.swapped
            && !leftovers.is_empty()
        {
            self.leftovers(node, info, swap, &leftovers);
        }
        fields
    }

    /// Reports the keys a kind swap left from the old kind, with the `--unset`s that remove
    /// them: one message for one mistake, instead of one unknown parameter per key.
    fn leftovers(&mut self, node: &NodeSpec, info: &KindInfo, swap: &KindSwap, keys: &[&str]) {
        let id = &node.id;
        let listed: Vec<String> = keys.iter().map(|k| format!("`{k}`")).collect();
        let unsets: Vec<String> = keys.iter().map(|k| format!("--unset {id}.{k}")).collect();
        let takes = accepted_keys(info);
        let (noun, verb) = match keys.len() {
            1 => ("parameter", "is not a parameter"),
            _ => ("parameters", "are not parameters"),
        };
        self.diags.push(
            Diagnostic::new(
                format!(
                    "node `{id}`: {} leaves {noun} {} of {}, which {verb} of {}",
                    swap.by,
                    listed.join(", "),
                    swap.from,
                    info.kind
                ),
                self.spans.value(&format!("nodes.{id}.kind")),
            )
            .expected(if takes.is_empty() {
                format!("no parameters: {} takes none", info.kind)
            } else {
                format!("only what {} takes: {}", info.kind, takes.join(", "))
            })
            .help(format!("add {}", unsets.join(" "))),
        );
    }

    /// Reports `key` as no parameter or input of the kind; returns the name it suggests.
    fn unknown_parameter<'r>(
        &mut self,
        node: &NodeSpec,
        info: &'r KindInfo,
        key: &str,
        path: &str,
    ) -> Option<&'r str> {
        let candidates = accepted_keys(info);
        let suggestion = closest(key, candidates.iter().copied());
        self.diags.push(
            Diagnostic::new(
                format!(
                    "node `{}` ({}): unknown parameter `{key}`",
                    node.id, info.kind
                ),
                self.spans.key(path),
            )
            .expected(if candidates.is_empty() {
                format!("no parameters: {} takes none", info.kind)
            } else {
                format!("one of: {}", candidates.join(", "))
            })
            .did_you_mean(suggestion),
        );
        suggestion
    }

    /// Required parameters and inputs the node leaves out (unless a misspelling was reported).
    fn missing(&mut self, node: &NodeSpec, info: &KindInfo, suggested: &[&str]) {
        for doc in info.params.params.iter().filter(|p| p.default.is_none()) {
            if !node.fields.contains_key(&doc.name) && !suggested.contains(&doc.name.as_str()) {
                self.diags.push(
                    Diagnostic::new(
                        format!(
                            "node `{}` ({}): missing parameter `{}`",
                            node.id, info.kind, doc.name
                        ),
                        self.spans.node(&node.id),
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
                self.diags.push(
                    Diagnostic::new(
                        format!(
                            "node `{}` ({}): input `{}` is not wired",
                            node.id, info.kind, port.name
                        ),
                        self.spans.node(&node.id),
                    )
                    .expected(format!(
                        "`{} = \"<node>.<port>\"` carrying {}",
                        port.name,
                        port.accepts_text()
                    )),
                );
            }
        }
    }

    /// The value of an input key: one wiring, or a list for a port that takes several.
    fn wirings(&mut self, path: &str, port: &InputPort, value: &toml::Value) -> Vec<PendingWire> {
        match value {
            toml::Value::Array(items) if port.multiple => items
                .iter()
                .enumerate()
                .filter_map(|(i, item)| self.wiring(&format!("{path}[{i}]"), port.name, item))
                .collect(),
            toml::Value::Array(_) => {
                self.diags.push(
                    Diagnostic::new(
                        format!("input `{}` takes one wiring, found a list", port.name),
                        self.spans.value(path),
                    )
                    .expected("a single \"<node>.<port>\""),
                );
                Vec::new()
            }
            v => self.wiring(path, port.name, v).into_iter().collect(),
        }
    }

    /// One wiring: `"<node>.<port>"`, or a table that also sets the queue.
    fn wiring(&mut self, path: &str, port: &str, value: &toml::Value) -> Option<PendingWire> {
        let mut wire = PendingWire {
            port: port.to_owned(),
            target: String::new(),
            span: self.spans.value(path),
            queue_size: self.spec.queue_size,
            queue_policy: self.spec.queue_policy,
        };
        match value {
            toml::Value::String(s) => wire.target = s.clone(),
            toml::Value::Table(t) => {
                for (key, v) in t {
                    self.wiring_option(&mut wire, &format!("{path}.{key}"), key, v);
                }
                if wire.target.is_empty() {
                    self.diags.push(
                        Diagnostic::new(
                            format!("wiring of `{port}` has no `from`"),
                            self.spans.value(path),
                        )
                        .expected("`from = \"<node>.<port>\"`"),
                    );
                    return None;
                }
            }
            other => {
                self.diags.push(
                    Diagnostic::new(format!("input `{port}` must name a producer, found a {}", other.type_str()), self.spans.value(path))
                        .expected("\"<node>.<port>\" or { from = \"<node>.<port>\", queue_size = N, queue_policy = \"block\" }"),
                );
                return None;
            }
        }
        Some(wire)
    }

    /// One key of a wiring table, set on `wire` or reported.
    fn wiring_option(
        &mut self,
        wire: &mut PendingWire,
        path: &str,
        key: &str,
        value: &toml::Value,
    ) {
        match (key, value) {
            ("from", toml::Value::String(s)) => {
                wire.target = s.clone();
                wire.span = self.spans.value(path);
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
                let expected = match key {
                    "from" => "a string \"<node>.<port>\"",
                    "queue_size" => "an integer from 1 to 1048576",
                    _ => "\"block\" or \"drop_oldest\"",
                };
                self.diags.push(
                    Diagnostic::new(
                        format!("wiring `{key}` = {other} is not valid"),
                        self.spans.value(path),
                    )
                    .expected(expected),
                );
            }
            _ => self.diags.push(
                Diagnostic::new(
                    format!("unknown wiring option `{key}`"),
                    self.spans.key(path),
                )
                .expected("`from`, `queue_size` or `queue_policy`")
                .did_you_mean(closest(key, ["from", "queue_size", "queue_policy"])),
            ),
        }
    }

    /// Every node's inputs, numbered as the node will see them.
    fn resolve(&mut self, drafts: &[Draft]) -> Vec<Vec<Wire>> {
        let producers = Producers {
            known: drafts.iter().map(|d| (d.node.id.as_str(), d)).collect(),
            ids: self.spec.nodes.iter().map(|n| n.id.as_str()).collect(),
        };
        drafts
            .iter()
            .map(|draft| self.inputs(draft, &producers))
            .collect()
    }

    /// One node's wirings resolved against their producers.
    fn inputs(&mut self, draft: &Draft, producers: &Producers) -> Vec<Wire> {
        let reported = self.diags.len();
        let mut inputs: Vec<Wire> = draft
            .pending
            .iter()
            .filter_map(|w| self.wire(draft, w, producers))
            .collect();
        // Number inputs in port declaration order, then list order.
        inputs.sort_by_key(|w| draft.info.inputs.iter().position(|p| p.name == w.port));
        if self.diags.len() > reported {
            self.faulty.insert(draft.node.id.clone());
        }
        inputs
    }

    /// One wiring as an edge, once its producer, port and message kind agree.
    fn wire(&mut self, draft: &Draft, w: &PendingWire, producers: &Producers) -> Option<Wire> {
        let node = &draft.node;
        let Some((from_node, from_port)) = w.target.split_once('.') else {
            self.diags.push(
                Diagnostic::new(
                    format!(
                        "node `{}`: input `{}` = \"{}\" is not a wiring",
                        node.id, w.port, w.target
                    ),
                    w.span.clone(),
                )
                .expected("\"<node>.<port>\", e.g. \"ft.out\""),
            );
            return None;
        };
        let Some(producer) = producers.known.get(from_node) else {
            // A node of unknown kind is in `ids`: that mistake is reported already.
            if !producers.ids.contains(&from_node) {
                self.diags.push(
                    Diagnostic::new(format!("node `{}`: input `{}` names node `{from_node}`, which the graph does not have", node.id, w.port), w.span.clone())
                        .expected(format!("one of: {}", producers.ids.join(", ")))
                        .did_you_mean(closest(from_node, producers.ids.iter().copied())),
                );
            }
            return None;
        };
        if self.unknown_outputs.contains(from_node) {
            return None;
        }
        let Some(out) = producer.node.outputs.iter().find(|o| o.port == from_port) else {
            self.diags
                .push(no_such_output(&node.id, w, producer, from_port));
            return None;
        };
        let port = draft
            .info
            .input(&w.port)
            .expect("pending wires name declared ports");
        if !port.accepts(out.kind) {
            self.diags.push(
                Diagnostic::new(
                    format!(
                        "node `{}`: input `{}` accepts {}, but `{from_node}.{from_port}` ({}) carries {}",
                        node.id, w.port, port.accepts_text(), producer.info.kind, out.kind
                    ),
                    w.span.clone(),
                )
                .expected(format!("an output carrying {}", port.accepts_text())),
            );
            return None;
        }
        Some(Wire {
            port: w.port.clone(),
            from_node: from_node.to_owned(),
            from_port: from_port.to_owned(),
            kind: out.kind,
            queue_size: w.queue_size,
            queue_policy: w.queue_policy,
        })
    }

    /// Builds the node as a run would, so that the kind's own checks report here too; skipped
    /// for a node with a problem reported already.
    fn build(&mut self, draft: &Draft) {
        let node = &draft.node;
        if self.faulty.contains(&node.id) {
            return;
        }
        let ctx = BuildContext {
            node_id: node.id.clone(),
            graph: self.spec.name.clone(),
            inputs: node.inputs.iter().map(|w| w.kind).collect(),
            sources: node
                .inputs
                .iter()
                .map(|w| format!("{}.{}", w.from_node, w.from_port))
                .collect(),
            bus: None,
        };
        if let Err(e) = draft.info.build(node.params.clone(), &ctx) {
            let span = e
                .field
                .as_ref()
                .and_then(|f| self.spans.value(&format!("nodes.{}.{f}", node.id)))
                .or(self.spans.node(&node.id));
            let what = e
                .field
                .as_ref()
                .map(|f| format!("parameter `{f}`: "))
                .unwrap_or_default();
            self.diags.push(Diagnostic::new(
                format!(
                    "node `{}` ({}): {what}{}",
                    node.id, draft.info.kind, e.message
                ),
                span,
            ));
        }
    }
}

/// A wiring of node `consumer` names `port`, which `producer` does not have.
fn no_such_output(consumer: &str, w: &PendingWire, producer: &Draft, port: &str) -> Diagnostic {
    let (from_node, kind) = (&producer.node.id, producer.info.kind);
    let outs: Vec<&str> = producer
        .node
        .outputs
        .iter()
        .map(|o| o.port.as_str())
        .collect();
    Diagnostic::new(
        format!("node `{consumer}`: input `{}` names port `{port}` of `{from_node}` ({kind}), which has no such output", w.port),
        w.span.clone(),
    )
    .expected(if outs.is_empty() {
        format!("nothing: {kind} is a sink and has no outputs")
    } else {
        format!("one of: {}", outs.iter().map(|o| format!("{from_node}.{o}")).collect::<Vec<_>>().join(", "))
    })
    .did_you_mean(closest(port, outs.iter().copied()).map(|o| format!("{from_node}.{o}")).as_deref())
}

/// The wiring as petgraph; node weights are positions in `nodes`.
fn dag(nodes: &[CheckedNode]) -> DiGraph<usize, ()> {
    let mut g: DiGraph<usize, ()> = DiGraph::new();
    let index: HashMap<&str, NodeIndex> = nodes
        .iter()
        .enumerate()
        .map(|(i, n)| (n.id.as_str(), g.add_node(i)))
        .collect();
    for n in nodes {
        for w in &n.inputs {
            g.add_edge(index[w.from_node.as_str()], index[n.id.as_str()], ());
        }
    }
    g
}

/// Cycles and nodes whose output reaches no sink.
fn structure(nodes: &[CheckedNode], spans: &SpanMap, diags: &mut Vec<Diagnostic>) {
    let g = dag(nodes);
    // Kosaraju's algorithm, whose depth-first searches keep their stack on the heap: a long
    // chain of nodes cannot overflow the thread's stack.
    for scc in petgraph::algo::kosaraju_scc(&g) {
        let self_loop = scc.len() == 1 && g.contains_edge(scc[0], scc[0]);
        if scc.len() > 1 || self_loop {
            let ids: Vec<&str> = cycle_in(&g, &scc)
                .iter()
                .map(|i| nodes[g[*i]].id.as_str())
                .collect();
            let first = ids[0];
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
        .filter(|(_, n)| n.outputs.is_empty())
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
    for (n, ok) in nodes.iter().zip(reaches) {
        if !ok {
            let port = n.outputs.first().map(|o| o.port.as_str()).unwrap_or("out");
            diags.push(
                Diagnostic::new(
                    format!(
                        "node `{}` ({}) has no path to a sink: its output would be lost",
                        n.id, n.kind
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

/// A shortest cycle inside a strongly connected component, from its node that comes first in
/// the graph's text back to that node (breadth-first, linear in the component's size).
fn cycle_in(g: &DiGraph<usize, ()>, component: &[NodeIndex]) -> Vec<NodeIndex> {
    let start = *component
        .iter()
        .min_by_key(|i| g[**i])
        .expect("a component has a node");
    let inside: HashSet<NodeIndex> = component.iter().copied().collect();
    let mut parent: HashMap<NodeIndex, NodeIndex> = HashMap::new();
    let mut queue = std::collections::VecDeque::from([start]);
    while let Some(v) = queue.pop_front() {
        for w in g.neighbors(v) {
            if w == start {
                let mut path = vec![v];
                while *path.last().expect("not empty") != start {
                    path.push(parent[path.last().expect("not empty")]);
                }
                path.reverse();
                path.push(start);
                return path;
            }
            if inside.contains(&w) && !parent.contains_key(&w) {
                parent.insert(w, v);
                queue.push_back(w);
            }
        }
    }
    vec![start, start]
}

fn topological(nodes: &[CheckedNode]) -> Vec<String> {
    let g = dag(nodes);
    petgraph::algo::toposort(&g, None)
        .map(|order| order.into_iter().map(|i| nodes[g[i]].id.clone()).collect())
        .unwrap_or_else(|_| nodes.iter().map(|n| n.id.clone()).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::plan::{Congestion, plan};
    use crate::graph::{load_str, load_str_with};
    use crate::node::Node;
    use crate::params::ParamError;
    use crate::registry::{NodeKind, OutputPort};

    /// The parameters of a stub kind that takes none.
    #[derive(Serialize, Deserialize, schemars::JsonSchema)]
    #[serde(deny_unknown_fields)]
    struct NoParams {}

    /// Parameters of `test.detect`.
    #[derive(Serialize, Deserialize, schemars::JsonSchema)]
    #[serde(deny_unknown_fields)]
    struct DetectParams {
        /// Decision threshold.
        #[schemars(range(min = 0.0, max = 1.0))]
        threshold: f64,
        /// Smoothing window in samples, odd; default 1.
        #[serde(default = "one")]
        window: usize,
    }

    fn one() -> usize {
        1
    }

    const SAMPLES: OutputPort = OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "",
    };

    struct Source;
    struct Filter;
    struct Detect;
    struct Sink;
    impl Node for Source {}
    impl Node for Filter {}
    impl Node for Detect {}
    impl Node for Sink {}

    impl NodeKind for Source {
        type Params = NoParams;
        const KIND: &'static str = "test.source";
        const SUMMARY: &'static str = "emits samples";
        const INPUTS: &'static [InputPort] = &[];
        const OUTPUTS: &'static [OutputPort] = &[SAMPLES];
        fn build(_: NoParams, _: &BuildContext) -> Result<Self, ParamError> {
            Ok(Source)
        }
    }

    impl NodeKind for Filter {
        type Params = NoParams;
        const KIND: &'static str = "test.filter";
        const SUMMARY: &'static str = "samples in, samples out";
        const INPUTS: &'static [InputPort] =
            &[InputPort::new("input", &[MessageKind::Samples], "")];
        const OUTPUTS: &'static [OutputPort] = &[SAMPLES];
        fn build(_: NoParams, _: &BuildContext) -> Result<Self, ParamError> {
            Ok(Filter)
        }
    }

    impl NodeKind for Detect {
        type Params = DetectParams;
        const KIND: &'static str = "test.detect";
        const SUMMARY: &'static str = "samples in, change points out";
        const INPUTS: &'static [InputPort] =
            &[InputPort::new("input", &[MessageKind::Samples], "")];
        const OUTPUTS: &'static [OutputPort] = &[OutputPort {
            name: "out",
            kind: MessageKind::ChangePoints,
            doc: "",
        }];
        fn build(params: DetectParams, _: &BuildContext) -> Result<Self, ParamError> {
            if params.window.is_multiple_of(2) {
                return Err(ParamError::field("window", "must be odd"));
            }
            Ok(Detect)
        }
    }

    impl NodeKind for Sink {
        type Params = NoParams;
        const KIND: &'static str = "test.sink";
        const SUMMARY: &'static str = "keeps change points";
        const INPUTS: &'static [InputPort] =
            &[InputPort::new("input", &[MessageKind::ChangePoints], "")];
        const OUTPUTS: &'static [OutputPort] = &[];
        fn build(_: NoParams, _: &BuildContext) -> Result<Self, ParamError> {
            Ok(Sink)
        }
    }

    fn registry() -> Registry {
        let mut r = Registry::new();
        r.register::<Source>()
            .register::<Filter>()
            .register::<Detect>()
            .register::<Sink>();
        r
    }

    /// The sink comes first in the file, so that the checked order differs from the file's.
    const VALID: &str = r#"[graph]
name = "g"

[nodes.sink]
kind = "test.sink"
input = "det.out"

[nodes.src]
kind = "test.source"

[nodes.lpf]
kind = "test.filter"
input = "src.out"

[nodes.det]
kind = "test.detect"
threshold = 0.5
input = { from = "lpf.out", queue_size = 8, queue_policy = "drop_oldest" }
"#;

    /// `VALID` with `from` replaced by `to`, which must be in it.
    fn valid_with(from: &str, to: &str) -> String {
        assert!(VALID.contains(from), "`{from}` is not in the valid graph");
        VALID.replace(from, to)
    }

    /// The problems found, one line each: `file:line:col: message (expected …); help`.
    fn problems(text: &str) -> Vec<String> {
        match load_str("g.toml", text, &[], &registry()) {
            Ok(graph) => panic!("expected problems, the graph checked: {graph:#?}"),
            Err(e) => e.messages(),
        }
    }

    #[test]
    fn a_valid_graph_checks_and_plans() {
        let graph = load_str("g.toml", VALID, &[], &registry()).expect("valid");
        let ids: Vec<&str> = graph.nodes.iter().map(|n| n.id.as_str()).collect();
        assert_eq!(ids, ["src", "lpf", "det", "sink"]);
        let det = graph.node("det").unwrap();
        assert_eq!(det.kind, "test.detect");
        assert_eq!(det.params, toml::toml! { threshold = 0.5 });
        assert_eq!(
            det.inputs,
            [Wire {
                port: "input".into(),
                from_node: "lpf".into(),
                from_port: "out".into(),
                kind: MessageKind::Samples,
                queue_size: 8,
                queue_policy: QueuePolicy::DropOldest,
            }]
        );
        assert_eq!(graph.node("lpf").unwrap().inputs[0].queue_size, 64);

        let deployment = plan(&graph);
        assert_eq!(deployment.machine_names(), ["default"]);
        let edges: Vec<(&str, &str, &str)> = deployment
            .edges
            .iter()
            .map(|e| (e.key.as_str(), e.from.as_str(), e.to.as_str()))
            .collect();
        assert_eq!(
            edges,
            [
                ("segflow/g/src/out", "src.out", "lpf.input"),
                ("segflow/g/lpf/out", "lpf.out", "det.input"),
                ("segflow/g/det/out", "det.out", "sink.input"),
            ]
        );
        let lpf = deployment.node("lpf").unwrap();
        assert_eq!(lpf.outputs[0].key, "segflow/g/lpf/out");
        // Its one consumer drops the oldest, so the publisher may drop too.
        assert_eq!(lpf.outputs[0].congestion, Congestion::Drop);
        assert_eq!(
            deployment.node("src").unwrap().outputs[0].congestion,
            Congestion::Block
        );
        assert_eq!(
            deployment.node("det").unwrap().inputs[0].key,
            "segflow/g/lpf/out"
        );
    }

    #[test]
    fn an_unknown_kind_is_named_with_a_suggestion_and_reported_once() {
        // The sink's wiring to `det` is not reported again.
        assert_eq!(
            problems(&valid_with("\"test.detect\"", "\"test.detekt\"")),
            ["g.toml:16:8: node `det`: unknown node kind `test.detekt` \
              (expected a registered kind (`segflow nodes` lists them)); \
              did you mean `test.detect`?"]
        );
    }

    #[test]
    fn a_wiring_to_an_unknown_node_or_port_lists_what_there_is() {
        assert_eq!(
            problems(&valid_with("\"src.out\"", "\"srcc.out\"")),
            [
                "g.toml:13:9: node `lpf`: input `input` names node `srcc`, which the graph does \
              not have (expected one of: sink, src, lpf, det); did you mean `src`?"
            ]
        );
        assert_eq!(
            problems(&valid_with("\"src.out\"", "\"src.output\"")),
            [
                "g.toml:13:9: node `lpf`: input `input` names port `output` of `src` \
              (test.source), which has no such output (expected one of: src.out); \
              did you mean `src.out`?"
            ]
        );
        assert_eq!(
            problems(&valid_with("\"src.out\"", "\"sink.out\"")),
            [
                "g.toml:13:9: node `lpf`: input `input` names port `out` of `sink` (test.sink), \
              which has no such output (expected nothing: test.sink is a sink and has no \
              outputs)"
            ]
        );
    }

    #[test]
    fn a_port_refuses_the_wrong_message_kind() {
        assert_eq!(
            problems(&valid_with("input = \"det.out\"", "input = \"lpf.out\"")),
            [
                "g.toml:6:9: node `sink`: input `input` accepts change_points, but `lpf.out` \
              (test.filter) carries samples (expected an output carrying change_points)"
            ]
        );
    }

    #[test]
    fn a_required_input_must_be_wired() {
        assert_eq!(
            problems(&valid_with("input = \"src.out\"\n", "")),
            [
                "g.toml:11:8: node `lpf` (test.filter): input `input` is not wired \
              (expected `input = \"<node>.<port>\"` carrying samples)"
            ]
        );
    }

    #[test]
    fn a_long_chain_checks_in_linear_time_without_recursion() {
        // Deeper than a recursive search survives on a test thread's 2 MB stack.
        let length = 30_000;
        let mut text =
            String::from("[graph]\nname = \"chain\"\n[nodes.n0]\nkind = \"test.source\"\n");
        for i in 1..length {
            text += &format!(
                "[nodes.n{i}]\nkind = \"test.filter\"\ninput = \"n{}.out\"\n",
                i - 1
            );
        }
        text += &format!(
            "[nodes.det]\nkind = \"test.detect\"\nthreshold = 0.5\ninput = \"n{}.out\"\n\
             [nodes.sink]\nkind = \"test.sink\"\ninput = \"det.out\"\n",
            length - 1
        );
        let graph = load_str("g.toml", &text, &[], &registry())
            .unwrap_or_else(|e| panic!("{:?}", e.messages()));
        assert_eq!(graph.nodes.len(), length + 2);
        assert_eq!(plan(&graph).edges.len(), length + 1);
        // A cycle through all the filters is named from the first of them.
        let closed = text.replacen(
            "input = \"n0.out\"",
            &format!("input = \"n{}.out\"", length - 1),
            1,
        );
        let found = match load_str("g.toml", &closed, &[], &registry()) {
            Ok(_) => panic!("the cycle was not found"),
            Err(e) => e.messages(),
        };
        assert_eq!(found.len(), 1, "{found:?}");
        assert!(
            found[0].contains("the graph has a cycle: n1 -> n2 -> n3 -> "),
            "{}",
            &found[0][..200]
        );
        assert!(
            found[0].contains("-> n29999 -> n1 (expected"),
            "{}",
            &found[0][..200]
        );
    }

    #[test]
    fn a_cycle_is_refused_at_its_first_node() {
        let text = valid_with("input = \"src.out\"", "input = \"lpf2.out\"")
            + "\n[nodes.lpf2]\nkind = \"test.filter\"\ninput = \"lpf.out\"\n";
        assert_eq!(
            problems(&text),
            [
                "g.toml:11:8: the graph has a cycle: lpf -> lpf2 -> lpf (expected a graph \
              without cycles (data flows from sources to sinks)); feedback loops are not \
              supported; break the cycle by removing one of its wirings"
            ]
        );
    }

    #[test]
    fn parameters_are_checked_by_name_range_and_kind() {
        // The misspelt `threshold` is not reported missing as well.
        assert_eq!(
            problems(&valid_with("threshold = 0.5", "treshold = 0.5")),
            [
                "g.toml:17:1: node `det` (test.detect): unknown parameter `treshold` \
              (expected one of: threshold, window, input); did you mean `threshold`?"
            ]
        );
        assert_eq!(
            problems(&valid_with("threshold = 0.5\n", "")),
            [
                "g.toml:15:8: node `det` (test.detect): missing parameter `threshold` \
              (expected `threshold = ...`: Decision threshold.); \
              add `threshold = <number>` to [nodes.det]"
            ]
        );
        assert_eq!(
            problems(&valid_with("threshold = 0.5", "threshold = 2")),
            [
                "g.toml:17:13: node `det`: parameter `threshold` = 2 is out of range \
              (expected a value >= 0 and <= 1)"
            ]
        );
        // The kind's own refusal, pointed at the parameter it names.
        assert_eq!(
            problems(&valid_with(
                "threshold = 0.5",
                "threshold = 0.5\nwindow = 4"
            )),
            ["g.toml:18:10: node `det` (test.detect): parameter `window`: must be odd"]
        );
    }

    #[test]
    fn wiring_tables_are_checked_option_by_option() {
        assert_eq!(
            problems(&valid_with(
                "queue_size = 8, queue_policy",
                "queue_size = 0, queue_polcy"
            )),
            [
                "g.toml:18:45: unknown wiring option `queue_polcy` \
                 (expected `from`, `queue_size` or `queue_policy`); did you mean `queue_policy`?",
                "g.toml:18:42: wiring `queue_size` = 0 is not valid \
                 (expected an integer from 1 to 1048576)",
            ]
        );
        assert_eq!(
            problems(&valid_with("input = \"src.out\"", "input = [\"src.out\"]")),
            ["g.toml:13:9: input `input` takes one wiring, found a list \
              (expected a single \"<node>.<port>\")"]
        );
    }

    #[test]
    fn links_between_machines_are_verified_unless_trusted() {
        let text = valid_with(
            "kind = \"test.sink\"",
            "kind = \"test.sink\"\nmachine = \"gpu\"",
        );
        assert_eq!(
            problems(&text),
            [
                "machines `default` and `gpu` exchange data (det -> sink) but neither connects to \
              an endpoint the other listens on (expected a direct Zenoh link: Zenoh peers do \
              not relay for each other); add e.g. `listen = [\"tls/0.0.0.0:7447\"]` and \
              `tls = { dir = \"certs\" }` to [zenoh.default], `connect = \
              [\"tls/<address of default>:7447\"]` and `tls = { dir = \"certs\" }` to \
              [zenoh.gpu], and write the certificates with `segflow certs GRAPH --out certs` \
              (a `tcp/` listener would take any peer on the network, unauthenticated)"
            ]
        );
        let graph = load_str_with("g.toml", &text, &[], &registry(), Links::Trust)
            .expect("links are not verified");
        let deployment = plan(&graph);
        assert_eq!(deployment.machine_names(), ["default", "gpu"]);
        let crossing: Vec<&str> = deployment
            .edges
            .iter()
            .filter(|e| e.crosses_machines())
            .map(|e| e.to.as_str())
            .collect();
        assert_eq!(crossing, ["sink.input"]);
    }
}
