//! `segflow status`: which nodes of a graph are running (their liveliness tokens), and what
//! each edge carries now (its rate, queue and losses, from each runtime's status answer).

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::Path;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::peers::{parse_token, status_key, tokens_of};
use segflow::graph::{DEFAULT_MACHINE, Graph};

/// What one runtime answers a status query with.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MachineStatus {
    /// The machine it runs.
    pub machine: String,
    /// Seconds since it started; rates are counts' differences over its differences.
    pub uptime_s: f64,
    /// The nodes it knows to be alive: its own and those of other machines it exchanges data
    /// with, so that reaching one machine is enough.
    pub alive: Vec<String>,
    /// Every edge consumed on that machine.
    pub edges: Vec<EdgeStatus>,
}

/// The counters of one edge at its consumer.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EdgeStatus {
    /// Producer `node.port`.
    pub from: String,
    /// Consumer `node.port`.
    pub to: String,
    /// Messages delivered so far.
    pub messages: u64,
    /// Samples, or change points, segments or labels (what the edge carries), so far.
    pub items: u64,
    /// What `items` counts.
    pub unit: String,
    /// Messages dropped by a `drop_oldest` queue so far.
    pub dropped: u64,
    /// Messages refused for not coming from the producer's session so far.
    pub refused: u64,
    /// Messages waiting in the consumer's queue now.
    pub queued: usize,
    /// The queue's size.
    pub capacity: usize,
}

/// What `segflow status` saw: the nodes alive, and each edge's counters at two moments.
#[derive(Debug, Default)]
pub struct Seen {
    /// Ids of the nodes alive.
    pub alive: BTreeSet<String>,
    /// `(machine, first answer, second answer)`.
    pub machines: Vec<(String, MachineStatus, MachineStatus)>,
}

/// Asks the runtimes of `graph`, over `settings` (the Zenoh settings of `machine`, whose
/// certificates a `tls` shorthand names), twice `interval` apart.
pub async fn look(
    graph: &str,
    machine: &str,
    settings: &toml::Table,
    zenoh_config: Option<&Path>,
    timeout: Duration,
    interval: Duration,
) -> anyhow::Result<Seen> {
    let config = crate::transport::session_config(machine, settings, zenoh_config)?;
    let session = zenoh::open(config)
        .await
        .map_err(|e| anyhow::anyhow!("cannot open a Zenoh session: {e}"))?;
    // Give the links a moment to come up before asking.
    tokio::time::sleep(timeout / 2).await;
    let mut seen = Seen {
        alive: alive_nodes(&session, graph, timeout).await?,
        machines: Vec::new(),
    };
    let first = ask(&session, graph, timeout).await?;
    tokio::time::sleep(interval).await;
    let mut second = ask(&session, graph, timeout).await?;
    for (machine, before) in first {
        seen.alive.extend(before.alive.iter().cloned());
        if let Some(after) = second.remove(&machine) {
            seen.alive.extend(after.alive.iter().cloned());
            seen.machines.push((machine, before, after));
        }
    }
    let _ = session.close().await;
    Ok(seen)
}

/// The ids of the nodes of `graph` whose liveliness tokens answer within `timeout`.
pub(crate) async fn alive_nodes(
    session: &zenoh::Session,
    graph: &str,
    timeout: Duration,
) -> anyhow::Result<BTreeSet<String>> {
    let replies = session
        .liveliness()
        .get(tokens_of(graph, "*"))
        .timeout(timeout)
        .await
        .map_err(|e| anyhow::anyhow!("liveliness query failed: {e}"))?;
    let mut alive = BTreeSet::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result()
            && let Some((node, _)) = parse_token(graph, sample.key_expr().as_str())
        {
            alive.insert(node.to_owned());
        }
    }
    Ok(alive)
}

/// Every runtime's answer, by machine.
async fn ask(
    session: &zenoh::Session,
    graph: &str,
    timeout: Duration,
) -> anyhow::Result<BTreeMap<String, MachineStatus>> {
    let replies = session
        .get(status_key(graph, "*"))
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(timeout)
        .await
        .map_err(|e| anyhow::anyhow!("status query failed: {e}"))?;
    let mut answers = BTreeMap::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result()
            && let Ok(status) =
                serde_json::from_slice::<MachineStatus>(&sample.payload().to_bytes())
        {
            answers.insert(status.machine.clone(), status);
        }
    }
    Ok(answers)
}

/// One line per node (id, kind, machine, alive or missing), then one per edge with its rates
/// over the interval, its queue and its losses.
pub fn describe(graph: &Graph, seen: &Seen) -> String {
    let alive = &seen.alive;
    let width = graph.nodes.iter().map(|n| n.id.len()).max().unwrap_or(0);
    let kind_width = graph.nodes.iter().map(|n| n.kind.len()).max().unwrap_or(0);
    let mut out = format!("graph `{}`:\n", graph.name);
    for n in &graph.nodes {
        let state = if alive.contains(&n.id) {
            "alive"
        } else {
            "missing"
        };
        let machine = n.machine.as_deref().unwrap_or(DEFAULT_MACHINE);
        let _ = writeln!(
            out,
            "  {:<width$}  {:<kind_width$}  {:<7}  on {machine}",
            n.id, n.kind, state
        );
    }
    let up = graph.nodes.iter().filter(|n| alive.contains(&n.id)).count();
    let _ = writeln!(out, "{up} of {} nodes alive", graph.nodes.len());
    let rows: Vec<(String, String)> = seen
        .machines
        .iter()
        .flat_map(|(machine, before, after)| edge_rows(machine, before, after))
        .collect();
    if !rows.is_empty() {
        let width = rows.iter().map(|(name, _)| name.len()).max().unwrap_or(0);
        out.push_str("edges (rates over the last interval):\n");
        for (name, state) in rows {
            let _ = writeln!(out, "  {name:<width$}  {state}");
        }
    }
    out
}

/// `(edge, what it does)` for each edge of one machine.
fn edge_rows(
    machine: &str,
    before: &MachineStatus,
    after: &MachineStatus,
) -> Vec<(String, String)> {
    let span = after.uptime_s - before.uptime_s;
    after
        .edges
        .iter()
        .map(|e| {
            let earlier = before
                .edges
                .iter()
                .find(|b| b.from == e.from && b.to == e.to);
            let rate = |now: u64, then: fn(&EdgeStatus) -> u64| match earlier {
                Some(b) if span > 0.0 => now.saturating_sub(then(b)) as f64 / span,
                _ => 0.0,
            };
            let mut state = format!(
                "{:.1} {}/s in {:.1} messages/s, queue {}/{}, {} dropped",
                rate(e.items, |b| b.items),
                e.unit,
                rate(e.messages, |b| b.messages),
                e.queued,
                e.capacity,
                e.dropped
            );
            if e.refused > 0 {
                let _ = write!(state, ", {} refused", e.refused);
            }
            let _ = write!(state, "  (on {machine})");
            (format!("{} -> {}", e.from, e.to), state)
        })
        .collect()
}
