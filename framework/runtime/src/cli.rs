//! The framework's commands (`run`, `check`, `nodes`, `graph`), reusable by any program that
//! brings its own registry: a third-party binary gets the same CLI for its own kinds.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand, ValueEnum};

use crate::runtime::{self, LocalEdges, RunOptions, StopSignal};
use crate::status;
use segflow::diagnostic::LoadError;
use segflow::graph::{self, Deployment, Graph, Override};
use segflow::registry::{KindInfo, Registry};

/// Options shared by the commands that load a graph.
#[derive(Debug, Clone, Args)]
pub struct GraphArgs {
    /// The graph file (TOML).
    pub graph: PathBuf,
    /// Override a parameter: NODE.PARAM=VALUE, VALUE in TOML syntax (a bare word is a string).
    /// Repeatable.
    #[arg(long = "set", value_name = "NODE.PARAM=VALUE")]
    pub set: Vec<String>,
    /// Remove a parameter (or input) from a node's table, e.g. one its new kind does not take
    /// after `--set NODE.kind=KIND`. Applied after the settings files and before every
    /// `--set`. Repeatable.
    #[arg(long = "unset", value_name = "NODE.PARAM")]
    pub unset: Vec<String>,
    /// Overrides from a TOML file of `[NODE]` tables with `PARAM = VALUE` lines (`segflow
    /// tune` writes one), applied before the `--unset` and `--set` ones. Repeatable.
    #[arg(long = "set-file", value_name = "FILE")]
    pub set_file: Vec<PathBuf>,
    /// A Zenoh JSON5 configuration file replacing the hermetic defaults; the graph's
    /// `[zenoh.<machine>]` settings apply on top, and links between machines are not verified.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Let the graph include files outside its own folder (by default an include must be in
    /// the graph file's folder or below it).
    #[arg(long)]
    pub allow_outside_includes: bool,
}

impl GraphArgs {
    /// Loads and checks the graph with its overrides.
    pub fn load(&self, registry: &Registry) -> Result<Graph, CliError> {
        let overrides =
            Override::from_args(&self.set_file, &self.unset, &self.set).map_err(CliError::Usage)?;
        let links = match self.zenoh_config {
            Some(_) => graph::Links::Trust,
            None => graph::Links::Verify,
        };
        let includes = match self.allow_outside_includes {
            true => graph::Includes::Anywhere,
            false => graph::Includes::WithinFolder,
        };
        graph::load_file_with(&self.graph, &overrides, registry, links, includes)
            .map_err(CliError::Graph)
    }
}

/// Output format of `segflow graph`.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum DrawFormat {
    /// Graphviz dot.
    Dot,
    /// Mermaid flowchart.
    Mermaid,
}

/// The framework's subcommands; embed them in a larger CLI with `#[command(flatten)]`.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run a graph until its sources end (Ctrl-C stops the sources, drains and flushes).
    Run {
        #[command(flatten)]
        graph: GraphArgs,
        /// Run only the nodes placed on this machine; `*` runs the whole graph in this process
        /// (with the hermetic Zenoh defaults).
        #[arg(long, default_value = graph::DEFAULT_MACHINE)]
        machine: String,
        /// How edges between nodes of this process travel: `direct` hands messages over in
        /// memory (still published on Zenoh when someone outside listens); `zenoh` encodes
        /// and sends them through Zenoh.
        #[arg(long, value_enum, default_value = "direct")]
        local_edges: LocalEdges,
        /// Seconds to wait at start-up for the nodes on other machines that this one
        /// exchanges data with.
        #[arg(long, value_name = "SECONDS", default_value_t = 30.0)]
        wait_timeout: f64,
        /// Print the end-of-run summary as JSON on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Validate a graph and print what would run where, without running it.
    Check {
        #[command(flatten)]
        graph: GraphArgs,
        /// Print the deployment plan as JSON.
        #[arg(long)]
        json: bool,
    },
    /// List the node kinds, or describe one with its ports and parameters.
    Nodes {
        /// A kind, e.g. `signal.lowpass`.
        kind: Option<String>,
    },
    /// List every node of a running graph, alive or missing, and its machine.
    Status {
        #[command(flatten)]
        graph: GraphArgs,
        /// Connect with this machine's `[zenoh]` settings (without its listeners; with its
        /// certificates when it has `tls`, and then required); by default connect to every
        /// endpoint the graph's machines listen on or connect to.
        #[arg(long)]
        machine: Option<String>,
        /// Extra endpoint to connect to, e.g. tcp/192.168.1.20:7447. Repeatable.
        #[arg(long, value_name = "ENDPOINT")]
        connect: Vec<String>,
        /// Seconds to wait for answers.
        #[arg(long, value_name = "SECONDS", default_value_t = 1.0)]
        timeout: f64,
    },
    /// Print the JSON Schema (draft 2020-12) of graph files, for completion and checks in an
    /// editor: `segflow schema > segflow.schema.json`.
    Schema,
    /// Draw a graph.
    Graph {
        #[command(flatten)]
        graph: GraphArgs,
        /// Output format.
        #[arg(long, value_enum, default_value = "dot")]
        format: DrawFormat,
    },
}

/// A failed command.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    /// The graph does not load.
    #[error("{0}")]
    Graph(LoadError),
    /// Bad command-line arguments.
    #[error("{0}")]
    Usage(String),
    /// The run failed.
    #[error("{0}")]
    Run(#[from] runtime::RunError),
    /// Anything else.
    #[error("{0:#}")]
    Other(#[from] anyhow::Error),
}

impl CliError {
    /// 2 for problems found before anything ran, 1 for failures while running.
    pub fn exit_code(&self) -> ExitCode {
        match self {
            CliError::Graph(_) | CliError::Usage(_) => ExitCode::from(2),
            CliError::Run(_) | CliError::Other(_) => ExitCode::from(1),
        }
    }
}

/// Global options.
#[derive(Debug, Clone, Args)]
pub struct GlobalArgs {
    /// More log output (-v: info, -vv: debug); RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
}

/// Sets up `tracing` on stderr.
pub fn init_logging(verbose: u8) {
    let default = match verbose {
        0 => "warn",
        1 => "info,zenoh=warn",
        _ => "debug,zenoh=info",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

/// A multi-threaded tokio runtime for commands that run graphs.
pub fn tokio_runtime() -> Result<tokio::runtime::Runtime, CliError> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| CliError::Other(anyhow::anyhow!("cannot start the async runtime: {e}")))
}

/// Runs a framework command.
pub fn execute(command: Command, registry: &Registry) -> Result<(), CliError> {
    match command {
        Command::Run {
            graph,
            machine,
            local_edges,
            wait_timeout,
            json,
        } => {
            let peer_timeout = seconds("--wait-timeout", wait_timeout)?;
            let options = RunOptions {
                machine,
                zenoh_config: graph.zenoh_config.clone(),
                stop: StopSignal::new(),
                local_edges,
                peer_timeout,
            };
            run_graph(&graph, registry, options, json)
        }
        Command::Check { graph, json } => {
            let checked = graph.load(registry)?;
            let deployment = graph::plan::plan(&checked);
            if json {
                println!("{}", to_json(&deployment)?);
            } else {
                print!("{}", describe_plan(&checked, &deployment));
            }
            Ok(())
        }
        Command::Nodes { kind: None } => {
            print!("{}", catalogue(registry));
            Ok(())
        }
        Command::Nodes { kind: Some(kind) } => {
            print!("{}", describe_kind(known_kind(registry, &kind)?));
            Ok(())
        }
        Command::Status {
            graph,
            machine,
            connect,
            timeout,
        } => show_status(&graph, registry, machine.as_deref(), connect, timeout),
        Command::Schema => print_whole(&to_json(&graph::schema::graph_schema(registry))?),
        Command::Graph { graph, format } => {
            let checked = graph.load(registry)?;
            print!(
                "{}",
                match format {
                    DrawFormat::Dot => graph::export::dot(&checked),
                    DrawFormat::Mermaid => graph::export::mermaid(&checked),
                }
            );
            Ok(())
        }
    }
}

/// A duration given in seconds on the command line.
fn seconds(option: &str, value: f64) -> Result<std::time::Duration, CliError> {
    std::time::Duration::try_from_secs_f64(value)
        .map_err(|_| CliError::Usage(format!("{option} takes seconds >= 0, found {value}")))
}

/// Writes `text` and a newline to stdout; a reader that stops early (`| head`) is no error.
fn print_whole(text: &str) -> Result<(), CliError> {
    use std::io::Write as _;
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{text}").and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(CliError::Other(
            anyhow::anyhow!("cannot write to stdout: {e}"),
        )),
        _ => Ok(()),
    }
}

fn to_json(value: &impl serde::Serialize) -> Result<String, CliError> {
    Ok(serde_json::to_string_pretty(value).map_err(anyhow::Error::from)?)
}

fn known_kind<'r>(registry: &'r Registry, kind: &str) -> Result<&'r KindInfo, CliError> {
    registry.get(kind).ok_or_else(|| {
        CliError::Usage(format!(
            "unknown node kind `{kind}`{}; `segflow nodes` lists them",
            registry
                .closest(kind)
                .map(|c| format!(" (did you mean `{c}`?)"))
                .unwrap_or_default()
        ))
    })
}

/// `segflow run`: this machine's share of the graph until it ends or Ctrl-C stops it.
fn run_graph(
    graph: &GraphArgs,
    registry: &Registry,
    options: RunOptions,
    json: bool,
) -> Result<(), CliError> {
    let checked = graph.load(registry)?;
    let deployment = graph::plan::plan(&checked);
    let report = tokio_runtime()?.block_on(async {
        watch_stop_signals(options.stop.clone());
        runtime::run(&deployment, registry, options).await
    })?;
    if json {
        println!("{}", to_json(&report)?);
    } else {
        eprint!("{report}");
    }
    Ok(())
}

/// `segflow status`: asks the graph's machines which of its nodes are running.
fn show_status(
    graph: &GraphArgs,
    registry: &Registry,
    machine: Option<&str>,
    connect: Vec<String>,
    timeout: f64,
) -> Result<(), CliError> {
    let checked = graph.load(registry)?;
    let timeout = seconds("--timeout", timeout)?;
    let settings = status_settings(&checked, machine, connect)?;
    let alive = tokio_runtime()?.block_on(status::alive_nodes(
        &checked.name,
        machine.unwrap_or("status"),
        &settings,
        graph.zenoh_config.as_deref(),
        timeout,
    ))?;
    print!("{}", status::describe(&checked, &alive));
    if checked.nodes.iter().all(|n| alive.contains(&n.id)) {
        Ok(())
    } else {
        Err(CliError::Other(anyhow::anyhow!(
            "some nodes of `{}` are not running",
            checked.name
        )))
    }
}

/// The Zenoh settings `segflow status` connects with: `machine`'s without its listeners, or
/// by default every specific endpoint the graph's machines listen on or connect to.
fn status_settings(
    checked: &Graph,
    machine: Option<&str>,
    connect: Vec<String>,
) -> Result<toml::Table, CliError> {
    let mut settings = match machine {
        Some(m) => checked
            .zenoh
            .get(m)
            .and_then(toml::Value::as_table)
            .cloned()
            .ok_or_else(|| CliError::Usage(format!("the graph has no [zenoh.{m}] table")))?,
        None if checked
            .zenoh
            .values()
            .any(|t| t.get(graph::tls::KEY).is_some()) =>
        {
            return Err(CliError::Usage(
                "the graph's links take only peers with its certificates: pass --machine NAME \
                 to connect with that machine's certificate"
                    .into(),
            ));
        }
        None => toml::Table::new(),
    };
    settings.remove("listen");
    let mut endpoints = connect;
    if machine.is_none() {
        for table in checked.zenoh.values().filter_map(toml::Value::as_table) {
            let e = graph::links::Endpoints::of(Some(table));
            let specific = e
                .listen
                .into_iter()
                .filter(|l| !l.contains("0.0.0.0") && !l.contains("[::]"));
            endpoints.extend(specific.chain(e.connect));
        }
    }
    endpoints.sort();
    endpoints.dedup();
    if !endpoints.is_empty() {
        settings.insert(
            "connect".into(),
            toml::Value::Array(endpoints.into_iter().map(Into::into).collect()),
        );
    }
    Ok(settings)
}

/// The first Ctrl-C, SIGTERM or SIGHUP (what `timeout`, systemd, `docker stop` and a closed
/// terminal send) stops the sources and lets the graph drain and flush; the second aborts.
pub fn watch_stop_signals(stop: StopSignal) {
    tokio::spawn(async move {
        let mut signals = match StopSignals::new() {
            Ok(signals) => signals,
            Err(e) => {
                eprintln!("warning: cannot watch for Ctrl-C and SIGTERM: {e}");
                return;
            }
        };
        let first = signals.next().await;
        eprintln!("stopping on {first}: sources stopped, draining and flushing (again aborts)");
        stop.request();
        let second = signals.next().await;
        eprintln!("aborted on {second}");
        std::process::exit(130);
    });
}

/// The signals that stop a run.
struct StopSignals {
    #[cfg(unix)]
    terminate: tokio::signal::unix::Signal,
    #[cfg(unix)]
    hang_up: tokio::signal::unix::Signal,
}

impl StopSignals {
    fn new() -> std::io::Result<Self> {
        #[cfg(unix)]
        {
            use tokio::signal::unix::{SignalKind, signal};
            Ok(StopSignals {
                terminate: signal(SignalKind::terminate())?,
                hang_up: signal(SignalKind::hangup())?,
            })
        }
        #[cfg(not(unix))]
        Ok(StopSignals {})
    }

    /// Waits for the next one and names it.
    async fn next(&mut self) -> &'static str {
        #[cfg(unix)]
        tokio::select! {
            _ = tokio::signal::ctrl_c() => "Ctrl-C",
            _ = self.terminate.recv() => "SIGTERM",
            _ = self.hang_up.recv() => "SIGHUP",
        }
        #[cfg(not(unix))]
        {
            let _ = tokio::signal::ctrl_c().await;
            "Ctrl-C"
        }
    }
}

/// Prints an error and returns the exit code.
pub fn report_error(e: &CliError) -> ExitCode {
    match e {
        // Rendered diagnostics carry their own `error:` headings.
        CliError::Graph(load) => eprintln!("{load}"),
        other => eprintln!("error: {other}"),
    }
    e.exit_code()
}

/// The whole CLI for a program that only adds node kinds.
#[derive(Debug, Parser)]
#[command(
    version,
    about = "segflow: dataflow graphs of sensor-processing nodes over Zenoh"
)]
pub struct Cli {
    #[command(flatten)]
    global: GlobalArgs,
    #[command(subcommand)]
    command: Command,
}

/// `main` for a program that brings its own registry.
pub fn main(registry: Registry) -> ExitCode {
    main_with(registry, Vec::new())
}

/// A command a program adds to the framework's (`segflow stats` over a dataset): its clap
/// definition, and what runs it with the parsed arguments.
pub struct Tool {
    /// The subcommand and its arguments.
    pub command: clap::Command,
    /// Runs it with the parsed arguments and the program's registry (so a command that runs
    /// graphs, such as `eval`, knows the program's own kinds).
    pub run: fn(&clap::ArgMatches, &Registry) -> Result<(), CliError>,
}

/// [`main`] with extra commands, listed in `--help` with the framework's.
pub fn main_with(mut registry: Registry, tools: Vec<Tool>) -> ExitCode {
    use clap::{CommandFactory, FromArgMatches};
    registry.register::<crate::external::External>();
    let command = tools
        .iter()
        .fold(Cli::command(), |c, tool| c.subcommand(tool.command.clone()));
    let matches = command.get_matches();
    init_logging(matches.get_count("verbose"));
    let tool = matches.subcommand().and_then(|(name, args)| {
        let tool = tools.iter().find(|t| t.command.get_name() == name)?;
        Some((tool, args))
    });
    let result = match tool {
        Some((tool, args)) => (tool.run)(args, &registry),
        None => match Cli::from_arg_matches(&matches) {
            Ok(cli) => execute(cli.command, &registry),
            Err(e) => e.exit(),
        },
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => report_error(&e),
    }
}

/// The `segflow nodes` listing.
pub fn catalogue(registry: &Registry) -> String {
    let width = registry.kinds().map(|k| k.kind.len()).max().unwrap_or(0);
    let mut out = String::new();
    for k in registry.kinds() {
        let _ = writeln!(out, "{:<width$}  {}", k.kind, k.summary);
    }
    let _ = writeln!(out, "\n`segflow nodes KIND` describes one kind.");
    out
}

/// The `segflow nodes KIND` page.
pub fn describe_kind(info: &KindInfo) -> String {
    let mut out = format!("{}\n  {}\n", info.kind, info.summary);
    out.push_str("\ninputs:\n");
    if info.inputs.is_empty() {
        out.push_str("  (none: a source)\n");
    }
    for p in info.inputs {
        let how = match (p.multiple, p.required) {
            (true, _) => "list",
            (false, true) => "required",
            (false, false) => "optional",
        };
        let _ = writeln!(
            out,
            "  {:<10} {:<16} {:<9} {}",
            p.name,
            p.accepts_text(),
            how,
            p.doc
        );
    }
    out.push_str("\noutputs:\n");
    if info.outputs_from_params {
        out.push_str("  (named by the node's parameters)\n");
    } else if info.outputs.is_empty() {
        out.push_str("  (none: a sink)\n");
    }
    for p in info.outputs {
        let _ = writeln!(out, "  {:<10} {:<16} {}", p.name, p.kind.name(), p.doc);
    }
    out.push_str("\nparameters:\n");
    if info.params.params.is_empty() {
        out.push_str("  (none)\n");
    }
    for p in &info.params.params {
        let default = p
            .default
            .as_ref()
            .map(|d| format!("default {d}"))
            .unwrap_or_else(|| "required".into());
        let range = p.range_text();
        let range = if range.is_empty() {
            String::new()
        } else {
            format!(", {range}")
        };
        let _ = writeln!(out, "  {} ({}; {default}{range})", p.name, p.type_name);
        for line in p.description.lines() {
            let _ = writeln!(out, "      {line}");
        }
    }
    out
}

/// The `segflow check` report.
pub fn describe_plan(graph: &Graph, deployment: &Deployment) -> String {
    let n_edges = deployment.edges.len();
    let mut out = format!(
        "graph `{}`: {} nodes, {n_edges} edges, {} machine{}: OK\n",
        graph.name,
        graph.nodes.len(),
        deployment.machines.len(),
        if deployment.machines.len() == 1 {
            ""
        } else {
            "s"
        }
    );
    if !graph.description.is_empty() {
        let _ = writeln!(out, "  {}", graph.description);
    }
    for m in &deployment.machines {
        let _ = writeln!(out, "\nmachine `{}`:", m.name);
        for n in &m.nodes {
            let params: Vec<String> = n.params.iter().map(|(k, v)| format!("{k} = {v}")).collect();
            let _ = writeln!(out, "  {} ({})", n.id, n.kind);
            if !params.is_empty() {
                let _ = writeln!(out, "      params: {}", params.join(", "));
            }
            for i in &n.inputs {
                let _ = writeln!(
                    out,
                    "      {} <- {} (queue {} {})",
                    i.port,
                    i.from,
                    i.queue_size,
                    i.queue_policy.name()
                );
            }
        }
    }
    out.push_str("\nkeys:\n");
    for e in &deployment.edges {
        let cross = if e.crosses_machines() {
            format!("  [{} -> {}]", e.from_machine, e.to_machine)
        } else {
            String::new()
        };
        let _ = writeln!(out, "  {}  {} -> {}{cross}", e.key, e.from, e.to);
    }
    out
}
