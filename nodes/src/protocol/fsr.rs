//! segflow's line format for fingertip force-sensing resistors read by a microcontroller
//! (the README has the reference firmware sketch):
//!
//! ```text
//! $FSR,<seq>,<t_us>,<c1>,...,<cn>*<XX>\r\n
//! ```
//!
//! `seq` counts lines (wrapping at 2^32), `t_us` is the microcontroller's `micros()`, `c1..cn`
//! are ADC counts, and `XX` is the XOR of the bytes between `$` and `*` in two hex digits, as
//! in NMEA 0183. Anything else on the line (boot messages, a line cut by the reset when the
//! port opens) is skipped and counted.

/// Longest line accepted, bytes.
const MAX_LINE: usize = 256;

/// One good line.
#[derive(Debug, Clone, PartialEq)]
pub struct Line {
    /// Line counter.
    pub seq: u32,
    /// The microcontroller's clock, µs.
    pub t_us: u64,
    /// ADC counts, one per sensor.
    pub counts: Vec<f64>,
}

/// XOR of the bytes of `body` (the text between `$` and `*`).
pub fn checksum(body: &str) -> u8 {
    body.bytes().fold(0, |x, b| x ^ b)
}

/// The line a microcontroller sends, for emulators and the documentation.
pub fn format_line(seq: u32, t_us: u64, counts: &[u32]) -> String {
    let mut body = format!("FSR,{seq},{t_us}");
    for c in counts {
        body.push_str(&format!(",{c}"));
    }
    format!("${body}*{:02X}\r\n", checksum(&body))
}

/// Parses one line (without its line end), or says why it is not one.
pub fn parse_line(line: &str) -> Result<Line, String> {
    let line = line.trim_end_matches('\r');
    let rest = line
        .strip_prefix('$')
        .ok_or_else(|| "does not start with `$`".to_owned())?;
    let (body, check) = rest
        .rsplit_once('*')
        .ok_or_else(|| "has no `*` before the checksum".to_owned())?;
    let check = u8::from_str_radix(check, 16)
        .map_err(|_| format!("checksum `{check}` is not two hex digits"))?;
    if checksum(body) != check {
        return Err(format!(
            "checksum {check:02X} does not match the line's {:02X}",
            checksum(body)
        ));
    }
    let mut fields = body.split(',');
    if fields.next() != Some("FSR") {
        return Err("is not an `FSR` line".into());
    }
    let mut number = |what: &str| -> Result<u64, String> {
        let f = fields.next().ok_or_else(|| format!("has no {what}"))?;
        f.parse()
            .map_err(|_| format!("{what} `{f}` is not a count"))
    };
    let seq = number("sequence number")?;
    let t_us = number("time")?;
    let counts = fields
        .map(|f| {
            f.parse::<u32>()
                .map(f64::from)
                .map_err(|_| format!("ADC value `{f}` is not a count"))
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Line {
        seq: seq as u32,
        t_us,
        counts,
    })
}

/// Bytes in, good lines out; bad lines are counted (and the first reason kept), lines
/// missing from the sequence numbers are counted too.
#[derive(Debug, Clone, Default)]
pub struct LineDecoder {
    partial: Vec<u8>,
    overlong: bool,
    last_seq: Option<u32>,
    /// Lines skipped as malformed.
    pub bad_lines: u64,
    /// Why the last bad line was skipped.
    pub last_error: Option<String>,
    /// Lines the sequence numbers say were lost on the way.
    pub missed: u64,
}

impl LineDecoder {
    /// Feeds bytes; `line(l)` for each good line.
    pub fn feed(&mut self, bytes: &[u8], line: &mut impl FnMut(Line)) {
        for &b in bytes {
            if b != b'\n' {
                if self.partial.len() == MAX_LINE {
                    self.overlong = true;
                } else {
                    self.partial.push(b);
                }
                continue;
            }
            let text = String::from_utf8_lossy(&self.partial).into_owned();
            self.partial.clear();
            let parsed = if std::mem::take(&mut self.overlong) {
                Err(format!("is longer than {MAX_LINE} bytes"))
            } else {
                parse_line(&text)
            };
            match parsed {
                Ok(l) => {
                    if let Some(last) = self.last_seq {
                        self.missed +=
                            u64::from(l.seq.wrapping_sub(last).wrapping_sub(1)).min(1 << 20);
                    }
                    self.last_seq = Some(l.seq);
                    line(l);
                }
                Err(e) => {
                    self.bad_lines += 1;
                    self.last_error = Some(format!("{text:?} {e}"));
                }
            }
        }
    }

    /// Forgets the sequence (a new connection, the board reset).
    pub fn restart(&mut self) {
        self.partial.clear();
        self.overlong = false;
        self.last_seq = None;
    }
}

/// ADC counts to newtons.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(tag = "model", rename_all = "snake_case", deny_unknown_fields)]
pub enum Calibration {
    /// The FSR above a pull-down resistor to ground, read as a voltage: the FSR's conductance
    /// gives the force by the piecewise-linear fit of the Adafruit FSR guide (G ≤ 1000 µS:
    /// F = G/80 N, above: F = (G − 1000)/30 N). Same for every sensor.
    Divider {
        /// The pull-down resistor, ohms; default 10000.
        #[serde(default = "default_resistor")]
        resistor_ohm: f64,
        /// The ADC count at the supply voltage; default 1023 (10-bit AVR; 4095 for 12 bits).
        #[serde(default = "default_adc_max")]
        adc_max: f64,
    },
    /// Per sensor: force = gain × (count − offset), newtons, from the user's own weights.
    Linear {
        /// Newtons per count, one per sensor.
        gain: Vec<f64>,
        /// Count at zero force, one per sensor.
        offset: Vec<f64>,
    },
    /// No conversion: ADC counts.
    Counts,
}

fn default_resistor() -> f64 {
    10_000.0
}
fn default_adc_max() -> f64 {
    1023.0
}

impl Default for Calibration {
    fn default() -> Self {
        Calibration::Divider {
            resistor_ohm: default_resistor(),
            adc_max: default_adc_max(),
        }
    }
}

impl Calibration {
    /// Checks the numbers for `sensors` sensors.
    pub fn check(&self, sensors: usize) -> Result<(), String> {
        match self {
            Calibration::Divider {
                resistor_ohm,
                adc_max,
            } => {
                if !(resistor_ohm.is_finite() && *resistor_ohm > 0.0) {
                    return Err(format!(
                        "resistor_ohm must be positive, found {resistor_ohm}"
                    ));
                }
                if !(adc_max.is_finite() && *adc_max >= 1.0) {
                    return Err(format!("adc_max must be at least 1, found {adc_max}"));
                }
            }
            Calibration::Linear { gain, offset } => {
                if gain.len() != sensors || offset.len() != sensors {
                    return Err(format!(
                        "gain and offset need one value per sensor ({sensors}), found {} and {}",
                        gain.len(),
                        offset.len()
                    ));
                }
                if gain.iter().chain(offset).any(|v| !v.is_finite()) {
                    return Err("gain and offset must be finite numbers".into());
                }
            }
            Calibration::Counts => {}
        }
        Ok(())
    }

    /// The force of sensor `k` at ADC `count`: newtons, or counts for [`Calibration::Counts`].
    pub fn force(&self, k: usize, count: f64) -> f64 {
        match self {
            Calibration::Divider {
                resistor_ohm,
                adc_max,
            } => {
                let v = (count / adc_max).clamp(0.0, 1.0);
                if v <= 0.0 {
                    return 0.0;
                }
                // Vo/Vcc = R / (R + R_fsr)  ⇒  conductance 1/R_fsr = v / (R (1 − v)).
                let micro_siemens = if v >= 1.0 {
                    f64::INFINITY
                } else {
                    1e6 * v / (resistor_ohm * (1.0 - v))
                };
                if micro_siemens <= 1000.0 {
                    micro_siemens / 80.0
                } else {
                    (micro_siemens - 1000.0) / 30.0
                }
            }
            Calibration::Linear { gain, offset } => gain[k] * (count - offset[k]),
            Calibration::Counts => count,
        }
    }

    /// The unit of the converted values.
    pub fn unit(&self) -> &'static str {
        match self {
            Calibration::Counts => "",
            _ => "N",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_round_trip_and_damage_is_counted() {
        let good = format_line(7, 123_456, &[0, 512, 1023, 5, 6]);
        assert_eq!(good, "$FSR,7,123456,0,512,1023,5,6*5E\r\n");
        let line = parse_line(good.trim_end()).unwrap();
        assert_eq!(line.counts, [0.0, 512.0, 1023.0, 5.0, 6.0]);
        let damaged = good.replace("512", "513");
        let e = parse_line(damaged.trim_end()).unwrap_err();
        assert!(e.contains("does not match"), "{e}");
        let stream = [
            "ot line\r\n".to_owned(),
            good.clone(),
            damaged,
            format_line(10, 1, &[1, 2, 3, 4, 5]),
            "$FSR,11,x,1*00\r\n".into(),
        ]
        .concat();
        for piece in [1, 5, stream.len()] {
            let mut d = LineDecoder::default();
            let mut got = Vec::new();
            for chunk in stream.as_bytes().chunks(piece) {
                d.feed(chunk, &mut |l| got.push(l.seq));
            }
            assert_eq!(got, [7, 10]);
            assert_eq!((d.bad_lines, d.missed), (3, 2));
        }
    }

    #[test]
    fn calibrations() {
        let divider = Calibration::default();
        assert_eq!(divider.force(0, 0.0), 0.0);
        // v = 0.5: R_fsr = R = 10 kΩ, 100 µS, 1.25 N (the guide's ~1 N at 6 kΩ, 0.2 N at 30 kΩ).
        assert!((divider.force(0, 511.5) - 1.25).abs() < 1e-12);
        // v = 10/11: R_fsr = 1 kΩ, 1000 µS, 12.5 N (the guide: ~10 N at 1 kΩ).
        assert!((divider.force(0, 1023.0 * 10.0 / 11.0) - 12.5).abs() < 1e-9);
        let linear = Calibration::Linear {
            gain: vec![0.01, 0.02],
            offset: vec![10.0, 0.0],
        };
        assert_eq!(linear.force(1, 100.0), 2.0);
        assert!(
            linear
                .check(3)
                .unwrap_err()
                .contains("one value per sensor (3)")
        );
        assert!(divider.check(5).is_ok());
    }
}
