//! `kind = "external"`: any program run as a node. The runtime starts it, hands it its keys,
//! parameters and Zenoh settings as one JSON line on stdin ([`Handoff`]), restarts it by
//! policy and stops it at the end. The program speaks the wire format over Zenoh, so for the
//! rest of the graph it is just a node on another machine.

use std::collections::BTreeMap;
use std::io::Write;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use serde_json::Value as Json;

use crate::peers::{token_prefix, tokens_of};
use crate::runtime::StopSignal;
use segflow::graph::plan::{Deployment, PlannedNode};
use segflow::graph::spec::PeerLoss;
use segflow::message::MessageKind;
use segflow::node::{Node, NodeError};
use segflow::params::ParamError;
use segflow::registry::{BuildContext, DeclaredOutput, InputPort, NodeKind, OutputPort};

/// The kind name.
pub const KIND: &str = "external";

/// The version of the [`Handoff`] layout; a program should refuse one it does not know.
pub const HANDOFF_VERSION: u32 = 2;

/// When a program that failed is started again.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Restart {
    /// A failure fails the run (the graph's `on_peer_loss` applies to its consumers).
    #[default]
    Never,
    /// A non-zero exit starts it again, up to `max_restarts` times; meanwhile its consumers
    /// see a gap, whatever the graph's `on_peer_loss`.
    OnFailure,
}

/// Parameters of an `external` node.
#[derive(Debug, Clone, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ExternalParams {
    /// Program and arguments, e.g. `["python3", "examples/python/scale_node.py"]`; relative
    /// paths are taken from the directory `segflow run` was started in.
    pub command: Vec<String>,
    /// Output ports and what each carries, e.g. `{ out = "samples" }`; none makes it a sink.
    #[serde(default)]
    pub outputs: BTreeMap<String, MessageKind>,
    /// Passed to the program as they are (the `params` of its handoff).
    #[serde(default)]
    pub params: serde_json::Map<String, Json>,
    /// Whether a failed program is started again.
    #[serde(default)]
    pub restart: Restart,
    /// How many times `on_failure` starts it again before the run fails.
    #[serde(default = "default_max_restarts")]
    #[schemars(range(max = 1000))]
    pub max_restarts: u32,
    /// Seconds the program may take to finish after the graph is asked to stop before it is
    /// sent SIGTERM (and, 3 s later, SIGKILL). Sources get SIGTERM at once.
    #[serde(default = "default_stop_grace")]
    #[schemars(range(min = 0.0, max = 3600.0))]
    pub stop_grace_s: f64,
}

fn default_max_restarts() -> u32 {
    3
}

fn default_stop_grace() -> f64 {
    5.0
}

/// The validated parameters. Never driven in-process: the runtime recognises [`KIND`] and
/// supervises the program instead.
#[derive(Debug)]
pub struct External {
    /// What to run.
    pub params: ExternalParams,
}

impl Node for External {}

impl NodeKind for External {
    type Params = ExternalParams;
    const KIND: &'static str = KIND;
    const SUMMARY: &'static str = "Runs a program as a node; it speaks the wire format over Zenoh (see the README, `Nodes in other languages`).";
    const INPUTS: &'static [InputPort] = &[InputPort {
        name: "inputs",
        accepts: &[],
        multiple: true,
        required: false,
        doc: "producers, numbered in list order in the handoff",
    }];
    const OUTPUTS: &'static [OutputPort] = &[];
    const OUTPUTS_FROM_PARAMS: bool = true;

    fn build(params: ExternalParams, _ctx: &BuildContext) -> Result<Self, ParamError> {
        if params.command.first().is_none_or(|p| p.trim().is_empty()) {
            return Err(ParamError::field(
                "command",
                "must name a program, e.g. [\"python3\", \"my_node.py\"]",
            ));
        }
        if let Some(bad) = params
            .outputs
            .keys()
            .find(|p| p.is_empty() || !p.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'))
        {
            return Err(ParamError::field(
                "outputs",
                format!("output name `{bad}` must be letters, digits and `_`"),
            ));
        }
        Ok(External { params })
    }

    fn outputs_for(params: &ExternalParams) -> Option<Vec<DeclaredOutput>> {
        Some(
            params
                .outputs
                .iter()
                .map(|(port, kind)| DeclaredOutput {
                    port: port.clone(),
                    kind: *kind,
                })
                .collect(),
        )
    }
}

/// What the program reads from stdin: one JSON object on one line.
#[derive(Debug, Clone, Serialize)]
pub struct Handoff {
    /// [`HANDOFF_VERSION`].
    pub version: u32,
    /// Graph name.
    pub graph: String,
    /// This node's id.
    pub node: String,
    /// The node's `params` table.
    pub params: serde_json::Map<String, Json>,
    /// Inputs in input-number order.
    pub inputs: Vec<HandoffInput>,
    /// Outputs in port order.
    pub outputs: Vec<HandoffOutput>,
    /// The liveliness key to declare once every input is subscribed and every output with
    /// consumers is matched; the graph waits for it before sending.
    pub alive: String,
    /// A Zenoh configuration (JSON) that connects to this machine's runtime.
    pub zenoh: Json,
    /// How long to wait for consumers to subscribe, in seconds.
    pub wait_timeout_s: f64,
    /// 0 on the first start, then how many times it was started again. On a restart, an
    /// input whose producer is no longer alive has ended.
    pub restart: u32,
}

/// One input of a [`Handoff`].
#[derive(Debug, Clone, Serialize)]
pub struct HandoffInput {
    /// Port name.
    pub port: String,
    /// Producer as `node.port`.
    pub from: String,
    /// Key to subscribe to.
    pub key: String,
    /// What arrives.
    pub kind: MessageKind,
    /// The producer's liveliness key: when it goes before end-of-stream arrived, the producer
    /// was lost and the input has ended.
    pub producer_alive: String,
}

/// One output of a [`Handoff`].
#[derive(Debug, Clone, Serialize)]
pub struct HandoffOutput {
    /// Port name.
    pub port: String,
    /// What to send.
    pub kind: MessageKind,
    /// Key to publish on.
    pub key: String,
    /// Liveliness keys of the consuming nodes: after end-of-stream, keep running until they
    /// are gone (a liveliness change can overtake the last data on the wire).
    pub consumers: Vec<String>,
}

impl Handoff {
    /// The handoff of `node`, whose runtime listens on `endpoint`.
    pub fn of(
        deployment: &Deployment,
        node: &PlannedNode,
        params: &ExternalParams,
        endpoint: &str,
        wait: Duration,
    ) -> Handoff {
        let graph = &deployment.graph;
        Handoff {
            version: HANDOFF_VERSION,
            graph: graph.clone(),
            node: node.id.clone(),
            params: params.params.clone(),
            inputs: node
                .inputs
                .iter()
                .map(|i| HandoffInput {
                    port: i.port.clone(),
                    from: i.from.clone(),
                    key: i.key.clone(),
                    kind: i.kind,
                    producer_alive: tokens_of(graph, i.from.split('.').next().unwrap_or_default()),
                })
                .collect(),
            outputs: node
                .outputs
                .iter()
                .map(|o| {
                    let from = format!("{}.{}", node.id, o.port);
                    HandoffOutput {
                        port: o.port.clone(),
                        kind: o.kind,
                        key: o.key.clone(),
                        consumers: deployment
                            .edges
                            .iter()
                            .filter(|e| e.from == from)
                            .filter_map(|e| e.to.split('.').next())
                            .map(|consumer| tokens_of(graph, consumer))
                            .collect(),
                    }
                })
                .collect(),
            alive: token_prefix(graph, &node.id),
            zenoh: serde_json::json!({
                "mode": "client",
                "connect": { "endpoints": [endpoint] },
                "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
            }),
            wait_timeout_s: wait.as_secs_f64(),
            restart: 0,
        }
    }
}

/// The parameters of an external node of a deployment (checked, so they parse).
pub fn params_of(node: &PlannedNode) -> Result<ExternalParams, ParamError> {
    segflow::params::deserialize::<ExternalParams>(node.params.clone())
}

/// What the consumers of `node` do when it vanishes: wait for it if it will be restarted.
pub fn loss_policy(node: Option<&PlannedNode>, graph_policy: PeerLoss) -> PeerLoss {
    match node.filter(|n| n.kind == KIND).map(params_of) {
        Some(Ok(p)) if p.restart == Restart::OnFailure => PeerLoss::Wait,
        _ => graph_policy,
    }
}

/// How one start of the program ended.
enum Ended {
    Exited(ExitStatus),
    /// The graph stopped and the program was told to (or killed).
    Stopped,
}

fn describe(command: &[String]) -> String {
    command.join(" ")
}

fn start(id: &str, command: &[String], handoff: &str) -> Result<Child, NodeError> {
    let mut cmd = Command::new(&command[0]);
    cmd.args(&command[1..])
        .stdin(Stdio::piped())
        .env("SEGFLOW_NODE", id);
    #[cfg(unix)]
    {
        use std::os::unix::process::CommandExt;
        // Its own process group: a Ctrl-C at the terminal reaches the runtime only, which
        // then stops the program in order.
        cmd.process_group(0);
        #[cfg(target_os = "linux")]
        // SAFETY: prctl is async-signal-safe and touches only the child being set up.
        unsafe {
            // If the runtime dies without stopping it, the program is sent SIGTERM.
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                Ok(())
            });
        }
    }
    let mut child = cmd
        .spawn()
        .map_err(|e| anyhow::anyhow!("cannot start `{}`: {e}", describe(command)))?;
    if let Some(mut stdin) = child.stdin.take() {
        // A program that exits without reading its handoff fails on its own; its exit status
        // says more than a broken pipe here.
        let _ = stdin.write_all(handoff.as_bytes());
        let _ = stdin.write_all(b"\n");
    }
    Ok(child)
}

/// Asks the program to finish (SIGTERM); elsewhere than Unix the grace period ends in a kill.
fn terminate(child: &Child) {
    #[cfg(unix)]
    // SAFETY: kill(2) on the pid of a child we have not reaped yet.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
    }
    #[cfg(not(unix))]
    let _ = child;
}

/// Polls until the program exits; once `stop` is raised, gives it `grace`, then SIGTERM,
/// then SIGKILL.
fn wait(child: &mut Child, stop: &StopSignal, grace: Duration) -> Result<Ended, NodeError> {
    let mut stop_seen: Option<Instant> = None;
    let mut termed = false;
    loop {
        if let Some(status) = child.try_wait()? {
            return Ok(if stop_seen.is_some() {
                Ended::Stopped
            } else {
                Ended::Exited(status)
            });
        }
        if stop.is_requested() {
            let since = *stop_seen.get_or_insert_with(Instant::now);
            if !termed && since.elapsed() >= grace {
                terminate(child);
                termed = true;
            }
            if since.elapsed() >= grace + Duration::from_secs(3) {
                child.kill()?;
                child.wait()?;
                return Ok(Ended::Stopped);
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Runs the program of node `id` until it finishes, restarting it by policy. Blocks.
pub(crate) fn supervise(
    id: &str,
    params: &ExternalParams,
    is_source: bool,
    mut handoff: Handoff,
    stop: &StopSignal,
) -> Result<(), NodeError> {
    let grace = if is_source {
        Duration::ZERO
    } else {
        Duration::from_secs_f64(params.stop_grace_s)
    };
    let mut restarts = 0;
    loop {
        handoff.restart = restarts;
        let mut child = start(id, &params.command, &serde_json::to_string(&handoff)?)?;
        let status = match wait(&mut child, stop, grace)? {
            Ended::Stopped => return Ok(()),
            Ended::Exited(status) if status.success() => return Ok(()),
            Ended::Exited(status) => status,
        };
        if params.restart == Restart::OnFailure && restarts < params.max_restarts {
            restarts += 1;
            let backoff = Duration::from_millis(200 << restarts.min(5));
            tracing::warn!(
                "node `{id}`: `{}` exited with {status}; starting it again in {backoff:?} ({restarts} of {} restarts)",
                describe(&params.command),
                params.max_restarts
            );
            let until = Instant::now() + backoff;
            while Instant::now() < until {
                if stop.is_requested() {
                    return Ok(());
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            continue;
        }
        let after = if restarts > 0 {
            format!(" (after {restarts} restarts)")
        } else {
            String::new()
        };
        return Err(anyhow::anyhow!(
            "`{}` exited with {status}{after}",
            describe(&params.command)
        ));
    }
}
