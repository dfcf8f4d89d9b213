//! `ros2.subscribe`: a ROS 2 topic as a sample stream, decoded from CDR.

use std::sync::mpsc;
use std::time::Duration;

use segflow::bus::{BusHandle, RawSample};
use segflow::message::now_ns;
use segflow::prelude::*;

use super::Topic;
use crate::protocol::ros2::{self, Decoded, Layout, RosType};

super::topic_params! {
    /// Parameters of `ros2.subscribe`.
    pub struct Params {
        /// The stream's name; default the node's id.
        #[serde(default)]
        pub stream: Option<String>,
        /// Stop after this many messages (a finite recording); default never (Ctrl-C ends
        /// it).
        #[serde(default)]
        #[schemars(range(min = 1))]
        pub messages: Option<u64>,
    }
}

const OUT: usize = 0;

/// How long `produce` waits for a message before letting the runtime look at Ctrl-C.
const POLL: Duration = Duration::from_millis(100);

/// The `ros2.subscribe` node.
pub struct Ros2SubscribeNode {
    params: Params,
    place: Topic,
    stream: String,
    node: String,
    bus: Option<BusHandle>,
    /// Held for as long as the node runs.
    subscription: Option<Box<dyn Send>>,
    arrived: Option<mpsc::Receiver<RawSample>>,
    received: u64,
    /// Messages that did not decode, and the first reason.
    refused: u64,
    first_refusal: Option<String>,
}

impl NodeKind for Ros2SubscribeNode {
    type Params = Params;
    const KIND: &'static str = "ros2.subscribe";
    const SUMMARY: &'static str = "Reads a ROS 2 topic (WrenchStamped, PoseStamped, TwistStamped, JointState, Float64MultiArray) from rmw_zenoh or zenoh-bridge-ros2dds, one sample per message.";
    const INPUTS: &'static [InputPort] = &[];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "one sample per message, stamped with its header (or its arrival when it has none)",
    }];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        let place = params.place();
        place.check()?;
        if place.ty == RosType::String {
            return Err(ParamError::field(
                "type",
                "std_msgs/msg/String carries events, which ros2.subscribe does not read; choose \
                 a message type with numbers",
            ));
        }
        Ok(Ros2SubscribeNode {
            stream: params.stream.clone().unwrap_or_else(|| ctx.node_id.clone()),
            node: ctx.node_id.clone(),
            bus: ctx.bus.clone(),
            params,
            place,
            subscription: None,
            arrived: None,
            received: 0,
            refused: 0,
            first_refusal: None,
        })
    }
}

impl Ros2SubscribeNode {
    /// The message of one sample, or why it is refused.
    fn decode(&self, sample: &RawSample) -> Result<Decoded, String> {
        if self.place.layout == Layout::RmwZenoh
            && let Some(a) = &sample.attachment
        {
            ros2::parse_attachment(a)?;
        }
        ros2::decode(self.place.ty, &sample.payload)
    }

    /// Sends `batch` if it holds anything.
    fn flush(&self, out: &mut Outputs, batch: &mut Option<Samples>) {
        if let Some(samples) = batch.take() {
            out.send_samples(OUT, &self.stream, samples);
        }
    }
}

impl Node for Ros2SubscribeNode {
    fn start(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        let bus = super::bus(&self.bus, &self.node)?;
        let (tx, rx) = mpsc::channel();
        let key = self.place.key(true);
        let subscription = bus
            .0
            .subscribe(
                &key,
                Box::new(move |sample| {
                    let _ = tx.send(sample);
                }),
            )
            .map_err(|e| anyhow::anyhow!("`{}`: {e}", self.node))?;
        self.subscription = Some(subscription);
        self.arrived = Some(rx);
        Ok(())
    }

    fn produce(&mut self, out: &mut Outputs) -> Result<Flow, NodeError> {
        let Some(arrived) = self.arrived.take() else {
            return Ok(Flow::Finished);
        };
        let mut next = arrived.recv_timeout(POLL).ok();
        // What has arrived meanwhile goes in one batch while its channels stay the same.
        let mut batch: Option<Samples> = None;
        while let Some(sample) = next {
            if self.params.messages.is_some_and(|n| self.received >= n) {
                break;
            }
            match self.decode(&sample) {
                Ok(m) => {
                    self.received += 1;
                    let t = m.stamp_ns.unwrap_or_else(now_ns);
                    if batch.as_ref().is_some_and(|b| *b.channels != *m.channels) {
                        self.flush(out, &mut batch);
                    }
                    let b = batch.get_or_insert_with(|| Samples {
                        recv_time_ns: now_ns(),
                        channels: m.channels.into(),
                        timestamps_ns: Vec::new(),
                        values: Vec::new(),
                    });
                    b.timestamps_ns.push(t);
                    b.values.extend(m.values);
                }
                Err(reason) => {
                    self.refused += 1;
                    if self.first_refusal.is_none() {
                        tracing::warn!("`{}`: refused {reason} on {}", self.node, sample.key);
                        self.first_refusal = Some(reason);
                    }
                }
            }
            next = arrived.try_recv().ok();
        }
        self.flush(out, &mut batch);
        if self.params.messages.is_some_and(|n| self.received >= n) {
            return Ok(Flow::Finished);
        }
        self.arrived = Some(arrived);
        Ok(Flow::Continue)
    }

    fn finish(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        self.subscription = None;
        Ok(())
    }

    fn progress(&self) -> Option<f64> {
        let n = self.params.messages?;
        Some(self.received as f64 / n as f64)
    }

    fn summary(&self) -> Option<String> {
        let mut line = format!(
            "{} messages of {} from {}",
            self.received,
            self.place.ty.ros_name(),
            self.place.key(true)
        );
        if let Some(reason) = &self.first_refusal {
            line += &format!("; refused {} (the first: {reason})", self.refused);
        }
        Some(line)
    }
}
