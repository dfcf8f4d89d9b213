//! Runs one machine's share of a [`Deployment`]: every edge is a Zenoh key, every node a
//! blocking tokio task (its own thread, so long computations and device reads stall nothing
//! else), every input a bounded queue with its policy.

use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet};
use std::fmt;
use std::panic::AssertUnwindSafe;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use zenoh::Wait;
use zenoh::qos::CongestionControl;
use zenoh::sample::{Sample, SourceInfo, SourceSn};

pub use segflow::node::StopSignal;

use crate::bus::ZenohBus;
use crate::external::{self, Handoff};
use crate::local::LocalSocket;
use crate::lock;
use crate::peers::{
    Inject, InputLink, Peers, Remote, Senders, status_key, supervisor_key, token_key,
};
use crate::progress;
use crate::status::{EdgeStatus, MachineStatus};
use segflow::bus::BusHandle;
use segflow::graph::links::Endpoints;
use segflow::graph::plan::{Congestion, Deployment, PlannedInput, PlannedNode, PlannedOutput};
use segflow::graph::spec::{PeerLoss, QueuePolicy};
use segflow::message::{Body, Message, MessageKind};
use segflow::node::{Flow, Node, NodeError, Outputs, Publish};
use segflow::registry::{BuildContext, DeclaredOutput, Registry};
use segflow::wire::{self, Decoder};

/// How edges between two nodes of the same process travel. Both behave identically (same
/// queues, order, end-of-stream and counters); `direct` skips encoding and copying.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LocalEdges {
    /// Hand the message object to the consumer's queue. The output is still published on its
    /// Zenoh key whenever a subscriber outside the process listens.
    #[default]
    Direct,
    /// Encode and send through Zenoh like an edge between machines (for debugging and for
    /// measuring the transport).
    Zenoh,
}

/// The machine name that runs the whole graph in one process.
pub const ALL_MACHINES: &str = "*";

/// How to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The machine whose nodes run here; [`ALL_MACHINES`] runs every node of the graph in
    /// this process with the hermetic Zenoh defaults.
    pub machine: String,
    /// A Zenoh JSON5 configuration file replacing the hermetic defaults.
    pub zenoh_config: Option<PathBuf>,
    /// Raised on Ctrl-C.
    pub stop: StopSignal,
    /// How same-process edges travel.
    pub local_edges: LocalEdges,
    /// How long to wait at start-up for the nodes on other machines this one exchanges data
    /// with.
    pub peer_timeout: Duration,
    /// Draw a progress bar on stderr (the CLI sets it when stderr is a terminal).
    pub progress: bool,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            machine: segflow::graph::DEFAULT_MACHINE.to_owned(),
            zenoh_config: None,
            stop: StopSignal::new(),
            local_edges: LocalEdges::default(),
            peer_timeout: Duration::from_secs(30),
            progress: false,
        }
    }
}

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// `--machine` names a machine with no nodes.
    #[error(
        "no node runs on machine `{machine}`; the graph's machines are: {known} (--machine NAME runs one of them, --machine '*' the whole graph in this process)"
    )]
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
    #[error("node `{node}` ({kind}) failed: {cause:#}{}", done_before(done))]
    Node {
        /// Node id.
        node: String,
        /// Kind.
        kind: String,
        /// What went wrong.
        cause: NodeError,
        /// Each node's summary when the run ended (what the sinks wrote, and where).
        done: Vec<(String, String)>,
    },
    /// Zenoh could not be set up.
    #[error("Zenoh: {0:#}")]
    Transport(anyhow::Error),
    /// Nodes on other machines never appeared.
    #[error(
        "gave up after {waited:.0?} waiting for nodes on other machines: {missing}. This machine (`{machine}`) {endpoints}. Start them (`segflow run GRAPH --machine NAME` on each) and check that the endpoints are reachable"
    )]
    PeersMissing {
        /// How long it waited.
        waited: Duration,
        /// `node` on `machine`, listed.
        missing: String,
        /// This machine.
        machine: String,
        /// What this machine listens on and connects to.
        endpoints: String,
    },
    /// Nodes on other machines vanished before finishing.
    #[error("lost {lost} before it finished; the rest of the graph was drained and flushed")]
    PeerLost {
        /// `node` on `machine`, listed.
        lost: String,
    },
}

fn list_nodes(nodes: &[(String, String)]) -> String {
    nodes
        .iter()
        .map(|(n, m)| format!("node `{n}` on machine `{m}`"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Counters of one edge, at its consumer.
#[derive(Debug, Default)]
struct EdgeStats {
    messages: AtomicU64,
    samples: AtomicU64,
    /// Change points, segments or cluster labels: what an event edge carries.
    events: AtomicU64,
    dropped: AtomicU64,
    /// Messages on the edge's key from a session that never ran its producer.
    refused: AtomicU64,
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
    /// What the edge carries.
    pub kind: MessageKind,
    /// Samples in those messages.
    pub samples: u64,
    /// Change points, segments or cluster labels in those messages.
    pub events: u64,
    /// Messages dropped by a `drop_oldest` queue.
    pub dropped: u64,
    /// Messages refused because they came from a session that never ran the producer.
    pub refused: u64,
}

impl EdgeReport {
    fn of(edge: CountedEdge) -> EdgeReport {
        let count = |c: &AtomicU64| c.load(Ordering::Relaxed);
        EdgeReport {
            from: edge.from,
            to: edge.to,
            kind: edge.kind,
            messages: count(&edge.stats.messages),
            samples: count(&edge.stats.samples),
            events: count(&edge.stats.events),
            dropped: count(&edge.stats.dropped),
            refused: count(&edge.stats.refused),
        }
    }

    /// (1000, "samples"), (11, "change points"): what was delivered, in the edge's own unit.
    fn carried(&self) -> (u64, &'static str) {
        let n = match self.kind {
            MessageKind::Samples => self.samples,
            _ => self.events,
        };
        (n, self.kind.unit())
    }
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

    /// Total messages refused on this machine for not coming from their producer's session.
    pub fn refused(&self) -> u64 {
        self.edges.iter().map(|e| e.refused).sum()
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
            let refused = match e.refused {
                0 => String::new(),
                n => format!(", {n} refused"),
            };
            writeln!(
                f,
                "  {name:<width$}  {} {} in {} messages, {} dropped{refused}",
                e.carried().0,
                e.carried().1,
                e.messages,
                e.dropped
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
        if self.refused() > 0 {
            writeln!(
                f,
                "  warning: {} messages were refused: they came from a Zenoh session that never \
                 ran their producer (another run of this graph on the network, or a forger)",
                self.refused()
            )?;
        }
        Ok(())
    }
}

/// What an input queue holds: a message handed over in-process, or a Zenoh sample to decode.
enum Delivery {
    /// The only consumer's copy, moved without an allocation.
    Owned(Message),
    /// One of several consumers' shared copy.
    Shared(Arc<Message>),
    Zenoh(Sample),
}

/// The producer side of one input queue, with the queue's policy.
#[derive(Clone)]
struct Queue {
    tx: flume::Sender<Delivery>,
    /// Only a drop_oldest queue keeps a receiver here (to drop from); a block queue must not,
    /// so that a consumer that has gone away unblocks its producer.
    oldest: Option<flume::Receiver<Delivery>>,
    stats: Arc<EdgeStats>,
}

impl Queue {
    fn depth(&self) -> QueueDepth {
        QueueDepth {
            queue: self.tx.downgrade(),
            capacity: self.tx.capacity().unwrap_or(usize::MAX),
        }
    }

    fn new(input: &PlannedInput) -> (Queue, flume::Receiver<Delivery>) {
        let (tx, rx) = flume::bounded(input.queue_size);
        let oldest = (input.queue_policy == QueuePolicy::DropOldest).then(|| rx.clone());
        let stats = Arc::new(EdgeStats::default());
        (Queue { tx, oldest, stats }, rx)
    }

    fn push(&self, item: Delivery) {
        match &self.oldest {
            // Blocking here backpressures the producer (in-process or local Zenoh) or the
            // link (remote).
            None => {
                let _ = self.tx.send(item);
            }
            Some(oldest) => {
                let mut item = item;
                loop {
                    match self.tx.try_send(item) {
                        Ok(()) | Err(flume::TrySendError::Disconnected(_)) => break,
                        Err(flume::TrySendError::Full(back)) => {
                            // End-of-stream is last on its edge, so what is dropped is data.
                            if oldest.try_recv().is_ok() {
                                self.stats.dropped.fetch_add(1, Ordering::Relaxed);
                            }
                            item = back;
                        }
                    }
                }
            }
        }
    }
}

impl Inject for Queue {
    fn inject(&self, msg: Message) {
        self.push(Delivery::Owned(msg));
    }
}

/// One output port: the queues of its consumers in this process, and its Zenoh key for
/// everyone else.
struct Edge {
    // Undeclared before its publisher.
    _matching: zenoh::matching::MatchingListener<()>,
    publisher: zenoh::pubsub::Publisher<'static>,
    /// Sequence number of the next message, sent with the publisher's id as its source, by
    /// which consumers tell the producer's messages from a stranger's.
    sent: SourceSn,
    /// Whether any Zenoh subscriber (another machine, a tool, a same-process consumer in
    /// `LocalEdges::Zenoh` mode) listens; nothing is encoded while none does.
    listened: Arc<AtomicBool>,
    direct: Vec<Queue>,
    /// Set once end-of-stream was sent, so a consumer that vanishes afterwards is not a loss.
    ended: Arc<AtomicBool>,
}

impl Publish for Edge {
    fn publish(&mut self, msg: Message) -> Result<(), NodeError> {
        let end = matches!(msg.body, Body::EndOfStream);
        if self.listened.load(Ordering::Acquire) {
            let bytes = wire::encode(&msg)?;
            let source = SourceInfo::new(self.publisher.id(), self.sent);
            self.sent = self.sent.wrapping_add(1);
            self.publisher
                .put(bytes)
                .source_info(source)
                .wait()
                .map_err(|e| anyhow::anyhow!("Zenoh put on {}: {e}", self.publisher.key_expr()))?;
        }
        match self.direct.as_slice() {
            [] => {}
            [only] => only.push(Delivery::Owned(msg)),
            many => {
                let shared = Arc::new(msg);
                for q in many {
                    q.push(Delivery::Shared(shared.clone()));
                }
            }
        }
        if end {
            self.ended.store(true, Ordering::Release);
        }
        Ok(())
    }
}

struct InputQueue {
    rx: flume::Receiver<Delivery>,
    stats: Arc<EdgeStats>,
    decoder: Decoder,
    ended: bool,
    from: String,
    _subscriber: Option<zenoh::pubsub::Subscriber<()>>,
}

impl InputQueue {
    /// An input filled in memory by a producer in this process.
    fn direct(rx: flume::Receiver<Delivery>, stats: Arc<EdgeStats>, from: &str) -> InputQueue {
        InputQueue {
            rx,
            stats,
            decoder: Decoder::new(),
            ended: false,
            from: from.to_owned(),
            _subscriber: None,
        }
    }

    /// The message, unwrapped without a copy when this queue holds the only reference.
    fn open(&mut self, delivery: Delivery) -> Result<Message, NodeError> {
        match delivery {
            Delivery::Owned(msg) => Ok(msg),
            Delivery::Shared(shared) => {
                Ok(Arc::try_unwrap(shared).unwrap_or_else(|s| (*s).clone()))
            }
            Delivery::Zenoh(sample) => self
                .decoder
                .decode(&sample.payload().to_bytes())
                .map_err(|e| anyhow::anyhow!("malformed message from `{}`: {e}", self.from)),
        }
    }
}

/// Subscribes an input to its producer's key; also returns the queue (to tell it about a lost
/// producer) and a flag raised when end-of-stream arrives. Only messages from a session that
/// has run the producer are taken; the rest are counted as refused.
async fn subscribe(
    session: &zenoh::Session,
    input: &PlannedInput,
    senders: Arc<Senders>,
) -> anyhow::Result<(InputQueue, Queue, Arc<AtomicBool>)> {
    let (queue, rx) = Queue::new(input);
    let stats = queue.stats.clone();
    let ended = Arc::new(AtomicBool::new(false));
    let (filler, flag) = (queue.clone(), ended.clone());
    let producer = input.from.split('.').next().unwrap_or_default().to_owned();
    let subscriber = session
        .declare_subscriber(input.key.clone())
        .callback(move |sample: Sample| {
            let source = sample.source_info().map(|s| s.source_id().zid());
            if !source.is_some_and(|zid| senders.ran(&producer, &zid)) {
                let seen = filler.stats.refused.fetch_add(1, Ordering::Relaxed);
                if seen == 0 {
                    tracing::warn!(
                        "refused a message on {} from {}: that session never ran `{producer}`",
                        sample.key_expr(),
                        source.map_or("an unnamed session".into(), |z| format!("session {z}"))
                    );
                }
                return;
            }
            // The header is enough; a large payload split over several buffers is not joined.
            let mut head = [0u8; wire::HEADER_LEN];
            let end = std::io::Read::read_exact(&mut sample.payload().reader(), &mut head).is_ok()
                && wire::is_end_of_stream(&head);
            filler.push(Delivery::Zenoh(sample));
            if end {
                flag.store(true, Ordering::Release);
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("cannot subscribe to {}: {e}", input.key))?;
    let input_queue = InputQueue {
        rx,
        stats,
        decoder: Decoder::new(),
        ended: false,
        from: input.from.clone(),
        _subscriber: Some(subscriber),
    };
    Ok((input_queue, queue, ended))
}

/// The next payload from any input that has not ended; `None` once all have.
fn next_input(inputs: &mut [InputQueue]) -> Option<(usize, Delivery)> {
    loop {
        let mut live = (0..inputs.len()).filter(|i| !inputs[*i].ended);
        let received = match (live.next(), live.next()) {
            (None, _) => return None,
            (Some(only), None) => (only, inputs[only].rx.recv()),
            _ => {
                let mut selector = flume::Selector::new();
                for (i, input) in inputs.iter().enumerate().filter(|(_, q)| !q.ended) {
                    selector = selector.recv(&input.rx, move |r| (i, r));
                }
                selector.wait()
            }
        };
        match received {
            (i, Ok(delivery)) => return Some((i, delivery)),
            // The subscription is gone: nothing more can arrive on it.
            (i, Err(_)) => inputs[i].ended = true,
        }
    }
}

fn check_sent(out: &mut Outputs) -> Result<(), NodeError> {
    out.take_error().map_or(Ok(()), Err)
}

/// Runs one node to its end; a source (the one with a progress share) produces until it is
/// finished or stopped.
fn drive(
    node: &mut dyn Node,
    out: &mut Outputs,
    inputs: &mut [InputQueue],
    stop: &StopSignal,
    share: Option<&progress::Share>,
) -> Result<(), NodeError> {
    node.start(out)?;
    check_sent(out)?;
    if let Some(share) = share {
        while !stop.is_requested() {
            let flow = node.produce(out)?;
            check_sent(out)?;
            share.set(node.progress());
            if flow == Flow::Finished {
                break;
            }
        }
    } else {
        while let Some((i, delivery)) = next_input(inputs) {
            let input = &mut inputs[i];
            let msg = input.open(delivery)?;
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
                Body::ChangePoint(_) | Body::Segment(_) | Body::ClusterLabel(_) => {
                    input.stats.events.fetch_add(1, Ordering::Relaxed);
                }
                Body::Gap(_) => {}
            }
            node.process(i, msg, out)?;
            check_sent(out)?;
        }
    }
    if stop.has_failed() {
        node.abandon(out)?;
    } else {
        node.finish(out)?;
    }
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

async fn declare_edge(
    session: &zenoh::Session,
    output: &PlannedOutput,
    direct: Vec<Queue>,
) -> anyhow::Result<Edge> {
    let congestion = match output.congestion {
        Congestion::Block => CongestionControl::Block,
        Congestion::Drop => CongestionControl::Drop,
    };
    let publisher = session
        .declare_publisher(output.key.clone())
        .congestion_control(congestion)
        .await
        .map_err(|e| anyhow::anyhow!("cannot publish on {}: {e}", output.key))?;
    let listened = Arc::new(AtomicBool::new(false));
    let flag = listened.clone();
    let matching = publisher
        .matching_listener()
        .callback(move |status| flag.store(status.matching(), Ordering::Release))
        .await
        .map_err(|e| anyhow::anyhow!("cannot watch subscribers of {}: {e}", output.key))?;
    // Subscribers already declared in this session count from the start.
    let now = publisher
        .matching_status()
        .await
        .map_err(|e| anyhow::anyhow!("cannot query subscribers of {}: {e}", output.key))?;
    listened.fetch_or(now.matching(), Ordering::AcqRel);
    Ok(Edge {
        publisher,
        sent: 0,
        listened,
        _matching: matching,
        direct,
        ended: Arc::new(AtomicBool::new(false)),
    })
}

async fn join(handles: Vec<tokio::task::JoinHandle<NodeOutcome>>) -> Vec<NodeOutcome> {
    let mut outcomes = Vec::new();
    for h in handles {
        match h.await {
            Ok(o) => outcomes.push(o),
            Err(e) => tracing::error!("a node task could not be joined: {e}"),
        }
    }
    outcomes
}

/// The first failed node, with what every node had done; later failures are logged (the
/// first is the run's error, printed once by whoever handles it).
fn first_failure(outcomes: Vec<NodeOutcome>) -> Option<RunError> {
    let done = summaries(&outcomes);
    let mut first = None;
    for o in outcomes {
        if let Err(cause) = o.result {
            match first {
                None => {
                    first = Some(RunError::Node {
                        node: o.id,
                        kind: o.kind,
                        cause,
                        done: done.clone(),
                    })
                }
                Some(_) => tracing::error!("node `{}` ({}) failed too: {cause:#}", o.id, o.kind),
            }
        }
    }
    first
}

/// `(node id, summary)` of the nodes that report one.
fn summaries(outcomes: &[NodeOutcome]) -> Vec<(String, String)> {
    outcomes
        .iter()
        .filter_map(|o| Some((o.id.clone(), o.summary.clone()?)))
        .collect()
}

/// The nodes' summaries after a failure, one line each.
fn done_before(done: &[(String, String)]) -> String {
    if done.is_empty() {
        return String::new();
    }
    let lines: Vec<String> = done
        .iter()
        .map(|(id, s)| format!("\n  {id}: {s}"))
        .collect();
    format!("\nwhat the nodes did:{}", lines.concat())
}

/// Starts supervising the program of an external node. When it fails for good, end-of-stream
/// is sent on its outputs for it, so its consumers everywhere finish.
async fn start_program(
    deployment: &Deployment,
    planned: &PlannedNode,
    endpoint: &str,
    session: &zenoh::Session,
    options: &RunOptions,
) -> Result<tokio::task::JoinHandle<NodeOutcome>, RunError> {
    let build_error = |message: String| RunError::Build {
        node: planned.id.clone(),
        kind: planned.kind.clone(),
        message,
    };
    let params = external::params_of(planned).map_err(|e| build_error(e.message))?;
    let handoff = Handoff::of(deployment, planned, &params, endpoint, options.peer_timeout);
    let (id, is_source) = (planned.id.clone(), planned.inputs.is_empty());
    let keys: Vec<String> = planned.outputs.iter().map(|o| o.key.clone()).collect();
    // Lets the consumers take this session's end-of-stream for the program's.
    let supervisor = session
        .liveliness()
        .declare_token(supervisor_key(&deployment.graph, &id, &session.zid()))
        .await
        .map_err(|e| build_error(format!("cannot declare its supervisor's token: {e}")))?;
    let (stop, session) = (options.stop.clone(), session.clone());
    Ok(tokio::task::spawn_blocking(move || {
        let _speaks_for_it = supervisor;
        let result = external::supervise(&id, &params, is_source, handoff, &stop);
        if result.is_err() {
            stop.fail();
            let end = wire::encode(&Message::new(&id, Body::EndOfStream));
            for key in &keys {
                if let Ok(bytes) = &end
                    && let Err(e) = session
                        .put(key, bytes.clone())
                        .source_info(SourceInfo::new(session.id(), 0))
                        .wait()
                {
                    tracing::warn!("cannot end {key} for `{id}`: {e}");
                }
            }
        }
        NodeOutcome {
            id,
            kind: external::KIND.to_owned(),
            result,
            summary: None,
        }
    }))
}

/// Runs `options.machine`'s nodes until every one has finished.
pub async fn run(
    deployment: &Deployment,
    registry: &Registry,
    options: RunOptions,
) -> Result<RunReport, RunError> {
    let started = Instant::now();
    let share = Share::of(deployment, &options.machine)?;
    let transport = Transport::open(&deployment.graph, &share, &options).await?;
    let session = &transport.session;
    let mut wiring = Wiring::new(deployment, &share);
    let inputs = wiring.inputs(session, options.local_edges).await?;
    let prepared = wiring.build(registry, session, inputs).await?;

    // Watch the remote nodes, announce ours (after their queues exist, so a producer that
    // sees our token can send), then wait for every remote node and every remote subscriber.
    let stop_on_loss = options.stop.clone();
    let remote = std::mem::take(&mut wiring.remote);
    let peers = Arc::new(
        Peers::watch(
            session,
            &deployment.graph,
            remote,
            wiring.senders.clone(),
            move || stop_on_loss.request(),
        )
        .await
        .map_err(RunError::Transport)?,
    );
    let mut handles = Vec::new();
    for planned in &share.programs {
        let endpoint = &transport.local_endpoint;
        handles.push(start_program(deployment, planned, endpoint, session, &options).await?);
    }
    for p in &prepared {
        wiring.senders.add(&p.id, session.zid());
    }
    let watched = Watched {
        started,
        edges: wiring.counted.clone(),
        peers: peers.clone(),
    };
    let announced = Announced::declare(session, deployment, &prepared, watched, &options).await?;
    if let Err(not_ready) = wait_for_peers(&peers, &wiring.must_match, &share, &options).await {
        // A program that failed to start is the better explanation of a missing node.
        options.stop.request();
        let outcomes = join(handles).await;
        return Err(first_failure(outcomes).unwrap_or(not_ready));
    }
    let Announced {
        tokens,
        running,
        status,
    } = announced;
    let shares: HashMap<String, Arc<progress::Share>> = prepared
        .iter()
        .filter(|p| p.is_source)
        .map(|p| (p.id.clone(), Arc::default()))
        .collect();
    let bar = options.progress.then(|| {
        let read: Vec<Arc<EdgeStats>> = wiring
            .counted
            .iter()
            .filter(|e| shares.contains_key(e.from.split('.').next().unwrap_or_default()))
            .map(|e| e.stats.clone())
            .collect();
        progress::Bar::start(shares.values().cloned().collect(), move || {
            read.iter().map(|s| s.samples.load(Ordering::Relaxed)).sum()
        })
    });
    handles.extend(spawn_nodes(
        prepared,
        tokens,
        &mut wiring.remote_consumers,
        &peers,
        &running,
        &shares,
        &options,
    ));
    let bounded_drain = tokio::spawn(end_remote_inputs_after_stop(
        peers.clone(),
        options.stop.clone(),
    ));
    let outcomes = join(handles).await;
    drop(bar);
    bounded_drain.abort();
    drop(status);
    transport.close().await;
    conclude(
        deployment,
        options,
        started,
        wiring.counted,
        outcomes,
        &peers,
    )
}

/// How long, after a stop, inputs from other machines may still bring data.
pub const REMOTE_DRAIN: Duration = Duration::from_secs(3);

/// A stop ends the sources of this machine only: data from another machine's sources would
/// keep coming, so [`REMOTE_DRAIN`] after a stop every input from another machine that has not
/// ended is ended here.
async fn end_remote_inputs_after_stop(peers: Arc<Peers>, stop: StopSignal) {
    while !stop.is_requested() {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    tokio::time::sleep(REMOTE_DRAIN).await;
    let ended = peers.end_remote_inputs();
    if !ended.is_empty() {
        eprintln!(
            "stopping: ended {} after a {} s drain (their producers run on other machines)",
            ended.join(", "),
            REMOTE_DRAIN.as_secs()
        );
    }
}

/// The nodes one machine runs, and its Zenoh settings.
struct Share<'a> {
    /// Nodes built from the registry.
    nodes: Vec<&'a PlannedNode>,
    /// External programs run as nodes.
    programs: Vec<&'a PlannedNode>,
    zenoh: toml::Table,
}

impl<'a> Share<'a> {
    fn of(deployment: &'a Deployment, machine: &str) -> Result<Share<'a>, RunError> {
        let (nodes, zenoh): (Vec<&PlannedNode>, toml::Table) = if machine == ALL_MACHINES {
            let all = deployment.machines.iter().flat_map(|m| &m.nodes).collect();
            (all, toml::Table::new())
        } else {
            let plan = deployment
                .machine(machine)
                .ok_or_else(|| RunError::UnknownMachine {
                    machine: machine.to_owned(),
                    known: deployment.machine_names().join(", "),
                })?;
            (plan.nodes.iter().collect(), plan.zenoh.clone())
        };
        let (programs, nodes) = nodes.into_iter().partition(|n| n.kind == external::KIND);
        Ok(Share {
            nodes,
            programs,
            zenoh,
        })
    }
}

/// The Zenoh session, and the Unix socket external programs and local tools reach it through.
struct Transport {
    session: zenoh::Session,
    local_endpoint: String,
    /// Holds the socket's name; its files are removed when the run ends.
    _socket: Socket,
}

/// Where the session's Unix socket is: in the user's runtime folder, where `segflow status`
/// and `segflow topic` find it, or, when that folder cannot be used, in a private temporary one.
enum Socket {
    Findable { _files: LocalSocket },
    Hidden { _dir: tempfile::TempDir },
}

impl Socket {
    fn open(graph: &str, machine: &str) -> Result<(Socket, String), RunError> {
        match LocalSocket::reserve(graph, machine) {
            Ok(socket) => {
                let endpoint = socket.endpoint.clone();
                Ok((Socket::Findable { _files: socket }, endpoint))
            }
            Err(e) => {
                eprintln!(
                    "warning: `segflow status` and `segflow topic` will reach this run only \
                     through its network endpoints: {e}"
                );
                let dir = tempfile::tempdir().map_err(|e| {
                    RunError::Transport(anyhow::anyhow!(
                        "cannot make a directory for the runtime's socket: {e}"
                    ))
                })?;
                let endpoint = format!(
                    "unixsock-stream/{}",
                    dir.path().join("zenoh.sock").display()
                );
                Ok((Socket::Hidden { _dir: dir }, endpoint))
            }
        }
    }
}

impl Transport {
    async fn open(
        graph: &str,
        share: &Share<'_>,
        options: &RunOptions,
    ) -> Result<Transport, RunError> {
        let mut config = crate::transport::session_config(
            &options.machine,
            &share.zenoh,
            options.zenoh_config.as_deref(),
        )
        .map_err(RunError::Transport)?;
        let (socket, local_endpoint) = Socket::open(graph, &options.machine)?;
        crate::transport::add_listener(&mut config, &local_endpoint)
            .map_err(RunError::Transport)?;
        let session = zenoh::open(config)
            .await
            .map_err(|e| RunError::Transport(anyhow::anyhow!("cannot open a session: {e}")))?;
        Ok(Transport {
            session,
            local_endpoint,
            _socket: socket,
        })
    }

    async fn close(self) {
        let _ = self.session.close().await;
    }
}

/// One edge's counters, with its ends, for the report and the status answer.
#[derive(Clone)]
struct CountedEdge {
    from: String,
    to: String,
    kind: MessageKind,
    stats: Arc<EdgeStats>,
    depth: QueueDepth,
}

impl CountedEdge {
    fn status(&self) -> EdgeStatus {
        let report = EdgeReport::of(self.clone());
        let (items, unit) = report.carried();
        EdgeStatus {
            from: report.from,
            to: report.to,
            messages: report.messages,
            items,
            unit: unit.to_owned(),
            dropped: report.dropped,
            refused: report.refused,
            queued: self.depth.queued(),
            capacity: self.depth.capacity,
        }
    }
}

/// How full an input queue is, seen without keeping it open.
#[derive(Clone)]
struct QueueDepth {
    queue: flume::WeakSender<Delivery>,
    capacity: usize,
}

impl QueueDepth {
    fn queued(&self) -> usize {
        self.queue.upgrade().map_or(0, |q| q.len())
    }
}

/// How this machine's nodes connect: to each other in memory, to the rest over Zenoh.
struct Wiring<'a> {
    deployment: &'a Deployment,
    nodes: Vec<&'a PlannedNode>,
    here: HashSet<&'a str>,
    machine_of: HashMap<&'a str, &'a str>,
    /// Consumers' queues in this process, by producer `node.port`, filled by its edge.
    direct: HashMap<String, Vec<Queue>>,
    /// The nodes on other machines this one exchanges data with.
    remote: BTreeMap<String, Remote>,
    /// Outputs with consumers on other machines: matched before their node starts.
    must_match: Vec<(String, Arc<AtomicBool>)>,
    /// Remote consumers of each node here, which its token waits for at the end.
    remote_consumers: HashMap<String, Vec<String>>,
    counted: Vec<CountedEdge>,
    /// The sessions each input accepts its producer's messages from.
    senders: Arc<Senders>,
}

/// A node built and wired, not yet started.
struct Prepared {
    id: String,
    kind: &'static str,
    is_source: bool,
    node: Box<dyn Node>,
    out: Outputs,
    inputs: Vec<InputQueue>,
}

impl<'a> Wiring<'a> {
    fn new(deployment: &'a Deployment, share: &Share<'a>) -> Wiring<'a> {
        let machine_of = deployment
            .machines
            .iter()
            .flat_map(|m| m.nodes.iter().map(|n| (n.id.as_str(), m.name.as_str())))
            .collect();
        Wiring {
            deployment,
            nodes: share.nodes.clone(),
            here: share.nodes.iter().map(|n| n.id.as_str()).collect(),
            machine_of,
            direct: HashMap::new(),
            remote: BTreeMap::new(),
            must_match: Vec::new(),
            remote_consumers: HashMap::new(),
            counted: Vec::new(),
            senders: Arc::default(),
        }
    }

    /// The entry of a node on another machine, made on first use.
    fn remote_peer(&mut self, node: &str) -> &mut Remote {
        let (deployment, machine_of) = (self.deployment, &self.machine_of);
        self.remote
            .entry(node.to_owned())
            .or_insert_with(|| Remote {
                machine: machine_of.get(node).copied().unwrap_or("?").to_owned(),
                policy: external::loss_policy(deployment.node(node), deployment.on_peer_loss),
                inputs: Vec::new(),
                outputs: Vec::new(),
            })
    }

    /// Inputs first: an input whose producer runs in this process gets a direct queue, which
    /// its producer's edge fills; any other input subscribes to the producer's key.
    async fn inputs(
        &mut self,
        session: &zenoh::Session,
        local_edges: LocalEdges,
    ) -> Result<Vec<Vec<InputQueue>>, RunError> {
        let mut inputs_of = Vec::new();
        for planned in self.nodes.clone() {
            let mut inputs = Vec::new();
            for i in &planned.inputs {
                let producer = i.from.split('.').next().unwrap_or_default();
                let consumer = format!("{}.{}", planned.id, i.port);
                let (queue, depth) =
                    if local_edges == LocalEdges::Direct && self.here.contains(producer) {
                        let (queue, rx) = Queue::new(i);
                        let input = InputQueue::direct(rx, queue.stats.clone(), &i.from);
                        let depth = queue.depth();
                        self.direct.entry(i.from.clone()).or_default().push(queue);
                        (input, depth)
                    } else {
                        let (input, queue, ended) = subscribe(session, i, self.senders.clone())
                            .await
                            .map_err(RunError::Transport)?;
                        let depth = queue.depth();
                        if !self.here.contains(producer) {
                            self.remote_peer(producer).inputs.push(InputLink {
                                queue: Box::new(queue),
                                ended,
                                consumer: consumer.clone(),
                            });
                        }
                        (input, depth)
                    };
                self.counted.push(CountedEdge {
                    from: i.from.clone(),
                    to: consumer,
                    kind: i.kind,
                    stats: queue.stats.clone(),
                    depth,
                });
                inputs.push(queue);
            }
            inputs_of.push(inputs);
        }
        Ok(inputs_of)
    }

    /// Builds every node from its parameters and declares its outputs.
    async fn build(
        &mut self,
        registry: &Registry,
        session: &zenoh::Session,
        inputs_of: Vec<Vec<InputQueue>>,
    ) -> Result<Vec<Prepared>, RunError> {
        let mut prepared = Vec::new();
        for (planned, inputs) in self.nodes.clone().into_iter().zip(inputs_of) {
            let build_error = |message: String| RunError::Build {
                node: planned.id.clone(),
                kind: planned.kind.clone(),
                message,
            };
            let info = registry
                .get(&planned.kind)
                .ok_or_else(|| build_error("kind is not registered in this program".into()))?;
            let ctx = BuildContext {
                node_id: planned.id.clone(),
                graph: self.deployment.graph.clone(),
                inputs: planned.inputs.iter().map(|i| i.kind).collect(),
                sources: planned.inputs.iter().map(|i| i.from.clone()).collect(),
                bus: Some(BusHandle(Arc::new(ZenohBus {
                    session: session.clone(),
                }))),
            };
            let node = info
                .build(planned.params.clone(), &ctx)
                .map_err(|e| build_error(e.message))?;
            let out = self.outputs(planned, session).await?;
            prepared.push(Prepared {
                id: planned.id.clone(),
                kind: info.kind,
                is_source: info.is_source(),
                node,
                out,
                inputs,
            });
        }
        Ok(prepared)
    }

    /// A node's output ports, each publishing on its key and filling the direct queues.
    async fn outputs(
        &mut self,
        planned: &PlannedNode,
        session: &zenoh::Session,
    ) -> Result<Outputs, RunError> {
        let mut publishers: Vec<Box<dyn Publish>> = Vec::new();
        for o in &planned.outputs {
            let from = format!("{}.{}", planned.id, o.port);
            let direct = self.direct.remove(&from).unwrap_or_default();
            let edge = declare_edge(session, o, direct)
                .await
                .map_err(RunError::Transport)?;
            let deployment = self.deployment;
            for e in deployment.edges.iter().filter(|e| e.from == from) {
                let consumer = e.to.split('.').next().unwrap_or_default();
                if !self.here.contains(consumer) {
                    self.remote_peer(consumer).outputs.push(edge.ended.clone());
                    self.remote_consumers
                        .entry(planned.id.clone())
                        .or_default()
                        .push(consumer.to_owned());
                    self.must_match.push((o.key.clone(), edge.listened.clone()));
                }
            }
            publishers.push(Box::new(edge));
        }
        let ports: Vec<DeclaredOutput> = planned
            .outputs
            .iter()
            .map(|o| DeclaredOutput {
                port: o.port.clone(),
                kind: o.kind,
            })
            .collect();
        Ok(Outputs::publishing(&ports, publishers))
    }
}

/// What the status queryable reports on.
struct Watched {
    started: Instant,
    edges: Vec<CountedEdge>,
    peers: Arc<Peers>,
}

/// This machine's nodes made visible: their liveliness tokens, and the status queryable.
struct Announced {
    tokens: Vec<zenoh::liveliness::LivelinessToken>,
    /// The nodes here still running, which the status queryable lists.
    running: Arc<Mutex<BTreeSet<String>>>,
    /// Answers `segflow status` while the nodes run.
    status: zenoh::query::Queryable<()>,
}

impl Announced {
    async fn declare(
        session: &zenoh::Session,
        deployment: &Deployment,
        prepared: &[Prepared],
        watched: Watched,
        options: &RunOptions,
    ) -> Result<Announced, RunError> {
        let mut tokens = Vec::new();
        for Prepared { id, .. } in prepared {
            let token = session
                .liveliness()
                .declare_token(token_key(&deployment.graph, id, &session.zid()))
                .await
                .map_err(|e| {
                    RunError::Transport(anyhow::anyhow!("cannot declare liveliness of `{id}`: {e}"))
                })?;
            tokens.push(token);
        }
        let running: Arc<Mutex<BTreeSet<String>>> =
            Arc::new(Mutex::new(prepared.iter().map(|p| p.id.clone()).collect()));
        let known = running.clone();
        let machine = options.machine.replace('*', "all");
        let key = status_key(&deployment.graph, &machine);
        // Each machine answers on its own key: answers on the query's (wildcard) key would be
        // consolidated into one.
        let answer_key = key.clone();
        let status = session
            .declare_queryable(key)
            .callback(move |query| {
                let mut alive = watched.peers.alive();
                alive.extend(lock(&known).iter().cloned());
                let answer = MachineStatus {
                    machine: machine.clone(),
                    uptime_s: watched.started.elapsed().as_secs_f64(),
                    alive: alive.into_iter().collect(),
                    edges: watched.edges.iter().map(CountedEdge::status).collect(),
                };
                if let Ok(json) = serde_json::to_string(&answer)
                    && let Err(e) = query.reply(answer_key.clone(), json).wait()
                {
                    tracing::debug!("status reply failed: {e}");
                }
            })
            .await
            .map_err(|e| {
                RunError::Transport(anyhow::anyhow!("cannot answer status queries: {e}"))
            })?;
        Ok(Announced {
            tokens,
            running,
            status,
        })
    }
}

/// Waits until every remote node is alive and every remote consumer subscribed.
async fn wait_for_peers(
    peers: &Peers,
    must_match: &[(String, Arc<AtomicBool>)],
    share: &Share<'_>,
    options: &RunOptions,
) -> Result<(), RunError> {
    let waiting = Instant::now();
    let missing_error = |missing: Vec<(String, String)>| RunError::PeersMissing {
        waited: waiting.elapsed(),
        missing: list_nodes(&missing),
        machine: options.machine.clone(),
        endpoints: match &options.zenoh_config {
            Some(file) => format!("uses the Zenoh configuration {}", file.display()),
            None => {
                let e = Endpoints::of(Some(&share.zenoh));
                // A refused certificate shows only on the listener's side, as a warning.
                let tls = if share.zenoh.contains_key(segflow::graph::tls::KEY) {
                    " over mutual TLS (every machine needs its own folder from the same \
                     `segflow certs` run, made after the graph's addresses last changed)"
                } else {
                    ""
                };
                format!(
                    "listens on [{}] and connects to [{}]{tls}",
                    e.listen.join(", "),
                    e.connect.join(", ")
                )
            }
        },
    };
    peers
        .wait_all(options.peer_timeout, || options.stop.is_requested())
        .await
        .map_err(missing_error)?;
    while let Some((key, _)) = must_match.iter().find(|(_, m)| !m.load(Ordering::Acquire)) {
        if waiting.elapsed() > options.peer_timeout || options.stop.is_requested() {
            return Err(RunError::Transport(anyhow::anyhow!(
                "the consumers of {key} are alive but their subscription never reached this machine"
            )));
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    Ok(())
}

/// Starts every node on its own thread. Every subscriber exists before any node starts, so
/// nothing sent is missed. A failing node raises the stop signal too, so the sources end and
/// the rest of the graph drains.
fn spawn_nodes(
    prepared: Vec<Prepared>,
    tokens: Vec<zenoh::liveliness::LivelinessToken>,
    remote_consumers: &mut HashMap<String, Vec<String>>,
    peers: &Arc<Peers>,
    running: &Arc<Mutex<BTreeSet<String>>>,
    shares: &HashMap<String, Arc<progress::Share>>,
    options: &RunOptions,
) -> Vec<tokio::task::JoinHandle<NodeOutcome>> {
    let mut handles = Vec::new();
    for (mut p, token) in prepared.into_iter().zip(tokens) {
        let stop = options.stop.clone();
        let share = shares.get(&p.id).cloned();
        let (peers, linger) = (peers.clone(), options.peer_timeout);
        let consumers = remote_consumers.remove(&p.id).unwrap_or_default();
        let running = running.clone();
        handles.push(tokio::task::spawn_blocking(move || {
            let result = std::panic::catch_unwind(AssertUnwindSafe(|| {
                drive(
                    p.node.as_mut(),
                    &mut p.out,
                    &mut p.inputs,
                    &stop,
                    share.as_deref(),
                )
            }))
            .unwrap_or_else(|e| Err(anyhow::anyhow!("panicked: {}", panic_message(e.as_ref()))));
            if result.is_err() {
                // Before end-of-stream goes out, so that the sinks downstream know.
                stop.fail();
            }
            // Downstream nodes finish and flush even when this one failed.
            p.out.end_all();
            // The token says the node is alive to the other machines; it stays until the
            // remote consumers have finished with what was sent.
            peers.wait_gone(&consumers, linger);
            lock(&running).remove(&p.id);
            drop(token);
            NodeOutcome {
                summary: p.node.summary(),
                id: p.id,
                kind: p.kind.to_owned(),
                result,
            }
        }));
    }
    handles
}

/// The report of a run whose nodes have all finished, or why it failed.
fn conclude(
    deployment: &Deployment,
    options: RunOptions,
    started: Instant,
    counted: Vec<CountedEdge>,
    outcomes: Vec<NodeOutcome>,
    peers: &Peers,
) -> Result<RunReport, RunError> {
    let summaries = summaries(&outcomes);
    if let Some(e) = first_failure(outcomes) {
        return Err(e);
    }
    let lost: Vec<(String, String)> = peers
        .lost()
        .into_iter()
        .filter(|(node, _)| {
            external::loss_policy(deployment.node(node), deployment.on_peer_loss) == PeerLoss::Stop
        })
        .collect();
    if !lost.is_empty() {
        return Err(RunError::PeerLost {
            lost: list_nodes(&lost),
        });
    }
    Ok(RunReport {
        graph: deployment.graph.clone(),
        machine: options.machine,
        wall: started.elapsed(),
        edges: counted.into_iter().map(EdgeReport::of).collect(),
        summaries,
        stopped: options.stop.is_requested(),
    })
}
