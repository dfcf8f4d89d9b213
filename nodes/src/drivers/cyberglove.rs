//! `driver.cyberglove`: a CyberGlove II data glove over serial, streaming (`S`) or polled
//! (`G`), with the number of sensors read from the glove.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use segflow::prelude::*;

use super::serial::{Poller, Port, Protocol, SerialSource, link, request_period};
use crate::protocol::cyberglove::{
    POLL, RecordDecoder, SENSORS_22, STOP, STREAM, fraction, query_reply, setter_echo,
};

/// How records are obtained.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// The glove streams at its own sample period (`S`).
    #[default]
    Stream,
    /// One `G` request per record at `rate_hz`.
    Poll,
}

/// Parameters of `driver.cyberglove`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Serial port, e.g. `/dev/ttyUSB0`.
    pub port: PathBuf,
    /// Baud rate; default 115200 (the glove's default).
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// `stream` or `poll`; default `stream`.
    #[serde(default)]
    pub mode: Mode,
    /// Poll mode: records per second, 1 to 150; default 100.
    #[serde(default = "default_rate")]
    #[schemars(range(min = 1.0, max = 150.0))]
    pub rate_hz: f64,
    /// Raw sensor bytes (1 to 254) instead of fractions of the range (0 to 1); default false.
    #[serde(default)]
    pub raw: bool,
    /// Seconds the glove may take to answer or stay silent before it counts as lost; default 2.
    #[serde(default = "default_timeout")]
    pub timeout_s: f64,
    /// Longest wait between reconnection attempts, seconds; default 2.
    #[serde(default = "default_timeout")]
    pub max_backoff_s: f64,
    /// Stop after this many records; default: run until stopped.
    #[serde(default)]
    pub samples: Option<u64>,
    /// Stream name; default `glove`.
    #[serde(default = "default_stream")]
    pub stream: String,
}

fn default_baud() -> u32 {
    115_200
}
fn default_rate() -> f64 {
    100.0
}
fn default_timeout() -> f64 {
    2.0
}
fn default_stream() -> String {
    "glove".into()
}

/// The CyberGlove side of the serial conversation.
pub(crate) struct CyberGlove {
    mode: Mode,
    raw: bool,
    sensors: usize,
    decoder: RecordDecoder,
    /// Counts of decoders of earlier connections: corrupt, flagged.
    before: (u64, u64),
    poller: Poller,
}

impl CyberGlove {
    /// Asks query `?letter` and returns its value.
    fn query(port: &mut Port, letter: u8, what: &str) -> anyhow::Result<u8> {
        let mut got = Vec::new();
        port.ask(&[b'?', letter], what, |bytes| {
            got.extend_from_slice(bytes);
            query_reply(&got, letter).map(Ok)
        })
    }

    /// Sets `letter value` and waits for the echo.
    fn set(port: &mut Port, letter: u8, value: u8, what: &str) -> anyhow::Result<()> {
        let mut got = Vec::new();
        port.ask(&[letter, value], what, |bytes| {
            got.extend_from_slice(bytes);
            setter_echo(&got, letter).then_some(Ok(()))
        })
    }
}

impl Protocol for CyberGlove {
    fn connect(&mut self, port: &mut Port) -> anyhow::Result<()> {
        // A glove left streaming would bury the replies in records: stop it and drain.
        port.write(&[STOP])?;
        let drain_until = Instant::now() + Duration::from_millis(100);
        let mut buf = [0u8; 512];
        while Instant::now() < drain_until {
            port.read(&mut buf)?;
        }
        let total = Self::query(port, b'S', "the sensor-count query ?S")?;
        let enabled = Self::query(port, b'N', "the enabled-sensor query ?N")?;
        if enabled == 0 || enabled > total {
            anyhow::bail!(
                "{} reports {enabled} enabled of {total} sensors",
                port.path()
            );
        }
        // Records without status byte and timestamp: one byte per sensor, then NUL.
        Self::set(port, b'U', 0, "switching off the status byte (U 0)")?;
        Self::set(port, b'D', 0, "switching off the timestamp (D 0)")?;
        let counts = (self.decoder.bad_records, self.decoder.flagged);
        self.before = (self.before.0 + counts.0, self.before.1 + counts.1);
        self.sensors = usize::from(enabled);
        match self.mode {
            Mode::Stream => {
                self.decoder = RecordDecoder::new(self.sensors, STREAM);
                port.write(&[STREAM])?;
            }
            Mode::Poll => {
                self.decoder = RecordDecoder::new(self.sensors, POLL);
                self.poller.restart();
            }
        }
        Ok(())
    }

    fn receive(&mut self, bytes: &[u8], values: &mut Vec<f64>) {
        let (raw, poller) = (self.raw, &mut self.poller);
        self.decoder.feed(bytes, &mut |record| {
            values.extend(
                record
                    .iter()
                    .map(|&b| if raw { f64::from(b) } else { fraction(b) }),
            );
            poller.answered();
        });
    }

    fn poll(&mut self, port: &mut Port) -> anyhow::Result<()> {
        if self.mode == Mode::Poll && self.poller.due() {
            port.write(&[POLL])?;
        }
        Ok(())
    }

    fn channels(&self) -> Vec<Channel> {
        if self.sensors == SENSORS_22.len() {
            SENSORS_22.iter().map(|n| Channel::new(*n, "")).collect()
        } else {
            (1..=self.sensors)
                .map(|k| Channel::new(format!("sensor{k}"), ""))
                .collect()
        }
    }

    fn corrupt(&self) -> u64 {
        self.before.0 + self.decoder.bad_records
    }

    fn report(&self) -> String {
        format!(
            "{} sensors; {} record(s) flagged by the glove (sample error or glove unplugged)",
            self.sensors,
            self.before.1 + self.decoder.flagged
        )
    }
}

/// The `driver.cyberglove` node.
pub(crate) type CyberGloveNode = SerialSource<CyberGlove>;

impl NodeKind for CyberGloveNode {
    type Params = Params;
    const KIND: &'static str = "driver.cyberglove";
    const SUMMARY: &'static str = "CyberGlove II data glove over serial: streamed or polled records, sensor count read from the glove.";
    const INPUTS: &'static [segflow::InputPort] = &[];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "one channel per enabled sensor (the 22 joint names of a full glove), 0..1 of the range or raw bytes, host clock; a gap event after a reconnection",
    }];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        let period = request_period(params.rate_hz, 150.0)?;
        let link = link(
            &params.port,
            params.baud,
            params.timeout_s,
            params.max_backoff_s,
            params.samples,
        )?;
        let protocol = CyberGlove {
            mode: params.mode,
            raw: params.raw,
            sensors: 0,
            decoder: RecordDecoder::new(0, STREAM),
            before: (0, 0),
            poller: Poller::new(period),
        };
        Ok(SerialSource::new(
            protocol,
            link,
            &ctx.node_id,
            params.stream,
        ))
    }
}
