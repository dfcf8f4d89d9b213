//! ROS 2 messages on Zenoh without ROS: the CDR encoding of the message types segflow reads
//! and writes, and the key expressions of the two ways ROS 2 meets Zenoh: rmw_zenoh (ROS 2's
//! own Zenoh middleware) and zenoh-bridge-ros2dds (a bridge from DDS).
//!
//! A payload is plain little-endian CDR (XCDR1) after the 4-byte encapsulation header
//! `00 01 00 00`. rmw_zenoh keys are `<domain>/<topic>/<pkg>::msg::dds_::<Name>_/<type hash>`
//! and every sample carries a 33-byte attachment (sequence number, source time, publisher id);
//! the bridge's keys are the topic name and its samples carry none.

use serde::{Deserialize, Serialize};

use segflow::message::Channel;

/// The message types segflow reads and writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub enum RosType {
    /// `geometry_msgs/msg/WrenchStamped`: fx fy fz in N, mx my mz in N·m.
    #[serde(rename = "geometry_msgs/msg/WrenchStamped")]
    WrenchStamped,
    /// `geometry_msgs/msg/PoseStamped`: px py pz in m, the orientation quaternion qx qy qz qw.
    #[serde(rename = "geometry_msgs/msg/PoseStamped")]
    PoseStamped,
    /// `geometry_msgs/msg/TwistStamped`: vx vy vz in m/s, wx wy wz in rad/s.
    #[serde(rename = "geometry_msgs/msg/TwistStamped")]
    TwistStamped,
    /// `sensor_msgs/msg/JointState`: `<joint>.position`, `.velocity`, `.effort` per joint.
    #[serde(rename = "sensor_msgs/msg/JointState")]
    JointState,
    /// `std_msgs/msg/Float64MultiArray`: one channel per element.
    #[serde(rename = "std_msgs/msg/Float64MultiArray")]
    Float64MultiArray,
    /// `std_msgs/msg/String`: how events (change points, segments, labels) are published, as
    /// one JSON object each.
    #[serde(rename = "std_msgs/msg/String")]
    String,
}

impl RosType {
    /// The ROS name, `pkg/msg/Name`.
    pub fn ros_name(self) -> &'static str {
        match self {
            RosType::WrenchStamped => "geometry_msgs/msg/WrenchStamped",
            RosType::PoseStamped => "geometry_msgs/msg/PoseStamped",
            RosType::TwistStamped => "geometry_msgs/msg/TwistStamped",
            RosType::JointState => "sensor_msgs/msg/JointState",
            RosType::Float64MultiArray => "std_msgs/msg/Float64MultiArray",
            RosType::String => "std_msgs/msg/String",
        }
    }

    /// The name as DDS (and so rmw_zenoh) spells it: `pkg::msg::dds_::Name_`.
    pub fn dds_name(self) -> String {
        let (package, name) = self.ros_name().rsplit_once('/').expect("pkg/msg/Name");
        format!("{}::dds_::{name}_", package.replace('/', "::"))
    }

    /// The type's RIHS01 hash (REP 2011), the same from Jazzy on; rmw_zenoh subscribers match
    /// it exactly.
    pub fn type_hash(self) -> &'static str {
        match self {
            RosType::WrenchStamped => {
                "RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77"
            }
            RosType::PoseStamped => {
                "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
            }
            RosType::TwistStamped => {
                "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64"
            }
            RosType::JointState => {
                "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
            }
            RosType::Float64MultiArray => {
                "RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f"
            }
            RosType::String => {
                "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
            }
        }
    }

    /// The channels of a fixed-layout type, in field order (`None`: they depend on the message).
    pub fn fixed_channels(self) -> Option<Vec<Channel>> {
        let named = |names: &[(&str, &str)]| {
            names
                .iter()
                .map(|(name, unit)| Channel::new(*name, *unit))
                .collect()
        };
        match self {
            RosType::WrenchStamped => Some(named(&[
                ("fx", "N"),
                ("fy", "N"),
                ("fz", "N"),
                ("mx", "Nm"),
                ("my", "Nm"),
                ("mz", "Nm"),
            ])),
            RosType::PoseStamped => Some(named(&[
                ("px", "m"),
                ("py", "m"),
                ("pz", "m"),
                ("qx", "1"),
                ("qy", "1"),
                ("qz", "1"),
                ("qw", "1"),
            ])),
            RosType::TwistStamped => Some(named(&[
                ("vx", "m/s"),
                ("vy", "m/s"),
                ("vz", "m/s"),
                ("wx", "rad/s"),
                ("wy", "rad/s"),
                ("wz", "rad/s"),
            ])),
            RosType::JointState | RosType::Float64MultiArray | RosType::String => None,
        }
    }
}

/// How ROS 2 meets Zenoh on the other side.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Layout {
    /// rmw_zenoh: `<domain>/<topic>/<type>/<hash>`, with an attachment on every sample.
    RmwZenoh,
    /// zenoh-bridge-ros2dds: `<namespace>/<topic>`, no attachment.
    Bridge,
}

/// The key a topic's messages travel on. `namespace` is the bridge's (`-n /bot1`); rmw_zenoh
/// puts a node's namespace into the topic name itself. For a subscription the hash is left
/// open, so that Humble's `TypeHashNotSupported` is taken too.
pub fn topic_key(
    layout: Layout,
    domain: u32,
    namespace: &str,
    topic: &str,
    ty: RosType,
    subscribe: bool,
) -> String {
    let topic = topic.trim_matches('/');
    match layout {
        Layout::RmwZenoh => {
            let hash = if subscribe { "*" } else { ty.type_hash() };
            format!("{domain}/{topic}/{}/{hash}", ty.dds_name())
        }
        Layout::Bridge => match namespace.trim_matches('/') {
            "" => topic.to_owned(),
            ns => format!("{ns}/{topic}"),
        },
    }
}

/// rmw_zenoh's attachment: sequence number and source time (i64 little-endian), then the
/// 16-byte publisher id as Zenoh's serializer writes an array (its length, 16, first).
pub fn attachment(sequence: i64, source_time_ns: i64, publisher: &[u8; 16]) -> Vec<u8> {
    let mut out = Vec::with_capacity(33);
    out.extend_from_slice(&sequence.to_le_bytes());
    out.extend_from_slice(&source_time_ns.to_le_bytes());
    out.push(16);
    out.extend_from_slice(publisher);
    out
}

/// The sequence number and source time of an rmw_zenoh attachment.
pub fn parse_attachment(bytes: &[u8]) -> Result<(i64, i64), String> {
    if bytes.len() != 33 || bytes[16] != 16 {
        return Err(format!(
            "an rmw_zenoh attachment has 33 bytes (sequence, time, 16-byte id); this one has {}",
            bytes.len()
        ));
    }
    let word = |at: usize| i64::from_le_bytes(bytes[at..at + 8].try_into().expect("8 bytes"));
    Ok((word(0), word(8)))
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Time {
    sec: i32,
    nanosec: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Header {
    stamp: Time,
    frame_id: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Vector3 {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Quaternion {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Stamped<T> {
    header: Header,
    body: T,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Pair {
    first: Vector3,
    second: Vector3,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Pose {
    position: Vector3,
    orientation: Quaternion,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct JointState {
    header: Header,
    name: Vec<String>,
    position: Vec<f64>,
    velocity: Vec<f64>,
    effort: Vec<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Dimension {
    label: String,
    size: u32,
    stride: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Float64MultiArray {
    dim: Vec<Dimension>,
    data_offset: u32,
    data: Vec<f64>,
}

/// The encapsulation header of little-endian plain CDR.
const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

fn to_cdr<T: Serialize>(value: &T) -> Vec<u8> {
    let mut out = CDR_LE.to_vec();
    // Serialising these plain structs into memory cannot fail.
    out.extend(
        cdr_encoding::to_vec::<T, byteorder::LittleEndian>(value).expect("plain structs encode"),
    );
    out
}

fn from_cdr<'de, T: Deserialize<'de>>(bytes: &'de [u8], ty: RosType) -> Result<T, String> {
    let name = ty.ros_name();
    let Some((head, body)) = bytes.split_first_chunk::<4>() else {
        return Err(format!(
            "a {name} of {} bytes, shorter than its CDR header",
            bytes.len()
        ));
    };
    if head[..2] != CDR_LE[..2] {
        return Err(format!(
            "a {name} whose CDR header is {:02x} {:02x} (expected 00 01: little-endian plain CDR)",
            head[0], head[1]
        ));
    }
    let (value, used) = cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(body)
        .map_err(|e| format!("a {name} that does not decode: {e}"))?;
    // Some DDS writers pad the end to 4 bytes.
    if body.len() - used > 3 {
        return Err(format!(
            "a {name} with {} bytes after its end",
            body.len() - used
        ));
    }
    Ok(value)
}

/// One decoded message: its stamp (ns since the epoch; `None` when the message has none or it
/// is zero), its channels and their values.
#[derive(Debug, Clone, PartialEq)]
pub struct Decoded {
    /// The header's stamp.
    pub stamp_ns: Option<i64>,
    /// The channels, in field order.
    pub channels: Vec<Channel>,
    /// One value per channel.
    pub values: Vec<f64>,
}

fn stamp_of(header: &Header) -> Option<i64> {
    let ns = i64::from(header.stamp.sec) * 1_000_000_000 + i64::from(header.stamp.nanosec);
    (ns != 0).then_some(ns)
}

fn fixed(ty: RosType, header: &Header, values: Vec<f64>) -> Decoded {
    Decoded {
        stamp_ns: stamp_of(header),
        channels: ty.fixed_channels().expect("a fixed type"),
        values,
    }
}

/// Decodes a payload of type `ty` (not `String`, which carries events segflow only sends).
pub fn decode(ty: RosType, bytes: &[u8]) -> Result<Decoded, String> {
    let v3 = |v: &Vector3| [v.x, v.y, v.z];
    Ok(match ty {
        RosType::WrenchStamped | RosType::TwistStamped => {
            let m: Stamped<Pair> = from_cdr(bytes, ty)?;
            let values = [v3(&m.body.first), v3(&m.body.second)].concat();
            fixed(ty, &m.header, values)
        }
        RosType::PoseStamped => {
            let m: Stamped<Pose> = from_cdr(bytes, ty)?;
            let q = &m.body.orientation;
            let values = [v3(&m.body.position).as_slice(), &[q.x, q.y, q.z, q.w]].concat();
            fixed(ty, &m.header, values)
        }
        RosType::JointState => {
            let m: JointState = from_cdr(bytes, ty)?;
            let mut channels = Vec::new();
            let mut values = Vec::new();
            for (what, list) in [
                ("position", &m.position),
                ("velocity", &m.velocity),
                ("effort", &m.effort),
            ] {
                if list.is_empty() {
                    continue;
                }
                if list.len() != m.name.len() {
                    return Err(format!(
                        "a JointState with {} names and {} {what} values",
                        m.name.len(),
                        list.len()
                    ));
                }
                channels.extend(
                    m.name
                        .iter()
                        .map(|n| Channel::new(format!("{n}.{what}"), "")),
                );
                values.extend_from_slice(list);
            }
            Decoded {
                stamp_ns: stamp_of(&m.header),
                channels,
                values,
            }
        }
        RosType::Float64MultiArray => {
            let m: Float64MultiArray = from_cdr(bytes, ty)?;
            let start = (m.data_offset as usize).min(m.data.len());
            let values = m.data[start..].to_vec();
            Decoded {
                stamp_ns: None,
                channels: (0..values.len())
                    .map(|i| Channel::new(format!("data{i}"), ""))
                    .collect(),
                values,
            }
        }
        RosType::String => {
            return Err("std_msgs/msg/String carries events; ros2.subscribe reads samples".into());
        }
    })
}

fn header(stamp_ns: i64, frame_id: &str) -> Header {
    Header {
        stamp: Time {
            sec: i32::try_from(stamp_ns.div_euclid(1_000_000_000)).unwrap_or(i32::MAX),
            nanosec: stamp_ns.rem_euclid(1_000_000_000) as u32,
        },
        frame_id: frame_id.to_owned(),
    }
}

/// Encodes one sample of `channels` as a message of type `ty`. The fixed types take their
/// channels by name (every one of [`RosType::fixed_channels`] must be there); JointState takes
/// `<joint>.position|velocity|effort` channels; Float64MultiArray takes them all in order.
pub fn encode(
    ty: RosType,
    stamp_ns: i64,
    frame_id: &str,
    channels: &[Channel],
    row: &[f64],
) -> Result<Vec<u8>, String> {
    let header = header(stamp_ns, frame_id);
    let take = |names: &[&str]| -> Result<Vec<f64>, String> {
        names
            .iter()
            .map(|name| {
                channels
                    .iter()
                    .position(|c| c.name == *name)
                    .map(|i| row[i])
                    .ok_or_else(|| missing(ty, channels))
            })
            .collect()
    };
    let v3 = |v: &[f64]| Vector3 {
        x: v[0],
        y: v[1],
        z: v[2],
    };
    Ok(match ty {
        RosType::WrenchStamped | RosType::TwistStamped => {
            let names: Vec<String> = ty
                .fixed_channels()
                .expect("fixed")
                .into_iter()
                .map(|c| c.name)
                .collect();
            let v = take(&names.iter().map(String::as_str).collect::<Vec<_>>())?;
            to_cdr(&Stamped {
                header,
                body: Pair {
                    first: v3(&v[..3]),
                    second: v3(&v[3..]),
                },
            })
        }
        RosType::PoseStamped => {
            let v = take(&["px", "py", "pz", "qx", "qy", "qz", "qw"])?;
            to_cdr(&Stamped {
                header,
                body: Pose {
                    position: v3(&v[..3]),
                    orientation: Quaternion {
                        x: v[3],
                        y: v[4],
                        z: v[5],
                        w: v[6],
                    },
                },
            })
        }
        RosType::JointState => {
            let mut m = JointState {
                header,
                name: Vec::new(),
                position: Vec::new(),
                velocity: Vec::new(),
                effort: Vec::new(),
            };
            for (c, v) in channels.iter().zip(row) {
                let Some((joint, what)) = c.name.rsplit_once('.') else {
                    return Err(missing(ty, channels));
                };
                let list = match what {
                    "position" => &mut m.position,
                    "velocity" => &mut m.velocity,
                    "effort" => &mut m.effort,
                    _ => return Err(missing(ty, channels)),
                };
                list.push(*v);
                if !m.name.iter().any(|n| n == joint) {
                    m.name.push(joint.to_owned());
                }
            }
            let n = m.name.len();
            if [&m.position, &m.velocity, &m.effort]
                .iter()
                .any(|l| !l.is_empty() && l.len() != n)
            {
                return Err(missing(ty, channels));
            }
            to_cdr(&m)
        }
        RosType::Float64MultiArray => to_cdr(&Float64MultiArray {
            dim: vec![Dimension {
                label: channels
                    .iter()
                    .map(Channel::column_header)
                    .collect::<Vec<_>>()
                    .join(","),
                size: row.len() as u32,
                stride: row.len() as u32,
            }],
            data_offset: 0,
            data: row.to_vec(),
        }),
        RosType::String => return Err("events are encoded with encode_text".into()),
    })
}

/// A `std_msgs/msg/String` holding `text`.
pub fn encode_text(text: &str) -> Vec<u8> {
    to_cdr(&text.to_owned())
}

fn missing(ty: RosType, channels: &[Channel]) -> String {
    let have: Vec<String> = channels.iter().map(Channel::column_header).collect();
    let wanted = match ty.fixed_channels() {
        Some(fixed) => fixed
            .iter()
            .map(|c| c.name.clone())
            .collect::<Vec<_>>()
            .join(", "),
        None => "<joint>.position, <joint>.velocity or <joint>.effort for each joint".into(),
    };
    format!(
        "{} needs the channels {wanted}; the input has {}",
        ty.ros_name(),
        have.join(", ")
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The research notes' worked example, produced by rosbags and by ROS itself: stamp 1 s
    /// 2 ns, frame "base", force 1 2 3, torque 4 5 6, 76 bytes.
    #[test]
    fn a_wrench_is_the_bytes_ros_writes() {
        let channels = RosType::WrenchStamped.fixed_channels().unwrap();
        let bytes = encode(
            RosType::WrenchStamped,
            1_000_000_002,
            "base",
            &channels,
            &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
        )
        .unwrap();
        assert_eq!(bytes.len(), 76);
        assert_eq!(&bytes[..4], &[0, 1, 0, 0]);
        assert_eq!(&bytes[4..12], &[1, 0, 0, 0, 2, 0, 0, 0]);
        assert_eq!(&bytes[12..21], &[5, 0, 0, 0, b'b', b'a', b's', b'e', 0]);
        assert_eq!(
            &bytes[21..28],
            &[0; 7],
            "the doubles start 8-aligned after the header"
        );
        assert_eq!(&bytes[28..36], &1.0f64.to_le_bytes());
        let back = decode(RosType::WrenchStamped, &bytes).unwrap();
        assert_eq!(back.stamp_ns, Some(1_000_000_002));
        assert_eq!(back.values, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(back.channels, channels);
    }

    #[test]
    fn joint_states_round_trip_by_joint() {
        let channels = vec![
            Channel::new("j1.position", ""),
            Channel::new("j2.position", ""),
            Channel::new("j1.effort", ""),
            Channel::new("j2.effort", ""),
        ];
        let bytes = encode(RosType::JointState, 5, "", &channels, &[0.1, 0.2, 3.0, 4.0]).unwrap();
        let back = decode(RosType::JointState, &bytes).unwrap();
        assert_eq!(back.channels, channels);
        assert_eq!(back.values, [0.1, 0.2, 3.0, 4.0]);
    }

    #[test]
    fn keys_follow_rmw_zenoh_and_the_bridge() {
        let ty = RosType::WrenchStamped;
        assert_eq!(ty.dds_name(), "geometry_msgs::msg::dds_::WrenchStamped_");
        assert_eq!(
            topic_key(Layout::RmwZenoh, 0, "", "/robot1/ft", ty, false),
            format!(
                "0/robot1/ft/geometry_msgs::msg::dds_::WrenchStamped_/{}",
                ty.type_hash()
            )
        );
        assert_eq!(
            topic_key(Layout::RmwZenoh, 3, "", "ft", ty, true),
            "3/ft/geometry_msgs::msg::dds_::WrenchStamped_/*"
        );
        assert_eq!(
            topic_key(Layout::Bridge, 0, "/bot1", "/ft", ty, true),
            "bot1/ft"
        );
        assert_eq!(topic_key(Layout::Bridge, 0, "/", "/ft", ty, false), "ft");
    }

    #[test]
    fn an_attachment_round_trips_and_a_short_one_is_refused() {
        let a = attachment(7, -3, &[9; 16]);
        assert_eq!(a.len(), 33);
        assert_eq!(parse_attachment(&a), Ok((7, -3)));
        assert!(parse_attachment(&a[..20]).unwrap_err().contains("33 bytes"));
    }

    #[test]
    fn bad_payloads_say_what_is_wrong() {
        let ty = RosType::PoseStamped;
        assert!(
            decode(ty, &[0, 1])
                .unwrap_err()
                .contains("shorter than its CDR header")
        );
        assert!(
            decode(ty, &[0, 0, 0, 0, 1])
                .unwrap_err()
                .contains("little-endian plain CDR")
        );
        assert!(
            decode(ty, &[0, 1, 0, 0, 1, 2])
                .unwrap_err()
                .contains("does not decode")
        );
        let mut long = encode_text("x");
        long.extend([1; 8]);
        assert!(decode(RosType::Float64MultiArray, &long).is_err());
        let e = encode(ty, 0, "", &[Channel::new("px", "m")], &[1.0]).unwrap_err();
        assert!(
            e.contains("needs the channels px, py, pz, qx, qy, qz, qw; the input has px[m]"),
            "{e}"
        );
    }
}
