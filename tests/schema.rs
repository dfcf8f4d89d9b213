//! `segflow schema`: a JSON Schema of graph files that accepts every graph shipped with
//! segflow and refuses the mistakes an editor should underline.

use crate::support;

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value as Json;
use support::{output, text};

/// What `segflow schema` prints, parsed.
fn schema() -> Json {
    let out = output(Command::new(env!("CARGO_BIN_EXE_segflow")).arg("schema"));
    assert!(out.status.success(), "{:?}", text(&out));
    serde_json::from_slice(&out.stdout).expect("segflow schema prints JSON")
}

fn validator(schema: &Json) -> jsonschema::Validator {
    jsonschema::draft202012::new(schema).expect("the schema compiles, every $ref resolved")
}

/// A TOML text as the JSON value a schema validator sees.
fn as_json(text: &str) -> Json {
    let table: toml::Table = toml::from_str(text).expect("valid TOML");
    serde_json::to_value(table).unwrap()
}

/// The schema's complaints about `text`, one line each with where they are.
fn complaints(validator: &jsonschema::Validator, text: &str) -> Vec<String> {
    let instance = as_json(text);
    validator
        .iter_errors(&instance)
        .map(|e| format!("{}: {e}", e.instance_path()))
        .collect()
}

/// Every graph file under `dir`: the TOML files with `[nodes.*]` tables (the grids beside
/// them, `[NODE]` tables of candidates for `segflow tune`, are not graph files).
fn graph_files(dir: &Path, found: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            graph_files(&path, found);
        } else if path.extension().is_some_and(|e| e == "toml") {
            let text = std::fs::read_to_string(&path).unwrap();
            if toml::from_str::<toml::Table>(&text)
                .unwrap()
                .contains_key("nodes")
            {
                found.push(path);
            }
        }
    }
}

#[test]
fn the_schema_is_draft_2020_12_and_covers_every_kind() {
    let schema = schema();
    assert!(
        jsonschema::draft202012::meta::is_valid(&schema),
        "not a valid draft 2020-12 schema"
    );
    assert_eq!(
        schema["$schema"],
        "https://json-schema.org/draft/2020-12/schema"
    );
    let listed: Vec<&str> = schema["$defs"]["node"]["properties"]["kind"]["oneOf"]
        .as_array()
        .unwrap()
        .iter()
        .map(|k| k["const"].as_str().unwrap())
        .collect();
    let mut registered: Vec<&str> = segflow_nodes::registry().kinds().map(|k| k.kind).collect();
    registered.push("external");
    registered.sort();
    assert_eq!(listed, registered);
    // Each kind's parameters are the checker's, with their documentation.
    let registry = segflow_nodes::registry();
    let lowpass = registry.get("signal.lowpass").unwrap();
    let cutoff = &schema["$defs"]["kind-signal.lowpass"]["properties"]["cutoff_hz"];
    assert_eq!(
        cutoff["description"].as_str(),
        Some(
            lowpass
                .params
                .get("cutoff_hz")
                .unwrap()
                .description
                .as_str()
        )
    );
}

#[test]
fn every_shipped_graph_is_valid() {
    let validator = validator(&schema());
    let root = support::workspace();
    let mut files = Vec::new();
    graph_files(&root.join("graphs"), &mut files);
    assert!(
        files.iter().any(|f| f.ends_with("graphs/demo.toml"))
            && files.iter().any(|f| f.ends_with("sugawara/common/ft.toml")),
        "graphs and includes found: {files:#?}"
    );
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        let found = complaints(&validator, &text);
        assert!(found.is_empty(), "{}: {found:#?}", file.display());
    }
}

#[test]
fn the_schema_refuses_what_an_editor_should_underline() {
    let validator = validator(&schema());
    let demo = std::fs::read_to_string(support::workspace().join("graphs/demo.toml")).unwrap();
    assert!(complaints(&validator, &demo).is_empty());
    let bad_graphs = [
        (
            demo.replace("cutoff_hz", "cutof_hz"),
            "/nodes/lpf",
            "cutof_hz",
        ),
        (
            demo.replace("\"signal.lowpass\"", "\"signal.lowpas\""),
            "/nodes/lpf/kind",
            "signal.lowpas",
        ),
        (
            demo.replace("cutoff_hz = 8.0", "cutoff_hz = \"fast\""),
            "/nodes/lpf/cutoff_hz",
            "fast",
        ),
        (
            demo.replace("input = \"ft.out\"", "input = \"ft\""),
            "/nodes/lpf/input",
            "ft",
        ),
        (format!("{demo}\n[grahp]\nname = \"x\"\n"), "", "grahp"),
        (
            demo.replace("[nodes.lpf]", "[nodes.Low-Pass]"),
            "/nodes",
            "Low-Pass",
        ),
    ];
    for (text, at, fragment) in &bad_graphs {
        let found = complaints(&validator, text);
        assert!(
            found
                .iter()
                .any(|c| c.starts_with(at) && c.contains(fragment)),
            "`{at}` … `{fragment}` not among {found:#?}"
        );
    }
    // A table without a kind changes a node of an included file: not checked here.
    assert!(complaints(&validator, "[nodes.lpf]\ncutoff_hz = 1.0\n").is_empty());
}
