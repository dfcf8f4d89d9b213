//! `segflow record GRAPH --out run.mcap` and `segflow view GRAPH`: run a graph with one sink
//! added that takes the chosen edges (default every output port), so the graph file stays as it
//! is: `sink.mcap` to record them, `sink.foxglove` to serve them live to Foxglove; and
//! `segflow recover`, which makes a complete file of a recording whose recorder was killed.

use std::collections::BTreeMap;
use std::path::PathBuf;

use clap::{Args, FromArgMatches};
use segflow::Registry;
use segflow::graph::{self, NodeSpec, Override, check::Graph};
use segflow_runtime::cli::{CliError, GraphArgs, Tool, tokio_runtime, watch_stop_signals};
use segflow_runtime::runtime::{self, LocalEdges, RunOptions, StopSignal};

/// What `record` and `view` share: the graph, the edges taken and how the graph runs.
#[derive(Debug, Args)]
struct TapArgs {
    #[command(flatten)]
    graph: GraphArgs,
    /// The edges to take, as the producers' NODE.PORT, comma-separated (`--edges
    /// ft.out,detector.out`); default every output port of the graph, consumed or not.
    #[arg(long, value_delimiter = ',', value_name = "NODE.PORT,...")]
    edges: Vec<String>,
    /// Run only the nodes placed on this machine (the added sink runs there too); `*` runs the
    /// whole graph in this process.
    #[arg(long, default_value = graph::DEFAULT_MACHINE)]
    machine: String,
    /// How edges between nodes of this process travel (`direct` or `zenoh`).
    #[arg(long, value_enum, default_value = "direct")]
    local_edges: LocalEdges,
    /// Seconds to wait at start-up for the nodes on other machines.
    #[arg(long, value_name = "SECONDS", default_value_t = 30.0)]
    wait_timeout: f64,
    /// Print the end-of-run summary as JSON on stdout.
    #[arg(long)]
    json: bool,
}

/// Runs a graph and records its edges into one MCAP file.
#[derive(Debug, Args)]
struct RecordArgs {
    #[command(flatten)]
    tap: TapArgs,
    /// The MCAP file to write (written as OUT.partial, renamed when the run ends).
    #[arg(long)]
    out: PathBuf,
    /// Also serve the recorded edges live to Foxglove, as `segflow view` does: `--view` on
    /// 127.0.0.1:8765, `--view=HOST:PORT` elsewhere (port 0 lets the system choose).
    #[arg(
        long,
        value_name = "HOST:PORT",
        num_args = 0..=1,
        require_equals = true,
        default_missing_value = "127.0.0.1:8765"
    )]
    view: Option<String>,
}

/// `segflow record GRAPH --out run.mcap [--edges node.port,...]`.
pub fn record() -> Tool {
    let command = RecordArgs::augment_args(clap::Command::new("record").about(
        "Run a graph and record its edges (default all) into one MCAP file, without editing the graph",
    ));
    Tool {
        command,
        run: run_record,
    }
}

/// Runs a graph and serves its edges live to the Foxglove app.
#[derive(Debug, Args)]
struct ViewArgs {
    #[command(flatten)]
    tap: TapArgs,
    /// The address to serve on; `0.0.0.0` opens the view to the network.
    #[arg(long, default_value = "127.0.0.1")]
    host: String,
    /// The TCP port (8765 is Foxglove's default); 0 lets the system choose one.
    #[arg(long, default_value_t = 8765)]
    port: u16,
}

/// `segflow view GRAPH [--port 8765] [--edges node.port,...]`.
pub fn view() -> Tool {
    let command = ViewArgs::augment_args(clap::Command::new("view").about(
        "Run a graph and serve its edges (default all) live to Foxglove over a WebSocket, without editing the graph",
    ));
    Tool {
        command,
        run: run_view,
    }
}

/// The overrides of `--set-file`, `--unset` and `--set`, in the order they apply.
fn overrides(args: &GraphArgs) -> Result<Vec<Override>, CliError> {
    Override::from_args(&args.set_file, &args.unset, &args.set).map_err(CliError::Usage)
}

/// The producers' `node.port` to take: `wanted`, checked against `graph`, or every output of
/// the nodes that run here. With `--machine NAME` only the outputs of NAME's nodes can be
/// taken: the other machines run the graph without the added sink, so their producers would
/// not wait for it.
fn chosen_edges(graph: &Graph, machine: &str, wanted: &[String]) -> Result<Vec<String>, CliError> {
    let machine_of = |n: &segflow::graph::check::CheckedNode| {
        n.machine
            .clone()
            .unwrap_or_else(|| graph::DEFAULT_MACHINE.to_owned())
    };
    let here = |n: &segflow::graph::check::CheckedNode| {
        machine == runtime::ALL_MACHINES || machine_of(n) == machine
    };
    if !graph.nodes.iter().any(here) {
        let mut machines: Vec<String> = graph.nodes.iter().map(machine_of).collect();
        machines.sort();
        machines.dedup();
        return Err(CliError::Usage(format!(
            "--machine `{machine}` runs no node of the graph (its machines: {})",
            machines.join(", ")
        )));
    }
    let edges_of = |n: &segflow::graph::check::CheckedNode| {
        n.outputs
            .iter()
            .map(|o| format!("{}.{}", n.id, o.port))
            .collect::<Vec<_>>()
    };
    let all: Vec<String> = graph.nodes.iter().flat_map(edges_of).collect();
    let local: Vec<String> = graph
        .nodes
        .iter()
        .filter(|n| here(n))
        .flat_map(edges_of)
        .collect();
    if wanted.is_empty() {
        if local.is_empty() {
            return Err(CliError::Usage(format!(
                "the nodes of machine `{machine}` have no outputs to take; run the command on a machine whose nodes produce them"
            )));
        }
        return Ok(local);
    }
    let mut chosen = Vec::new();
    for edge in wanted {
        let edge = edge.trim();
        if chosen.iter().any(|c| c == edge) {
            return Err(CliError::Usage(format!("--edges names `{edge}` twice")));
        }
        if !all.iter().any(|a| a == edge) {
            let problem = match edge.split_once('.') {
                None => "is not NODE.PORT".to_owned(),
                Some((node, port)) => match graph.node(node) {
                    None => format!("names node `{node}`, which the graph does not have"),
                    Some(n) => format!(
                        "names output `{port}` of node `{node}`, which has {}",
                        match n.outputs.len() {
                            0 => "no outputs (a sink)".to_owned(),
                            _ => format!(
                                "only {}",
                                n.outputs
                                    .iter()
                                    .map(|o| format!("`{}`", o.port))
                                    .collect::<Vec<_>>()
                                    .join(", ")
                            ),
                        }
                    ),
                },
            };
            let hint = segflow::suggest::closest(edge, all.iter().map(String::as_str))
                .map(|c| format!("; did you mean `{c}`?"))
                .unwrap_or_default();
            return Err(CliError::Usage(format!(
                "--edges: `{edge}` {problem}{hint} (the graph's edges: {})",
                all.join(", ")
            )));
        }
        if !local.iter().any(|l| l == edge) {
            let (node, _) = edge.split_once('.').expect("an edge of the graph");
            let producer = graph.node(node).map(machine_of).unwrap_or_default();
            return Err(CliError::Usage(format!(
                "--edges: `{edge}` is produced on machine `{producer}`, not `{machine}`; take it there (`--machine {producer}`), or add the sink to the graph file with `machine = \"{machine}\"` so that every machine knows it"
            )));
        }
        chosen.push(edge.to_owned());
    }
    Ok(chosen)
}

/// The graph file, the graph as checked (after includes and settings) and the settings, as
/// metadata records of the recording.
fn metadata(
    args: &GraphArgs,
    text: &str,
    checked: &Graph,
    overrides: &[Override],
) -> Result<BTreeMap<String, BTreeMap<String, String>>, CliError> {
    let checked = serde_json::to_string(checked).map_err(anyhow::Error::from)?;
    let graph = BTreeMap::from([
        ("file".to_owned(), args.graph.display().to_string()),
        ("text".to_owned(), text.to_owned()),
        ("checked".to_owned(), checked),
    ]);
    // The last one of a parameter is the one that applied.
    let settings = overrides
        .iter()
        .map(|o| {
            let value = match &o.change {
                graph::Change::Set(value) => value.to_string(),
                graph::Change::Unset => "(unset)".to_owned(),
            };
            (format!("{}.{}", o.node, o.field), value)
        })
        .collect();
    Ok(BTreeMap::from([
        ("segflow.graph".to_owned(), graph),
        ("segflow.settings".to_owned(), settings),
    ]))
}

/// The sink a command adds to the graph, wired to every taken edge.
struct Tap {
    /// Its kind.
    kind: &'static str,
    /// Its id, or with `_2`, `_3`… the first such id the graph leaves free.
    id: &'static str,
    /// Its parameters, but for `inputs`.
    fields: toml::Table,
    /// How each edge is queued for it.
    queue_size: usize,
    queue_policy: &'static str,
}

/// What a [`Tap`] is made from: the graph as the user wrote it and as checked.
struct Tapped<'a> {
    args: &'a GraphArgs,
    text: &'a str,
    checked: &'a Graph,
    overrides: &'a [Override],
    edges: &'a [String],
}

fn run_record(matches: &clap::ArgMatches, registry: &Registry) -> Result<(), CliError> {
    let args = RecordArgs::from_arg_matches(matches).map_err(|e| CliError::Usage(e.to_string()))?;
    let view = args.view.as_deref().map(host_port).transpose()?;
    run_tapped(&args.tap, registry, |graph| {
        let metadata = metadata(graph.args, graph.text, graph.checked, graph.overrides)?;
        let recorder = Tap {
            kind: "sink.mcap",
            id: "record",
            fields: toml::Table::from_iter([
                (
                    "path".to_owned(),
                    toml::Value::from(args.out.display().to_string()),
                ),
                ("topics".to_owned(), topics(graph.edges)),
                (
                    "metadata".to_owned(),
                    toml::Value::try_from(metadata).map_err(anyhow::Error::from)?,
                ),
            ]),
            // A recorder loses nothing: the producer waits for it rather than drop.
            queue_size: 1024,
            queue_policy: "block",
        };
        let view = view.map(|(host, port)| view_tap(host, port, graph.edges));
        Ok([Some(recorder), view].into_iter().flatten().collect())
    })
}

/// `HOST:PORT` of `--view`.
fn host_port(text: &str) -> Result<(String, u16), CliError> {
    text.rsplit_once(':')
        .and_then(|(host, port)| Some((host.to_owned(), port.parse().ok()?)))
        .filter(|(host, _)| !host.is_empty())
        .ok_or_else(|| {
            CliError::Usage(format!(
                "--view takes HOST:PORT (e.g. --view=127.0.0.1:8765, or --view=127.0.0.1:0 for a port the system chooses), found `{text}`"
            ))
        })
}

/// The topics of a tap's inputs: the producers' `node.port`.
fn topics(edges: &[String]) -> toml::Value {
    toml::Value::Array(edges.iter().cloned().map(toml::Value::from).collect())
}

/// A `sink.foxglove` on `host:port` serving `edges`.
fn view_tap(host: String, port: u16, edges: &[String]) -> Tap {
    Tap {
        kind: "sink.foxglove",
        id: "view",
        fields: toml::Table::from_iter([
            ("host".to_owned(), toml::Value::from(host)),
            ("port".to_owned(), toml::Value::from(i64::from(port))),
            ("topics".to_owned(), topics(edges)),
        ]),
        // A viewer never holds the graph back: a busy view drops its oldest messages.
        queue_size: 4096,
        queue_policy: "drop_oldest",
    }
}

fn run_view(matches: &clap::ArgMatches, registry: &Registry) -> Result<(), CliError> {
    let args = ViewArgs::from_arg_matches(matches).map_err(|e| CliError::Usage(e.to_string()))?;
    run_tapped(&args.tap, registry, |graph| {
        Ok(vec![view_tap(args.host.clone(), args.port, graph.edges)])
    })
}

/// Runs the graph of `args` with the sinks `taps` makes, each wired to the chosen edges.
fn run_tapped(
    args: &TapArgs,
    registry: &Registry,
    taps: impl FnOnce(&Tapped) -> Result<Vec<Tap>, CliError>,
) -> Result<(), CliError> {
    let original = args.graph.load(registry)?;
    let edges = chosen_edges(&original, &args.machine, &args.edges)?;
    let overrides = overrides(&args.graph)?;
    let text = segflow::files::read_text(&args.graph.graph).map_err(|e| {
        CliError::Usage(format!(
            "cannot read graph file {}: {e}",
            args.graph.graph.display()
        ))
    })?;
    let includes = match args.graph.allow_outside_includes {
        true => graph::Includes::Anywhere,
        false => graph::Includes::WithinFolder,
    };
    let links = match args.graph.zenoh_config {
        Some(_) => graph::Links::Trust,
        None => graph::Links::Verify,
    };
    let name = args.graph.graph.display().to_string();
    let mut parsed =
        graph::spec::parse_with(&name, &text, &overrides, includes).map_err(CliError::Graph)?;
    let taps = taps(&Tapped {
        args: &args.graph,
        text: &text,
        checked: &original,
        overrides: &overrides,
        edges: &edges,
    })?;
    let machine = match args.machine.as_str() {
        graph::DEFAULT_MACHINE | runtime::ALL_MACHINES => None,
        m => Some(m.to_owned()),
    };
    for tap in taps {
        let id = (1..)
            .map(|i| match i {
                1 => tap.id.to_owned(),
                i => format!("{}_{i}", tap.id),
            })
            .find(|id| parsed.spec.nodes.iter().all(|n| &n.id != id))
            .expect("some id is free");
        let wire = |edge: &String| {
            toml::Value::Table(toml::Table::from_iter([
                ("from".to_owned(), toml::Value::from(edge.clone())),
                (
                    "queue_size".to_owned(),
                    toml::Value::from(tap.queue_size as i64),
                ),
                (
                    "queue_policy".to_owned(),
                    toml::Value::from(tap.queue_policy),
                ),
            ]))
        };
        let mut fields = tap.fields;
        fields.insert(
            "inputs".to_owned(),
            toml::Value::Array(edges.iter().map(wire).collect()),
        );
        parsed.spec.nodes.push(NodeSpec {
            id,
            kind: tap.kind.into(),
            machine: machine.clone(),
            fields,
            swapped: None,
        });
    }
    let tapped = graph::check::check_with(parsed, registry, links).map_err(CliError::Graph)?;
    let deployment = graph::plan::plan(&tapped);
    let options = RunOptions {
        machine: args.machine.clone(),
        zenoh_config: args.graph.zenoh_config.clone(),
        stop: StopSignal::new(),
        local_edges: args.local_edges,
        peer_timeout: std::time::Duration::try_from_secs_f64(args.wait_timeout).map_err(|_| {
            CliError::Usage(format!(
                "--wait-timeout takes seconds >= 0, found {}",
                args.wait_timeout
            ))
        })?,
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
    };
    let report = tokio_runtime()?.block_on(async {
        watch_stop_signals(options.stop.clone());
        runtime::run(&deployment, registry, options).await
    })?;
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&report).map_err(anyhow::Error::from)?
        );
    } else {
        eprint!("{report}");
    }
    Ok(())
}

/// Makes a complete MCAP file of a recording whose recorder was killed.
#[derive(Debug, Args)]
struct RecoverArgs {
    /// The cut recording (e.g. `run.mcap.partial` after a SIGKILL).
    input: PathBuf,
    /// The complete file to write.
    #[arg(long)]
    out: PathBuf,
}

/// `segflow recover IN --out OUT`: everything up to the last whole chunk of a cut recording,
/// as a complete file that `replay.mcap` and every MCAP reader open.
pub fn recover() -> Tool {
    let command = RecoverArgs::augment_args(clap::Command::new("recover").about(
        "Copy what a cut MCAP recording holds (up to its last whole chunk) into a complete file",
    ));
    Tool {
        command,
        run: run_recover,
    }
}

fn run_recover(matches: &clap::ArgMatches, _: &Registry) -> Result<(), CliError> {
    let args =
        RecoverArgs::from_arg_matches(matches).map_err(|e| CliError::Usage(e.to_string()))?;
    if args.out == args.input {
        return Err(CliError::Usage(
            "--out must be another file than the one recovered".into(),
        ));
    }
    let done = segflow_nodes::sinks::mcap::recover(&args.input, &args.out)?;
    let stopped = done
        .stopped
        .map(|why| format!(" (the rest is unreadable: {why})"))
        .unwrap_or_default();
    println!(
        "recovered {} messages and {} metadata records from {} into {}{stopped}",
        done.messages,
        done.metadata,
        args.input.display(),
        args.out.display()
    );
    Ok(())
}
