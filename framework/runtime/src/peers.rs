//! The nodes on other machines that this machine exchanges data with, watched through Zenoh
//! liveliness tokens: waited for at start-up, and noticed when they vanish mid-run.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use zenoh::sample::SampleKind;
use zenoh::session::ZenohId;

use segflow::graph::spec::PeerLoss;
use segflow::message::{Body, Gap, Message, now_ns};

use crate::lock;

/// Where the liveliness tokens of `node` live; each session running it adds its Zenoh id, so
/// that consumers know which session's messages to accept.
pub fn token_prefix(graph: &str, node: &str) -> String {
    format!("segflow/{graph}/@alive/{node}")
}

/// The liveliness token of `node` run by the Zenoh session `zid`.
pub fn token_key(graph: &str, node: &str, zid: &ZenohId) -> String {
    format!("{}/{zid}", token_prefix(graph, node))
}

/// The token by which the runtime session `zid`, which runs `node` as an external program,
/// may speak for it (it ends the program's outputs when the program fails for good). It does not
/// make the node alive.
pub fn supervisor_key(graph: &str, node: &str, zid: &ZenohId) -> String {
    format!("{}/supervisor", token_key(graph, node, zid))
}

/// Matches the tokens of `node` (`*`: of every node) whichever session holds them.
pub fn tokens_of(graph: &str, node: &str) -> String {
    format!("{}/*", token_prefix(graph, node))
}

/// The node and the session of a token key of `graph` (not of a supervisor's).
pub fn parse_token<'k>(graph: &str, key: &'k str) -> Option<(&'k str, ZenohId)> {
    let rest = key.strip_prefix(&token_prefix(graph, ""))?;
    let (node, zid) = rest.split_once('/')?;
    Some((node, zid.parse().ok()?))
}

/// The node and the session of a supervisor's token key of `graph`.
fn parse_supervisor<'k>(graph: &str, key: &'k str) -> Option<(&'k str, ZenohId)> {
    parse_token(graph, key.strip_suffix("/supervisor")?)
}

/// The Zenoh sessions that have held each node's token during this run: an input accepts a
/// message only from one of its producer's, so that a stranger on the graph's keys (another run
/// of the same graph on the network, or a forger without a forged source) changes nothing.
#[derive(Default)]
pub(crate) struct Senders(Mutex<HashMap<String, Vec<ZenohId>>>);

impl Senders {
    /// Records that `zid` runs `node`.
    pub fn add(&self, node: &str, zid: ZenohId) {
        let mut known = lock(&self.0);
        let sessions = known.entry(node.to_owned()).or_default();
        if !sessions.contains(&zid) {
            sessions.push(zid);
        }
    }

    /// Whether `zid` has run `node` in this run.
    pub fn ran(&self, node: &str, zid: &ZenohId) -> bool {
        lock(&self.0).get(node).is_some_and(|s| s.contains(zid))
    }
}

/// The key on which a machine's runtime answers which nodes it knows to be alive (its own and
/// the remote ones it exchanges data with), so `segflow status` sees through any one machine.
pub fn status_key(graph: &str, machine: &str) -> String {
    format!("segflow/{graph}/@status/{machine}")
}

/// Something that can be told about a lost producer: an input queue of this machine.
pub(crate) trait Inject: Send + Sync {
    /// Puts a synthetic message into the queue.
    fn inject(&self, msg: Message);
}

/// A local input fed by a remote producer.
pub(crate) struct InputLink {
    /// The queue to inject into.
    pub queue: Box<dyn Inject>,
    /// Set by the subscriber when end-of-stream arrived.
    pub ended: Arc<AtomicBool>,
    /// `node.port` of the consumer, for messages.
    pub consumer: String,
}

/// A remote node and what links it to this machine.
pub(crate) struct Remote {
    pub machine: String,
    /// What its loss means here.
    pub policy: PeerLoss,
    pub inputs: Vec<InputLink>,
    /// End-of-stream flags of local outputs it consumes.
    pub outputs: Vec<Arc<AtomicBool>>,
}

impl Remote {
    /// Whether the node finished normally: every edge with it has carried end-of-stream.
    fn finished(&self) -> bool {
        self.inputs.iter().all(|i| i.ended.load(Ordering::Acquire))
            && self.outputs.iter().all(|o| o.load(Ordering::Acquire))
    }
}

#[derive(Default)]
struct State {
    /// The sessions holding each node's token now (a restarted node may briefly have two).
    alive: BTreeMap<String, BTreeSet<ZenohId>>,
    lost: Vec<(String, String)>,
}

impl State {
    /// Records a token; returns whether its node was not alive before.
    fn appeared(&mut self, node: &str, zid: ZenohId) -> bool {
        let sessions = self.alive.entry(node.to_owned()).or_default();
        let was_dead = sessions.is_empty();
        sessions.insert(zid);
        was_dead
    }

    /// Forgets a token; returns whether its node has no other.
    fn vanished(&mut self, node: &str, zid: &ZenohId) -> bool {
        let Some(sessions) = self.alive.get_mut(node) else {
            return false;
        };
        sessions.remove(zid);
        if sessions.is_empty() {
            self.alive.remove(node);
            return true;
        }
        false
    }

    fn is_alive(&self, node: &str) -> bool {
        self.alive.contains_key(node)
    }
}

/// Watches the remote nodes of one run.
pub(crate) struct Peers {
    remote: Arc<BTreeMap<String, Remote>>,
    state: Arc<Mutex<State>>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl Peers {
    /// Starts watching `remote` (node id → its links). `on_lost` is called once per node that
    /// vanishes before finishing under the `stop` policy, after its inputs were told.
    pub async fn watch(
        session: &zenoh::Session,
        graph: &str,
        remote: BTreeMap<String, Remote>,
        senders: Arc<Senders>,
        on_lost: impl Fn() + Send + Sync + 'static,
    ) -> anyhow::Result<Peers> {
        let remote = Arc::new(remote);
        let state = Arc::new(Mutex::new(State::default()));
        let (watched, shared, graph_name) = (remote.clone(), state.clone(), graph.to_owned());
        let subscriber = session
            .liveliness()
            .declare_subscriber(format!("{}**", token_prefix(graph, "")))
            .history(true)
            .callback(move |sample| {
                let key = sample.key_expr().as_str();
                if let Some((node, zid)) = parse_supervisor(&graph_name, key) {
                    senders.add(node, zid);
                    return;
                }
                let Some((node, zid)) = parse_token(&graph_name, key) else {
                    return;
                };
                if sample.kind() == SampleKind::Put {
                    // Known before the node can send: its data is accepted from now on.
                    senders.add(node, zid);
                }
                let mut state = lock(&shared);
                // Every token seen is remembered (for `segflow status`); only the nodes this
                // machine exchanges data with are acted upon.
                let Some(peer) = watched.get(node) else {
                    match sample.kind() {
                        SampleKind::Put => state.appeared(node, zid),
                        SampleKind::Delete => state.vanished(node, &zid),
                    };
                    return;
                };
                match sample.kind() {
                    SampleKind::Put => {
                        if !state.appeared(node, zid) {
                            return;
                        }
                        if state.lost.iter().any(|(n, _)| n == node) {
                            tracing::info!("node `{node}` on machine `{}` is back", peer.machine);
                        }
                    }
                    SampleKind::Delete => {
                        if !state.vanished(node, &zid) || peer.finished() {
                            return;
                        }
                        tracing::warn!("lost node `{node}` on machine `{}`", peer.machine);
                        state.lost.push((node.to_owned(), peer.machine.clone()));
                        let now = now_ns();
                        for input in peer
                            .inputs
                            .iter()
                            .filter(|i| !i.ended.load(Ordering::Acquire))
                        {
                            let body = match peer.policy {
                                PeerLoss::Stop => Body::EndOfStream,
                                PeerLoss::Wait => Body::Gap(Gap {
                                    from_ns: now,
                                    to_ns: now,
                                    reason: format!(
                                        "producer `{node}` on machine `{}` lost; waiting for it",
                                        peer.machine
                                    ),
                                }),
                            };
                            tracing::debug!("telling {} about the loss", input.consumer);
                            input.queue.inject(Message::new(node, body));
                        }
                        if peer.policy == PeerLoss::Stop {
                            on_lost();
                        }
                    }
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("cannot watch liveliness of graph `{graph}`: {e}"))?;
        Ok(Peers {
            remote,
            state,
            _subscriber: subscriber,
        })
    }

    /// Ends every input fed by a remote producer that has not ended, as its end-of-stream
    /// would; returns those inputs (`node.port` of their consumers).
    pub fn end_remote_inputs(&self) -> Vec<String> {
        let mut ended = Vec::new();
        for (node, peer) in self.remote.iter() {
            for input in &peer.inputs {
                if !input.ended.swap(true, Ordering::AcqRel) {
                    input.queue.inject(Message::new(node, Body::EndOfStream));
                    ended.push(format!("{} (from `{node}`)", input.consumer));
                }
            }
        }
        ended
    }

    /// Waits until every remote node is alive; on timeout returns the missing `(node, machine)`.
    pub async fn wait_all(
        &self,
        timeout: Duration,
        give_up: impl Fn() -> bool,
    ) -> Result<(), Vec<(String, String)>> {
        let deadline = Instant::now() + timeout;
        loop {
            let missing: Vec<(String, String)> = {
                let state = lock(&self.state);
                self.remote
                    .iter()
                    .filter(|(n, _)| !state.is_alive(n))
                    .map(|(n, r)| (n.clone(), r.machine.clone()))
                    .collect()
            };
            if missing.is_empty() {
                return Ok(());
            }
            if Instant::now() >= deadline || give_up() {
                return Err(missing);
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }

    /// Blocks until none of `nodes` is alive any more, or `timeout` passes. A producer keeps
    /// its token until its remote consumers are done, so that they never see it vanish
    /// before its last messages (liveliness can overtake data on the wire).
    pub fn wait_gone(&self, nodes: &[String], timeout: Duration) {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            let any_alive = {
                let state = lock(&self.state);
                nodes.iter().any(|n| state.is_alive(n))
            };
            if !any_alive {
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        tracing::warn!("gave up waiting for {} to finish", nodes.join(", "));
    }

    /// The nodes of other machines seen alive now.
    pub fn alive(&self) -> BTreeSet<String> {
        lock(&self.state).alive.keys().cloned().collect()
    }

    /// The nodes lost before they finished, `(node, machine)`.
    pub fn lost(&self) -> Vec<(String, String)> {
        lock(&self.state).lost.clone()
    }
}
