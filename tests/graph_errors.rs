//! Every mistake a user can make in a graph file is refused before anything runs, with the
//! file, line and column, what was found and what was expected.

use std::path::Path;

use segflow::graph::{Override, load_str};
use segflow::{
    BuildContext, InputPort, MessageKind, Node, NodeKind, OutputPort, ParamError, Registry,
};

/// A stand-in detector so that a graph can wire change points into a samples input.
struct Detector;

#[derive(serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct NoParams {}

impl Node for Detector {}

impl NodeKind for Detector {
    type Params = NoParams;
    const KIND: &'static str = "test.detector";
    const SUMMARY: &'static str = "emits change points";
    const INPUTS: &'static [InputPort] = &[InputPort::new("input", &[MessageKind::Samples], "")];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::ChangePoints,
        doc: "",
    }];
    fn build(_: NoParams, _: &BuildContext) -> Result<Self, ParamError> {
        Ok(Detector)
    }
}

fn registry() -> Registry {
    let mut r = segflow_nodes::registry();
    r.register::<Detector>();
    r
}

const GOOD: &str = r#"[graph]
name = "g"

[nodes.ft]
kind = "replay.csv"
path = "ft.csv"

[nodes.lpf]
kind = "signal.lowpass"
cutoff_hz = 8.0
input = "ft.out"

[nodes.sink]
kind = "sink.csv"
path = "out.csv"
input = "lpf.out"
"#;

/// The problems found, one line each: `file:line:col: message (expected …); help`.
fn problems_with(text: &str, overrides: &[&str]) -> Vec<String> {
    let overrides: Vec<Override> = overrides
        .iter()
        .map(|o| Override::parse(o).expect("well-formed --set"))
        .collect();
    match load_str("g.toml", text, &overrides, &registry()) {
        Ok(_) => Vec::new(),
        Err(e) => e.messages(),
    }
}

fn problems(text: &str) -> Vec<String> {
    problems_with(text, &[])
}

/// Exactly one problem, which contains every expected fragment.
fn assert_one(text: &str, fragments: &[&str]) {
    let found = problems(text);
    assert_eq!(found.len(), 1, "expected one problem, found {found:#?}");
    for f in fragments {
        assert!(found[0].contains(f), "`{f}` missing from:\n{}", found[0]);
    }
}

#[test]
fn the_good_graph_loads() {
    assert_eq!(problems(GOOD), Vec::<String>::new());
}

#[test]
fn toml_syntax() {
    let text = GOOD.replace("cutoff_hz = 8.0", "cutoff_hz = = 8.0");
    assert_one(
        &text,
        &["g.toml:10:13: TOML syntax error", "expected valid TOML"],
    );
}

#[test]
fn unknown_kind_suggests_the_closest() {
    let text = GOOD.replace("\"signal.lowpass\"", "\"signal.lowpas\"");
    assert_one(
        &text,
        &[
            "g.toml:9:8: node `lpf`: unknown node kind `signal.lowpas`",
            "did you mean `signal.lowpass`?",
        ],
    );
}

#[test]
fn unknown_parameter_suggests_the_closest() {
    let text = GOOD.replace("cutoff_hz", "cutof_hz");
    assert_one(
        &text,
        &[
            "g.toml:10:1: node `lpf` (signal.lowpass): unknown parameter `cutof_hz`",
            "did you mean `cutoff_hz`?",
        ],
    );
}

#[test]
fn missing_parameter_names_it() {
    let text = GOOD.replace("cutoff_hz = 8.0\n", "");
    assert_one(
        &text,
        &[
            "g.toml:8:8: node `lpf` (signal.lowpass): missing parameter `cutoff_hz`",
            "Cutoff frequency in Hz",
        ],
    );
}

#[test]
fn wrong_value_type() {
    let text = GOOD.replace("cutoff_hz = 8.0", "cutoff_hz = \"fast\"");
    assert_one(
        &text,
        &[
            "g.toml:10:13: node `lpf` (signal.lowpass): parameter `cutoff_hz`",
            "expected f64",
        ],
    );
}

#[test]
fn wrong_enum_value_lists_the_choices() {
    let text = GOOD.replace("path = \"ft.csv\"", "path = \"ft.csv\"\npace = \"slow\"");
    assert_one(
        &text,
        &[
            "g.toml:7:8: node `ft` (replay.csv): parameter `pace`",
            "unknown variant `slow`",
            "`fast`",
            "`recorded`",
        ],
    );
}

#[test]
fn out_of_range_value() {
    let text = GOOD.replace("cutoff_hz = 8.0", "cutoff_hz = -1.0");
    assert_one(
        &text,
        &[
            "g.toml:10:13: node `lpf`: parameter `cutoff_hz` = -1.0 is out of range",
            "expected a value > 0",
        ],
    );
    let text = GOOD.replace("path = \"ft.csv\"", "path = \"ft.csv\"\nbatch = 0");
    assert_one(
        &text,
        &[
            "g.toml:7:9: node `ft`: parameter `batch` = 0 is out of range",
            ">= 1 and <= 1000000",
        ],
    );
}

#[test]
fn unknown_node_in_a_wiring() {
    let text = GOOD.replace("input = \"ft.out\"", "input = \"fft.out\"");
    assert_one(
        &text,
        &[
            "g.toml:11:9: node `lpf`: input `input` names node `fft`, which the graph does not have",
            "did you mean `ft`?",
        ],
    );
}

#[test]
fn unknown_port_in_a_wiring() {
    let text = GOOD.replace("input = \"ft.out\"", "input = \"ft.output\"");
    assert_one(
        &text,
        &[
            "g.toml:11:9: node `lpf`: input `input` names port `output` of `ft` (replay.csv)",
            "expected one of: ft.out",
            "did you mean `ft.out`?",
        ],
    );
}

#[test]
fn wiring_without_a_port() {
    let text = GOOD.replace("input = \"ft.out\"", "input = \"ft\"");
    assert_one(
        &text,
        &[
            "g.toml:11:9: node `lpf`: input `input` = \"ft\" is not a wiring",
            "\"<node>.<port>\"",
        ],
    );
}

#[test]
fn port_of_the_wrong_message_kind() {
    let text = GOOD.replace("input = \"lpf.out\"", "input = \"det.out\"")
        + "\n[nodes.det]\nkind = \"test.detector\"\ninput = \"lpf.out\"\n\n[nodes.bad]\nkind = \"signal.lowpass\"\ncutoff_hz = 1.0\ninput = \"det.out\"\n\n[nodes.sink2]\nkind = \"sink.csv\"\npath = \"b.csv\"\ninput = \"bad.out\"\n";
    assert_one(
        &text,
        &[
            "g.toml:25:9: node `bad`: input `input` accepts samples, but `det.out` (test.detector) carries change_points",
        ],
    );
}

#[test]
fn a_cycle_is_named() {
    let text = r#"
[nodes.a]
kind = "signal.lowpass"
cutoff_hz = 1.0
input = "b.out"

[nodes.b]
kind = "signal.lowpass"
cutoff_hz = 1.0
input = "a.out"

[nodes.sink]
kind = "sink.csv"
path = "x.csv"
input = "b.out"
"#;
    let found = problems(text);
    assert_eq!(found.len(), 1, "{found:#?}");
    assert!(found[0].contains("the graph has a cycle: "), "{}", found[0]);
    assert!(
        found[0].contains("a -> b -> a") || found[0].contains("b -> a -> b"),
        "{}",
        found[0]
    );
    assert!(
        found[0].starts_with("g.toml:2:") || found[0].starts_with("g.toml:7:"),
        "{}",
        found[0]
    );
}

#[test]
fn a_node_with_no_path_to_a_sink() {
    let text = GOOD.to_owned()
        + "\n[nodes.orphan]\nkind = \"signal.lowpass\"\ncutoff_hz = 2.0\ninput = \"ft.out\"\n";
    assert_one(
        &text,
        &[
            "g.toml:18:8: node `orphan` (signal.lowpass) has no path to a sink",
            "wire `orphan.out` into a sink",
        ],
    );
}

#[test]
fn a_graph_without_a_sink() {
    let text = "[nodes.ft]\nkind = \"replay.csv\"\npath = \"x.csv\"\n";
    assert_one(text, &["the graph has no sink", "sink.csv"]);
}

#[test]
fn duplicate_ids() {
    let text = GOOD.to_owned()
        + "\n[nodes.lpf]\nkind = \"signal.lowpass\"\ncutoff_hz = 2.0\ninput = \"ft.out\"\n";
    assert_one(&text, &["g.toml:18:8: duplicate id or key `lpf`"]);
}

#[test]
fn ids_must_be_key_chunks_and_nodes_need_a_kind() {
    let text = GOOD
        .replace("[nodes.lpf]", "[nodes.LowPass]")
        .replace("\"lpf.out\"", "\"LowPass.out\"");
    assert_one(
        &text,
        &[
            "g.toml:8:8: node id `LowPass` cannot be used in Zenoh keys",
            "lower-case letters",
        ],
    );
    let text = GOOD.replace("kind = \"signal.lowpass\"\n", "");
    assert_one(&text, &["g.toml:8:8: node `lpf` has no `kind`"]);
}

#[test]
fn unwired_inputs_and_lists_on_single_ports() {
    let text = GOOD.replace("input = \"ft.out\"\n", "");
    let found = problems(&text);
    assert!(
        found
            .iter()
            .any(|p| p
                .contains("g.toml:8:8: node `lpf` (signal.lowpass): input `input` is not wired")),
        "{found:#?}"
    );
    let text = GOOD.replace("input = \"ft.out\"", "input = [\"ft.out\", \"ft.out\"]");
    assert_one(
        &text,
        &["g.toml:11:9: input `input` takes one wiring, found a list"],
    );
}

#[test]
fn queue_options_are_checked() {
    let text = GOOD.replace(
        "input = \"ft.out\"",
        "input = { from = \"ft.out\", queue_policy = \"drop_newest\" }",
    );
    assert_one(
        &text,
        &[
            "g.toml:11:43: wiring `queue_policy` = \"drop_newest\" is not valid",
            "\"block\" or \"drop_oldest\"",
        ],
    );
    let text = GOOD.replace(
        "input = \"ft.out\"",
        "input = { from = \"ft.out\", queue = 3 }",
    );
    assert_one(
        &text,
        &[
            "g.toml:11:28: unknown wiring option `queue`",
            "did you mean `queue_size`?",
        ],
    );
}

#[test]
fn graph_table_is_checked() {
    let text = GOOD.replace("name = \"g\"", "name = \"g\"\nqueue_sise = 3");
    assert_one(
        &text,
        &["g.toml:3:1: in [graph]: unknown field `queue_sise`"],
    );
    let text = GOOD.replace("name = \"g\"", "name = \"Peg In Hole\"");
    assert_one(
        &text,
        &["g.toml:2:8: graph name `Peg In Hole` cannot be used in Zenoh keys"],
    );
    let text = GOOD.replace("[graph]", "[grahp]");
    let found = problems(&text);
    assert!(
        found.iter().any(
            |p| p.contains("g.toml:1:2: unknown top-level table `grahp`")
                && p.contains("did you mean `graph`?")
        ),
        "{found:#?}"
    );
}

#[test]
fn overrides_are_checked_and_located() {
    let found = problems_with(GOOD, &["lpf.cutoff_hz=fast"]);
    assert_eq!(found.len(), 1, "{found:#?}");
    assert!(
        found[0].starts_with(
            "--set lpf.cutoff_hz=fast:1:15: node `lpf` (signal.lowpass): parameter `cutoff_hz`"
        ),
        "{}",
        found[0]
    );
    let found = problems_with(GOOD, &["lfp.cutoff_hz=2.0"]);
    assert!(
        found[0].contains("--set names node `lfp`, which the graph does not have")
            && found[0].contains("did you mean `lpf`?"),
        "{found:#?}"
    );
    let found = problems_with(GOOD, &["lpf.cutoff=2.0"]);
    assert!(
        found[0].contains("unknown parameter `cutoff`")
            && found[0].contains("did you mean `cutoff_hz`?"),
        "{found:#?}"
    );
    assert!(
        Override::parse("lpf-cutoff=2")
            .unwrap_err()
            .contains("NODE.PARAM=VALUE")
    );
}

#[test]
fn overrides_change_the_checked_graph() {
    let o = [
        Override::parse("lpf.cutoff_hz=2.5").unwrap(),
        Override::parse("ft.path=other.csv").unwrap(),
    ];
    let g = load_str("g.toml", GOOD, &o, &registry()).expect("valid");
    assert_eq!(
        g.node("lpf").unwrap().params["cutoff_hz"],
        toml::Value::Float(2.5)
    );
    assert_eq!(
        g.node("ft").unwrap().params["path"],
        toml::Value::String("other.csv".into())
    );
}

#[test]
fn several_problems_are_reported_together() {
    let text = GOOD
        .replace("cutoff_hz", "cutof_hz")
        .replace("\"sink.csv\"", "\"sink.cvs\"");
    let found = problems(&text);
    assert_eq!(found.len(), 2, "{found:#?}");
    assert!(
        found[0].contains("cutof_hz") && found[1].contains("sink.cvs"),
        "{found:#?}"
    );
}

#[test]
fn rendered_errors_show_the_line() {
    let text = GOOD.replace("\"signal.lowpass\"", "\"signal.lowpas\"");
    let err = load_str("g.toml", &text, &[], &registry()).unwrap_err();
    let shown = err.to_string();
    assert!(shown.contains("┌─ g.toml:9:8"), "{shown}");
    assert!(shown.contains("kind = \"signal.lowpas\""), "{shown}");
    assert!(
        shown.contains("help: did you mean `signal.lowpass`?"),
        "{shown}"
    );
    assert!(
        shown.ends_with("1 problem found; nothing was run"),
        "{shown}"
    );
}

const TWO_MACHINES: &str = r#"[graph]
name = "g"

[zenoh.lab]
listen = ["tcp/0.0.0.0:7447"]

[zenoh.gpu]
connect = ["tcp/10.0.0.2:7447"]

[nodes.ft]
kind = "replay.csv"
machine = "lab"
path = "ft.csv"

[nodes.sink]
kind = "sink.csv"
machine = "gpu"
path = "out.csv"
input = "ft.out"
"#;

#[test]
fn machines_that_exchange_data_must_be_linked() {
    assert_eq!(problems(TWO_MACHINES), Vec::<String>::new());
    let text = TWO_MACHINES.replace("tcp/10.0.0.2:7447", "tcp/10.0.0.2:7448");
    assert_one(
        &text,
        &[
            "g.toml:4:8: machines `lab` and `gpu` exchange data (ft -> sink) but neither connects to an endpoint the other listens on",
            "Zenoh peers do not relay",
            "add e.g. `listen = [\"tls/0.0.0.0:7447\"]` and `tls = { dir = \"certs\" }` to [zenoh.lab], `connect = [\"tls/<address of lab>:7447\"]` and `tls = { dir = \"certs\" }` to [zenoh.gpu]",
            "(a `tcp/` listener would take any peer on the network, unauthenticated)",
        ],
    );
    // Without any [zenoh] table the machines cannot find each other either.
    let text = TWO_MACHINES.replace("[zenoh.lab]\nlisten = [\"tcp/0.0.0.0:7447\"]\n\n[zenoh.gpu]\nconnect = [\"tcp/10.0.0.2:7447\"]\n", "");
    assert_one(&text, &["machines `lab` and `gpu` exchange data"]);
    // The other direction counts too.
    let text = TWO_MACHINES
        .replace(
            "listen = [\"tcp/0.0.0.0:7447\"]",
            "connect = [\"tcp/10.0.0.3:7000\"]",
        )
        .replace(
            "connect = [\"tcp/10.0.0.2:7447\"]",
            "listen = [\"tcp/10.0.0.3:7000\"]",
        );
    assert_eq!(problems(&text), Vec::<String>::new());
}

#[test]
fn tls_settings_are_located_in_the_file() {
    let tls = TWO_MACHINES.replace("tcp/", "tls/");
    assert_eq!(
        problems(&tls),
        [
            "g.toml:7:8: [zenoh.gpu] uses `tls/10.0.0.2:7447` but has no certificates (expected \
             `tls = { dir = \"certs\" }` in [zenoh.gpu]); `segflow certs GRAPH --out certs` \
             writes every machine's certificates",
            "g.toml:4:8: [zenoh.lab] uses `tls/0.0.0.0:7447` but has no certificates (expected \
             `tls = { dir = \"certs\" }` in [zenoh.lab]); `segflow certs GRAPH --out certs` \
             writes every machine's certificates"
        ]
    );
    let found = problems(&tls.replace("[zenoh.gpu]\n", "[zenoh.gpu]\ntls = \"certs\"\n"));
    assert_eq!(
        found[0],
        "g.toml:8:7: [zenoh.gpu] `tls` must be a table, found string (expected tls = { dir = \
         \"certs\" }, the folder `segflow certs` wrote)"
    );
}

#[test]
fn zenoh_tables_must_name_machines_of_the_graph() {
    let text = TWO_MACHINES.replace("[zenoh.gpu]", "[zenoh.gpus]");
    let found = problems(&text);
    assert!(
        found.iter().any(|p| p
            .contains("g.toml:7:8: [zenoh.gpus] configures a machine that runs no node")
            && p.contains("did you mean `gpu`?")),
        "{found:#?}"
    );
}

/// Writes `files` into a fresh folder and loads the first one from there.
fn load_with_includes(
    files: &[(&str, &str)],
) -> (
    tempfile::TempDir,
    Result<segflow::graph::Graph, Vec<String>>,
) {
    let dir = tempfile::tempdir().unwrap();
    for (name, text) in files {
        let path = dir.path().join(name);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, text).unwrap();
    }
    let loaded = segflow::graph::load_file(
        &dir.path().join(files[0].0),
        &[],
        &registry(),
        segflow::graph::Links::Verify,
    )
    .map_err(|e| e.messages());
    (dir, loaded)
}

const SHARED: &str = r#"# shared preprocessing
[graph]
description = "a fragment"

[nodes.ft]
kind = "replay.csv"
path = "ft.csv"

[nodes.lpf]
kind = "signal.lowpass"
cutoff_hz = 8.0
input = "ft.out"
"#;

#[test]
fn includes_merge_node_tables_key_by_key() {
    let method = r#"[graph]
include = ["common/shared.toml"]

[nodes.lpf]
cutoff_hz = 1.0

[nodes.sink]
kind = "sink.csv"
path = "out.csv"
input = "lpf.out"
"#;
    let (_dir, graph) =
        load_with_includes(&[("method.toml", method), ("common/shared.toml", SHARED)]);
    let graph = graph.expect("the merged graph loads");
    let ids: Vec<_> = graph.nodes.iter().map(|n| n.id.as_str()).collect();
    assert_eq!(
        ids,
        ["ft", "lpf", "sink"],
        "included nodes first, in file order"
    );
    let lpf = &graph.nodes[1];
    assert_eq!(
        lpf.kind, "signal.lowpass",
        "the kind comes from the include"
    );
    assert_eq!(
        lpf.params["cutoff_hz"],
        toml::Value::Float(1.0),
        "the includer wins"
    );
    assert_eq!(lpf.inputs[0].from_node, "ft");
    assert_eq!(graph.name, "method", "the name is the including file's");
}

/// Graph files by name.
type Files<'a> = Vec<(&'a str, String)>;

#[test]
fn include_mistakes_name_the_file_and_line() {
    let with = |include: &str| {
        format!(
            "[graph]\ninclude = {include}\n\n[nodes.sink]\nkind = \"sink.csv\"\npath = \"o.csv\"\ninput = \"lpf.out\"\n"
        )
    };
    let shared = |from: &str, to: &str| SHARED.replace(from, to);
    let cases: [(Files, &[&str]); 5] = [
        (
            vec![("m.toml", with("[\"nope.toml\"]"))],
            &["m.toml:2:12: cannot read included graph file", "nope.toml"],
        ),
        (
            vec![
                ("m.toml", with("\"shared.toml\"")),
                ("shared.toml", SHARED.into()),
            ],
            &["m.toml:2:11: `include` must list graph files"],
        ),
        (
            vec![
                ("m.toml", with("[\"a.toml\"]")),
                ("a.toml", "[graph]\ninclude = [\"m.toml\"]\n".into()),
            ],
            &["a.toml:2:12:", "includes itself"],
        ),
        (
            vec![
                ("m.toml", with("[\"shared.toml\"]")),
                (
                    "shared.toml",
                    shared("description", "queue_size = 4\ndescription"),
                ),
            ],
            &["shared.toml:3:1: `graph.queue_size` in an included file would be ignored"],
        ),
        // A mistake inside an included node is located in the included file.
        (
            vec![
                ("m.toml", with("[\"shared.toml\"]")),
                ("shared.toml", shared("cutoff_hz = 8.0", "cutof_hz = 8.0")),
            ],
            &["shared.toml:11:1: node `lpf` (signal.lowpass): unknown parameter `cutof_hz`"],
        ),
    ];
    for (files, fragments) in cases {
        let files: Vec<(&str, &str)> = files.iter().map(|(n, t)| (*n, t.as_str())).collect();
        let (_dir, loaded) = load_with_includes(&files);
        let Err(problems) = loaded else {
            panic!("accepted: {files:?}")
        };
        assert_eq!(problems.len(), 1, "{problems:#?}");
        for f in fragments {
            assert!(
                problems[0].contains(f),
                "`{f}` missing from {}",
                problems[0]
            );
        }
    }
}

#[test]
fn a_misspelt_include_lists_the_graph_keys() {
    let text = GOOD.replace("name = \"g\"", "name = \"g\"\nincludes = [\"x.toml\"]");
    assert_one(
        &text,
        &[
            "g.toml:3:1: in [graph]: unknown field `includes`",
            "`include`",
        ],
    );
}

#[test]
fn two_sinks_writing_one_file() {
    let text = GOOD.to_owned()
        + "\n[nodes.raw]\nkind = \"sink.csv\"\npath = \"./data/../out.csv\"\ninput = \"ft.out\"\n";
    assert_one(
        &text,
        &[
            "g.toml:20:8: node `raw`: `path` = \"./data/../out.csv\" is written by node `sink` (sink.csv) too",
            "expected a file that no other node of the graph writes",
        ],
    );
}

#[test]
fn a_sink_writing_over_an_input() {
    let text = GOOD.replace("path = \"out.csv\"", "path = \"ft.csv\"");
    assert_one(
        &text,
        &[
            "g.toml:15:8: node `sink`: `path` = \"ft.csv\" is the file that node `ft` (replay.csv) reads",
            "expected an output file outside the graph's inputs",
        ],
    );
    // A trial folder's files are all inputs of replay.trial.
    let trial = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../data/demo/peg_in_hole/trial01"
    );
    let text = GOOD
        .replace(
            "kind = \"replay.csv\"\npath = \"ft.csv\"",
            &format!("kind = \"replay.trial\"\npath = \"{trial}\"\nstreams = [\"ft\"]"),
        )
        .replace("input = \"ft.out\"", "input = \"ft.ft\"")
        .replace("path = \"out.csv\"", &format!("path = \"{trial}/cp.csv\""));
    assert_one(
        &text,
        &[&format!(
            "node `sink`: `path` = \"{trial}/cp.csv\" is in the folder `{trial}` that node `ft` \
             (replay.trial) reads"
        )],
    );
}

#[test]
fn a_nan_or_infinite_parameter_without_a_declared_range() {
    let text = GOOD.replace(
        "kind = \"signal.lowpass\"\ncutoff_hz = 8.0",
        "kind = \"signal.normalize\"\nstd = [1.0, inf]\nmean = [0.0, 0.0]",
    );
    assert_one(
        &text,
        &[
            "g.toml:10:7: node `lpf`: parameter `std` holds inf, which is not a number a node can use",
            "expected finite numbers (no nan, inf or -inf)",
        ],
    );
}

/// A graph may include files of its own folder and below; one outside (`../`, an absolute
/// path) only when the user allows it, from the library or the command line.
#[test]
fn an_include_outside_the_graph_folder_needs_the_users_word() {
    let method = "[graph]\ninclude = [\"../shared.toml\"]\n\n[nodes.sink]\nkind = \"sink.csv\"\npath = \"o.csv\"\ninput = \"lpf.out\"\n";
    let (dir, loaded) = load_with_includes(&[("graphs/m.toml", method), ("shared.toml", SHARED)]);
    let problems = loaded.expect_err("an include outside the folder is refused");
    assert!(
        problems[0].contains("m.toml:2:12:")
            && problems[0].contains("shared.toml is outside the graph's folder")
            && problems[0].contains("--allow-outside-includes"),
        "{problems:#?}"
    );
    let graph_file = dir.path().join("graphs/m.toml");
    let allowed = segflow::graph::load_file_with(
        &graph_file,
        &[],
        &registry(),
        segflow::graph::Links::Verify,
        segflow::graph::Includes::Anywhere,
    )
    .map_err(|e| e.messages());
    assert_eq!(allowed.expect("allowed").nodes.len(), 3);
    let out = crate::support::output(
        std::process::Command::new(env!("CARGO_BIN_EXE_segflow"))
            .arg("check")
            .arg(&graph_file)
            .arg("--allow-outside-includes"),
    );
    let (stdout, stderr) = crate::support::text(&out);
    assert!(out.status.success(), "{stdout}{stderr}");
    let out = crate::support::output(
        std::process::Command::new(env!("CARGO_BIN_EXE_segflow"))
            .arg("check")
            .arg(&graph_file),
    );
    assert_eq!(out.status.code(), Some(2));
    assert!(
        crate::support::text(&out)
            .1
            .contains("is outside the graph's folder")
    );
}

/// The problems found after `--set-file`s, `--unset`s and `--set`s, applied as the command
/// line applies them.
fn problems_after(text: &str, set_files: &[&Path], unsets: &[&str], sets: &[&str]) -> Vec<String> {
    let overrides = Override::from_args(set_files, unsets, sets).expect("well-formed arguments");
    match load_str("g.toml", text, &overrides, &registry()) {
        Ok(_) => Vec::new(),
        Err(e) => e.messages(),
    }
}

#[test]
fn unset_removes_a_key_after_the_settings_files_and_before_set() {
    // Removing a wiring leaves the input unwired: the key is gone from the checked node.
    let found = problems_after(GOOD, &[], &["sink.input"], &[]);
    assert_eq!(found.len(), 1, "{found:#?}");
    assert!(
        found[0].contains("node `sink` (sink.csv): input `input` is not wired"),
        "{found:#?}"
    );
    // --set applies after --unset, whatever their order on the command line: the value is
    // the one set, and a key only --set adds is not there yet to unset.
    let overrides =
        Override::from_args(&[] as &[&Path], &["lpf.cutoff_hz"], &["lpf.cutoff_hz=2"]).unwrap();
    let g = load_str("g.toml", GOOD, &overrides, &registry()).expect("valid");
    assert_eq!(
        g.node("lpf").unwrap().params["cutoff_hz"],
        toml::Value::Integer(2)
    );
    let found = problems_after(GOOD, &[], &["lpf.initial"], &["lpf.initial=zero"]);
    assert!(
        found[0].contains("--unset lpf.initial:1:5: --unset names `initial` of node `lpf`"),
        "{found:#?}"
    );
    // A settings file applies first, so --unset removes what it added.
    let dir = tempfile::tempdir().unwrap();
    let best = dir.path().join("best.toml");
    std::fs::write(&best, "[lpf]\ninitial = \"zero\"\n").unwrap();
    let overrides = Override::from_args(&[&best], &["lpf.initial"], &[] as &[&str]).unwrap();
    let g = load_str("g.toml", GOOD, &overrides, &registry()).expect("valid");
    assert!(!g.node("lpf").unwrap().params.contains_key("initial"));
    assert!(problems_after(GOOD, &[&best], &[], &[]).is_empty());
}

#[test]
fn unset_mistakes_name_the_node_and_the_key_with_a_suggestion() {
    let found = problems_after(GOOD, &[], &["lfp.cutoff_hz"], &[]);
    assert_eq!(found.len(), 1, "{found:#?}");
    assert!(
        found[0].contains("--unset names node `lfp`, which the graph does not have")
            && found[0].contains("expected one of: ft, lpf, sink")
            && found[0].contains("did you mean `lpf`?"),
        "{found:#?}"
    );
    let found = problems_after(GOOD, &[], &["lpf.cutof_hz"], &[]);
    assert_eq!(found.len(), 1, "{found:#?}");
    assert!(
        found[0].starts_with(
            "--unset lpf.cutof_hz:1:5: --unset names `cutof_hz` of node `lpf` (signal.lowpass), \
             which the node does not have"
        ) && found[0].contains("expected one of: cutoff_hz, input")
            && found[0].contains("did you mean `cutoff_hz`?"),
        "{found:#?}"
    );
    let found = problems_after(GOOD, &[], &["lpf.kind"], &[]);
    assert!(
        found[0].contains("--unset cannot remove the `kind` of node `lpf`")
            && found[0].contains("--set lpf.kind=KIND"),
        "{found:#?}"
    );
    let found = problems_after(GOOD, &[], &["lpf.machine"], &[]);
    assert!(
        found[0].contains("--unset names `machine` of node `lpf`"),
        "{found:#?}"
    );
    for (bad, why) in [
        ("lpf", "no `.` between node and parameter"),
        ("lpf.cutoff_hz=3", "it takes no value"),
        (".cutoff_hz", "empty node or parameter name"),
    ] {
        let err = Override::unset(bad).unwrap_err();
        assert!(
            err.contains("--unset expects NODE.PARAM") && err.contains(why),
            "{err}"
        );
    }
}

/// A BOCPD detector with two keys Fearnhead's segmentation does not take (`rule`, `lag_s`).
const BOCPD: &str = r#"[graph]
name = "g"

[nodes.ft]
kind = "replay.csv"
path = "ft.csv"

[nodes.det]
kind = "changepoint.bocpd"
input = "ft.out"
model = "normal_gamma"
segment_s = 0.8
rule = "half_drop"
lag_s = 0.05

[nodes.sink]
kind = "sink.csv"
path = "out.csv"
input = "det.out"
"#;

#[test]
fn a_kind_swap_names_the_leftovers_and_the_unsets_that_remove_them() {
    let swap = "det.kind=changepoint.fearnhead";
    let found = problems_after(BOCPD, &[], &[], &[swap]);
    assert_eq!(found.len(), 1, "one message for the swap: {found:#?}");
    assert!(
        found[0].starts_with(&format!(
            "--set {swap}:1:10: node `det`: --set {swap} leaves parameters `lag_s`, `rule` of \
             changepoint.bocpd, which are not parameters of changepoint.fearnhead"
        )) && found[0].contains("expected only what changepoint.fearnhead takes: model, weights")
            && found[0].contains("; add --unset det.lag_s --unset det.rule"),
        "{found:#?}"
    );
    // The suggested arguments make it valid.
    assert!(problems_after(BOCPD, &[], &["det.lag_s", "det.rule"], &[swap]).is_empty());
    // One left over is named alone.
    let found = problems_after(BOCPD, &[], &["det.lag_s"], &[swap]);
    assert!(
        found[0].contains("leaves parameter `rule` of changepoint.bocpd, which is not a parameter")
            && found[0].contains("; add --unset det.rule"),
        "{found:#?}"
    );
    // A key the user sets after the swap is their own: a misspelling, not a leftover.
    let found = problems_after(
        BOCPD,
        &[],
        &["det.lag_s", "det.rule"],
        &[swap, "det.prune_nat=3"],
    );
    assert_eq!(found.len(), 1, "{found:#?}");
    assert!(
        found[0].contains("node `det` (changepoint.fearnhead): unknown parameter `prune_nat`")
            && found[0].contains("did you mean `prune_nats`?"),
        "{found:#?}"
    );
    // A swap back to the file's kind is no swap; a swap in a settings file is named as such.
    assert!(problems_after(BOCPD, &[], &[], &[swap, "det.kind=changepoint.bocpd"]).is_empty());
    let dir = tempfile::tempdir().unwrap();
    let best = dir.path().join("best.toml");
    std::fs::write(&best, "[det]\nkind = \"changepoint.fearnhead\"\n").unwrap();
    let found = problems_after(BOCPD, &[&best], &[], &[]);
    assert!(
        found[0].contains(&format!("node `det`: --set-file {}", best.display()))
            && found[0].contains("; add --unset det.lag_s --unset det.rule"),
        "{found:#?}"
    );
}
