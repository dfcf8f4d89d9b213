//! The binary wire encoding of [`Message`]s on Zenoh, version 1.
//!
//! Every integer and float is little-endian; a `str` is a `u16` byte length followed by UTF-8.
//! A message is a header followed by a body that depends on the kind byte:
//!
//! | field    | type      | notes                                  |
//! |----------|-----------|----------------------------------------|
//! | magic    | `[u8; 2]` | `b"SF"`                                |
//! | version  | `u8`      | [`WIRE_VERSION`]                       |
//! | kind     | `u8`      | 1 samples, 2 change point, 3 segment, 4 cluster label, 5 gap, 6 end of stream |
//! | stream   | `str`     |                                        |
//! | seq      | `u64`     | per-port sequence number               |
//!
//! Bodies:
//! - samples: `recv_time_ns: i64`, `n_channels: u16`, `n_channels × (name: str, unit: str)`,
//!   `n_samples: u32`, `n_samples × timestamp_ns: i64`, `n_samples × n_channels × value: f64`
//!   (sample-major);
//! - change point: `t_ns: i64`, `index: u64`, `score: f64`, `probability: f64`;
//! - segment: `start_ns: i64`, `end_ns: i64`, `start_index: u64`, `end_index: u64`, `label: str`;
//! - cluster label: `start_ns: i64`, `end_ns: i64`, `cluster: i64`, `label: str`;
//! - gap: `from_ns: i64`, `to_ns: i64`, `reason: str`;
//! - end of stream: nothing.
//!
//! Bytes after the body are an error, so a reader never silently ignores data it does not know.

use std::sync::Arc;

use crate::message::{Body, ChangePoint, Channel, ClusterLabel, Gap, Message, Samples, Segment};

/// The version this build writes and reads.
pub const WIRE_VERSION: u8 = 1;
const MAGIC: [u8; 2] = *b"SF";
/// Bytes of magic, version and kind at the start of every message: enough to tell its kind.
pub const HEADER_LEN: usize = 4;

const KIND_SAMPLES: u8 = 1;
const KIND_CHANGE_POINT: u8 = 2;
const KIND_SEGMENT: u8 = 3;
const KIND_CLUSTER_LABEL: u8 = 4;
const KIND_GAP: u8 = 5;
const KIND_END_OF_STREAM: u8 = 6;

/// Why a payload could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// The payload does not start with `SF`.
    #[error("not a segflow message (expected magic bytes \"SF\", found {found:?})")]
    BadMagic {
        /// The first bytes found.
        found: Vec<u8>,
    },
    /// Written by a different version of the format.
    #[error("unsupported wire version {found} (this build reads version {WIRE_VERSION})")]
    UnknownVersion {
        /// The version byte found.
        found: u8,
    },
    /// A kind byte this version does not define.
    #[error("unknown message kind {found} (version {WIRE_VERSION} defines kinds 1 to 6)")]
    UnknownKind {
        /// The kind byte found.
        found: u8,
    },
    /// The payload ends before the message does.
    #[error("truncated message: needed {needed} more bytes for {field} at offset {offset}")]
    Truncated {
        /// What was being read.
        field: &'static str,
        /// Where it starts.
        offset: usize,
        /// How many bytes were missing.
        needed: usize,
    },
    /// A string field is not UTF-8.
    #[error("field {field} at offset {offset} is not valid UTF-8")]
    BadUtf8 {
        /// Which field.
        field: &'static str,
        /// Where it starts.
        offset: usize,
    },
    /// Bytes remain after the message.
    #[error("{extra} unexpected bytes after the end of the message")]
    TrailingBytes {
        /// How many.
        extra: usize,
    },
    /// A sample batch whose value count is not samples × channels.
    #[error("a batch holds {found} values where samples × channels is {expected}")]
    ValueCount {
        /// Values present.
        found: usize,
        /// Samples × channels.
        expected: usize,
    },
    /// A length that cannot be represented in the format.
    #[error("{field} is too long for the wire format ({len}, at most {max})")]
    TooLong {
        /// Which field.
        field: &'static str,
        /// Its length.
        len: usize,
        /// The limit.
        max: usize,
    },
}

/// Whether an encoded payload is an end-of-stream, without decoding it.
pub fn is_end_of_stream(payload: &[u8]) -> bool {
    payload.len() >= HEADER_LEN && payload[..2] == MAGIC && payload[3] == KIND_END_OF_STREAM
}

/// Encodes a message. Fails only for strings over 65535 bytes or more than 65535 channels.
pub fn encode(msg: &Message) -> Result<Vec<u8>, WireError> {
    let mut out = Vec::with_capacity(encoded_len_hint(msg));
    out.extend_from_slice(&MAGIC);
    out.push(WIRE_VERSION);
    out.push(kind_byte(&msg.body));
    put_str(&mut out, "stream", &msg.stream)?;
    out.extend_from_slice(&msg.seq.to_le_bytes());
    match &msg.body {
        Body::Samples(s) => {
            let width = s.channels.len();
            if s.values.len() != s.timestamps_ns.len() * width {
                return Err(WireError::ValueCount {
                    found: s.values.len(),
                    expected: s.timestamps_ns.len() * width,
                });
            }
            out.extend_from_slice(&s.recv_time_ns.to_le_bytes());
            let n_channels = u16::try_from(width).map_err(|_| WireError::TooLong {
                field: "channels",
                len: width,
                max: u16::MAX as usize,
            })?;
            out.extend_from_slice(&n_channels.to_le_bytes());
            for c in s.channels.iter() {
                put_str(&mut out, "channel name", &c.name)?;
                put_str(&mut out, "channel unit", &c.unit)?;
            }
            let n_samples = u32::try_from(s.len()).map_err(|_| WireError::TooLong {
                field: "samples",
                len: s.len(),
                max: u32::MAX as usize,
            })?;
            out.extend_from_slice(&n_samples.to_le_bytes());
            put_array(&mut out, &s.timestamps_ns);
            put_array(&mut out, &s.values);
        }
        Body::ChangePoint(c) => {
            out.extend_from_slice(&c.t_ns.to_le_bytes());
            out.extend_from_slice(&c.index.to_le_bytes());
            out.extend_from_slice(&c.score.to_le_bytes());
            out.extend_from_slice(&c.probability.to_le_bytes());
        }
        Body::Segment(s) => {
            out.extend_from_slice(&s.start_ns.to_le_bytes());
            out.extend_from_slice(&s.end_ns.to_le_bytes());
            out.extend_from_slice(&s.start_index.to_le_bytes());
            out.extend_from_slice(&s.end_index.to_le_bytes());
            put_str(&mut out, "label", &s.label)?;
        }
        Body::ClusterLabel(c) => {
            out.extend_from_slice(&c.start_ns.to_le_bytes());
            out.extend_from_slice(&c.end_ns.to_le_bytes());
            out.extend_from_slice(&c.cluster.to_le_bytes());
            put_str(&mut out, "label", &c.label)?;
        }
        Body::Gap(g) => {
            out.extend_from_slice(&g.from_ns.to_le_bytes());
            out.extend_from_slice(&g.to_ns.to_le_bytes());
            put_str(&mut out, "reason", &g.reason)?;
        }
        Body::EndOfStream => {}
    }
    Ok(out)
}

fn kind_byte(body: &Body) -> u8 {
    match body {
        Body::Samples(_) => KIND_SAMPLES,
        Body::ChangePoint(_) => KIND_CHANGE_POINT,
        Body::Segment(_) => KIND_SEGMENT,
        Body::ClusterLabel(_) => KIND_CLUSTER_LABEL,
        Body::Gap(_) => KIND_GAP,
        Body::EndOfStream => KIND_END_OF_STREAM,
    }
}

fn encoded_len_hint(msg: &Message) -> usize {
    let body = match &msg.body {
        Body::Samples(s) => {
            18 + s
                .channels
                .iter()
                .map(|c| 4 + c.name.len() + c.unit.len())
                .sum::<usize>()
                + 8 * (s.timestamps_ns.len() + s.values.len())
        }
        _ => 64,
    };
    HEADER_LEN + 2 + msg.stream.len() + 8 + body
}

fn put_str(out: &mut Vec<u8>, field: &'static str, s: &str) -> Result<(), WireError> {
    let len = u16::try_from(s.len()).map_err(|_| WireError::TooLong {
        field,
        len: s.len(),
        max: u16::MAX as usize,
    })?;
    out.extend_from_slice(&len.to_le_bytes());
    out.extend_from_slice(s.as_bytes());
    Ok(())
}

/// Appends 8-byte numbers little-endian: one copy on little-endian machines.
fn put_array<T: bytemuck::Pod + ToLe>(out: &mut Vec<u8>, values: &[T]) {
    if cfg!(target_endian = "little") {
        out.extend_from_slice(bytemuck::cast_slice(values));
    } else {
        for v in values {
            out.extend_from_slice(&v.to_le());
        }
    }
}

/// The 8-byte numbers of the format.
trait ToLe: Sized {
    fn to_le(self) -> [u8; 8];
    fn from_le(bytes: [u8; 8]) -> Self;
}

impl ToLe for f64 {
    fn to_le(self) -> [u8; 8] {
        self.to_le_bytes()
    }
    fn from_le(bytes: [u8; 8]) -> Self {
        f64::from_le_bytes(bytes)
    }
}

impl ToLe for i64 {
    fn to_le(self) -> [u8; 8] {
        self.to_le_bytes()
    }
    fn from_le(bytes: [u8; 8]) -> Self {
        i64::from_le_bytes(bytes)
    }
}

/// Decodes payloads, reusing the channel list of the previous batch when it is unchanged so a
/// steady stream does not allocate channel names per message.
#[derive(Debug, Default)]
pub struct Decoder {
    last_channels: Option<(Vec<u8>, Arc<[Channel]>)>,
}

impl Decoder {
    /// A decoder with an empty channel cache.
    pub fn new() -> Self {
        Self::default()
    }

    /// Decodes one payload.
    pub fn decode(&mut self, payload: &[u8]) -> Result<Message, WireError> {
        let mut r = Reader {
            buf: payload,
            pos: 0,
        };
        let magic = r.take("magic", 2)?;
        if magic != MAGIC {
            return Err(WireError::BadMagic {
                found: magic.to_vec(),
            });
        }
        let version = r.u8("version")?;
        if version != WIRE_VERSION {
            return Err(WireError::UnknownVersion { found: version });
        }
        let kind = r.u8("kind")?;
        let stream = r.string("stream")?;
        let seq = r.u64("seq")?;
        let body = match kind {
            KIND_SAMPLES => Body::Samples(self.samples(&mut r)?),
            KIND_CHANGE_POINT => Body::ChangePoint(ChangePoint {
                t_ns: r.i64("t_ns")?,
                index: r.u64("index")?,
                score: r.f64("score")?,
                probability: r.f64("probability")?,
            }),
            KIND_SEGMENT => Body::Segment(Segment {
                start_ns: r.i64("start_ns")?,
                end_ns: r.i64("end_ns")?,
                start_index: r.u64("start_index")?,
                end_index: r.u64("end_index")?,
                label: r.string("label")?,
            }),
            KIND_CLUSTER_LABEL => Body::ClusterLabel(ClusterLabel {
                start_ns: r.i64("start_ns")?,
                end_ns: r.i64("end_ns")?,
                cluster: r.i64("cluster")?,
                label: r.string("label")?,
            }),
            KIND_GAP => Body::Gap(Gap {
                from_ns: r.i64("from_ns")?,
                to_ns: r.i64("to_ns")?,
                reason: r.string("reason")?,
            }),
            KIND_END_OF_STREAM => Body::EndOfStream,
            other => return Err(WireError::UnknownKind { found: other }),
        };
        if r.pos != payload.len() {
            return Err(WireError::TrailingBytes {
                extra: payload.len() - r.pos,
            });
        }
        Ok(Message { stream, seq, body })
    }

    fn samples(&mut self, r: &mut Reader<'_>) -> Result<Samples, WireError> {
        let recv_time_ns = r.i64("recv_time_ns")?;
        let channels_start = r.pos;
        let n_channels = r.u16("n_channels")? as usize;
        for _ in 0..n_channels {
            r.str_bytes("channel name")?;
            r.str_bytes("channel unit")?;
        }
        let channel_bytes = &r.buf[channels_start..r.pos];
        let channels = match &self.last_channels {
            Some((bytes, channels)) if bytes.as_slice() == channel_bytes => channels.clone(),
            _ => {
                let mut cr = Reader {
                    buf: r.buf,
                    pos: channels_start + 2,
                };
                let mut list = Vec::with_capacity(n_channels);
                for _ in 0..n_channels {
                    list.push(Channel {
                        name: cr.string("channel name")?,
                        unit: cr.string("channel unit")?,
                    });
                }
                let channels: Arc<[Channel]> = list.into();
                self.last_channels = Some((channel_bytes.to_vec(), channels.clone()));
                channels
            }
        };
        let n_samples = r.u32("n_samples")? as usize;
        let timestamps_ns = r.array::<i64>("timestamps", n_samples)?;
        let n_values = n_samples
            .checked_mul(n_channels)
            .ok_or(WireError::Truncated {
                field: "values",
                offset: r.pos,
                needed: usize::MAX,
            })?;
        let values = r.array::<f64>("values", n_values)?;
        Ok(Samples {
            recv_time_ns,
            channels,
            timestamps_ns,
            values,
        })
    }
}

/// Decodes one payload without a channel cache.
pub fn decode(payload: &[u8]) -> Result<Message, WireError> {
    Decoder::new().decode(payload)
}

struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, field: &'static str, n: usize) -> Result<&'a [u8], WireError> {
        let available = self.buf.len() - self.pos;
        if n > available {
            return Err(WireError::Truncated {
                field,
                offset: self.pos,
                needed: n - available,
            });
        }
        let bytes = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(bytes)
    }

    fn fixed<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], WireError> {
        let bytes = self.take(field, N)?;
        let mut out = [0u8; N];
        out.copy_from_slice(bytes);
        Ok(out)
    }

    fn u8(&mut self, field: &'static str) -> Result<u8, WireError> {
        Ok(self.fixed::<1>(field)?[0])
    }
    fn u16(&mut self, field: &'static str) -> Result<u16, WireError> {
        Ok(u16::from_le_bytes(self.fixed(field)?))
    }
    fn u32(&mut self, field: &'static str) -> Result<u32, WireError> {
        Ok(u32::from_le_bytes(self.fixed(field)?))
    }
    fn u64(&mut self, field: &'static str) -> Result<u64, WireError> {
        Ok(u64::from_le_bytes(self.fixed(field)?))
    }
    fn i64(&mut self, field: &'static str) -> Result<i64, WireError> {
        Ok(i64::from_le_bytes(self.fixed(field)?))
    }
    fn f64(&mut self, field: &'static str) -> Result<f64, WireError> {
        Ok(f64::from_le_bytes(self.fixed(field)?))
    }

    fn str_bytes(&mut self, field: &'static str) -> Result<&'a [u8], WireError> {
        let len = self.u16(field)? as usize;
        self.take(field, len)
    }

    fn string(&mut self, field: &'static str) -> Result<String, WireError> {
        let offset = self.pos;
        let bytes = self.str_bytes(field)?;
        std::str::from_utf8(bytes)
            .map(str::to_owned)
            .map_err(|_| WireError::BadUtf8 { field, offset })
    }

    /// Reads `n` 8-byte numbers: one copy on little-endian machines (the payload need not be
    /// aligned).
    fn array<T: bytemuck::Pod + ToLe>(
        &mut self,
        field: &'static str,
        n: usize,
    ) -> Result<Vec<T>, WireError> {
        let len = n.checked_mul(8).ok_or(WireError::Truncated {
            field,
            offset: self.pos,
            needed: usize::MAX,
        })?;
        let bytes = self.take(field, len)?;
        if cfg!(target_endian = "little") {
            Ok(bytemuck::pod_collect_to_vec(bytes))
        } else {
            Ok(bytes
                .chunks_exact(8)
                .map(|c| {
                    let mut a = [0u8; 8];
                    a.copy_from_slice(c);
                    T::from_le(a)
                })
                .collect())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn samples() -> Message {
        Message {
            stream: "ft".into(),
            seq: 7,
            body: Body::Samples(Samples {
                recv_time_ns: 123,
                channels: vec![Channel::new("fx", "N"), Channel::new("mz", "Nm")].into(),
                timestamps_ns: vec![0, 8_000_000],
                values: vec![1.5, -2.0, f64::NAN, 4.0],
            }),
        }
    }

    fn all_kinds() -> Vec<Message> {
        let bodies = vec![
            Body::ChangePoint(ChangePoint {
                t_ns: 5,
                index: 3,
                score: 12.0,
                probability: 0.25,
            }),
            Body::Segment(Segment {
                start_ns: 1,
                end_ns: 2,
                start_index: 3,
                end_index: 4,
                label: "ar2".into(),
            }),
            Body::ClusterLabel(ClusterLabel {
                start_ns: 1,
                end_ns: 2,
                cluster: -1,
                label: "noise".into(),
            }),
            Body::Gap(Gap {
                from_ns: 10,
                to_ns: 20,
                reason: "device vanished".into(),
            }),
            Body::EndOfStream,
        ];
        bodies
            .into_iter()
            .map(|b| Message {
                stream: "s".into(),
                seq: 1,
                body: b,
            })
            .collect()
    }

    #[test]
    fn every_kind_round_trips() {
        for msg in all_kinds() {
            assert_eq!(decode(&encode(&msg).unwrap()).unwrap(), msg);
        }
        let bytes = encode(&samples()).unwrap();
        let back = decode(&bytes).unwrap();
        // NaN != NaN, so compare bit patterns.
        let (Body::Samples(a), Body::Samples(b)) = (&samples().body, &back.body) else {
            panic!("kind changed");
        };
        assert_eq!(a.channels, b.channels);
        assert_eq!(a.timestamps_ns, b.timestamps_ns);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a.values), bits(&b.values));
    }

    #[test]
    fn layout_matches_the_documented_header() {
        let bytes = encode(&samples()).unwrap();
        assert_eq!(&bytes[..4], &[b'S', b'F', 1, 1]);
        assert_eq!(&bytes[4..6], &2u16.to_le_bytes());
        assert_eq!(&bytes[6..8], b"ft");
        assert_eq!(&bytes[8..16], &7u64.to_le_bytes());
        // header 16 + recv 8 + n_channels 2 + (2+2+2+1)+(2+2+2+2) + n_samples 4 + 2*8 + 4*8
        assert_eq!(bytes.len(), 16 + 8 + 2 + 7 + 8 + 4 + 16 + 32);
        assert_eq!(
            encode(all_kinds().last().unwrap()).unwrap()[3],
            KIND_END_OF_STREAM
        );
    }

    #[test]
    fn every_truncation_is_an_error_not_a_panic() {
        for msg in all_kinds().into_iter().chain([samples()]) {
            let bytes = encode(&msg).unwrap();
            for cut in 0..bytes.len() {
                let err = decode(&bytes[..cut]).unwrap_err();
                assert!(
                    matches!(
                        err,
                        WireError::Truncated { .. } | WireError::BadMagic { .. }
                    ),
                    "cut at {cut}: {err}"
                );
            }
        }
    }

    #[test]
    fn unknown_version_kind_and_trailing_bytes_are_named() {
        let mut bytes = encode(&samples()).unwrap();
        bytes[2] = 9;
        assert_eq!(
            decode(&bytes).unwrap_err().to_string(),
            "unsupported wire version 9 (this build reads version 1)"
        );
        bytes[2] = 1;
        bytes[3] = 42;
        assert_eq!(
            decode(&bytes).unwrap_err(),
            WireError::UnknownKind { found: 42 }
        );
        let mut long = encode(&samples()).unwrap();
        long.push(0);
        assert_eq!(
            decode(&long).unwrap_err(),
            WireError::TrailingBytes { extra: 1 }
        );
        assert!(matches!(
            decode(b"XX\x01\x06").unwrap_err(),
            WireError::BadMagic { .. }
        ));
    }

    #[test]
    fn decoder_reuses_unchanged_channels() {
        let mut d = Decoder::new();
        let bytes = encode(&samples()).unwrap();
        let (Body::Samples(a), Body::Samples(b)) = (
            d.decode(&bytes).unwrap().body,
            d.decode(&bytes).unwrap().body,
        ) else {
            panic!("kind changed");
        };
        assert!(Arc::ptr_eq(&a.channels, &b.channels));
    }

    #[test]
    fn mismatched_value_count_is_refused() {
        let mut msg = samples();
        if let Body::Samples(s) = &mut msg.body {
            s.values.pop();
        }
        assert!(encode(&msg).is_err());
    }
}
