//! The JSON Schema (draft 2020-12) of graph files, for editors and other tools: `[graph]`,
//! `[zenoh.<machine>]` and `[nodes.<id>]`, each node's keys chosen by its `kind` from the same
//! parameter schemas the checker reads. It describes one file as written: a node table
//! without a `kind` (one that changes a node of an included file) is not checked, and
//! what only the whole graph can tell (required parameters a file may leave to an include,
//! wirings to nodes that exist) is left to `segflow check`.

use serde_json::{Map, Value as Json, json};

use super::spec::GraphSettings;
use crate::registry::{InputPort, KindInfo, Registry};

/// The JSON Schema dialect of [`graph_schema`].
pub const DIALECT: &str = "https://json-schema.org/draft/2020-12/schema";

/// Node ids, graph and machine names: one Zenoh key chunk (see [`super::spec::is_key_chunk`]).
const KEY_CHUNK: &str = "^[a-z0-9_-]+$";

/// The schema of a graph file whose nodes are of the kinds in `registry`.
pub fn graph_schema(registry: &Registry) -> Json {
    let mut defs = Map::new();
    defs.insert("node".into(), node(registry));
    defs.insert("machine".into(), machine());
    defs.insert("wiring".into(), wiring());
    for info in registry.kinds() {
        defs.insert(kind_ref_name(info.kind), kind(info));
    }
    json!({
        "$schema": DIALECT,
        "title": "segflow graph file",
        "description": "A segflow graph: `[graph]` settings, `[zenoh.<machine>]` links and \
                        `[nodes.<id>]` tables (`segflow nodes KIND` describes each kind).",
        "type": "object",
        "properties": {
            "graph": graph_table(),
            "zenoh": {
                "description": "Zenoh settings per machine, `[zenoh.<machine>]`, passed to \
                                Zenoh as they are (plus `tls = { dir = ... }`).",
                "type": "object",
                "propertyNames": { "pattern": KEY_CHUNK },
                "additionalProperties": { "type": "object" },
            },
            "nodes": {
                "description": "The nodes, `[nodes.<id>]`, the id one Zenoh key chunk.",
                "type": "object",
                "propertyNames": { "pattern": KEY_CHUNK },
                "additionalProperties": { "$ref": "#/$defs/node" },
            },
        },
        "additionalProperties": false,
        "$defs": defs,
    })
}

/// The `[graph]` table, from the struct the loader reads it with.
fn graph_table() -> Json {
    let mut schema = crate::params::json_schema_of::<GraphSettings>();
    if let Some(table) = schema.as_object_mut() {
        table.remove("$schema");
        table.insert(
            "description".into(),
            "Graph-wide settings; an included file may hold only `description` and `include`."
                .into(),
        );
    }
    schema
}

/// Any node table: `kind` chooses the schema of the rest.
fn node(registry: &Registry) -> Json {
    let kinds: Vec<Json> = registry
        .kinds()
        .map(|k| json!({ "const": k.kind, "description": k.summary }))
        .collect();
    let by_kind: Vec<Json> = registry
        .kinds()
        .map(|k| {
            json!({
                "if": { "properties": { "kind": { "const": k.kind } }, "required": ["kind"] },
                "then": { "$ref": format!("#/$defs/{}", kind_ref_name(k.kind)) },
            })
        })
        .collect();
    json!({
        "description": "A node: its `kind`, an optional `machine`, its parameters and its input \
                        wirings. Without a `kind`, it changes the node of that id in an \
                        included file.",
        "type": "object",
        "properties": {
            "kind": { "description": "The node kind (`segflow nodes` lists them).", "oneOf": kinds },
            "machine": { "$ref": "#/$defs/machine" },
        },
        "allOf": by_kind,
    })
}

/// Where a kind's schema sits in `$defs` (kind names may lack a `.`, as `external` does).
fn kind_ref_name(kind: &str) -> String {
    format!("kind-{kind}")
}

/// The keys of one kind: `kind`, `machine`, its parameters and its input ports, nothing else.
fn kind(info: &KindInfo) -> Json {
    let mut properties = Map::new();
    properties.insert("kind".into(), json!({ "const": info.kind }));
    properties.insert("machine".into(), json!({ "$ref": "#/$defs/machine" }));
    if let Some(params) = info.params.json.get("properties").and_then(Json::as_object) {
        properties.extend(params.clone());
    }
    for port in info.inputs {
        properties.insert(port.name.into(), input(port));
    }
    json!({
        "description": info.summary,
        "type": "object",
        "properties": properties,
        "additionalProperties": false,
    })
}

/// An input port's key: one wiring, or for a port that takes several, a list of them.
fn input(port: &InputPort) -> Json {
    let doc = format!("Input ({}): {}", port.accepts_text(), port.doc);
    if port.multiple {
        json!({
            "description": doc,
            "anyOf": [
                { "$ref": "#/$defs/wiring" },
                { "type": "array", "items": { "$ref": "#/$defs/wiring" } },
            ],
        })
    } else {
        json!({ "description": doc, "$ref": "#/$defs/wiring" })
    }
}

/// `machine = "..."`.
fn machine() -> Json {
    json!({
        "description": "The machine the node runs on (`[zenoh.<machine>]` links it); by default \
                        the one `segflow run` runs on.",
        "type": "string",
        "pattern": KEY_CHUNK,
    })
}

/// `"<node>.<port>"`, or the long form that also sets the queue.
fn wiring() -> Json {
    let from = json!({
        "description": "The producer: `<node>.<port>`.",
        "type": "string",
        "pattern": "^[a-z0-9_-]+\\..+$",
    });
    json!({
        "anyOf": [
            from,
            {
                "type": "object",
                "properties": {
                    "from": from,
                    "queue_size": {
                        "description": "Capacity of this input's queue, in messages.",
                        "type": "integer",
                        "minimum": 1,
                        "maximum": 1_048_576,
                    },
                    "queue_policy": {
                        "description": "`block` makes the producer wait; `drop_oldest` drops \
                                        and counts.",
                        "enum": ["block", "drop_oldest"],
                    },
                },
                "required": ["from"],
                "additionalProperties": false,
            },
        ],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A schema with a `$ref` left inside could not be embedded as it is.
    #[test]
    fn graph_settings_embed_without_references() {
        let text = graph_table().to_string();
        assert!(!text.contains("$ref") && !text.contains("$defs"), "{text}");
    }
}
