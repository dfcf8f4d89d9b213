//! The framework's commands (`run`, `check`, `nodes`, `graph`), reusable by any program that
//! brings its own registry: a third-party binary gets the same CLI for its own kinds.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand, ValueEnum};

use crate::runtime::{self, LocalEdges, RunOptions, StopSignal};
use crate::{status, topic};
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
    /// List every node of a running graph, alive or missing, and what each edge carries now
    /// (its rate, queue and drops).
    Status {
        #[command(flatten)]
        graph: GraphArgs,
        #[command(flatten)]
        reach: ReachArgs,
        /// Seconds between the two looks the edges' rates are measured over.
        #[arg(long, value_name = "SECONDS", default_value_t = 1.0)]
        interval: f64,
    },
    /// The outputs of a graph (`list`), and what flows on one while the graph runs (`echo`,
    /// `hz`); read-only, from another terminal or machine.
    Topic {
        #[command(subcommand)]
        action: TopicAction,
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

/// How a tool reaches a running graph: the Unix sockets of the graph's machines on this
/// computer, and by default every endpoint the graph's machines listen on or connect to.
#[derive(Debug, Clone, Args)]
pub struct ReachArgs {
    /// Connect with this machine's `[zenoh]` settings (without its listeners; with its
    /// certificates when it has `tls`, needed then unless the graph runs on this computer)
    /// instead of to every endpoint of the graph.
    #[arg(long)]
    pub machine: Option<String>,
    /// Extra endpoint to connect to, e.g. tcp/192.168.1.20:7447. Repeatable.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Seconds to wait for answers.
    #[arg(long, value_name = "SECONDS", default_value_t = 1.0)]
    pub timeout: f64,
}

/// What `segflow topic` does.
#[derive(Debug, Subcommand)]
pub enum TopicAction {
    /// Every output of the graph: what it carries, its Zenoh key, its consumers, and whether
    /// its node is running.
    List {
        #[command(flatten)]
        graph: GraphArgs,
        #[command(flatten)]
        reach: ReachArgs,
    },
    /// Print what arrives on one output: a line per sample or event, until its end-of-stream.
    Echo {
        #[command(flatten)]
        graph: GraphArgs,
        /// The output, as `node.port` or its Zenoh key.
        edge: String,
        #[command(flatten)]
        reach: ReachArgs,
        /// One JSON object per sample or event instead, as `sink.jsonl` writes them.
        #[arg(long)]
        json: bool,
        /// Stop after this many messages (batches of samples, or events).
        #[arg(long, value_name = "N")]
        count: Option<u64>,
        /// Stop after this many seconds.
        #[arg(long, value_name = "SECONDS")]
        duration: Option<f64>,
    },
    /// Print the rate of one output every window: messages and samples (or events) per second
    /// and the spread of the time between messages.
    Hz {
        #[command(flatten)]
        graph: GraphArgs,
        /// The output, as `node.port` or its Zenoh key.
        edge: String,
        #[command(flatten)]
        reach: ReachArgs,
        /// Seconds per line.
        #[arg(long, value_name = "SECONDS", default_value_t = 1.0)]
        window: f64,
        /// Stop after this many seconds.
        #[arg(long, value_name = "SECONDS")]
        duration: Option<f64>,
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
    // A Unix socket link that fails is a run of this computer that has just ended: Zenoh's
    // retries would only repeat it.
    let default = match verbose {
        0 => "warn,zenoh_link_unixsock_stream=error",
        1 => "info,zenoh=warn,zenoh_link_unixsock_stream=error",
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
                // A bar only where somebody watches: never into a log file.
                progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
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
            reach,
            interval,
        } => show_status(&graph, registry, &reach, interval),
        Command::Topic { action } => topic_command(action, registry),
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
pub(crate) fn seconds(option: &str, value: f64) -> Result<std::time::Duration, CliError> {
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

/// `segflow status`: asks the graph's machines which of its nodes are running and what their
/// edges carry.
fn show_status(
    graph: &GraphArgs,
    registry: &Registry,
    reach: &ReachArgs,
    interval: f64,
) -> Result<(), CliError> {
    let checked = graph.load(registry)?;
    let interval = seconds("--interval", interval)?;
    let timeout = seconds("--timeout", reach.timeout)?;
    let settings = reach_settings(&checked, reach)?;
    let seen = tokio_runtime()?.block_on(status::look(
        &checked.name,
        reach.machine.as_deref().unwrap_or("status"),
        &settings,
        graph.zenoh_config.as_deref(),
        timeout,
        interval,
    ))?;
    print!("{}", status::describe(&checked, &seen));
    if checked.nodes.iter().all(|n| seen.alive.contains(&n.id)) {
        Ok(())
    } else {
        Err(CliError::Other(anyhow::anyhow!(
            "some nodes of `{}` are not running",
            checked.name
        )))
    }
}

/// The Zenoh settings a tool connects with: the sockets of the graph's machines running on this
/// computer, and for the others `--machine`'s settings without its listeners, or by default
/// every specific endpoint the graph's machines listen on or connect to. A machine reached by
/// its socket is not also reached over the network: Zenoh keeps one link per peer, and two
/// racing could leave none.
pub(crate) fn reach_settings(checked: &Graph, reach: &ReachArgs) -> Result<toml::Table, CliError> {
    let local = crate::local::running_endpoints(&checked.name);
    let uses_tls = checked
        .zenoh
        .values()
        .any(|t| t.get(graph::tls::KEY).is_some());
    let mut settings = match &reach.machine {
        Some(m) => checked
            .zenoh
            .get(m)
            .and_then(toml::Value::as_table)
            .cloned()
            .ok_or_else(|| CliError::Usage(format!("the graph has no [zenoh.{m}] table")))?,
        None if uses_tls && local.is_empty() => {
            return Err(CliError::Usage(
                "the graph's links take only peers with its certificates, and none of its \
                 machines runs on this computer: pass --machine NAME to connect with that \
                 machine's certificate"
                    .into(),
            ));
        }
        None => toml::Table::new(),
    };
    settings.remove("listen");
    let listens_of = |machine: &str| {
        let table = checked.zenoh.get(machine).and_then(toml::Value::as_table);
        graph::links::Endpoints::of(table).listen
    };
    let here: Vec<String> = local
        .iter()
        .flat_map(|(machine, _)| listens_of(machine))
        .collect();
    let mut network: Vec<String> = reach.connect.clone();
    match &reach.machine {
        Some(_) => network.extend(graph::links::Endpoints::of(Some(&settings)).connect),
        None if !uses_tls => {
            for table in checked.zenoh.values().filter_map(toml::Value::as_table) {
                let e = graph::links::Endpoints::of(Some(table));
                let specific = e
                    .listen
                    .into_iter()
                    .filter(|l| !l.contains("0.0.0.0") && !l.contains("[::]"));
                network.extend(specific.chain(e.connect));
            }
        }
        None => {}
    }
    let mut endpoints: Vec<String> = network
        .into_iter()
        .filter(|e| !here.iter().any(|l| reaches(e, l)))
        .collect();
    endpoints.extend(local.into_iter().map(|(_, endpoint)| endpoint));
    endpoints.sort();
    endpoints.dedup();
    settings.remove("connect");
    if !endpoints.is_empty() {
        settings.insert(
            "connect".into(),
            toml::Value::Array(endpoints.into_iter().map(Into::into).collect()),
        );
    }
    Ok(settings)
}

/// Whether connecting to `endpoint` reaches the listener `listen`: the same endpoint, or the
/// same protocol and port of a wildcard listener.
fn reaches(endpoint: &str, listen: &str) -> bool {
    if endpoint == listen {
        return true;
    }
    let wildcard = listen.contains("0.0.0.0") || listen.contains("[::]");
    let scheme_port = |e: &str| {
        let (scheme, rest) = e.split_once('/')?;
        Some((scheme.to_owned(), rest.rsplit_once(':')?.1.to_owned()))
    };
    wildcard && scheme_port(endpoint).is_some() && scheme_port(endpoint) == scheme_port(listen)
}

/// `segflow topic list | echo | hz`.
fn topic_command(action: TopicAction, registry: &Registry) -> Result<(), CliError> {
    let (graph, reach) = match &action {
        TopicAction::List { graph, reach }
        | TopicAction::Echo { graph, reach, .. }
        | TopicAction::Hz { graph, reach, .. } => (graph, reach),
    };
    let checked = graph.load(registry)?;
    let deployment = graph::plan::plan(&checked);
    let topics = topic::topics(&deployment);
    let timeout = seconds("--timeout", reach.timeout)?;
    let settings = reach_settings(&checked, reach)?;
    let machine = reach.machine.as_deref().unwrap_or("topic");
    let config =
        crate::transport::session_config(machine, &settings, graph.zenoh_config.as_deref())?;
    let limit = |option: &str, value: Option<f64>| value.map(|v| seconds(option, v)).transpose();
    tokio_runtime()?.block_on(async {
        let session = zenoh::open(config)
            .await
            .map_err(|e| anyhow::anyhow!("cannot open a Zenoh session: {e}"))?;
        let result = match action {
            TopicAction::List { .. } => {
                tokio::time::sleep(timeout / 2).await;
                let alive = status::alive_nodes(&session, &checked.name, timeout).await?;
                println!("graph `{}`:", checked.name);
                print!("{}", topic::describe(&topics, |n| alive.contains(n)));
                Ok(())
            }
            TopicAction::Echo {
                edge,
                json,
                count,
                duration,
                ..
            } => {
                let topic = topic::find(&topics, &edge).map_err(CliError::Usage)?;
                let until = deadline(limit("--duration", duration)?);
                let mut tap = topic::Tap::open(&session, &topic.key).await?;
                say_if_idle(&session, &checked.name, topic, timeout).await?;
                let mut seen = 0;
                while count.is_none_or(|n| seen < n) {
                    let Some(arrived) = next_or_stop(&mut tap, until).await else {
                        break;
                    };
                    let msg = arrived.map_err(|e| CliError::Other(anyhow::anyhow!(e)))?;
                    seen += 1;
                    if json {
                        for object in segflow::message::to_json(&msg) {
                            println!("{object}");
                        }
                    } else {
                        print!("{}", topic::as_text(&msg));
                    }
                    if matches!(msg.body, segflow::message::Body::EndOfStream) {
                        break;
                    }
                }
                Ok(())
            }
            TopicAction::Hz {
                edge,
                window,
                duration,
                ..
            } => {
                let topic = topic::find(&topics, &edge).map_err(CliError::Usage)?;
                let window = seconds("--window", window)?;
                let until = deadline(limit("--duration", duration)?);
                let mut tap = topic::Tap::open(&session, &topic.key).await?;
                say_if_idle(&session, &checked.name, topic, timeout).await?;
                let mut rate = topic::Rate::default();
                let mut started = std::time::Instant::now();
                let mut ended = false;
                while !ended && std::time::Instant::now() < until {
                    let line_due = (started + window).min(until);
                    while let Some(arrived) = next_or_stop(&mut tap, line_due).await {
                        let msg = arrived.map_err(|e| CliError::Other(anyhow::anyhow!(e)))?;
                        rate.count(&msg, std::time::Instant::now());
                        if matches!(msg.body, segflow::message::Body::EndOfStream) {
                            ended = true;
                            break;
                        }
                    }
                    let now = std::time::Instant::now();
                    println!(
                        "{}",
                        rate.report(now.duration_since(started), topic.kind.unit())
                    );
                    started = now;
                }
                Ok(())
            }
        };
        let _ = session.close().await;
        result
    })
}

/// Tells on stderr when the producer of `topic` is not running, so that waiting for it is not
/// mistaken for a quiet edge.
async fn say_if_idle(
    session: &zenoh::Session,
    graph: &str,
    topic: &topic::Topic,
    timeout: std::time::Duration,
) -> anyhow::Result<()> {
    tokio::time::sleep(timeout / 2).await;
    let node = topic.name.split('.').next().unwrap_or_default();
    if !status::alive_nodes(session, graph, timeout)
        .await?
        .contains(node)
    {
        eprintln!(
            "`{node}` of graph `{graph}` is not running (or not reachable from here); \
             waiting for it"
        );
    }
    Ok(())
}

/// When a tool given `--duration` stops (or, without one, a time that never comes).
fn deadline(duration: Option<std::time::Duration>) -> std::time::Instant {
    let far = std::time::Duration::from_secs(10 * 365 * 24 * 3600);
    std::time::Instant::now() + duration.unwrap_or(far)
}

/// The next message of `tap`, or `None` at `until` or on Ctrl-C.
async fn next_or_stop(
    tap: &mut topic::Tap,
    until: std::time::Instant,
) -> Option<Result<segflow::message::Message, String>> {
    tokio::select! {
        arrived = tap.next(until) => arrived,
        _ = tokio::signal::ctrl_c() => None,
    }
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

#[cfg(test)]
mod tests {
    use super::reaches;

    #[test]
    fn a_wildcard_listener_is_reached_by_any_address_on_its_port() {
        assert!(reaches("tcp/127.0.0.1:7447", "tcp/127.0.0.1:7447"));
        assert!(reaches("tcp/192.168.1.20:7447", "tcp/0.0.0.0:7447"));
        assert!(reaches("tcp/[fe80::1]:7447", "tcp/[::]:7447"));
        assert!(!reaches("tcp/192.168.1.20:7448", "tcp/0.0.0.0:7447"));
        assert!(!reaches("tls/192.168.1.20:7447", "tcp/0.0.0.0:7447"));
        assert!(!reaches("tcp/192.168.1.20:7447", "tcp/192.168.1.21:7447"));
    }
}
