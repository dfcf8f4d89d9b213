//! `driver.fsr`: fingertip force-sensing resistors read by a microcontroller that sends
//! segflow's checksummed line format ([`crate::protocol::fsr`]), ADC counts converted to
//! newtons by a calibration.

use std::collections::VecDeque;
use std::path::PathBuf;

use segflow::prelude::*;

use super::serial::{Port, Protocol, SerialSource, link};
use crate::protocol::fsr::{Calibration, Line, LineDecoder};

/// Parameters of `driver.fsr`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Serial port of the microcontroller, e.g. `/dev/ttyACM0`.
    pub port: PathBuf,
    /// Baud rate; default 115200 (the reference sketch's).
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// Sensors per line, 1 to 32; default 5 (one hand).
    #[serde(default = "default_sensors")]
    #[schemars(range(min = 1, max = 32))]
    pub sensors: usize,
    /// Channel names, one per sensor; default `f1`, `f2`, ….
    #[serde(default)]
    pub names: Option<Vec<String>>,
    /// Counts to force: `{ model = "divider", resistor_ohm = 10000, adc_max = 1023 }`
    /// (default), `{ model = "linear", gain = [...], offset = [...] }` per sensor, or
    /// `{ model = "counts" }`.
    #[serde(default)]
    pub calibration: Calibration,
    /// Seconds the board may take to send its first line (it resets when the port opens) or
    /// stay silent before it counts as lost; default 3.
    #[serde(default = "default_timeout")]
    pub timeout_s: f64,
    /// Longest wait between reconnection attempts, seconds; default 2.
    #[serde(default = "default_backoff")]
    pub max_backoff_s: f64,
    /// Stop after this many lines; default: run until stopped.
    #[serde(default)]
    pub samples: Option<u64>,
    /// Stream name; default `fsr`.
    #[serde(default = "default_stream")]
    pub stream: String,
}

fn default_baud() -> u32 {
    115_200
}
fn default_sensors() -> usize {
    5
}
fn default_timeout() -> f64 {
    3.0
}
fn default_backoff() -> f64 {
    2.0
}
fn default_stream() -> String {
    "fsr".into()
}

/// The microcontroller side of the serial conversation.
pub(crate) struct Fsr {
    names: Vec<String>,
    calibration: Calibration,
    decoder: LineDecoder,
    lines: VecDeque<Line>,
    /// Lines with the wrong number of values.
    wrong_width: u64,
    /// Lines reported missing by earlier connections.
    missed_before: u64,
}

impl Fsr {
    fn feed(&mut self, bytes: &[u8]) {
        let (lines, width, wrong) = (&mut self.lines, self.names.len(), &mut self.wrong_width);
        self.decoder.feed(bytes, &mut |line| {
            if line.counts.len() == width {
                lines.push_back(line);
            } else {
                *wrong += 1;
            }
        });
    }
}

impl Protocol for Fsr {
    fn connect(&mut self, port: &mut Port) -> anyhow::Result<()> {
        self.missed_before += self.decoder.missed;
        self.decoder.missed = 0;
        self.decoder.restart();
        self.lines.clear();
        port.ask(&[], "the first FSR line", |bytes| {
            self.feed(bytes);
            (!self.lines.is_empty()).then_some(Ok(()))
        })
    }

    fn receive(&mut self, bytes: &[u8], values: &mut Vec<f64>) {
        self.feed(bytes);
        for line in self.lines.drain(..) {
            values.extend(
                line.counts
                    .iter()
                    .enumerate()
                    .map(|(k, &c)| self.calibration.force(k, c)),
            );
        }
    }

    fn channels(&self) -> Vec<Channel> {
        let unit = self.calibration.unit();
        self.names.iter().map(|n| Channel::new(n, unit)).collect()
    }

    fn corrupt(&self) -> u64 {
        self.decoder.bad_lines + self.wrong_width
    }

    fn report(&self) -> String {
        let mut r = format!(
            "{} line(s) missing from the sequence; {} with the wrong number of values",
            self.missed_before + self.decoder.missed,
            self.wrong_width
        );
        if let Some(e) = &self.decoder.last_error {
            r.push_str(&format!("; last bad line: {e}"));
        }
        r
    }
}

/// The `driver.fsr` node.
pub(crate) type FsrNode = SerialSource<Fsr>;

impl NodeKind for FsrNode {
    type Params = Params;
    const KIND: &'static str = "driver.fsr";
    const SUMMARY: &'static str = "Fingertip FSRs through a microcontroller: checksummed `$FSR` lines, counts to newtons by a calibration.";
    const INPUTS: &'static [segflow::InputPort] = &[];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "one channel per sensor in N (counts with `model = \"counts\"`), host clock; a gap event after a reconnection",
    }];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        if !(1..=32).contains(&params.sensors) {
            return Err(ParamError::field(
                "sensors",
                format!("must be 1 to 32, found {}", params.sensors),
            ));
        }
        let names = match params.names {
            Some(names) if names.len() != params.sensors => {
                return Err(ParamError::field(
                    "names",
                    format!(
                        "needs one name per sensor ({}), found {}",
                        params.sensors,
                        names.len()
                    ),
                ));
            }
            Some(names) => names,
            None => (1..=params.sensors).map(|k| format!("f{k}")).collect(),
        };
        params
            .calibration
            .check(params.sensors)
            .map_err(|e| ParamError::field("calibration", e))?;
        let link = link(
            &params.port,
            params.baud,
            params.timeout_s,
            params.max_backoff_s,
            params.samples,
        )?;
        let protocol = Fsr {
            names,
            calibration: params.calibration,
            decoder: LineDecoder::default(),
            lines: VecDeque::new(),
            wrong_width: 0,
            missed_before: 0,
        };
        Ok(SerialSource::new(
            protocol,
            link,
            &ctx.node_id,
            params.stream,
        ))
    }
}
