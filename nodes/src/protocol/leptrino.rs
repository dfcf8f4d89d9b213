//! The serial protocol of Leptrino 6-axis force/torque sensors (CFS/PFS USB series, e.g. the
//! CFS034CA301U of paper 000), as the vendor's sample code and the public drivers speak it:
//! frames `DLE STX | body | DLE ETX | BCC`, every 0x10 in the body sent twice, BCC the XOR of
//! the unstuffed body and ETX; a body is `[len, 0xFF, command, result, payload…]`.

/// Data link escape.
pub const DLE: u8 = 0x10;
/// Start of text.
pub const STX: u8 = 0x02;
/// End of text.
pub const ETX: u8 = 0x03;
/// The sensor's answer to a frame it could not read.
pub const NAK: u8 = 0x15;
/// The sensor number every body carries.
const SENSOR: u8 = 0xFF;
/// Longest body accepted (the public drivers' bound).
const MAX_BODY: usize = 128;
/// Counts at the rated load: value = counts × rated limit / 10000.
const COUNTS_AT_RATED_LOAD: f64 = 10_000.0;

/// The requests a driver sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// Model, serial number, firmware version (ASCII).
    ProductInfo = 0x2A,
    /// The six rated limits (N, N·m), the scale of the counts.
    RatedLimits = 0x2B,
    /// One measurement (handshake mode).
    GetOne = 0x30,
    /// Measurements without asking, until stopped (continuous mode).
    StartContinuous = 0x32,
    /// Ends continuous mode.
    StopContinuous = 0x33,
}

/// A whole frame around `body`.
pub fn encode(body: &[u8]) -> Vec<u8> {
    let mut frame = vec![DLE, STX];
    let mut bcc = ETX;
    for &b in body {
        frame.push(b);
        if b == DLE {
            frame.push(DLE);
        }
        bcc ^= b;
    }
    frame.extend([DLE, ETX, bcc]);
    frame
}

/// The frame of a request without payload: body `04 FF command 00`.
pub fn request(command: Command) -> Vec<u8> {
    encode(&[4, SENSOR, command as u8, 0])
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Idle,
    AfterDle,
    Body,
    BodyAfterDle,
    Check,
}

/// Bytes in, checked bodies out: a frame with a bad check byte, a wrong length or sensor
/// number, an overlong body or a broken escape is counted and skipped; bytes between frames
/// are ignored; a frame may arrive in any number of pieces.
#[derive(Debug, Clone)]
pub struct Decoder {
    state: State,
    body: Vec<u8>,
    /// Frames dropped as corrupt.
    pub bad_frames: u64,
    /// NAKs received (the sensor could not read a request).
    pub naks: u64,
}

impl Default for Decoder {
    fn default() -> Self {
        Decoder {
            state: State::Idle,
            body: Vec::with_capacity(MAX_BODY),
            bad_frames: 0,
            naks: 0,
        }
    }
}

impl Decoder {
    /// Feeds bytes; `body(b)` for each good frame, in order.
    pub fn feed(&mut self, bytes: &[u8], body: &mut impl FnMut(&[u8])) {
        for &b in bytes {
            self.state = match (self.state, b) {
                (State::Idle, DLE) => State::AfterDle,
                (State::Idle, _) => State::Idle,
                (State::AfterDle, STX) => {
                    self.body.clear();
                    State::Body
                }
                (State::AfterDle, NAK) => {
                    self.naks += 1;
                    State::Idle
                }
                (State::AfterDle, DLE) => State::AfterDle,
                (State::AfterDle, _) => State::Idle,
                (State::Body, DLE) => State::BodyAfterDle,
                (State::Body, b) => self.push(b),
                (State::BodyAfterDle, DLE) => self.push(DLE),
                (State::BodyAfterDle, ETX) => State::Check,
                (State::BodyAfterDle, STX) => {
                    // A new frame starts inside the last one: that one is lost.
                    self.bad_frames += 1;
                    self.body.clear();
                    State::Body
                }
                (State::BodyAfterDle, _) => {
                    self.bad_frames += 1;
                    State::Idle
                }
                (State::Check, bcc) => {
                    let expected = self.body.iter().fold(ETX, |x, b| x ^ b);
                    let framed = self.body.len() >= 4
                        && usize::from(self.body[0]) == self.body.len()
                        && self.body[1] == SENSOR;
                    if bcc == expected && framed {
                        body(&self.body);
                    } else {
                        self.bad_frames += 1;
                    }
                    State::Idle
                }
            };
        }
    }

    fn push(&mut self, b: u8) -> State {
        if self.body.len() == MAX_BODY {
            self.bad_frames += 1;
            return State::Idle;
        }
        self.body.push(b);
        State::Body
    }
}

/// What a reply's body says, or why it says nothing usable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReplyError {
    /// The sensor refused the request (result byte not 0).
    #[error("the sensor answered command 0x{command:02X} with error {code} ({})", result_text(*code))]
    Refused {
        /// The command answered.
        command: u8,
        /// The result byte.
        code: u8,
    },
    /// The body is not the expected reply.
    #[error(
        "expected the reply to command 0x{expected:02X} of {length} bytes, found command 0x{found:02X} of {found_length} bytes"
    )]
    Unexpected {
        /// The command whose reply was expected.
        expected: u8,
        /// Its body length.
        length: usize,
        /// The command found.
        found: u8,
        /// The length found.
        found_length: usize,
    },
}

fn result_text(code: u8) -> &'static str {
    match code {
        1 => "length error",
        2 => "undefined command",
        3 => "bad value",
        4 => "state error, retry",
        _ => "unknown",
    }
}

/// Checks a reply's header: `command` answered without error, `length` bytes.
fn check(body: &[u8], command: u8, length: usize) -> Result<(), ReplyError> {
    if body.len() >= 4 && body[2] == command && body[3] != 0 {
        return Err(ReplyError::Refused {
            command,
            code: body[3],
        });
    }
    if body.len() < length || body[2] != command {
        return Err(ReplyError::Unexpected {
            expected: command,
            length,
            found: body.get(2).copied().unwrap_or(0),
            found_length: body.len(),
        });
    }
    Ok(())
}

/// The status byte of a measurement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Status(pub u8);

impl Status {
    /// The correction data in ROM is bad.
    pub fn rom_error(self) -> bool {
        self.0 & 0x01 != 0
    }
    /// The sensor reports an error.
    pub fn sensor_error(self) -> bool {
        self.0 & 0x02 != 0
    }
    /// A load above the rated limit.
    pub fn overload(self) -> bool {
        self.0 & 0x04 != 0
    }
}

/// One measurement: raw counts of Fx, Fy, Fz, Mx, My, Mz and the status.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Measurement {
    /// Counts; 10000 is the rated limit.
    pub counts: [i16; 6],
    /// Status bits.
    pub status: Status,
}

impl Measurement {
    /// A measurement reply (to `GetOne` or in continuous mode: 20-byte body).
    pub fn parse(body: &[u8]) -> Result<Self, ReplyError> {
        let command = match body.get(2) {
            Some(&c) if c == Command::StartContinuous as u8 => c,
            _ => Command::GetOne as u8,
        };
        check(body, command, 20)?;
        let mut counts = [0i16; 6];
        for (k, c) in counts.iter_mut().enumerate() {
            *c = i16::from_le_bytes([body[4 + 2 * k], body[5 + 2 * k]]);
        }
        Ok(Measurement {
            counts,
            status: Status(body[18]),
        })
    }

    /// The frame a sensor sends for this measurement (`command` 0x30 or 0x32), for emulators.
    pub fn frame(&self, command: Command) -> Vec<u8> {
        let mut body = vec![20, SENSOR, command as u8, 0];
        for c in self.counts {
            body.extend(c.to_le_bytes());
        }
        body.extend([0, 0, self.status.0, 0]);
        encode(&body)
    }

    /// In N and N·m, given the rated limits.
    pub fn values(&self, limits: &[f64; 6]) -> [f64; 6] {
        std::array::from_fn(|k| f64::from(self.counts[k]) * limits[k] / COUNTS_AT_RATED_LOAD)
    }
}

/// The rated-limits reply: six little-endian f32 (N, N·m).
pub fn parse_limits(body: &[u8]) -> Result<[f64; 6], ReplyError> {
    check(body, Command::RatedLimits as u8, 28)?;
    Ok(std::array::from_fn(|k| {
        let at = 4 + 4 * k;
        f64::from(f32::from_le_bytes([
            body[at],
            body[at + 1],
            body[at + 2],
            body[at + 3],
        ]))
    }))
}

/// The frame of a rated-limits reply, for emulators.
pub fn limits_frame(limits: &[f32; 6]) -> Vec<u8> {
    let mut body = vec![28, SENSOR, Command::RatedLimits as u8, 0];
    for l in limits {
        body.extend(l.to_le_bytes());
    }
    encode(&body)
}

/// The frame of an acknowledgement (a reply without payload), for emulators.
pub fn ack_frame(command: u8, result: u8) -> Vec<u8> {
    encode(&[4, SENSOR, command, result])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hex(s: &str) -> Vec<u8> {
        s.split_whitespace()
            .map(|b| u8::from_str_radix(b, 16).unwrap())
            .collect()
    }

    #[test]
    fn requests_match_the_reference_vectors() {
        // ../shared/reference/sensors.md §1a, computed from the vendor's rules.
        assert_eq!(
            request(Command::ProductInfo),
            hex("10 02 04 FF 2A 00 10 03 D2")
        );
        assert_eq!(
            request(Command::RatedLimits),
            hex("10 02 04 FF 2B 00 10 03 D3")
        );
        assert_eq!(request(Command::GetOne), hex("10 02 04 FF 30 00 10 03 C8"));
        assert_eq!(
            request(Command::StartContinuous),
            hex("10 02 04 FF 32 00 10 03 CA")
        );
        assert_eq!(
            request(Command::StopContinuous),
            hex("10 02 04 FF 33 00 10 03 CB")
        );
        assert_eq!(
            encode(&hex("08 FF A6 00 02 00 00 00")),
            hex("10 02 08 FF A6 00 02 00 00 00 10 03 50")
        );
    }

    const REPLY: &str =
        "10 02 14 FF 30 00 64 00 38 FF 10 10 27 10 10 00 F0 FF 00 00 00 00 00 00 10 03 53";

    #[test]
    fn a_measurement_with_stuffed_bytes_decodes_in_any_pieces() {
        let frame = hex(REPLY);
        for piece in [1, 3, frame.len()] {
            let mut d = Decoder::default();
            let mut got = Vec::new();
            // Noise before, between and after frames is ignored.
            let stream: Vec<u8> = [&[0x55, 0x10, 0x41][..], &frame, &[0x00], &frame].concat();
            for chunk in stream.chunks(piece) {
                d.feed(chunk, &mut |b| got.push(Measurement::parse(b).unwrap()));
            }
            assert_eq!(got.len(), 2, "pieces of {piece}");
            assert_eq!(got[0].counts, [100, -200, 10000, 16, -16, 0]);
            assert_eq!(d.bad_frames, 0);
        }
        let m = Measurement::parse(&{
            let mut body = Vec::new();
            Decoder::default().feed(&frame, &mut |b| body = b.to_vec());
            body
        })
        .unwrap();
        let limits = [200.0, 200.0, 400.0, 4.0, 4.0, 4.0];
        assert_eq!(m.values(&limits), [2.0, -4.0, 400.0, 0.0064, -0.0064, 0.0]);
        // An encoded body decodes to itself.
        let mut d = Decoder::default();
        let mut body = Vec::new();
        d.feed(
            &encode(&hex(
                "14 FF 30 00 64 00 38 FF 10 27 10 00 F0 FF 00 00 00 00 04 00",
            )),
            &mut |b| body = b.to_vec(),
        );
        assert!(Measurement::parse(&body).unwrap().status.overload());
        // The emulator's side encodes the reference reply.
        let m = Measurement {
            counts: [100, -200, 10000, 16, -16, 0],
            status: Status(0),
        };
        assert_eq!(m.frame(Command::GetOne), frame);
    }

    #[test]
    fn corrupt_frames_are_counted_and_skipped() {
        let good = hex(REPLY);
        let mut bad_check = good.clone();
        *bad_check.last_mut().unwrap() ^= 0xFF;
        let mut broken_escape = good.clone();
        broken_escape[11] = 0x41; // "10 10" becomes "10 41"
        let stream = [bad_check, broken_escape, hex("10 15"), good].concat();
        let mut d = Decoder::default();
        let mut count = 0;
        d.feed(&stream, &mut |b| {
            Measurement::parse(b).unwrap();
            count += 1;
        });
        assert_eq!((count, d.bad_frames, d.naks), (1, 2, 1));
    }

    #[test]
    fn replies_are_checked() {
        let mut limits_body = vec![28, 0xFF, 0x2B, 0];
        for v in [100.0f32, 100.0, 200.0, 2.0, 2.0, 2.5] {
            limits_body.extend(v.to_le_bytes());
        }
        assert_eq!(
            parse_limits(&limits_body).unwrap(),
            [100.0, 100.0, 200.0, 2.0, 2.0, 2.5]
        );
        assert_eq!(
            limits_frame(&[100.0, 100.0, 200.0, 2.0, 2.0, 2.5]),
            encode(&limits_body)
        );
        let refused = [4, 0xFF, 0x2B, 2];
        let e = parse_limits(&refused).unwrap_err().to_string();
        assert!(e.contains("error 2 (undefined command)"), "{e}");
        let e = Measurement::parse(&limits_body).unwrap_err().to_string();
        assert!(e.contains("expected the reply to command 0x30"), "{e}");
    }
}
