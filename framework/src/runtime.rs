//! Runs one machine's share of a [`Deployment`]: every edge is a Zenoh key, every node a
//! blocking tokio task (its own thread, so long computations and device reads stall nothing
//! else), every input a bounded queue with its policy.

use std::fmt;
use std::panic::AssertUnwindSafe;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use zenoh::Wait;
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;

use crate::graph::plan::{Congestion, Deployment, PlannedInput};
use crate::graph::spec::QueuePolicy;
use crate::message::Body;
use crate::node::{Flow, Node, NodeError, Outputs, Publish};
use crate::registry::{BuildContext, Registry};
use crate::wire::Decoder;

/// Asks the sources to stop; the rest of the graph then drains and flushes.
#[derive(Debug, Clone, Default)]
pub struct StopSignal(Arc<AtomicBool>);

impl StopSignal {
    /// A signal not yet raised.
    pub fn new() -> Self {
        Self::default()
    }
    /// Raises it.
    pub fn request(&self) {
        self.0.store(true, Ordering::SeqCst);
    }
    /// Whether it was raised.
    pub fn is_requested(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// How to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The machine whose nodes run here.
    pub machine: String,
    /// A Zenoh JSON5 configuration file replacing the hermetic defaults.
    pub zenoh_config: Option<PathBuf>,
    /// Raised on Ctrl-C.
    pub stop: StopSignal,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            machine: crate::graph::DEFAULT_MACHINE.to_owned(),
            zenoh_config: None,
            stop: StopSignal::new(),
        }
    }
}

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// `--machine` names a machine with no nodes.
    #[error("no node runs on machine `{machine}`; the graph's machines are: {known}")]
    UnknownMachine {
        /// The name asked for.
        machine: String,
        /// The names the graph has.
        known: String,
    },
    /// A node could not be built from its parameters.
    #[error("node `{node}` ({kind}): {message}")]
    Build {
        /// Node id.
        node: String,
        /// Kind.
        kind: String,
        /// The parameter error.
        message: String,
    },
    /// A node failed while running.
    #[error("node `{node}` ({kind}) failed: {cause:#}")]
    Node {
        /// Node id.
        node: String,
        /// Kind.
        kind: String,
        /// What went wrong.
        cause: NodeError,
    },
    /// Zenoh could not be set up.
    #[error("Zenoh: {0:#}")]
    Transport(anyhow::Error),
}

/// Counters of one edge, at its consumer.
#[derive(Debug, Default)]
struct EdgeStats {
    messages: AtomicU64,
    samples: AtomicU64,
    dropped: AtomicU64,
}

/// What one edge carried.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct EdgeReport {
    /// Producer `node.port`.
    pub from: String,
    /// Consumer `node.port`.
    pub to: String,
    /// Messages delivered to the consumer.
    pub messages: u64,
    /// Samples in those messages.
    pub samples: u64,
    /// Messages dropped by a `drop_oldest` queue.
    pub dropped: u64,
}

/// The end-of-run summary.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RunReport {
    /// Graph name.
    pub graph: String,
    /// Machine run.
    pub machine: String,
    /// Wall time from start-up to the last sink finishing.
    pub wall: Duration,
    /// Every edge consumed on this machine.
    pub edges: Vec<EdgeReport>,
    /// `(node id, summary line)` of nodes that report one (sinks say where they wrote).
    pub summaries: Vec<(String, String)>,
    /// Whether the run was stopped by a stop request rather than by its sources ending.
    pub stopped: bool,
}

impl RunReport {
    /// Total messages dropped on this machine.
    pub fn dropped(&self) -> u64 {
        self.edges.iter().map(|e| e.dropped).sum()
    }
}

impl fmt::Display for RunReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let how = if self.stopped { "stopped" } else { "finished" };
        writeln!(
            f,
            "graph `{}` {how} in {:.1} ms",
            self.graph,
            self.wall.as_secs_f64() * 1e3
        )?;
        let width = self
            .edges
            .iter()
            .map(|e| e.from.len() + e.to.len() + 4)
            .max()
            .unwrap_or(0);
        for e in &self.edges {
            let name = format!("{} -> {}", e.from, e.to);
            writeln!(
                f,
                "  {name:<width$}  {} samples in {} messages, {} dropped",
                e.samples, e.messages, e.dropped
            )?;
        }
        for (node, line) in &self.summaries {
            writeln!(f, "  {node}: {line}")?;
        }
        if self.dropped() > 0 {
            writeln!(
                f,
                "  warning: {} messages were dropped by drop_oldest queues",
                self.dropped()
            )?;
        }
        Ok(())
    }
}

struct ZenohPublisher(zenoh::pubsub::Publisher<'static>);

impl Publish for ZenohPublisher {
    fn publish(&mut self, payload: Vec<u8>) -> Result<(), NodeError> {
        self.0
            .put(payload)
            .wait()
            .map_err(|e| anyhow::anyhow!("Zenoh put on {}: {e}", self.0.key_expr()))
    }
}

struct InputQueue {
    rx: flume::Receiver<Sample>,
    stats: Arc<EdgeStats>,
    decoder: Decoder,
    ended: bool,
    from: String,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

async fn declare_input(
    session: &zenoh::Session,
    input: &PlannedInput,
) -> anyhow::Result<InputQueue> {
    let (tx, rx) = flume::bounded::<Sample>(input.queue_size);
    let stats = Arc::new(EdgeStats::default());
    let callback_stats = stats.clone();
    // Only a drop_oldest queue keeps a receiver in the callback (to drop from); a block queue
    // must not, so that a consumer that has gone away unblocks its producer.
    let oldest = (input.queue_policy == QueuePolicy::DropOldest).then(|| rx.clone());
    let subscriber = session
        .declare_subscriber(input.key.clone())
        .callback(move |sample: Sample| match &oldest {
            // Blocking here backpressures the producer (local) or the link (remote).
            None => {
                let _ = tx.send(sample);
            }
            Some(oldest) => {
                let mut sample = sample;
                loop {
                    match tx.try_send(sample) {
                        Ok(()) | Err(flume::TrySendError::Disconnected(_)) => break,
                        Err(flume::TrySendError::Full(s)) => {
                            // End-of-stream is last on its edge, so what is dropped is data.
                            if oldest.try_recv().is_ok() {
                                callback_stats.dropped.fetch_add(1, Ordering::Relaxed);
                            }
                            sample = s;
                        }
                    }
                }
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("cannot subscribe to {}: {e}", input.key))?;
    Ok(InputQueue {
        rx,
        stats,
        decoder: Decoder::new(),
        ended: false,
        from: input.from.clone(),
        _subscriber: subscriber,
    })
}

/// The next payload from any input that has not ended; `None` once all have.
fn next_input(inputs: &mut [InputQueue]) -> Option<(usize, Sample)> {
    loop {
        let live: Vec<usize> = (0..inputs.len()).filter(|i| !inputs[*i].ended).collect();
        let received = match live.as_slice() {
            [] => return None,
            [only] => (*only, inputs[*only].rx.recv()),
            many => {
                let mut selector = flume::Selector::new();
                for &i in many {
                    selector = selector.recv(&inputs[i].rx, move |r| (i, r));
                }
                selector.wait()
            }
        };
        match received {
            (i, Ok(sample)) => return Some((i, sample)),
            // The subscription is gone: nothing more can arrive on it.
            (i, Err(_)) => inputs[i].ended = true,
        }
    }
}

fn check_sent(out: &mut Outputs) -> Result<(), NodeError> {
    out.take_error().map_or(Ok(()), Err)
}

fn drive(
    node: &mut dyn Node,
    out: &mut Outputs,
    inputs: &mut [InputQueue],
    stop: &StopSignal,
    is_source: bool,
) -> Result<(), NodeError> {
    node.start(out)?;
    check_sent(out)?;
    if is_source {
        while !stop.is_requested() {
            let flow = node.produce(out)?;
            check_sent(out)?;
            if flow == Flow::Finished {
                break;
            }
        }
    } else {
        while let Some((i, sample)) = next_input(inputs) {
            let input = &mut inputs[i];
            let msg = input
                .decoder
                .decode(&sample.payload().to_bytes())
                .map_err(|e| anyhow::anyhow!("malformed message from `{}`: {e}", input.from))?;
            input.stats.messages.fetch_add(1, Ordering::Relaxed);
            match &msg.body {
                Body::EndOfStream => {
                    input.ended = true;
                    continue;
                }
                Body::Samples(s) => {
                    input
                        .stats
                        .samples
                        .fetch_add(s.len() as u64, Ordering::Relaxed);
                }
                _ => {}
            }
            node.process(i, msg, out)?;
            check_sent(out)?;
        }
    }
    node.finish(out)?;
    check_sent(out)
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into())
}

struct NodeOutcome {
    id: String,
    kind: String,
    result: Result<(), NodeError>,
    summary: Option<String>,
}

/// Runs `options.machine`'s nodes until every one has finished.
pub async fn run(
    deployment: &Deployment,
    registry: &Registry,
    options: RunOptions,
) -> Result<RunReport, RunError> {
    let started = Instant::now();
    let plan = deployment
        .machine(&options.machine)
        .ok_or_else(|| RunError::UnknownMachine {
            machine: options.machine.clone(),
            known: deployment.machine_names().join(", "),
        })?;
    let config = crate::transport::session_config(&plan.zenoh, options.zenoh_config.as_deref())
        .map_err(RunError::Transport)?;
    let session = zenoh::open(config)
        .await
        .map_err(|e| RunError::Transport(anyhow::anyhow!("cannot open a session: {e}")))?;

    let mut prepared = Vec::new();
    let mut edges = Vec::new();
    for planned in &plan.nodes {
        let info = registry.get(&planned.kind).ok_or_else(|| RunError::Build {
            node: planned.id.clone(),
            kind: planned.kind.clone(),
            message: "kind is not registered in this program".into(),
        })?;
        let ctx = BuildContext {
            node_id: planned.id.clone(),
            graph: deployment.graph.clone(),
            inputs: planned.inputs.iter().map(|i| i.kind).collect(),
        };
        let node = info
            .build(planned.params.clone(), &ctx)
            .map_err(|e| RunError::Build {
                node: planned.id.clone(),
                kind: planned.kind.clone(),
                message: e.message,
            })?;
        let mut publishers: Vec<Box<dyn Publish>> = Vec::new();
        for o in &planned.outputs {
            let congestion = match o.congestion {
                Congestion::Block => CongestionControl::Block,
                Congestion::Drop => CongestionControl::Drop,
            };
            let publisher = session
                .declare_publisher(o.key.clone())
                .congestion_control(congestion)
                .await
                .map_err(|e| {
                    RunError::Transport(anyhow::anyhow!("cannot publish on {}: {e}", o.key))
                })?;
            publishers.push(Box::new(ZenohPublisher(publisher)));
        }
        let mut inputs = Vec::new();
        for i in &planned.inputs {
            let queue = declare_input(&session, i)
                .await
                .map_err(RunError::Transport)?;
            edges.push((
                i.from.clone(),
                format!("{}.{}", planned.id, i.port),
                queue.stats.clone(),
            ));
            inputs.push(queue);
        }
        let out = Outputs::publishing(info.outputs, publishers);
        prepared.push((
            planned.id.clone(),
            info.kind,
            info.is_source(),
            node,
            out,
            inputs,
        ));
    }

    // Every subscriber exists before any node starts, so nothing sent is missed. A failing
    // node raises the stop signal too, so the sources end and the rest of the graph drains.
    let mut handles = Vec::new();
    for (id, kind, is_source, mut node, mut out, mut inputs) in prepared {
        let stop = options.stop.clone();
        handles.push(tokio::task::spawn_blocking(move || {
            let result = std::panic::catch_unwind(AssertUnwindSafe(|| {
                drive(node.as_mut(), &mut out, &mut inputs, &stop, is_source)
            }))
            .unwrap_or_else(|p| Err(anyhow::anyhow!("panicked: {}", panic_message(p.as_ref()))));
            if result.is_err() {
                stop.request();
            }
            // Downstream nodes finish and flush even when this one failed.
            out.end_all();
            NodeOutcome {
                id,
                kind: kind.to_owned(),
                result,
                summary: node.summary(),
            }
        }));
    }
    let mut outcomes = Vec::new();
    for h in handles {
        match h.await {
            Ok(o) => outcomes.push(o),
            Err(e) => tracing::error!("a node task could not be joined: {e}"),
        }
    }
    let _ = session.close().await;

    let mut first_error = None;
    let mut summaries = Vec::new();
    for o in outcomes {
        if let Some(s) = o.summary {
            summaries.push((o.id.clone(), s));
        }
        if let Err(cause) = o.result {
            tracing::error!("node `{}` ({}) failed: {cause:#}", o.id, o.kind);
            first_error.get_or_insert(RunError::Node {
                node: o.id,
                kind: o.kind,
                cause,
            });
        }
    }
    if let Some(e) = first_error {
        return Err(e);
    }
    Ok(RunReport {
        graph: deployment.graph.clone(),
        machine: options.machine,
        wall: started.elapsed(),
        edges: edges
            .into_iter()
            .map(|(from, to, s)| EdgeReport {
                from,
                to,
                messages: s.messages.load(Ordering::Relaxed),
                samples: s.samples.load(Ordering::Relaxed),
                dropped: s.dropped.load(Ordering::Relaxed),
            })
            .collect(),
        summaries,
        stopped: options.stop.is_requested(),
    })
}
