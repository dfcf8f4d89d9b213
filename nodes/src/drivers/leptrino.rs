//! `driver.leptrino`: a Leptrino 6-axis force/torque sensor (CFS034CA301U in paper 000) over
//! its USB serial port, in continuous or handshake mode, counts converted to N and N·m with
//! the sensor's own rated limits.

use std::collections::VecDeque;
use std::path::PathBuf;

use segflow::prelude::*;

use super::serial::{Poller, Port, Protocol, SerialSource, link, request_period};
use crate::protocol::leptrino::{Command, Decoder, Measurement, Status, parse_limits, request};

/// How the sensor is asked for data.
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
    /// The sensor streams at its own rate (command 0x32).
    #[default]
    Continuous,
    /// One request per sample (command 0x30) at `rate_hz`.
    Handshake,
}

/// Parameters of `driver.leptrino`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Serial port, e.g. `/dev/ttyACM0` or a `/dev/serial/by-id/...` link.
    pub port: PathBuf,
    /// Baud rate; default 460800 (the vendor's sample; a USB CDC sensor ignores it).
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// `continuous` or `handshake`; default `continuous`.
    #[serde(default)]
    pub mode: Mode,
    /// Handshake mode: requests per second, 1 to 1200; default 125 (the 8 ms of paper 000).
    #[serde(default = "default_rate")]
    #[schemars(range(min = 1.0, max = 1200.0))]
    pub rate_hz: f64,
    /// Seconds the sensor may take to answer or stay silent before it counts as lost; default 2.
    #[serde(default = "default_timeout")]
    pub timeout_s: f64,
    /// Longest wait between reconnection attempts, seconds; default 2.
    #[serde(default = "default_timeout")]
    pub max_backoff_s: f64,
    /// Stop after this many samples; default: run until stopped.
    #[serde(default)]
    pub samples: Option<u64>,
    /// Stream name; default `ft`.
    #[serde(default = "default_stream")]
    pub stream: String,
    /// Add the status byte as a seventh channel `status` (bits: 1 ROM error, 2 sensor error,
    /// 4 overload); default false (status changes are logged either way).
    #[serde(default)]
    pub status_channel: bool,
}

fn default_baud() -> u32 {
    460_800
}
fn default_rate() -> f64 {
    125.0
}
fn default_timeout() -> f64 {
    2.0
}
fn default_stream() -> String {
    "ft".into()
}

/// The Leptrino side of the serial conversation.
pub(crate) struct Leptrino {
    node: String,
    mode: Mode,
    status_channel: bool,
    decoder: Decoder,
    /// Corrupt frames counted by decoders of earlier connections.
    corrupt_before: u64,
    /// Checked bodies not yet used.
    bodies: VecDeque<Vec<u8>>,
    limits: [f64; 6],
    status: Status,
    overloaded: u64,
    refused: u64,
    /// Handshake mode's requests.
    poller: Poller,
}

impl Leptrino {
    fn feed(&mut self, bytes: &[u8]) {
        let bodies = &mut self.bodies;
        self.decoder
            .feed(bytes, &mut |b| bodies.push_back(b.to_vec()));
    }

    /// Asks `command` and returns its reply body, dropping what came before it (stale
    /// measurements); later bodies stay queued.
    fn ask(&mut self, port: &mut Port, command: Command, what: &str) -> anyhow::Result<Vec<u8>> {
        let wanted = command as u8;
        port.ask(&request(command), what, |bytes| {
            self.feed(bytes);
            let at = self.bodies.iter().position(|b| {
                b[2] == wanted && (command != Command::StartContinuous || b.len() == 4)
            })?;
            self.bodies.drain(..at);
            Some(Ok(self.bodies.pop_front().expect("found")))
        })
    }

    fn note_status(&mut self, status: Status) {
        if status.overload() {
            self.overloaded += 1;
        }
        if status != self.status {
            let mut what = Vec::new();
            if status.rom_error() {
                what.push("ROM correction data error");
            }
            if status.sensor_error() {
                what.push("sensor error");
            }
            if status.overload() {
                what.push("load over the rated limit");
            }
            if what.is_empty() {
                tracing::info!("{}: sensor status back to normal", self.node);
            } else {
                tracing::warn!("{}: sensor reports {}", self.node, what.join(", "));
            }
            self.status = status;
        }
    }
}

impl Protocol for Leptrino {
    fn connect(&mut self, port: &mut Port) -> anyhow::Result<()> {
        self.corrupt_before += self.decoder.bad_frames;
        self.decoder = Decoder::default();
        self.bodies.clear();
        // A sensor left streaming by an earlier run would bury the replies in measurements.
        self.ask(port, Command::StopContinuous, "stop (0x33)")?;
        let body = self.ask(port, Command::RatedLimits, "the rated-limits query (0x2B)")?;
        self.limits = parse_limits(&body)?;
        match self.mode {
            Mode::Continuous => {
                let ack = self.ask(port, Command::StartContinuous, "start (0x32)")?;
                if ack[3] != 0 {
                    anyhow::bail!(
                        "{} refused continuous mode (result {})",
                        port.path(),
                        ack[3]
                    );
                }
            }
            Mode::Handshake => self.poller.restart(),
        }
        Ok(())
    }

    fn receive(&mut self, bytes: &[u8], values: &mut Vec<f64>) {
        self.feed(bytes);
        while let Some(body) = self.bodies.pop_front() {
            match Measurement::parse(&body) {
                Ok(m) => {
                    values.extend(m.values(&self.limits));
                    if self.status_channel {
                        values.push(f64::from(m.status.0));
                    }
                    self.note_status(m.status);
                    self.poller.answered();
                }
                Err(e) => {
                    self.refused += 1;
                    tracing::warn!("{}: {e}", self.node);
                }
            }
        }
    }

    fn poll(&mut self, port: &mut Port) -> anyhow::Result<()> {
        if self.mode == Mode::Handshake && self.poller.due() {
            port.write(&request(Command::GetOne))?;
        }
        Ok(())
    }

    fn channels(&self) -> Vec<Channel> {
        let mut channels: Vec<Channel> = [
            ("fx", "N"),
            ("fy", "N"),
            ("fz", "N"),
            ("mx", "Nm"),
            ("my", "Nm"),
            ("mz", "Nm"),
        ]
        .into_iter()
        .map(|(n, u)| Channel::new(n, u))
        .collect();
        if self.status_channel {
            channels.push(Channel::new("status", ""));
        }
        channels
    }

    fn corrupt(&self) -> u64 {
        self.corrupt_before + self.decoder.bad_frames
    }

    fn report(&self) -> String {
        format!(
            "{} NAK(s), {} refused reply(ies), {} sample(s) over the rated load; rated limits {:?}",
            self.decoder.naks, self.refused, self.overloaded, self.limits
        )
    }
}

/// The `driver.leptrino` node.
pub(crate) type LeptrinoNode = SerialSource<Leptrino>;

impl NodeKind for LeptrinoNode {
    type Params = Params;
    const KIND: &'static str = "driver.leptrino";
    const SUMMARY: &'static str = "Leptrino 6-axis force/torque sensor over USB serial: continuous or handshake mode, counts to N and N·m, status bits logged.";
    const INPUTS: &'static [segflow::InputPort] = &[];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "fx[N] fy[N] fz[N] mx[Nm] my[Nm] mz[Nm] (and status), stamped on the host clock; a gap event after a reconnection",
    }];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        let period = request_period(params.rate_hz, 1200.0)?;
        let link = link(
            &params.port,
            params.baud,
            params.timeout_s,
            params.max_backoff_s,
            params.samples,
        )?;
        let protocol = Leptrino {
            node: ctx.node_id.clone(),
            mode: params.mode,
            status_channel: params.status_channel,
            decoder: Decoder::default(),
            corrupt_before: 0,
            bodies: VecDeque::new(),
            limits: [0.0; 6],
            status: Status::default(),
            overloaded: 0,
            refused: 0,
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
