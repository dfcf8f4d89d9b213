//! Stage 1: graph text (plus `--set` overrides) to a [`GraphSpec`], keeping the span of every
//! key and value so later stages can point at mistakes.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use toml::de::{DeTable, DeValue};

use crate::diagnostic::{Diagnostic, LoadError, Sources, Span};
use crate::suggest::closest;

/// How an input queue behaves when it is full.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum QueuePolicy {
    /// The producer waits: nothing is lost (recorders, offline runs).
    #[default]
    Block,
    /// The oldest queued message is dropped and counted (live sensor streams).
    DropOldest,
}

impl QueuePolicy {
    /// The name used in graph files.
    pub fn name(self) -> &'static str {
        match self {
            QueuePolicy::Block => "block",
            QueuePolicy::DropOldest => "drop_oldest",
        }
    }
}

/// What a machine does when a node on another machine that it exchanges data with vanishes.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum PeerLoss {
    /// End the lost producer's edges, let the graph drain and flush, exit non-zero naming it.
    #[default]
    Stop,
    /// Mark the hole with a gap event and carry on; data resumes when the node comes back.
    Wait,
}

/// The `[graph]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct GraphSettings {
    /// Graph name, one Zenoh key chunk (`[a-z0-9_-]`); defaults to the file name.
    #[serde(default)]
    pub name: Option<String>,
    /// Free text.
    #[serde(default)]
    pub description: String,
    /// Default capacity of every input queue, in messages.
    #[serde(default = "default_queue_size")]
    #[schemars(range(min = 1, max = 1048576))]
    pub queue_size: usize,
    /// Default policy of every input queue.
    #[serde(default)]
    pub queue_policy: QueuePolicy,
    /// What to do when a node on another machine vanishes mid-run.
    #[serde(default)]
    pub on_peer_loss: PeerLoss,
    /// Graph files whose nodes this one starts from (merged while the files are read; here so
    /// that the `[graph]` keys are listed and checked in one place).
    #[serde(default)]
    pub include: Vec<String>,
}

fn default_queue_size() -> usize {
    64
}

/// A parsed graph: names, kinds and the raw fields of each node. Parameters and wirings are
/// told apart by the checker, which knows each kind's ports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraphSpec {
    /// Graph name (a Zenoh key chunk).
    pub name: String,
    /// Free text.
    pub description: String,
    /// Default input queue capacity.
    pub queue_size: usize,
    /// Default input queue policy.
    pub queue_policy: QueuePolicy,
    /// What to do when a remote node vanishes.
    pub on_peer_loss: PeerLoss,
    /// Zenoh settings per machine (`[zenoh.<machine>]`), passed through to Zenoh.
    pub zenoh: toml::Table,
    /// Nodes in file order.
    pub nodes: Vec<NodeSpec>,
}

/// One `[nodes.<id>]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeSpec {
    /// Node id (a Zenoh key chunk).
    pub id: String,
    /// Node kind, e.g. `signal.lowpass`.
    pub kind: String,
    /// The machine it runs on, if named.
    pub machine: Option<String>,
    /// Every other key: parameters and input wirings.
    pub fields: toml::Table,
    /// How an override changed the node's kind, if one did: the checker then names the keys
    /// left over from the old kind and the `--unset`s that remove them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub swapped: Option<KindSwap>,
}

/// A node kind changed by an override (`--set det.kind=changepoint.fearnhead`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KindSwap {
    /// The kind before the override.
    pub from: String,
    /// The override, as given with where it came from (`--set det.kind=...`).
    pub by: String,
    /// The node's keys from before the swap that no later override set: if the new kind does
    /// not take them, they are leftovers of the old one.
    pub kept: Vec<String>,
}

/// Spans of keys and values by dotted path (`nodes.lpf.cutoff_hz`, `nodes.sink.inputs[1]`).
#[derive(Debug, Clone, Default)]
pub struct SpanMap {
    values: HashMap<String, Span>,
    keys: HashMap<String, Span>,
}

impl SpanMap {
    /// The span of the value at `path`.
    pub fn value(&self, path: &str) -> Option<Span> {
        self.values.get(path).cloned()
    }

    /// The span of the key at `path`, falling back to its value.
    pub fn key(&self, path: &str) -> Option<Span> {
        self.keys.get(path).cloned().or_else(|| self.value(path))
    }

    /// The span of the `[nodes.<id>]` header (its key).
    pub fn node(&self, id: &str) -> Option<Span> {
        self.key(&format!("nodes.{id}"))
    }

    fn record_table(&mut self, source: usize, prefix: &str, table: &DeTable<'_>) {
        for (k, v) in table {
            let path = join(prefix, k.get_ref());
            self.keys.insert(
                path.clone(),
                Span {
                    source,
                    range: k.span(),
                },
            );
            self.record_value(source, &path, v);
        }
    }

    fn record_value(&mut self, source: usize, path: &str, v: &toml::Spanned<DeValue<'_>>) {
        self.values.insert(
            path.to_owned(),
            Span {
                source,
                range: v.span(),
            },
        );
        match v.get_ref() {
            DeValue::Table(t) => self.record_table(source, path, t),
            DeValue::Array(a) => {
                for (i, item) in a.iter().enumerate() {
                    self.record_value(source, &format!("{path}[{i}]"), item);
                }
            }
            _ => {}
        }
    }
}

fn join(prefix: &str, key: &str) -> String {
    if prefix.is_empty() {
        key.to_owned()
    } else {
        format!("{prefix}.{key}")
    }
}

/// A `--set NODE.PARAM=VALUE` or `--unset NODE.PARAM` argument, or one line of a settings file.
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    /// Node id.
    pub node: String,
    /// Field name.
    pub field: String,
    /// What happens to the field.
    pub change: Change,
    /// The argument as given.
    pub text: String,
    /// Where it came from, for messages: `--set`, `--unset`, or `--set-file FILE`.
    pub origin: String,
}

/// What an [`Override`] does to a node's field.
#[derive(Debug, Clone, PartialEq)]
pub enum Change {
    /// Sets it to this value (`--set`, a settings file): TOML syntax, or a bare word taken as
    /// a string.
    Set(toml::Value),
    /// Removes it from the node's table (`--unset`), e.g. a parameter the node's new kind
    /// does not take.
    Unset,
}

impl Override {
    /// Parses `NODE.PARAM=VALUE`.
    pub fn parse(arg: &str) -> Result<Self, String> {
        let (target, value) = arg
            .split_once('=')
            .ok_or_else(|| format!("--set expects NODE.PARAM=VALUE, found `{arg}` (no `=`)"))?;
        let (node, field) = node_and_field("--set", "NODE.PARAM=VALUE", arg, target.trim())?;
        Ok(Override {
            node,
            field,
            change: Change::Set(parse_value(value)),
            text: arg.to_owned(),
            origin: "--set".into(),
        })
    }

    /// Parses the `NODE.PARAM` of `--unset`.
    pub fn unset(arg: &str) -> Result<Self, String> {
        if arg.contains('=') {
            return Err(format!(
                "--unset expects NODE.PARAM, found `{arg}` (it takes no value; --set sets one)"
            ));
        }
        let (node, field) = node_and_field("--unset", "NODE.PARAM", arg, arg.trim())?;
        Ok(Override {
            node,
            field,
            change: Change::Unset,
            text: arg.trim().to_owned(),
            origin: "--unset".into(),
        })
    }

    /// Every override of one command, in the order they apply: the settings files (in
    /// order), then the `--unset`s, then the `--set`s. So `--unset` removes what the graph or
    /// a settings file holds, and `--set` has the last word.
    pub fn from_args(
        set_files: &[impl AsRef<Path>],
        unsets: &[impl AsRef<str>],
        sets: &[impl AsRef<str>],
    ) -> Result<Vec<Self>, String> {
        let mut overrides = Vec::new();
        for file in set_files {
            overrides.extend(Override::from_file(file.as_ref())?);
        }
        for arg in unsets {
            overrides.push(Override::unset(arg.as_ref())?);
        }
        for arg in sets {
            overrides.push(Override::parse(arg.as_ref())?);
        }
        Ok(overrides)
    }

    /// Reads a settings file: one `[NODE]` table per node, `PARAM = VALUE` in it (what
    /// `segflow tune` writes as the best setting).
    pub fn from_file(path: &std::path::Path) -> Result<Vec<Self>, String> {
        let name = path.display();
        let text = crate::files::read_text(path)
            .map_err(|e| format!("cannot read the settings file {name}: {e}"))?;
        let table: toml::Table = toml::from_str(&text)
            .map_err(|e| format!("settings file {name}: {}", e.to_string().trim_end()))?;
        let mut overrides = Vec::new();
        for (node, params) in table {
            let toml::Value::Table(params) = params else {
                return Err(format!(
                    "settings file {name}: `{node}` must be a `[{node}]` table of PARAM = VALUE \
                     lines, found a {}",
                    params.type_str()
                ));
            };
            for (field, value) in params {
                overrides.push(Override {
                    text: format!("{node}.{field}={value}"),
                    node: node.clone(),
                    field,
                    change: Change::Set(value),
                    origin: format!("--set-file {name}"),
                });
            }
        }
        Ok(overrides)
    }

    /// Where the value starts in [`Override::text`] (after `=`), or the field for `--unset`.
    fn value_offset(&self) -> usize {
        match self.change {
            Change::Set(_) => self.text.find('=').map(|i| i + 1).unwrap_or(0),
            Change::Unset => self.node.len() + 1,
        }
    }
}

/// `NODE.PARAM` split at its first `.`; `option` and `form` name the argument in errors.
fn node_and_field(
    option: &str,
    form: &str,
    arg: &str,
    target: &str,
) -> Result<(String, String), String> {
    let (node, field) = target.split_once('.').ok_or_else(|| {
        format!("{option} expects {form}, found `{arg}` (no `.` between node and parameter)")
    })?;
    if node.is_empty() || field.is_empty() {
        return Err(format!(
            "{option} expects {form}, found `{arg}` (empty node or parameter name)"
        ));
    }
    Ok((node.to_owned(), field.to_owned()))
}

/// A value in TOML syntax; anything that is not valid TOML is taken as a string.
pub fn parse_value(text: &str) -> toml::Value {
    let doc = format!("v = {text}");
    toml::from_str::<toml::Table>(&doc)
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(text.to_owned()))
}

/// The result of stage 1.
#[derive(Debug, Clone)]
pub struct ParsedGraph {
    /// The spec.
    pub spec: GraphSpec,
    /// The texts spans point into.
    pub sources: Sources,
    /// Spans of every key and value.
    pub spans: SpanMap,
}

/// Whether `id` is usable as one Zenoh key chunk: `[a-z0-9_-]+`.
pub fn is_key_chunk(id: &str) -> bool {
    !id.is_empty()
        && id
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_' || b == b'-')
}

/// One graph file after its includes: its top-level tables other than `nodes`, and the nodes
/// of its includes with its own merged over them.
struct Layer {
    root: toml::Table,
    nodes: Vec<NodeTable>,
}

/// A `[nodes.<id>]` table as written: `kind` and `machine` are still among its fields.
struct NodeTable {
    id: String,
    fields: toml::Table,
}

/// Which files a graph may include.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Includes {
    /// Only files in the graph file's folder and its subfolders: a graph from elsewhere cannot
    /// make segflow read (and quote in its errors) a file outside them.
    #[default]
    WithinFolder,
    /// Any file: the user said so on the command line.
    Anywhere,
}

/// What stage 1 gathers over the graph file, its includes and the overrides.
#[derive(Default)]
struct Reader {
    sources: Sources,
    spans: SpanMap,
    diags: Vec<Diagnostic>,
    /// The files being read, to refuse an include cycle.
    chain: Vec<PathBuf>,
    /// The folder includes must stay in, unless they may be anywhere.
    folder: Option<PathBuf>,
}

/// Parses graph text. `file_name` is used in messages, as the default graph name and as the
/// place includes are relative to (and, by default, must stay within).
pub fn parse(
    file_name: &str,
    text: &str,
    overrides: &[Override],
) -> Result<ParsedGraph, LoadError> {
    parse_with(file_name, text, overrides, Includes::default())
}

/// [`parse`], choosing which files the graph may include.
pub fn parse_with(
    file_name: &str,
    text: &str,
    overrides: &[Override],
    includes: Includes,
) -> Result<ParsedGraph, LoadError> {
    let mut r = Reader {
        folder: match includes {
            Includes::WithinFolder => Some(canonical(
                Path::new(file_name)
                    .parent()
                    .filter(|p| !p.as_os_str().is_empty())
                    .unwrap_or(Path::new(".")),
            )),
            Includes::Anywhere => None,
        },
        ..Reader::default()
    };
    let Some(Layer { mut root, nodes }) = r.read_layer(file_name, text) else {
        return Err(r.fail());
    };
    let settings = r.settings(&mut root);
    let name = r.graph_name(file_name, settings.as_ref());
    r.check_queue_size(settings.as_ref());
    let zenoh = take_table(
        &mut root,
        "zenoh",
        "a `[zenoh.<machine>]` table",
        &r.spans,
        &mut r.diags,
    );
    let mut nodes: Vec<NodeSpec> = nodes.into_iter().filter_map(|n| r.node(n)).collect();
    if nodes.is_empty() && r.diags.is_empty() {
        r.diags.push(
            Diagnostic::new("the graph has no nodes", None)
                .expected("at least one `[nodes.<id>]` table with a `kind`"),
        );
    }
    for o in overrides {
        r.apply(o, &mut nodes);
    }
    if !r.diags.is_empty() {
        return Err(r.fail());
    }
    let settings = settings.expect("no diagnostics means the settings parsed");
    Ok(ParsedGraph {
        spec: GraphSpec {
            name,
            description: settings.description,
            queue_size: settings.queue_size,
            queue_policy: settings.queue_policy,
            on_peer_loss: settings.on_peer_loss,
            zenoh,
            nodes,
        },
        sources: r.sources,
        spans: r.spans,
    })
}

impl Reader {
    fn fail(self) -> LoadError {
        LoadError {
            sources: self.sources,
            diagnostics: self.diags,
        }
    }

    /// Reads one graph file and, first, the files its `[graph] include = [...]` names (relative
    /// to it). Same-id node tables merge key by key, later files winning, so a method's graph
    /// states only what differs from the shared preprocessing.
    fn read_layer(&mut self, file_name: &str, text: &str) -> Option<Layer> {
        let file = self.sources.add(file_name, text);
        let own = self.record_spans(file, text)?;
        let mut root: toml::Table = match toml::from_str(text) {
            Ok(t) => t,
            Err(e) => {
                self.diags.push(Diagnostic::new(
                    format!("TOML error: {}", e.message().trim()),
                    error_span(file, &e),
                ));
                return None;
            }
        };
        for key in root.keys() {
            if !["graph", "nodes", "zenoh"].contains(&key.as_str()) {
                self.diags.push(
                    Diagnostic::new(format!("unknown top-level table `{key}`"), own.key(key))
                        .expected("`graph`, `nodes` or `zenoh`")
                        .did_you_mean(closest(key, ["graph", "nodes", "zenoh"])),
                );
            }
        }
        let included = !self.chain.is_empty();
        self.chain.push(canonical(Path::new(file_name)));
        let includes = self.includes(&mut root, &own);
        let mut nodes = self.read_includes(file_name, &includes, &own);
        self.chain.pop();
        if included {
            self.ignored_in_include(&root, &own);
        }
        let mine = self.own_nodes(&mut root, &own);
        merge_nodes(&mut nodes, mine);
        self.spans.values.extend(own.values);
        self.spans.keys.extend(own.keys);
        Some(Layer { root, nodes })
    }

    /// The spans of one file's keys and values; `None` when it is not valid TOML (reported).
    fn record_spans(&mut self, file: usize, text: &str) -> Option<SpanMap> {
        let doc = match DeTable::parse(text) {
            Ok(d) => d,
            Err(e) => {
                let span = error_span(file, &e);
                let message = e.message().trim().to_owned();
                self.diags.push(if message.contains("duplicate key") {
                    let key = e
                        .span()
                        .and_then(|r| text.get(r))
                        .unwrap_or("")
                        .trim_matches(['[', ']', ' ', '"']);
                    Diagnostic::new(format!("duplicate id or key `{key}`: {message}"), span)
                        .expected("each node id and each key once")
                        .help("rename one of the two, or merge them")
                } else {
                    Diagnostic::new(format!("TOML syntax error: {message}"), span)
                        .expected("valid TOML")
                });
                return None;
            }
        };
        let mut own = SpanMap::default();
        own.record_table(file, "", doc.get_ref());
        Some(own)
    }

    /// The files `[graph] include` names.
    fn includes(&mut self, root: &mut toml::Table, own: &SpanMap) -> Vec<String> {
        match root.get("graph").and_then(|g| g.get("include")).cloned() {
            None => Vec::new(),
            Some(toml::Value::Array(list)) if list.iter().all(|v| v.is_str()) => list
                .into_iter()
                .filter_map(|v| v.as_str().map(str::to_owned))
                .collect(),
            Some(_) => {
                self.diags.push(
                    Diagnostic::new(
                        "`include` must list graph files",
                        own.value("graph.include"),
                    )
                    .expected("an array of paths relative to this file, e.g. [\"common.toml\"]"),
                );
                // Reported here, with the example; not again as a [graph] type error.
                if let Some(graph) = root.get_mut("graph").and_then(|g| g.as_table_mut()) {
                    graph.remove("include");
                }
                Vec::new()
            }
        }
    }

    /// The nodes of the included files, merged in include order.
    fn read_includes(
        &mut self,
        file_name: &str,
        includes: &[String],
        own: &SpanMap,
    ) -> Vec<NodeTable> {
        let dir = Path::new(file_name).parent().unwrap_or(Path::new(""));
        let mut nodes = Vec::new();
        for (i, include) in includes.iter().enumerate() {
            let path = dir.join(include);
            let name = path.display().to_string();
            let at = own.value(&format!("graph.include[{i}]"));
            let outside = match (&self.folder, std::fs::canonicalize(&path)) {
                (Some(folder), Ok(real)) => !real.starts_with(folder),
                // A file that is not there is reported as unreadable below.
                _ => false,
            };
            if let (true, Some(folder)) = (outside, &self.folder) {
                self.diags.push(
                    Diagnostic::new(
                        format!(
                            "{name} is outside the graph's folder {}",
                            folder.display()
                        ),
                        at,
                    )
                    .expected(
                        "an include in the graph file's folder or below it; to read this one anyway, give --allow-outside-includes",
                    ),
                );
                continue;
            }
            if self.chain.contains(&canonical(&path)) {
                self.diags.push(
                    Diagnostic::new(format!("{name} includes itself, through {file_name}"), at)
                        .expected("includes that do not lead back to a file being read"),
                );
                continue;
            }
            let text = match crate::files::read_text(&path) {
                Ok(t) => t,
                Err(e) => {
                    self.diags.push(
                        Diagnostic::new(format!("cannot read included graph file {name}: {e}"), at)
                            .expected("a readable graph file, relative to the including file"),
                    );
                    continue;
                }
            };
            if let Some(layer) = self.read_layer(&name, &text) {
                merge_nodes(&mut nodes, layer.nodes);
            }
        }
        nodes
    }

    /// Graph-wide settings in an included file, which only the including graph may set.
    fn ignored_in_include(&mut self, root: &toml::Table, own: &SpanMap) {
        for (table, allowed) in [
            ("graph", &["description", "include"][..]),
            ("zenoh", &[][..]),
        ] {
            let Some(toml::Value::Table(t)) = root.get(table) else {
                continue;
            };
            for key in t.keys().filter(|k| !allowed.contains(&k.as_str())) {
                self.diags.push(
                    Diagnostic::new(
                        format!("`{table}.{key}` in an included file would be ignored"),
                        own.key(&format!("{table}.{key}")),
                    )
                    .expected("only `[nodes.<id>]` tables, `include` and `description`")
                    .help("set it in the graph that includes this file"),
                );
            }
        }
    }

    /// The file's own `[nodes.<id>]` tables, taken out of `root`, in file order.
    fn own_nodes(&mut self, root: &mut toml::Table, own: &SpanMap) -> Vec<NodeTable> {
        let table = take_table(root, "nodes", "`[nodes.<id>]` tables", own, &mut self.diags);
        let mut mine = Vec::new();
        for (id, value) in table {
            match value {
                toml::Value::Table(fields) => mine.push(NodeTable { id, fields }),
                _ => self.diags.push(
                    Diagnostic::new(
                        format!("node `{id}` must be a table"),
                        own.value(&format!("nodes.{id}")),
                    )
                    .expected(format!("a `[nodes.{id}]` table with a `kind`")),
                ),
            }
        }
        // toml keeps tables sorted by key; keep the file order instead, so plans read like the file.
        mine.sort_by_key(|n| own.node(&n.id).map(|s| s.range.start).unwrap_or(usize::MAX));
        mine
    }

    /// The `[graph]` settings; `None` when they do not parse (reported).
    fn settings(&mut self, root: &mut toml::Table) -> Option<GraphSettings> {
        let table = take_table(
            root,
            "graph",
            "a `[graph]` table",
            &self.spans,
            &mut self.diags,
        );
        match crate::params::deserialize::<GraphSettings>(table) {
            Ok(s) => Some(s),
            Err(e) => {
                let path = e.field.as_ref().map(|f| format!("graph.{f}"));
                let span = path
                    .as_ref()
                    .and_then(|p| self.spans.key(p))
                    .or(self.spans.key("graph"));
                self.diags
                    .push(Diagnostic::new(format!("in [graph]: {}", e.message), span));
                None
            }
        }
    }

    /// `[graph] name`, or one made from the file name; it must be usable in Zenoh keys.
    fn graph_name(&mut self, file_name: &str, settings: Option<&GraphSettings>) -> String {
        let default_name = Path::new(file_name)
            .file_stem()
            .map(|s| s.to_string_lossy().to_lowercase().replace([' ', '.'], "-"))
            .unwrap_or_else(|| "graph".into());
        let name = settings
            .and_then(|s| s.name.clone())
            .unwrap_or(default_name);
        if !is_key_chunk(&name) {
            self.diags.push(
                Diagnostic::new(
                    format!("graph name `{name}` cannot be used in Zenoh keys"),
                    self.spans.value("graph.name"),
                )
                .expected("lower-case letters, digits, `_` and `-` only")
                .help("set `name` in [graph] to e.g. `peg-in-hole`"),
            );
        }
        name
    }

    /// serde takes any `usize`; the documented range is checked here.
    fn check_queue_size(&mut self, settings: Option<&GraphSettings>) {
        if let Some(s) = settings
            && let Some(doc) = crate::params::ParamSchema::of::<GraphSettings>().get("queue_size")
            && let Err(expected) = doc.check_range(s.queue_size as f64)
        {
            self.diags.push(
                Diagnostic::new(
                    format!("queue_size {} is out of range", s.queue_size),
                    self.spans.value("graph.queue_size"),
                )
                .expected(expected),
            );
        }
    }

    /// A node table's id, `kind` and `machine`; `None` without a usable kind (reported).
    fn node(&mut self, table: NodeTable) -> Option<NodeSpec> {
        let NodeTable { id, mut fields } = table;
        let path = format!("nodes.{id}");
        if !is_key_chunk(&id) {
            self.diags.push(
                Diagnostic::new(
                    format!("node id `{id}` cannot be used in Zenoh keys"),
                    self.spans.key(&path),
                )
                .expected("lower-case letters, digits, `_` and `-` only"),
            );
        }
        let kind = match fields.remove("kind") {
            Some(toml::Value::String(k)) => k,
            Some(other) => {
                self.diags.push(
                    Diagnostic::new(
                        format!(
                            "`kind` of node `{id}` must be a string, found a {}",
                            other.type_str()
                        ),
                        self.spans.value(&format!("{path}.kind")),
                    )
                    .expected("a kind name such as \"replay.csv\" (see `segflow nodes`)"),
                );
                return None;
            }
            None => {
                self.diags.push(
                    Diagnostic::new(format!("node `{id}` has no `kind`"), self.spans.key(&path))
                        .expected("a `kind = \"...\"` line (see `segflow nodes` for the kinds)"),
                );
                return None;
            }
        };
        let machine = match fields.remove("machine") {
            None => None,
            Some(toml::Value::String(m)) if is_key_chunk(&m) => Some(m),
            Some(other) => {
                self.diags.push(
                    Diagnostic::new(
                        format!("`machine` of node `{id}` must be a machine name"),
                        self.spans.value(&format!("{path}.machine")),
                    )
                    .expected(format!(
                        "a string of lower-case letters, digits, `_` and `-`, found {other}"
                    )),
                );
                None
            }
        };
        Some(NodeSpec {
            id,
            kind,
            machine,
            fields,
            swapped: None,
        })
    }

    /// Applies one override; its text becomes a source, so its mistakes are shown in it.
    fn apply(&mut self, o: &Override, nodes: &mut [NodeSpec]) {
        let source = self
            .sources
            .add(format!("{} {}", o.origin, o.text), o.text.clone());
        let span = Span {
            source,
            range: o.value_offset()..o.text.len(),
        };
        let Some(node) = nodes.iter_mut().find(|n| n.id == o.node) else {
            let ids = || nodes.iter().map(|n| n.id.as_str());
            self.diags.push(
                Diagnostic::new(
                    format!(
                        "{} names node `{}`, which the graph does not have",
                        o.origin, o.node
                    ),
                    Some(Span {
                        source,
                        range: 0..o.node.len(),
                    }),
                )
                .expected(format!("one of: {}", ids().collect::<Vec<_>>().join(", ")))
                .did_you_mean(closest(&o.node, ids())),
            );
            return;
        };
        let value = match &o.change {
            Change::Set(value) => value,
            Change::Unset => {
                if let Some(diagnostic) = unset(node, &o.field, span) {
                    self.diags.push(diagnostic);
                }
                return;
            }
        };
        match (o.field.as_str(), value) {
            ("kind", toml::Value::String(k)) => {
                swap_kind(node, k, format!("{} {}", o.origin, o.text))
            }
            ("machine", toml::Value::String(m)) => node.machine = Some(m.clone()),
            _ => {
                node.fields.insert(o.field.clone(), value.clone());
                if let Some(swap) = &mut node.swapped {
                    swap.kept.retain(|k| *k != o.field);
                }
            }
        }
        let path = format!("nodes.{}.{}", o.node, o.field);
        self.spans.values.insert(path.clone(), span.clone());
        self.spans.keys.insert(path, span);
    }
}

/// Gives `node` the kind `kind`, remembering the kind it had before the first override that
/// changed it (and forgetting it when the kind comes back).
fn swap_kind(node: &mut NodeSpec, kind: &str, by: String) {
    let (from, kept) = match node.swapped.take() {
        Some(swap) => (swap.from, swap.kept),
        None => (node.kind.clone(), node.fields.keys().cloned().collect()),
    };
    if from != kind {
        node.swapped = Some(KindSwap { from, by, kept });
    }
    node.kind = kind.to_owned();
}

/// Removes `field` from `node` (`--unset`); a diagnostic at `span` when it cannot.
fn unset(node: &mut NodeSpec, field: &str, span: Span) -> Option<Diagnostic> {
    let id = &node.id;
    if field == "kind" {
        return Some(
            Diagnostic::new(
                format!("--unset cannot remove the `kind` of node `{id}`: every node has one"),
                Some(span),
            )
            .expected(format!("a parameter or input of node `{id}`"))
            .help(format!("change it with --set {id}.kind=KIND")),
        );
    }
    let removed = match field {
        "machine" => node.machine.take().is_some(),
        _ => node.fields.remove(field).is_some(),
    };
    if removed {
        return None;
    }
    let keys: Vec<&str> = node
        .fields
        .keys()
        .map(String::as_str)
        .chain(node.machine.as_ref().map(|_| "machine"))
        .collect();
    Some(
        Diagnostic::new(
            format!(
                "--unset names `{field}` of node `{id}` ({}), which the node does not have",
                node.kind
            ),
            Some(span),
        )
        .expected(if keys.is_empty() {
            format!("nothing: node `{id}` sets no parameters or inputs")
        } else {
            format!("one of: {}", keys.join(", "))
        })
        .did_you_mean(closest(field, keys.iter().copied())),
    )
}

/// Takes the table `key` out of `root`; anything else there is reported and read as empty.
fn take_table(
    root: &mut toml::Table,
    key: &str,
    expected: &str,
    spans: &SpanMap,
    diags: &mut Vec<Diagnostic>,
) -> toml::Table {
    match root.remove(key) {
        None => toml::Table::new(),
        Some(toml::Value::Table(t)) => t,
        Some(other) => {
            diags.push(
                Diagnostic::new(
                    format!("`{key}` must be a table, found a {}", other.type_str()),
                    spans.value(key),
                )
                .expected(expected),
            );
            toml::Table::new()
        }
    }
}

fn error_span(file: usize, e: &toml::de::Error) -> Option<Span> {
    e.span().map(|range| Span {
        source: file,
        range,
    })
}

/// The path include cycles are recognised by, whichever way a file is named.
fn canonical(path: &Path) -> PathBuf {
    std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf())
}

/// Merges `later` over `nodes`: a known id gets the later keys, a new id is appended.
fn merge_nodes(nodes: &mut Vec<NodeTable>, later: Vec<NodeTable>) {
    let mut at: HashMap<String, usize> = nodes
        .iter()
        .enumerate()
        .map(|(i, n)| (n.id.clone(), i))
        .collect();
    for table in later {
        match at.get(&table.id) {
            Some(&i) => nodes[i].fields.extend(table.fields),
            None => {
                at.insert(table.id.clone(), nodes.len());
                nodes.push(table);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overrides_take_toml_or_bare_words() {
        let o = Override::parse("lpf.cutoff_hz=8.5").unwrap();
        assert_eq!((o.node.as_str(), o.field.as_str()), ("lpf", "cutoff_hz"));
        assert_eq!(o.change, Change::Set(toml::Value::Float(8.5)));
        assert_eq!(
            Override::parse("ft.path=data/x.csv").unwrap().change,
            Change::Set(toml::Value::String("data/x.csv".into()))
        );
        assert_eq!(
            Override::parse("d.model=[\"ar1\", \"ar2\"]")
                .unwrap()
                .change,
            Change::Set(toml::Value::Array(vec!["ar1".into(), "ar2".into()]))
        );
        assert!(Override::parse("nodot=1").is_err());
        assert!(Override::parse("a.b").is_err());
    }

    #[test]
    fn spec_keeps_file_order_and_spans() {
        let text =
            "[graph]\nname = \"g\"\n[nodes.zz]\nkind = \"a\"\nx = 1\n[nodes.aa]\nkind = \"b\"\n";
        let p = parse("g.toml", text, &[]).unwrap();
        let ids: Vec<_> = p.spec.nodes.iter().map(|n| n.id.as_str()).collect();
        assert_eq!(ids, ["zz", "aa"]);
        let loc = p
            .sources
            .location(&p.spans.value("nodes.zz.x").unwrap())
            .unwrap();
        assert_eq!((loc.line, loc.column), (5, 5));
    }
}
