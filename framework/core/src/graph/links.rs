//! Whether every producer can reach each of its consumers on another machine. Zenoh 1.9+ peers
//! do not relay for each other, so two machines that exchange data need a direct link: one of
//! them must connect to an endpoint the other listens on.

use std::collections::{BTreeMap, BTreeSet};

use super::check::CheckedNode;
use super::plan::DEFAULT_MACHINE;
use super::spec::SpanMap;
use crate::diagnostic::Diagnostic;
use crate::suggest::closest;

/// The endpoints a machine's `[zenoh.<machine>]` table listens on and connects to.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Endpoints {
    /// `listen = [...]` (or `listen.endpoints`).
    pub listen: Vec<String>,
    /// `connect = [...]` (or `connect.endpoints`).
    pub connect: Vec<String>,
}

impl Endpoints {
    /// Reads the shorthand and the long form from a `[zenoh.<machine>]` table.
    pub fn of(table: Option<&toml::Table>) -> Self {
        let list = |key: &str| -> Vec<String> {
            let value = table.and_then(|t| t.get(key));
            let value = match value {
                Some(toml::Value::Table(t)) => t.get("endpoints"),
                other => other,
            };
            value
                .and_then(toml::Value::as_array)
                .map(|a| {
                    a.iter()
                        .filter_map(|v| v.as_str().map(str::to_owned))
                        .collect()
                })
                .unwrap_or_default()
        };
        Endpoints {
            listen: list("listen"),
            connect: list("connect"),
        }
    }
}

/// Whether a client connecting to `connect` reaches a listener on `listen`: the same protocol
/// and address, or the same protocol and port when the listener binds every address.
pub fn reaches(connect: &str, listen: &str) -> bool {
    if connect.trim() == listen.trim() {
        return true;
    }
    match (endpoint_parts(connect), endpoint_parts(listen)) {
        (Some((cp, _, cport)), Some((lp, lhost, lport))) => {
            cp == lp && cport == lport && (lhost == "0.0.0.0" || lhost == "::")
        }
        _ => false,
    }
}

/// An endpoint's protocol, host (without IPv6 brackets) and port; `None` for an endpoint
/// without a port, such as a Unix socket.
pub(crate) fn endpoint_parts(endpoint: &str) -> Option<(String, String, String)> {
    let (proto, rest) = endpoint.split_once('/')?;
    let rest = rest.split('#').next().unwrap_or(rest);
    let (host, port) = rest.rsplit_once(':')?;
    Some((
        proto.to_owned(),
        host.trim_matches(['[', ']']).to_owned(),
        port.to_owned(),
    ))
}

fn linked(a: &Endpoints, b: &Endpoints) -> bool {
    let one_way = |from: &Endpoints, to: &Endpoints| {
        from.connect
            .iter()
            .any(|c| to.listen.iter().any(|l| reaches(c, l)))
    };
    one_way(a, b) || one_way(b, a)
}

/// Checks `[zenoh.*]` names, their TLS settings, and the links between machines that exchange
/// data.
pub fn check_links(
    nodes: &[CheckedNode],
    zenoh: &toml::Table,
    spans: &SpanMap,
    diags: &mut Vec<Diagnostic>,
) {
    let machine_of: BTreeMap<&str, &str> = nodes
        .iter()
        .map(|n| {
            (
                n.id.as_str(),
                n.machine.as_deref().unwrap_or(DEFAULT_MACHINE),
            )
        })
        .collect();
    let machines: BTreeSet<&str> = machine_of.values().copied().collect();
    check_machine_tables(&machines, zenoh, spans, diags);
    super::tls::check_tls(zenoh, spans, diags);
    // Each pair of machines once, named producer first as its first edge has it.
    let mut pairs: BTreeMap<(&str, &str), Exchange> = BTreeMap::new();
    for node in nodes {
        let id = node.id.as_str();
        for p in node.inputs.iter().map(|w| w.from_node.as_str()) {
            let (pm, cm) = (machine_of[p], machine_of[id]);
            if pm != cm {
                let key = if pm < cm { (pm, cm) } else { (cm, pm) };
                pairs
                    .entry(key)
                    .or_insert(Exchange {
                        a: pm,
                        b: cm,
                        edges: BTreeSet::new(),
                    })
                    .edges
                    .insert(format!("{p} -> {id}"));
            }
        }
    }
    for Exchange { a, b, edges } in pairs.into_values() {
        let (ea, eb) = (
            Endpoints::of(zenoh.get(a).and_then(toml::Value::as_table)),
            Endpoints::of(zenoh.get(b).and_then(toml::Value::as_table)),
        );
        if !linked(&ea, &eb) {
            let span = spans
                .key(&format!("zenoh.{a}"))
                .or(spans.key(&format!("zenoh.{b}")));
            diags.push(
                Diagnostic::new(
                    format!(
                        "machines `{a}` and `{b}` exchange data ({}) but neither connects to an endpoint the other listens on",
                        edges.into_iter().collect::<Vec<_>>().join(", ")
                    ),
                    span,
                )
                .expected("a direct Zenoh link: Zenoh peers do not relay for each other")
                .help(format!(
                    "add e.g. `listen = [\"tls/0.0.0.0:7447\"]` and `{tls}` to [zenoh.{a}], `connect = [\"tls/<address of {a}>:7447\"]` and `{tls}` to [zenoh.{b}], and write the certificates with `segflow certs GRAPH --out certs` (a `tcp/` listener would take any peer on the network, unauthenticated)",
                    tls = super::tls::EXAMPLE
                )),
            );
        }
    }
}

/// Two machines that exchange data, `a` the machine of the first producer found.
struct Exchange<'a> {
    a: &'a str,
    b: &'a str,
    /// `producer -> consumer` for every edge between them.
    edges: BTreeSet<String>,
}

/// Each `[zenoh.<machine>]` must configure a machine of the graph, with a table.
fn check_machine_tables(
    machines: &BTreeSet<&str>,
    zenoh: &toml::Table,
    spans: &SpanMap,
    diags: &mut Vec<Diagnostic>,
) {
    for (name, value) in zenoh {
        if !machines.contains(name.as_str()) {
            diags.push(
                Diagnostic::new(
                    format!("[zenoh.{name}] configures a machine that runs no node"),
                    spans.key(&format!("zenoh.{name}")),
                )
                .expected(format!(
                    "one of the graph's machines: {}",
                    machines.iter().copied().collect::<Vec<_>>().join(", ")
                ))
                .did_you_mean(closest(name, machines.iter().copied())),
            );
        } else if !value.is_table() {
            diags.push(
                Diagnostic::new(
                    format!("`zenoh.{name}` must be a table"),
                    spans.value(&format!("zenoh.{name}")),
                )
                .expected("mode, listen, connect and other Zenoh settings"),
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::reaches;

    #[test]
    fn endpoints_match_by_address_or_by_port_on_a_wildcard_listener() {
        assert!(reaches("tcp/127.0.0.1:7447", "tcp/127.0.0.1:7447"));
        assert!(reaches("tcp/10.0.0.2:7447", "tcp/0.0.0.0:7447"));
        assert!(reaches("tcp/[fe80::1]:7447", "tcp/[::]:7447"));
        assert!(!reaches("tcp/10.0.0.2:7448", "tcp/0.0.0.0:7447"));
        assert!(!reaches("udp/10.0.0.2:7447", "tcp/0.0.0.0:7447"));
        assert!(!reaches("tcp/10.0.0.3:7447", "tcp/10.0.0.2:7447"));
        assert!(reaches(
            "unixsock-stream//tmp/a.sock",
            "unixsock-stream//tmp/a.sock"
        ));
    }
}
