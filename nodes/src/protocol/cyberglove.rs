//! The 8-bit serial protocol of the CyberGlove II (as the public drivers speak it: asr, TAMS,
//! Shadow): queries `?X` answered `? X value… NUL`, setters `X value` echoed `X NUL`, and
//! records `S`/`G`, one byte per enabled sensor, a NUL at the end. Sensor bytes are 1..=254,
//! so a NUL inside a record means it was cut short and is a reliable point to resynchronise.

/// Stops streaming (`^C`).
pub const STOP: u8 = 0x03;
/// Header of a streamed record, and the command that starts streaming.
pub const STREAM: u8 = b'S';
/// Header of a polled record, and the command that asks for one.
pub const POLL: u8 = b'G';

/// The 22 sensors of a CyberGlove II in record order (TAMS cybergloveraw.cpp).
pub const SENSORS_22: [&str; 22] = [
    "thumb_rotate",
    "thumb_mpj",
    "thumb_ij",
    "thumb_ab",
    "index_mpj",
    "index_pij",
    "index_dij",
    "middle_mpj",
    "middle_pij",
    "middle_dij",
    "middle_index_ab",
    "ring_mpj",
    "ring_pij",
    "ring_dij",
    "ring_middle_ab",
    "pinkie_mpj",
    "pinkie_pij",
    "pinkie_dij",
    "pinkie_ring_ab",
    "palm_arch",
    "wrist_pitch",
    "wrist_yaw",
];

/// The value byte of the reply to query `?letter` (e.g. `S`: sensors, `N`: enabled sensors),
/// once `bytes` (everything received since asking) holds all of it.
pub fn query_reply(bytes: &[u8], letter: u8) -> Option<u8> {
    let at = bytes.windows(2).position(|w| w == [b'?', letter])?;
    match bytes.get(at + 2..at + 4) {
        Some(&[value, 0]) => Some(value),
        _ => None,
    }
}

/// Whether `bytes` holds the echo `letter NUL` of a setter.
pub fn setter_echo(bytes: &[u8], letter: u8) -> bool {
    bytes.windows(2).any(|w| w == [letter, 0])
}

/// One record for `values` (1..=254 each) under `header`, as a glove sends it.
pub fn record(header: u8, values: &[u8]) -> Vec<u8> {
    let mut r = Vec::with_capacity(values.len() + 2);
    r.push(header);
    r.extend_from_slice(values);
    r.push(0);
    r
}

/// A sensor byte as a fraction of its range, 0 to 1. The bytes a glove sends are 1..=254; a
/// 255 (line noise, a wrong baud rate) is taken as 254, so that the value stays in range.
pub fn fraction(byte: u8) -> f64 {
    f64::from(byte.clamp(1, 254) - 1) / 253.0
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    /// Dropping bytes until a NUL.
    Resync,
    Header,
    Values,
    End,
    ErrorCode,
}

/// Bytes in, complete records out: a record cut short, overlong or with a wrong header is
/// counted and skipped; records the glove flags (`e s` sample error, `e g` glove unplugged)
/// are counted apart.
#[derive(Debug, Clone)]
pub struct RecordDecoder {
    sensors: usize,
    header: u8,
    state: State,
    values: Vec<u8>,
    /// Records dropped as corrupt.
    pub bad_records: u64,
    /// Records the glove itself flagged.
    pub flagged: u64,
}

impl RecordDecoder {
    /// Records of `sensors` bytes under `header` ([`STREAM`] or [`POLL`]).
    pub fn new(sensors: usize, header: u8) -> Self {
        RecordDecoder {
            sensors,
            header,
            state: State::Header,
            values: Vec::with_capacity(sensors),
            bad_records: 0,
            flagged: 0,
        }
    }

    /// Feeds bytes; `record(values)` for each good record, in order.
    pub fn feed(&mut self, bytes: &[u8], record: &mut impl FnMut(&[u8])) {
        for &b in bytes {
            self.state = match (self.state, b) {
                (State::Resync, 0) => State::Header,
                (State::Resync, _) => State::Resync,
                (State::Header, 0) => State::Header,
                (State::Header, h) if h == self.header => {
                    self.values.clear();
                    if self.sensors == 0 {
                        State::End
                    } else {
                        State::Values
                    }
                }
                (State::Header, _) => self.bad(),
                (State::Values, 0) => {
                    self.bad_records += 1;
                    State::Header
                }
                (State::Values, v) => {
                    self.values.push(v);
                    if self.values.len() == self.sensors {
                        State::End
                    } else {
                        State::Values
                    }
                }
                (State::End, 0) => {
                    record(&self.values);
                    State::Header
                }
                (State::End, b'e') => State::ErrorCode,
                (State::End, _) => self.bad(),
                (State::ErrorCode, _) => {
                    self.flagged += 1;
                    State::Resync
                }
            };
        }
    }

    fn bad(&mut self) -> State {
        self.bad_records += 1;
        State::Resync
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_decode_in_any_pieces_and_damage_is_skipped() {
        let a: Vec<u8> = (1..=22).collect();
        let b: Vec<u8> = (100..122).collect();
        let mut short = record(STREAM, &a);
        short.remove(5); // one sensor byte lost: the NUL arrives early
        let mut long = record(STREAM, &b);
        long.insert(3, 77); // one byte too many: no NUL where expected
        let flagged = [&[STREAM][..], &a, b"es", &[0]].concat();
        let stream = [
            record(STREAM, &a),
            short,
            record(STREAM, &b),
            long,
            flagged,
            record(STREAM, &b),
        ]
        .concat();
        for piece in [1, 7, stream.len()] {
            let mut d = RecordDecoder::new(22, STREAM);
            let mut got = Vec::new();
            for chunk in stream.chunks(piece) {
                d.feed(chunk, &mut |r| got.push(r.to_vec()));
            }
            assert_eq!(got, [a.clone(), b.clone(), b.clone()], "pieces of {piece}");
            assert_eq!((d.bad_records, d.flagged), (2, 1));
        }
    }

    #[test]
    fn replies_and_values() {
        assert_eq!(query_reply(b"\x00?S\x16\x00", b'S'), Some(22));
        assert_eq!(query_reply(b"?S\x16", b'S'), None);
        assert_eq!(query_reply(b"?N\x12\x00", b'S'), None);
        assert!(setter_echo(b"U\x00", b'U'));
        assert_eq!((fraction(1), fraction(254)), (0.0, 1.0));
        // Out of the protocol's range; 255 was 254/253 before (found by the fuzz target).
        assert_eq!((fraction(0), fraction(255)), (0.0, 1.0));
        let mut d = RecordDecoder::new(1, STREAM);
        let mut got = Vec::new();
        d.feed(&record(STREAM, &[255]), &mut |r| got.push(fraction(r[0])));
        assert_eq!(got, [1.0]);
    }
}
