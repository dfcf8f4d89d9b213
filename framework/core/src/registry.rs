//! The catalogue of node kinds. Built-in kinds register with one line each; an application
//! adds its own the same way and gets the same CLI.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::message::MessageKind;
use crate::node::Node;
use crate::params::{ParamError, ParamSchema};

/// An input port of a node kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct InputPort {
    /// Name, also the key that wires it in a graph file (`input = "ft.out"`).
    pub name: &'static str,
    /// Message kinds accepted; empty accepts every kind.
    pub accepts: &'static [MessageKind],
    /// Whether the port takes a list of wirings (`inputs = ["a.out", "b.out"]`), each of
    /// which gets its own input number in [`Node::process`].
    pub multiple: bool,
    /// Whether a graph must wire it.
    pub required: bool,
    /// What the port is for.
    pub doc: &'static str,
}

impl InputPort {
    /// A required single input accepting `accepts`.
    pub const fn new(
        name: &'static str,
        accepts: &'static [MessageKind],
        doc: &'static str,
    ) -> Self {
        InputPort {
            name,
            accepts,
            multiple: false,
            required: true,
            doc,
        }
    }

    /// A required port taking a list of wirings, each its own input number.
    pub const fn list(
        name: &'static str,
        accepts: &'static [MessageKind],
        doc: &'static str,
    ) -> Self {
        InputPort {
            multiple: true,
            ..InputPort::new(name, accepts, doc)
        }
    }

    /// Whether this port accepts messages of `kind`.
    pub fn accepts(&self, kind: MessageKind) -> bool {
        self.accepts.is_empty() || self.accepts.contains(&kind)
    }

    /// The accepted kinds as text, for the catalogue and errors.
    pub fn accepts_text(&self) -> String {
        if self.accepts.is_empty() {
            "any".into()
        } else {
            self.accepts
                .iter()
                .map(|k| k.name())
                .collect::<Vec<_>>()
                .join(" | ")
        }
    }
}

/// An output port of a node kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct OutputPort {
    /// Name, used in wirings as `node.port`.
    pub name: &'static str,
    /// The kind of data it carries.
    pub kind: MessageKind,
    /// What it carries.
    pub doc: &'static str,
}

/// An output port as a checked graph knows it: declared by the kind, or by the node's own
/// parameters for kinds whose ports are not fixed (`external`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, serde::Deserialize)]
pub struct DeclaredOutput {
    /// Port name.
    pub port: String,
    /// What it carries.
    pub kind: MessageKind,
}

/// Facts about the node being built that it may need (for names and error messages).
#[derive(Debug, Clone)]
pub struct BuildContext {
    /// The node's id in the graph.
    pub node_id: String,
    /// The graph's name.
    pub graph: String,
    /// What each wired input carries, in input-number order.
    pub inputs: Vec<MessageKind>,
    /// The producer of each wired input, `node.port`, in input-number order (a recording
    /// names its channels after them).
    pub sources: Vec<String>,
    /// The transport, for nodes that bridge to other systems; `None` where nothing runs.
    pub bus: Option<crate::bus::BusHandle>,
}

/// A node kind: its name, ports, parameters and constructor.
pub trait NodeKind: Node + Sized + 'static {
    /// Parameters: a serde struct with `deny_unknown_fields` and a doc comment (unit, range,
    /// default) on every field.
    type Params: DeserializeOwned + Serialize + JsonSchema;
    /// The name used in graph files, `family.name`.
    const KIND: &'static str;
    /// One sentence for the catalogue.
    const SUMMARY: &'static str;
    /// Input ports; none for a source.
    const INPUTS: &'static [InputPort];
    /// Output ports; none for a sink.
    const OUTPUTS: &'static [OutputPort];

    /// Builds the node. Must be cheap and touch no device: `segflow check` calls it too.
    fn build(params: Self::Params, ctx: &BuildContext) -> Result<Self, ParamError>;

    /// Whether the graph file names the output ports (see [`NodeKind::outputs_for`]).
    const OUTPUTS_FROM_PARAMS: bool = false;

    /// The output ports of a node with these parameters, for the rare kind whose ports the
    /// graph file names; `None` (the default) means [`NodeKind::OUTPUTS`].
    fn outputs_for(params: &Self::Params) -> Option<Vec<DeclaredOutput>> {
        let _ = params;
        None
    }
}

type BuildFn = fn(toml::Table, &BuildContext) -> Result<Box<dyn Node>, ParamError>;
type OutputsFn = fn(&toml::Table) -> Option<Vec<DeclaredOutput>>;

/// Everything the checker, the runtime and the CLI know about a kind.
#[derive(Clone)]
pub struct KindInfo {
    /// `family.name`.
    pub kind: &'static str,
    /// One sentence.
    pub summary: &'static str,
    /// Input ports.
    pub inputs: &'static [InputPort],
    /// Output ports.
    pub outputs: &'static [OutputPort],
    /// Whether each node's parameters name its output ports instead.
    pub outputs_from_params: bool,
    /// Parameter documentation.
    pub params: ParamSchema,
    build: BuildFn,
    outputs_for: OutputsFn,
}

impl KindInfo {
    /// Builds a node of this kind from its parameter table, refusing values outside the
    /// schema's ranges.
    pub fn build(
        &self,
        params: toml::Table,
        ctx: &BuildContext,
    ) -> Result<Box<dyn Node>, ParamError> {
        // The declared ranges hold however the node is built, not only after `check`.
        for (key, value) in &params {
            if let Some(refusal) = self.params.get(key).and_then(|doc| doc.refuse(value)) {
                return Err(ParamError::field(
                    key,
                    format!(
                        "{}; expected {}",
                        refusal.problem.trim_start_matches("= "),
                        refusal.expected
                    ),
                ));
            }
        }
        (self.build)(params, ctx)
    }

    /// The output ports of a node with parameters `params`; `None` when they are named by
    /// parameters that do not parse ([`KindInfo::build`] reports the mistake).
    pub fn outputs_for(&self, params: &toml::Table) -> Option<Vec<DeclaredOutput>> {
        if self.outputs_from_params {
            return (self.outputs_for)(params);
        }
        Some(
            self.outputs
                .iter()
                .map(|o| DeclaredOutput {
                    port: o.name.to_owned(),
                    kind: o.kind,
                })
                .collect(),
        )
    }

    /// Sources have no inputs.
    pub fn is_source(&self) -> bool {
        self.inputs.is_empty()
    }

    /// The input port named `name`.
    pub fn input(&self, name: &str) -> Option<&InputPort> {
        self.inputs.iter().find(|p| p.name == name)
    }
}

impl std::fmt::Debug for KindInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KindInfo")
            .field("kind", &self.kind)
            .finish()
    }
}

fn build_boxed<K: NodeKind>(
    table: toml::Table,
    ctx: &BuildContext,
) -> Result<Box<dyn Node>, ParamError> {
    let params = crate::params::deserialize::<K::Params>(table)?;
    Ok(Box::new(K::build(params, ctx)?))
}

fn outputs_boxed<K: NodeKind>(table: &toml::Table) -> Option<Vec<DeclaredOutput>> {
    let params = crate::params::deserialize::<K::Params>(table.clone()).ok()?;
    K::outputs_for(&params)
}

/// The node kinds an application knows.
#[derive(Debug, Clone, Default)]
pub struct Registry {
    kinds: BTreeMap<&'static str, KindInfo>,
}

impl Registry {
    /// An empty registry (the runtime's CLI adds its `external` kind, a program run as a node).
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a kind; a later registration of the same name replaces the earlier one.
    pub fn register<K: NodeKind>(&mut self) -> &mut Self {
        self.kinds.insert(
            K::KIND,
            KindInfo {
                kind: K::KIND,
                summary: K::SUMMARY,
                inputs: K::INPUTS,
                outputs: K::OUTPUTS,
                outputs_from_params: K::OUTPUTS_FROM_PARAMS,
                params: ParamSchema::of::<K::Params>(),
                build: build_boxed::<K>,
                outputs_for: outputs_boxed::<K>,
            },
        );
        self
    }

    /// The kind named `name`.
    pub fn get(&self, name: &str) -> Option<&KindInfo> {
        self.kinds.get(name)
    }

    /// Every kind, sorted by name.
    pub fn kinds(&self) -> impl Iterator<Item = &KindInfo> {
        self.kinds.values()
    }

    /// The registered name closest to `name`, for "did you mean".
    pub fn closest(&self, name: &str) -> Option<&'static str> {
        crate::suggest::closest(name, self.kinds.keys().copied())
    }
}
