//! ROS 2 in and out over Zenoh, without linking ROS: rmw_zenoh's keys and attachments, or
//! zenoh-bridge-ros2dds's keys ([`crate::protocol::ros2`]).

use crate::protocol::ros2::{Layout, RosType};

/// Where a topic is: the parameters both nodes take (each kind declares them in its own
/// parameters, since a flattened table could not refuse unknown keys).
#[derive(Debug, Clone)]
pub struct Topic {
    /// The ROS topic name.
    pub topic: String,
    /// The message type.
    pub ty: RosType,
    /// rmw_zenoh or the bridge.
    pub layout: Layout,
    /// `ROS_DOMAIN_ID` (rmw_zenoh).
    pub domain_id: u32,
    /// The bridge's namespace.
    pub namespace: String,
}

/// Declares the topic parameters of a ROS 2 node kind's `Params`, documented once.
macro_rules! topic_params {
    ($(#[$meta:meta])* pub struct $name:ident { $($(#[$field_meta:meta])* pub $field:ident: $ty:ty,)* }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
        #[serde(deny_unknown_fields)]
        pub struct $name {
            /// The ROS topic, e.g. `/ft_sensor/wrench` (a node's namespace is part of it).
            pub topic: String,
            /// The message type: `geometry_msgs/msg/WrenchStamped`,
            /// `geometry_msgs/msg/PoseStamped`, `geometry_msgs/msg/TwistStamped`,
            /// `sensor_msgs/msg/JointState`, `std_msgs/msg/Float64MultiArray`, or (events from
            /// `ros2.publish`) `std_msgs/msg/String`.
            #[serde(rename = "type")]
            pub ty: $crate::protocol::ros2::RosType,
            /// How ROS 2 is on Zenoh: `rmw_zenoh` (ROS 2 with
            /// `RMW_IMPLEMENTATION=rmw_zenoh_cpp`; default) or `bridge` (DDS nodes behind
            /// zenoh-bridge-ros2dds).
            #[serde(default = "crate::ros2::default_layout")]
            pub layout: $crate::protocol::ros2::Layout,
            /// `ROS_DOMAIN_ID` (rmw_zenoh only); default 0.
            #[serde(default)]
            #[schemars(range(max = 232))]
            pub domain_id: u32,
            /// The bridge's namespace (`zenoh-bridge-ros2dds -n /bot1`), `bridge` only; default
            /// none.
            #[serde(default)]
            pub namespace: String,
            $($(#[$field_meta])* pub $field: $ty,)*
        }

        impl $name {
            /// Where the topic is.
            pub fn place(&self) -> $crate::ros2::Topic {
                $crate::ros2::Topic {
                    topic: self.topic.clone(),
                    ty: self.ty,
                    layout: self.layout,
                    domain_id: self.domain_id,
                    namespace: self.namespace.clone(),
                }
            }
        }
    };
}
pub(crate) use topic_params;

pub(crate) fn default_layout() -> Layout {
    Layout::RmwZenoh
}

impl Topic {
    /// The key to subscribe to or publish on.
    fn key(&self, subscribe: bool) -> String {
        crate::protocol::ros2::topic_key(
            self.layout,
            self.domain_id,
            &self.namespace,
            &self.topic,
            self.ty,
            subscribe,
        )
    }

    /// A topic name ROS accepts, so that a mistake shows when the graph is checked.
    fn check(&self) -> Result<(), segflow::ParamError> {
        let name = self.topic.trim_matches('/');
        let valid = !name.is_empty()
            && name.split('/').all(|part| {
                part.chars()
                    .next()
                    .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
                    && part.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
            });
        if !valid {
            return Err(segflow::ParamError::field(
                "topic",
                format!(
                    "`{}` is not a ROS topic name (letters, digits and `_` between `/`, each part \
                     starting with a letter or `_`)",
                    self.topic
                ),
            ));
        }
        Ok(())
    }
}

/// The bus a node needs to reach ROS, or why it has none.
fn bus(
    ctx: &Option<segflow::bus::BusHandle>,
    node: &str,
) -> Result<segflow::bus::BusHandle, segflow::NodeError> {
    ctx.clone().ok_or_else(|| {
        anyhow::anyhow!("`{node}` needs a Zenoh session to reach ROS 2: run it with `segflow run`")
    })
}

pub mod publish;
pub mod subscribe;
