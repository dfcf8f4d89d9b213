//! `sink.foxglove`: a Foxglove WebSocket server that publishes every input while the graph
//! runs, with the channels and JSON Schemas `sink.mcap` records (the layout of
//! [`super::json_channels`]), so the Foxglove app shows a running graph as it shows a recording.
//!
//! Events (change points, segments, cluster labels, gaps) are latched: the view keeps the last
//! [`LATCHED_EVENTS`] of each channel and sends them to a viewer when it subscribes, so a
//! viewer that connects mid-run sees the change points found so far, each once.
//!
//! Log times: a message is logged at its own time on the stream's clock, shifted once for the
//! whole node so that the first message sent or latched is logged when it arrived. Streams on one clock stay
//! aligned (a change point sits on the force it was found in), and a replay at recorded pace
//! plays on the viewer's clock.

use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{
    ChannelBuilder, ChannelId, Context, PartialMetadata, RawChannel, Schema, SinkId,
    WebSocketServer,
};
use segflow::message::now_ns;
use segflow::prelude::*;

use super::json_channels::{
    BodyKind, ChannelSink, ChannelSpec, JsonChannels, JsonMessage, input_topics,
};

/// Events kept per channel for viewers that subscribe later.
pub const LATCHED_EVENTS: usize = 10_000;

/// Parameters of `sink.foxglove`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// The address to listen on: `127.0.0.1` (default) serves this computer only; `0.0.0.0`
    /// serves the network (anyone who reaches the port sees the data).
    #[serde(default = "default_host")]
    pub host: String,
    /// The TCP port; default 8765, Foxglove's; 0 lets the system choose one (printed at
    /// start).
    #[serde(default = "default_port")]
    pub port: u16,
    /// The topic of each input, in wiring order (letters, digits, `_`, `-` and `.`); default
    /// the producer's `node.port`.
    #[serde(default)]
    pub topics: Option<Vec<String>>,
    /// Messages queued for each viewer, 1 to 1048576; when a slow viewer's queue is full its
    /// oldest messages are dropped (the graph never waits for a viewer). Default 65536.
    #[serde(default = "default_backlog")]
    #[schemars(range(min = 1, max = 1_048_576))]
    pub backlog: usize,
    /// Seconds the server stays up after its inputs end while a viewer is connected, 0 to 60,
    /// so that the viewer gets what is still queued for it (a detector's last change points
    /// come at the very end); default 1.
    #[serde(default = "default_linger_s")]
    #[schemars(range(min = 0.0, max = 60.0))]
    pub linger_s: f64,
}

fn default_host() -> String {
    "127.0.0.1".into()
}

fn default_port() -> u16 {
    8765
}

fn default_backlog() -> usize {
    1 << 16
}

fn default_linger_s() -> f64 {
    1.0
}

/// An event channel: its last events, and the viewers that have been sent them.
struct LatchedChannel {
    channel: Arc<RawChannel>,
    kept: VecDeque<(Vec<u8>, u64)>,
    subscribers: Vec<SinkId>,
}

/// The event channels, shared between the node and the server's subscription callbacks:
/// under one lock an event either reaches a viewer live or is in what it is sent on
/// subscribing, never both.
#[derive(Default)]
struct Latched(Mutex<HashMap<ChannelId, LatchedChannel>>);

impl Latched {
    fn lock(&self) -> MutexGuard<'_, HashMap<ChannelId, LatchedChannel>> {
        self.0
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }
}

impl ServerListener for Latched {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        let Some(sink) = client.sink_id() else {
            return;
        };
        if let Some(latched) = self.lock().get_mut(&channel.id()) {
            for (json, log_time) in &latched.kept {
                let meta = PartialMetadata {
                    log_time: Some(*log_time),
                };
                latched
                    .channel
                    .log_with_meta_to_sink(json, meta, Some(sink));
            }
            latched.subscribers.push(sink);
        }
    }

    fn on_unsubscribe(&self, client: Client, channel: ChannelView) {
        if let (Some(sink), Some(latched)) = (client.sink_id(), self.lock().get_mut(&channel.id()))
        {
            latched.subscribers.retain(|s| *s != sink);
        }
    }
}

/// A channel of the view.
#[derive(Clone)]
enum ViewChannel {
    /// Samples, sent to whoever is subscribed.
    Stream(Arc<RawChannel>),
    /// Events, latched.
    Events(ChannelId),
}

/// The running server and the shift of its log times.
struct Serving {
    context: Arc<Context>,
    latched: Arc<Latched>,
    server: foxglove::WebSocketServerHandle,
    address: String,
    /// Added to a message's time to make its log time; set by the first message.
    shift_ns: Option<i64>,
    sent: u64,
}

/// The `sink.foxglove` node.
pub struct SinkFoxgloveNode {
    name: String,
    host: String,
    port: u16,
    backlog: usize,
    linger: Duration,
    channels: JsonChannels<ViewChannel>,
    /// Inputs the view could not show (a stream with two channels of one name), left out.
    unshown: Vec<bool>,
    serving: Option<Serving>,
    /// The address served and the messages sent, once stopped.
    served: Option<(String, u64)>,
}

impl NodeKind for SinkFoxgloveNode {
    type Params = Params;
    const KIND: &'static str = "sink.foxglove";
    const SUMMARY: &'static str = "Serves every input (any message kind) live to the Foxglove app over a WebSocket, one channel per edge, as sink.mcap records them.";
    const INPUTS: &'static [InputPort] = &[InputPort::list(
        "inputs",
        &[],
        "any streams and events, one Foxglove topic each",
    )];
    const OUTPUTS: &'static [OutputPort] = &[];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        if params.host.trim().is_empty() {
            return Err(ParamError::field(
                "host",
                "must name the address to listen on, e.g. \"127.0.0.1\"",
            ));
        }
        if !(1..=1_048_576).contains(&params.backlog) {
            return Err(ParamError::field(
                "backlog",
                format!(
                    "must be from 1 to 1048576 messages, found {}",
                    params.backlog
                ),
            ));
        }
        if !(0.0..=60.0).contains(&params.linger_s) {
            return Err(ParamError::field(
                "linger_s",
                format!("must be from 0 to 60 seconds, found {}", params.linger_s),
            ));
        }
        let topics = input_topics(params.topics, ctx)?;
        let target = format!("{} ({})", ctx.node_id, Self::KIND);
        Ok(SinkFoxgloveNode {
            name: format!("segflow {}", ctx.graph),
            host: params.host,
            port: params.port,
            backlog: params.backlog,
            linger: Duration::from_secs_f64(params.linger_s),
            unshown: vec![false; topics.len()],
            channels: JsonChannels::new(topics, ctx.inputs.clone(), target),
            serving: None,
            served: None,
        })
    }
}

impl SinkFoxgloveNode {
    /// The address viewers connect to, once started: `ws://HOST:PORT`.
    pub fn address(&self) -> Option<&str> {
        self.serving.as_ref().map(|s| s.address.as_str())
    }

    fn stop(&mut self) {
        if let Some(serving) = self.serving.take() {
            if serving.server.client_count() > 0 {
                // Stopping drops what is still queued for a viewer: give it time to take it.
                std::thread::sleep(self.linger);
            }
            // Closes every viewer's connection and waits for the server's tasks to end.
            serving.server.stop().wait_blocking();
            self.served = Some((serving.address, serving.sent));
        }
    }
}

/// The URL a viewer opens: `ws://HOST:PORT`, an IPv6 host in brackets.
fn ws_address(host: &str, port: u16) -> String {
    match host.contains(':') && !host.starts_with('[') {
        true => format!("ws://[{host}]:{port}"),
        false => format!("ws://{host}:{port}"),
    }
}

impl ChannelSink for Serving {
    type Channel = ViewChannel;

    fn open(&mut self, spec: &ChannelSpec) -> Result<ViewChannel, NodeError> {
        let channel = ChannelBuilder::new(&spec.topic)
            .context(&self.context)
            .message_encoding("json")
            .schema(Schema::new(
                &spec.schema_name,
                "jsonschema",
                spec.schema.clone().into_bytes(),
            ))
            .metadata(spec.metadata.clone())
            .build_raw()
            .map_err(|e| anyhow::anyhow!("cannot open Foxglove channel `{}`: {e}", spec.topic))?;
        if spec.body == BodyKind::Samples {
            return Ok(ViewChannel::Stream(channel));
        }
        let id = channel.id();
        self.latched.lock().insert(
            id,
            LatchedChannel {
                channel,
                kept: VecDeque::new(),
                subscribers: Vec::new(),
            },
        );
        Ok(ViewChannel::Events(id))
    }

    fn wants(&self, channel: &ViewChannel) -> bool {
        match channel {
            // Nobody subscribed: no JSON is made.
            ViewChannel::Stream(channel) => channel.has_sinks(),
            ViewChannel::Events(_) => true,
        }
    }

    fn write(&mut self, channel: &ViewChannel, message: &JsonMessage) -> Result<(), NodeError> {
        let shift = *self
            .shift_ns
            .get_or_insert_with(|| now_ns().saturating_sub(message.time_ns));
        let log_time = message.time_ns.saturating_add(shift).max(0) as u64;
        let meta = PartialMetadata {
            log_time: Some(log_time),
        };
        let watched = match channel {
            ViewChannel::Stream(channel) => {
                channel.log_with_meta(message.json, meta);
                true
            }
            ViewChannel::Events(id) => {
                let mut latched = self.latched.lock();
                let latched = latched.get_mut(id).expect("opened");
                for sink in &latched.subscribers {
                    latched
                        .channel
                        .log_with_meta_to_sink(message.json, meta, Some(*sink));
                }
                if latched.kept.len() == LATCHED_EVENTS {
                    latched.kept.pop_front();
                }
                latched.kept.push_back((message.json.to_vec(), log_time));
                !latched.subscribers.is_empty()
            }
        };
        // What reached a viewer as it happened (not what was latched for later ones).
        self.sent += u64::from(watched);
        Ok(())
    }
}

impl Node for SinkFoxgloveNode {
    fn start(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        let context = Context::new();
        let latched = Arc::new(Latched::default());
        let server = WebSocketServer::new()
            .listener(latched.clone())
            .name(self.name.clone())
            .bind(self.host.clone(), self.port)
            .message_backlog_size(self.backlog)
            .context(&context)
            .start_blocking()
            .map_err(|e| {
                anyhow::anyhow!(
                    "cannot serve the Foxglove view on {}:{}: {e}",
                    self.host,
                    self.port
                )
            })?;
        let address = ws_address(&self.host, server.port());
        // The one thing a user must know to connect: printed, whatever the log level.
        eprintln!("Foxglove view on {address} (in Foxglove: Open connection, Foxglove WebSocket)");
        self.serving = Some(Serving {
            context,
            latched,
            server,
            address,
            shift_ns: None,
            sent: 0,
        });
        Ok(())
    }

    fn process(&mut self, input: usize, msg: Message, _out: &mut Outputs) -> Result<(), NodeError> {
        if self.unshown[input] {
            return Ok(());
        }
        let serving = self.serving.as_mut().expect("started");
        if let Err(e) = self.channels.encode(serving, input, &msg) {
            // A view that cannot show an edge must not stop the graph it watches.
            tracing::warn!("{e:#}; the view leaves this edge out");
            self.unshown[input] = true;
        }
        Ok(())
    }

    fn finish(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        self.stop();
        Ok(())
    }

    fn abandon(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        self.stop();
        Ok(())
    }

    fn summary(&self) -> Option<String> {
        let (address, sent) = match (&self.serving, &self.served) {
            (Some(s), _) => (s.address.as_str(), s.sent),
            (None, Some((address, sent))) => (address.as_str(), *sent),
            (None, None) => return None,
        };
        Some(format!(
            "served {sent} messages on {} topics at {address}",
            self.channels.topics().len()
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn build(params: &str) -> Result<SinkFoxgloveNode, ParamError> {
        let ctx = BuildContext {
            node_id: "view".into(),
            graph: "g".into(),
            inputs: vec![MessageKind::Samples],
            sources: vec!["ft.out".into()],
            bus: None,
        };
        SinkFoxgloveNode::build(toml::from_str(params).unwrap(), &ctx)
    }

    fn refusal(params: &str) -> (String, String) {
        let e = build(params).err().expect("refused");
        (e.field.unwrap_or_default(), e.message)
    }

    #[test]
    fn an_empty_host_or_a_backlog_or_linger_out_of_range_is_refused() {
        let (field, message) = refusal("host = \" \"");
        assert_eq!(field, "host");
        assert!(message.contains("127.0.0.1"), "{message}");
        for backlog in [0, 1_048_577] {
            let (field, message) = refusal(&format!("backlog = {backlog}"));
            assert_eq!(field, "backlog");
            assert!(message.contains(&format!("found {backlog}")), "{message}");
        }
        let (field, message) = refusal("linger_s = -1.0");
        assert_eq!(field, "linger_s");
        assert!(
            message.contains("from 0 to 60 seconds, found -1"),
            "{message}"
        );
        let (field, message) = refusal("topics = [\"a\", \"b\"]");
        assert_eq!(field, "topics");
        assert!(message.contains("2 topics for 1 wired inputs"), "{message}");
    }

    #[test]
    fn an_ipv6_host_is_bracketed_in_the_address() {
        assert_eq!(ws_address("127.0.0.1", 8765), "ws://127.0.0.1:8765");
        assert_eq!(ws_address("::1", 8765), "ws://[::1]:8765");
        assert_eq!(ws_address("localhost", 9000), "ws://localhost:9000");
    }

    #[test]
    fn an_address_that_cannot_be_served_is_named() {
        let mut node = build("host = \"no.such.host.invalid\"\nport = 0").unwrap();
        let mut out = Outputs::collecting(SinkFoxgloveNode::OUTPUTS);
        let err = node.start(&mut out).unwrap_err().to_string();
        assert!(
            err.contains("cannot serve the Foxglove view on no.such.host.invalid:0"),
            "{err}"
        );
        assert_eq!(node.summary(), None, "nothing was served");
    }

    #[test]
    fn a_stream_the_view_cannot_show_is_left_out_and_the_graph_goes_on() {
        let mut node = build("port = 0").unwrap();
        let mut out = Outputs::collecting(SinkFoxgloveNode::OUTPUTS);
        node.start(&mut out).unwrap();
        let samples = Samples {
            recv_time_ns: 0,
            channels: vec![Channel::new("x", "N"), Channel::new("x", "m")].into(),
            timestamps_ns: vec![0],
            values: vec![1.0, 2.0],
        };
        let msg = Message::new("ft", Body::Samples(samples));
        node.process(0, msg.clone(), &mut out).unwrap();
        assert_eq!(node.unshown, [true]);
        node.process(0, msg, &mut out).unwrap();
        node.finish(&mut out).unwrap();
    }

    #[test]
    fn a_view_nobody_watches_encodes_nothing_and_stops_cleanly() {
        let mut node = build("port = 0").unwrap();
        let mut out = Outputs::collecting(SinkFoxgloveNode::OUTPUTS);
        node.start(&mut out).unwrap();
        let address = node.address().unwrap().to_owned();
        assert!(address.starts_with("ws://127.0.0.1:"), "{address}");
        let samples = Samples {
            recv_time_ns: 0,
            channels: vec![Channel::new("fx", "N")].into(),
            timestamps_ns: vec![0, 1_000_000],
            values: vec![1.0, 2.0],
        };
        node.process(0, Message::new("ft", Body::Samples(samples)), &mut out)
            .unwrap();
        node.finish(&mut out).unwrap();
        assert_eq!(
            node.summary().unwrap(),
            format!("served 0 messages on 1 topics at {address}")
        );
    }
}
