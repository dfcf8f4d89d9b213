//! `ros2.publish`: a stream to a ROS 2 topic, one message per sample, or each event as a
//! `std_msgs/msg/String` holding its JSON object.

use std::hash::{Hash, Hasher};

use segflow::bus::{BusHandle, RawPublisher};
use segflow::message::{now_ns, to_json};
use segflow::prelude::*;

use super::Topic;
use crate::protocol::ros2::{self, Layout, RosType};

super::topic_params! {
    /// Parameters of `ros2.publish`.
    pub struct Params {
        /// The `frame_id` of the messages' headers; default none.
        #[serde(default)]
        pub frame_id: String,
        /// Seconds to wait at start for a subscriber before sending (what is sent to nobody
        /// is lost, as with ROS's volatile topics); default 0, do not wait.
        #[serde(default)]
        #[schemars(range(min = 0.0, max = 3600.0))]
        pub wait_for_subscriber_s: f64,
    }
}

/// The `ros2.publish` node.
pub struct Ros2PublishNode {
    params: Params,
    place: Topic,
    node: String,
    graph: String,
    bus: Option<BusHandle>,
    publisher: Option<Box<dyn RawPublisher>>,
    /// rmw_zenoh's discovery tokens, held while the node runs.
    tokens: Vec<Box<dyn Send>>,
    /// rmw_zenoh's publisher id and the last sequence number sent.
    gid: [u8; 16],
    sent: i64,
}

impl NodeKind for Ros2PublishNode {
    type Params = Params;
    const KIND: &'static str = "ros2.publish";
    const SUMMARY: &'static str = "Publishes a stream on a ROS 2 topic for rmw_zenoh or zenoh-bridge-ros2dds: a message per sample, or each event as a std_msgs/msg/String of JSON.";
    const INPUTS: &'static [InputPort] = &[InputPort::new(
        "input",
        &[],
        "samples (with the type's channels), or events (as std_msgs/msg/String)",
    )];
    const OUTPUTS: &'static [OutputPort] = &[];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        let place = params.place();
        place.check()?;
        let events = ctx
            .inputs
            .first()
            .is_some_and(|k| *k != MessageKind::Samples);
        match (events, place.ty) {
            (true, ty) if ty != RosType::String => {
                return Err(ParamError::field(
                    "type",
                    format!(
                        "the input carries {}, which are published as std_msgs/msg/String; {} \
                         carries samples",
                        ctx.inputs[0].unit(),
                        ty.ros_name()
                    ),
                ));
            }
            (false, RosType::String) => {
                return Err(ParamError::field(
                    "type",
                    "std_msgs/msg/String carries events; the input carries samples (choose the \
                     type their channels make, e.g. geometry_msgs/msg/WrenchStamped)",
                ));
            }
            _ => {}
        }
        Ok(Ros2PublishNode {
            gid: publisher_id(&ctx.graph, &ctx.node_id),
            node: ctx.node_id.clone(),
            graph: ctx.graph.clone(),
            bus: ctx.bus.clone(),
            params,
            place,
            publisher: None,
            tokens: Vec::new(),
            sent: 0,
        })
    }
}

/// A stable 16-byte id of this publisher, as rmw_zenoh gives each of its own.
fn publisher_id(graph: &str, node: &str) -> [u8; 16] {
    let half = |salt: u8| {
        let mut h = std::collections::hash_map::DefaultHasher::new();
        (salt, graph, node).hash(&mut h);
        h.finish().to_le_bytes()
    };
    let mut id = [0; 16];
    id[..8].copy_from_slice(&half(0));
    id[8..].copy_from_slice(&half(1));
    id
}

/// rmw_zenoh's liveliness tokens of a node with one publisher, by which `ros2 node list` and
/// `ros2 topic list` see it: `@ros2_lv/<domain>/<session>/<node>/<entity>/NN|MP/<enclave>/
/// <namespace>/<name>[/<topic>/<type>/<hash>/<qos>]`, `/` in names written `%`, default QoS
/// left empty.
fn discovery_tokens(
    domain: u32,
    session: &str,
    name: &str,
    topic: &str,
    ty: RosType,
) -> [String; 2] {
    let node = format!("@ros2_lv/{domain}/{session}/0/0/NN/%/%/{name}");
    let topic = format!("%{}", topic.trim_matches('/').replace('/', "%"));
    let publisher = format!(
        "@ros2_lv/{domain}/{session}/0/1/MP/%/%/{name}/{topic}/{}/{}/::,:,:,:,,",
        ty.dds_name(),
        ty.type_hash()
    );
    [node, publisher]
}

impl Ros2PublishNode {
    fn put(&mut self, payload: Vec<u8>) -> Result<(), NodeError> {
        let Some(publisher) = self.publisher.as_mut() else {
            return Ok(());
        };
        self.sent += 1;
        let attachment = (self.place.layout == Layout::RmwZenoh)
            .then(|| ros2::attachment(self.sent, now_ns(), &self.gid));
        publisher
            .put(payload, attachment)
            .map_err(|e| anyhow::anyhow!("`{}`: {e}", self.node))
    }
}

impl Node for Ros2PublishNode {
    fn start(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        let bus = super::bus(&self.bus, &self.node)?;
        let key = self.place.key(false);
        let failed = |e: String| anyhow::anyhow!("`{}`: {e}", self.node);
        let publisher = bus.0.publisher(&key).map_err(failed)?;
        let deadline = std::time::Instant::now()
            + std::time::Duration::from_secs_f64(self.params.wait_for_subscriber_s);
        while !publisher.has_subscribers() && std::time::Instant::now() < deadline {
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        self.publisher = Some(publisher);
        if self.place.layout == Layout::RmwZenoh {
            let name: String = format!("segflow_{}_{}", self.graph, self.node)
                .chars()
                .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
                .collect();
            let session = bus.0.session_id();
            for token in discovery_tokens(
                self.place.domain_id,
                &session,
                &name,
                &self.place.topic,
                self.place.ty,
            ) {
                self.tokens
                    .push(bus.0.declare_token(&token).map_err(failed)?);
            }
        }
        Ok(())
    }

    fn process(
        &mut self,
        _input: usize,
        msg: Message,
        _out: &mut Outputs,
    ) -> Result<(), NodeError> {
        match &msg.body {
            Body::Samples(s) => {
                for (t, row) in s.rows() {
                    let payload =
                        ros2::encode(self.place.ty, t, &self.params.frame_id, &s.channels, row)
                            .map_err(|e| anyhow::anyhow!("`{}`: {e}", self.node))?;
                    self.put(payload)?;
                }
            }
            Body::ChangePoint(_) | Body::Segment(_) | Body::ClusterLabel(_) => {
                for object in to_json(&msg) {
                    self.put(ros2::encode_text(&object.to_string()))?;
                }
            }
            Body::Gap(_) | Body::EndOfStream => {}
        }
        Ok(())
    }

    fn finish(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        self.publisher = None;
        self.tokens.clear();
        Ok(())
    }

    fn summary(&self) -> Option<String> {
        Some(format!(
            "published {} {} messages on {}",
            self.sent,
            self.place.ty.ros_name(),
            self.place.key(false)
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn discovery_tokens_follow_rmw_zenoh() {
        let [node, publisher] = discovery_tokens(
            0,
            "8b20917502ee955ac4476e0266340d5c",
            "segflow_g_out",
            "/robot1/ft",
            RosType::WrenchStamped,
        );
        assert_eq!(
            node,
            "@ros2_lv/0/8b20917502ee955ac4476e0266340d5c/0/0/NN/%/%/segflow_g_out"
        );
        assert!(
            publisher.starts_with(
                "@ros2_lv/0/8b20917502ee955ac4476e0266340d5c/0/1/MP/%/%/segflow_g_out/%robot1%ft/geometry_msgs::msg::dds_::WrenchStamped_/RIHS01_8dc3"
            ),
            "{publisher}"
        );
    }

    #[test]
    fn the_publisher_id_is_stable_and_its_own() {
        assert_eq!(publisher_id("g", "a"), publisher_id("g", "a"));
        assert_ne!(publisher_id("g", "a"), publisher_id("g", "b"));
    }
}
