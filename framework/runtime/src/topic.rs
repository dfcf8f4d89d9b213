//! `segflow topic`: the edges of a graph, and what flows on one of them while it runs, seen over
//! Zenoh from another terminal or machine. Read-only: it subscribes and never publishes, and a
//! producer encodes for it only while it listens.

use std::fmt::Write as _;
use std::time::{Duration, Instant};

use segflow::graph::plan::Deployment;
use segflow::message::{Body, Message, MessageKind, ns_to_seconds};
use segflow::wire::Decoder;

/// One output port of a graph, its Zenoh key and who consumes it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topic {
    /// `node.port`.
    pub name: String,
    /// What it carries.
    pub kind: MessageKind,
    /// The Zenoh key it is published on.
    pub key: String,
    /// Its consumers, `node.port`.
    pub consumers: Vec<String>,
    /// The producer's machine.
    pub machine: String,
}

/// Every output port of `deployment`, in node order.
pub fn topics(deployment: &Deployment) -> Vec<Topic> {
    let mut list = Vec::new();
    for machine in &deployment.machines {
        for node in &machine.nodes {
            for output in &node.outputs {
                let name = format!("{}.{}", node.id, output.port);
                let consumers = deployment
                    .edges
                    .iter()
                    .filter(|e| e.from == name)
                    .map(|e| e.to.clone())
                    .collect();
                list.push(Topic {
                    name,
                    kind: output.kind,
                    key: output.key.clone(),
                    consumers,
                    machine: machine.name.clone(),
                });
            }
        }
    }
    list
}

/// The topic named `edge`: a `node.port` or its Zenoh key; the error lists the names.
pub fn find<'t>(topics: &'t [Topic], edge: &str) -> Result<&'t Topic, String> {
    topics
        .iter()
        .find(|t| t.name == edge || t.key == edge)
        .ok_or_else(|| {
            let names: Vec<&str> = topics.iter().map(|t| t.name.as_str()).collect();
            format!(
                "the graph has no output `{edge}`; its outputs are: {}",
                names.join(", ")
            )
        })
}

/// The `topic list` table; `alive` tells which producers run now.
pub fn describe(topics: &[Topic], alive: impl Fn(&str) -> bool) -> String {
    let width = topics.iter().map(|t| t.name.len()).max().unwrap_or(0);
    let kind_width = topics
        .iter()
        .map(|t| t.kind.name().len())
        .max()
        .unwrap_or(0);
    let mut out = String::new();
    for t in topics {
        let node = t.name.split('.').next().unwrap_or_default();
        let state = if alive(node) { "live" } else { "idle" };
        let to = match t.consumers.as_slice() {
            [] => "no consumer".to_owned(),
            many => format!("-> {}", many.join(", ")),
        };
        let _ = writeln!(
            out,
            "  {:<width$}  {:<kind_width$}  {state}  {}  {to}  (on {})",
            t.name,
            t.kind.name(),
            t.key,
            t.machine
        );
    }
    out
}

/// One message as text: a line per sample (`t` then each channel) or per event, after the
/// stream's name.
pub fn as_text(msg: &Message) -> String {
    let mut out = String::new();
    let stream = match msg.stream.as_str() {
        "" => String::new(),
        name => format!("{name}  "),
    };
    match &msg.body {
        Body::Samples(s) => {
            for (t, row) in s.rows() {
                let _ = write!(out, "{stream}t={:.6}", ns_to_seconds(t));
                for (c, v) in s.channels.iter().zip(row) {
                    let _ = write!(out, "  {c}={v}");
                }
                out.push('\n');
            }
        }
        Body::ChangePoint(c) => {
            let _ = writeln!(
                out,
                "{stream}change point t={:.6} index={} score={} probability={}",
                ns_to_seconds(c.t_ns),
                c.index,
                c.score,
                c.probability
            );
        }
        Body::Segment(s) => {
            let _ = writeln!(
                out,
                "{stream}segment {:.6}..{:.6} s  index {}..{}  {}",
                ns_to_seconds(s.start_ns),
                ns_to_seconds(s.end_ns),
                s.start_index,
                s.end_index,
                s.label
            );
        }
        Body::ClusterLabel(l) => {
            let _ = writeln!(
                out,
                "{stream}cluster {} {:.6}..{:.6} s  {}",
                l.cluster,
                ns_to_seconds(l.start_ns),
                ns_to_seconds(l.end_ns),
                l.label
            );
        }
        Body::Gap(g) => {
            let _ = writeln!(
                out,
                "{stream}gap {:.6}..{:.6} s: {}",
                ns_to_seconds(g.from_ns),
                ns_to_seconds(g.to_ns),
                g.reason
            );
        }
        Body::EndOfStream => {
            let _ = writeln!(out, "{stream}end of stream");
        }
    }
    out
}

/// What `topic hz` counts over one window.
#[derive(Debug, Default)]
pub struct Rate {
    started: Option<Instant>,
    messages: u64,
    items: u64,
    /// Gaps between consecutive messages, seconds.
    gaps: Vec<f64>,
    last: Option<Instant>,
}

impl Rate {
    /// Counts one message arriving at `at`.
    pub fn count(&mut self, msg: &Message, at: Instant) {
        self.started.get_or_insert(at);
        self.messages += 1;
        self.items += match &msg.body {
            Body::Samples(s) => s.len() as u64,
            Body::EndOfStream | Body::Gap(_) => 0,
            _ => 1,
        };
        if let Some(last) = self.last.replace(at) {
            self.gaps.push(at.duration_since(last).as_secs_f64());
        }
    }

    /// The window's line, measured over `span`, with items counted in `unit`; and a fresh
    /// window.
    pub fn report(&mut self, span: Duration, unit: &str) -> String {
        let secs = span.as_secs_f64().max(1e-9);
        let mut line = format!(
            "{:.1} messages/s, {:.1} {unit}/s over {:.1} s ({} messages)",
            self.messages as f64 / secs,
            self.items as f64 / secs,
            secs,
            self.messages
        );
        if !self.gaps.is_empty() {
            let n = self.gaps.len() as f64;
            let mean = self.gaps.iter().sum::<f64>() / n;
            let sd = (self.gaps.iter().map(|g| (g - mean).powi(2)).sum::<f64>() / n).sqrt();
            let (min, max) = self
                .gaps
                .iter()
                .fold((f64::INFINITY, 0.0f64), |(lo, hi), g| {
                    (lo.min(*g), hi.max(*g))
                });
            let _ = write!(
                line,
                "; between messages {:.4} s mean, {min:.4} min, {max:.4} max, {sd:.4} sd",
                mean
            );
        }
        let last = self.last;
        *self = Rate {
            last,
            ..Rate::default()
        };
        line
    }
}

/// A subscription to one topic, decoding what arrives.
pub struct Tap {
    _subscriber: zenoh::pubsub::Subscriber<()>,
    rx: flume::Receiver<Vec<u8>>,
    decoder: Decoder,
    key: String,
}

impl Tap {
    /// Subscribes to `key` over `session`.
    pub async fn open(session: &zenoh::Session, key: &str) -> anyhow::Result<Tap> {
        let (tx, rx) = flume::unbounded();
        let subscriber = session
            .declare_subscriber(key.to_owned())
            .callback(move |sample: zenoh::sample::Sample| {
                let _ = tx.send(sample.payload().to_bytes().into_owned());
            })
            .await
            .map_err(|e| anyhow::anyhow!("cannot subscribe to {key}: {e}"))?;
        Ok(Tap {
            _subscriber: subscriber,
            rx,
            decoder: Decoder::new(),
            key: key.to_owned(),
        })
    }

    /// The next message, or `None` when `until` passes first.
    pub async fn next(&mut self, until: Instant) -> Option<Result<Message, String>> {
        let left = until.saturating_duration_since(Instant::now());
        let payload = tokio::time::timeout(left, self.rx.recv_async())
            .await
            .ok()?
            .ok()?;
        Some(
            self.decoder
                .decode(&payload)
                .map_err(|e| format!("a message on {} that is not one: {e}", self.key)),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use segflow::message::{Channel, Samples};

    fn samples(n: usize) -> Message {
        Message::new(
            "ft",
            Body::Samples(Samples {
                recv_time_ns: 0,
                channels: vec![Channel::new("fx", "N")].into(),
                timestamps_ns: (0..n as i64).map(|i| i * 1_000_000).collect(),
                values: (0..n).map(|i| i as f64).collect(),
            }),
        )
    }

    #[test]
    fn samples_are_shown_a_line_each_with_their_channels() {
        assert_eq!(
            as_text(&samples(2)),
            "ft  t=0.000000  fx[N]=0\nft  t=0.001000  fx[N]=1\n"
        );
    }

    #[test]
    fn a_window_counts_messages_and_samples() {
        let mut rate = Rate::default();
        let t0 = Instant::now();
        for i in 0..4 {
            rate.count(&samples(10), t0 + Duration::from_millis(100 * i));
        }
        let line = rate.report(Duration::from_secs(2), "samples");
        assert!(
            line.starts_with("2.0 messages/s, 20.0 samples/s over 2.0 s (4 messages)"),
            "{line}"
        );
        assert!(line.contains("0.1000 s mean"), "{line}");
        assert!(
            rate.report(Duration::from_secs(1), "samples")
                .starts_with("0.0 messages/s")
        );
    }
}
