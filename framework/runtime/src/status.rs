//! `segflow status`: which nodes of a graph are running, from their liveliness tokens.

use std::collections::BTreeSet;
use std::fmt::Write as _;
use std::path::Path;
use std::time::Duration;

use crate::peers::{parse_token, status_key, tokens_of};
use segflow::graph::{DEFAULT_MACHINE, Graph};

/// The ids of the nodes of `graph` whose tokens answer within `timeout`, asked with
/// `settings`, the Zenoh settings of `machine` (whose certificates a `tls` shorthand names).
pub async fn alive_nodes(
    graph: &str,
    machine: &str,
    settings: &toml::Table,
    zenoh_config: Option<&Path>,
    timeout: Duration,
) -> anyhow::Result<BTreeSet<String>> {
    let config = crate::transport::session_config(machine, settings, zenoh_config)?;
    let session = zenoh::open(config)
        .await
        .map_err(|e| anyhow::anyhow!("cannot open a Zenoh session: {e}"))?;
    // Give the links a moment to come up before asking.
    tokio::time::sleep(timeout / 2).await;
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
    // Each runtime also vouches for the nodes of other machines it exchanges data with.
    let replies = session
        .get(status_key(graph, "*"))
        .timeout(timeout)
        .await
        .map_err(|e| anyhow::anyhow!("status query failed: {e}"))?;
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result()
            && let Ok(nodes) = serde_json::from_slice::<Vec<String>>(&sample.payload().to_bytes())
        {
            alive.extend(nodes);
        }
    }
    let _ = session.close().await;
    Ok(alive)
}

/// One line per node: id, kind, machine, alive or missing.
pub fn describe(graph: &Graph, alive: &BTreeSet<String>) -> String {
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
    out
}
