//! What every serial driver shares: opening the port, asking and waiting for an answer,
//! stamping samples on the host clock, and riding out a device that vanishes (reconnect with
//! backoff, then a gap event) so that the rest of the graph keeps running.

use std::io::{Read, Write};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::{READ_SLICE, Recovery, Stamper, seconds};

use anyhow::Context;
use segflow::message::{Body, now_ns};
use segflow::prelude::*;

/// An open serial port, named in every error.
pub(crate) struct Port {
    port: Box<dyn serialport::SerialPort>,
    path: String,
    /// How long a device may take to answer.
    pub answer_timeout: Duration,
}

impl Port {
    fn open(path: &str, baud: u32, answer_timeout: Duration) -> anyhow::Result<Self> {
        let port = serialport::new(path, baud)
            .timeout(READ_SLICE)
            .open()
            .with_context(|| format!("cannot open serial port {path}"))?;
        Ok(Port {
            port,
            path: path.to_owned(),
            answer_timeout,
        })
    }

    /// The port's path, for messages.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// Writes all of `bytes`.
    pub fn write(&mut self, bytes: &[u8]) -> anyhow::Result<()> {
        self.port
            .write_all(bytes)
            .with_context(|| format!("cannot write to {}", self.path))
    }

    /// Reads what arrives within one short slice; `Ok(0)` if nothing did.
    pub fn read(&mut self, buf: &mut [u8]) -> anyhow::Result<usize> {
        match self.port.read(buf) {
            Ok(0) => anyhow::bail!("{} was closed", self.path),
            Ok(n) => Ok(n),
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => Ok(0),
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => Ok(0),
            Err(e) => Err(e).with_context(|| format!("cannot read from {}", self.path)),
        }
    }

    /// Sends `request` and feeds what comes back to `answer` until it returns a result or the
    /// answer timeout passes; `what` names the request in the error.
    pub fn ask<T>(
        &mut self,
        request: &[u8],
        what: &str,
        mut answer: impl FnMut(&[u8]) -> Option<anyhow::Result<T>>,
    ) -> anyhow::Result<T> {
        self.write(request)?;
        let deadline = Instant::now() + self.answer_timeout;
        let mut buf = [0u8; 512];
        // Bytes that arrived with an earlier answer may already hold this one.
        if let Some(result) = answer(&[]) {
            return result;
        }
        while Instant::now() < deadline {
            let n = self.read(&mut buf)?;
            if n > 0
                && let Some(result) = answer(&buf[..n])
            {
                return result;
            }
        }
        anyhow::bail!(
            "no answer to {what} from {} within {:.1} s: is the device connected, powered and \
             set to this protocol?",
            self.path,
            self.answer_timeout.as_secs_f64()
        )
    }
}

/// A device's side of the conversation; [`SerialSource`] does the I/O around it.
pub(crate) trait Protocol: Send {
    /// Brings a just-opened device to where samples flow (queries, start streaming). Called on
    /// every connection, so the device may be in any state.
    fn connect(&mut self, port: &mut Port) -> anyhow::Result<()>;

    /// Decodes `bytes`, appending each complete sample's values to `values`.
    fn receive(&mut self, bytes: &[u8], values: &mut Vec<f64>);

    /// After each read: requests to send now (polling modes).
    fn poll(&mut self, _port: &mut Port) -> anyhow::Result<()> {
        Ok(())
    }

    /// The channels of a sample, known after the first `connect`.
    fn channels(&self) -> Vec<Channel>;

    /// Corrupt frames or lines skipped so far.
    fn corrupt(&self) -> u64;

    /// Device-specific counts for the end-of-run summary.
    fn report(&self) -> String {
        String::new()
    }
}

/// Where and how to reach a serial device.
#[derive(Debug, Clone)]
pub(crate) struct Link {
    /// The port, e.g. `/dev/ttyUSB0` or a `/dev/serial/by-id/` link.
    pub path: PathBuf,
    /// Baud rate.
    pub baud: u32,
    /// How long the device may take to answer, and to stay silent while streaming.
    pub timeout: Duration,
    /// Longest wait between reconnection attempts.
    pub max_backoff: Duration,
    /// Stop after this many samples (`None`: until stopped).
    pub samples: Option<u64>,
}

/// Checks the link parameters every serial driver takes.
pub(crate) fn link(
    path: &std::path::Path,
    baud: u32,
    timeout_s: f64,
    max_backoff_s: f64,
    samples: Option<u64>,
) -> Result<Link, segflow::ParamError> {
    if path.as_os_str().is_empty() {
        return Err(segflow::ParamError::field(
            "port",
            "must name a serial port, e.g. /dev/ttyUSB0",
        ));
    }
    if baud == 0 {
        return Err(segflow::ParamError::field("baud", "must be positive"));
    }
    Ok(Link {
        path: path.to_owned(),
        baud,
        timeout: seconds("timeout_s", timeout_s)?,
        max_backoff: seconds("max_backoff_s", max_backoff_s)?,
        samples,
    })
}

/// Paces one request per sample (polling modes): the next goes out when the last was
/// answered and its period has passed, or again if its answer is overdue (lost or corrupted).
#[derive(Debug, Clone)]
pub(crate) struct Poller {
    period: Duration,
    asked: Option<Instant>,
    next: Instant,
}

impl Poller {
    /// One request every `period`.
    pub fn new(period: Duration) -> Self {
        Poller {
            period,
            asked: None,
            next: Instant::now(),
        }
    }

    /// Whether to send a request now; if so it counts as sent.
    pub fn due(&mut self) -> bool {
        let now = Instant::now();
        let overdue = self
            .asked
            .is_some_and(|at| now - at > (self.period * 10).max(Duration::from_millis(100)));
        if (self.asked.is_none() && now >= self.next) || overdue {
            self.asked = Some(now);
            self.next = (self.next + self.period).max(now);
            true
        } else {
            false
        }
    }

    /// The outstanding request was answered.
    pub fn answered(&mut self) {
        self.asked = None;
    }

    /// Forgets the outstanding request (a new connection).
    pub fn restart(&mut self) {
        self.asked = None;
        self.next = Instant::now();
    }
}

/// The time between requests at `rate_hz` (parameter `rate_hz`, at most `max`).
pub(crate) fn request_period(rate_hz: f64, max: f64) -> Result<Duration, segflow::ParamError> {
    if rate_hz.is_finite() && (1.0..=max).contains(&rate_hz) {
        Ok(Duration::from_secs_f64(1.0 / rate_hz))
    } else {
        Err(segflow::ParamError::field(
            "rate_hz",
            format!("must be in 1..={max} requests per second, found {rate_hz}"),
        ))
    }
}

/// A source node reading a serial device through protocol `P`.
pub(crate) struct SerialSource<P> {
    pub protocol: P,
    link: Link,
    node: String,
    stream: String,
    port: Option<Port>,
    recovery: Recovery,
    channels: Arc<[Channel]>,
    stamper: Stamper,
    last_data: Instant,
    buf: Vec<u8>,
    sent: u64,
    warned_corrupt: u64,
}

const OUT: usize = 0;

impl<P: Protocol> SerialSource<P> {
    /// A source for `protocol` on `link`; `node` (the node id) prefixes its warnings.
    pub fn new(protocol: P, link: Link, node: &str, stream: String) -> Self {
        let max_backoff = link.max_backoff;
        SerialSource {
            protocol,
            link,
            node: node.to_owned(),
            stream,
            port: None,
            recovery: Recovery::new(max_backoff),
            channels: Vec::new().into(),
            stamper: Stamper::default(),
            last_data: Instant::now(),
            buf: vec![0; 4096],
            sent: 0,
            warned_corrupt: 0,
        }
    }

    fn path(&self) -> String {
        self.link.path.display().to_string()
    }

    fn connect(&mut self) -> anyhow::Result<()> {
        let mut port = Port::open(&self.path(), self.link.baud, self.link.timeout)?;
        self.protocol.connect(&mut port)?;
        let channels = self.protocol.channels();
        if !self.channels.is_empty() && *self.channels != *channels {
            anyhow::bail!(
                "the device on {} came back with other channels ({} instead of {}): a \
                 different device?",
                self.path(),
                channels.len(),
                self.channels.len()
            );
        }
        self.channels = channels.into();
        self.port = Some(port);
        self.last_data = Instant::now();
        Ok(())
    }

    /// One reconnection attempt when it is due; a gap event once the device is back.
    fn reconnect(&mut self, out: &mut Outputs) {
        if !self.recovery.attempt_due() {
            return;
        }
        match self.connect() {
            Ok(()) => {
                let gap = self.recovery.recovered(&self.node, &self.path());
                out.send(OUT, Message::new(self.stream.clone(), Body::Gap(gap)));
            }
            Err(e) => self.recovery.failed(&self.node, &e),
        }
    }

    fn read(&mut self, out: &mut Outputs) -> anyhow::Result<()> {
        let port = self.port.as_mut().expect("connected");
        let n = port.read(&mut self.buf)?;
        let mut values = Vec::new();
        if n > 0 {
            self.protocol.receive(&self.buf[..n], &mut values);
        }
        self.protocol.poll(port)?;
        let corrupt = self.protocol.corrupt();
        if corrupt > self.warned_corrupt {
            tracing::warn!(
                "{}: {} skipped {} corrupt frame(s) ({} so far)",
                self.node,
                self.link.path.display(),
                corrupt - self.warned_corrupt,
                corrupt
            );
            self.warned_corrupt = corrupt;
        }
        let width = self.channels.len().max(1);
        let mut count = values.len() / width;
        if let Some(limit) = self.link.samples {
            count = count.min((limit - self.sent) as usize);
            values.truncate(count * width);
        }
        if count == 0 {
            if self.last_data.elapsed() > self.link.timeout {
                anyhow::bail!(
                    "no samples for {:.1} s",
                    self.last_data.elapsed().as_secs_f64()
                );
            }
            return Ok(());
        }
        self.last_data = Instant::now();
        let samples = Samples {
            recv_time_ns: now_ns(),
            channels: self.channels.clone(),
            timestamps_ns: self.stamper.stamps(count, now_ns()),
            values,
        };
        self.sent += count as u64;
        out.send_samples(OUT, &self.stream, samples);
        Ok(())
    }
}

impl<P: Protocol> Node for SerialSource<P> {
    /// The device must answer now; later losses are ridden out.
    fn start(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        self.connect()
    }

    fn produce(&mut self, out: &mut Outputs) -> Result<Flow, NodeError> {
        if self.link.samples.is_some_and(|n| self.sent >= n) {
            return Ok(Flow::Finished);
        }
        if self.recovery.is_lost() {
            self.reconnect(out);
        } else if let Err(e) = self.read(out) {
            self.port = None;
            let since = self.stamper.last_ns().unwrap_or_else(now_ns);
            self.recovery
                .lose(&self.node, &self.path(), format!("{e:#}"), since);
        }
        Ok(Flow::Continue)
    }

    fn summary(&self) -> Option<String> {
        let extra = self.protocol.report();
        Some(format!(
            "{} samples from {}; {} corrupt frame(s) skipped; reconnected {} time(s){}{}",
            self.sent,
            self.link.path.display(),
            self.protocol.corrupt(),
            self.recovery.recovered_count(),
            if extra.is_empty() { "" } else { "; " },
            extra
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn link_parameters_are_checked() {
        let p = std::path::Path::new("/dev/ttyUSB0");
        assert!(link(p, 115200, 2.0, 2.0, None).is_ok());
        let e = link(p, 115200, 0.0, 2.0, None).unwrap_err();
        assert_eq!(e.field.as_deref(), Some("timeout_s"));
        let e = link(p, 0, 1.0, 2.0, None).unwrap_err();
        assert_eq!(e.field.as_deref(), Some("baud"));
        let e = link(std::path::Path::new(""), 9600, 1.0, 2.0, None).unwrap_err();
        assert_eq!(e.field.as_deref(), Some("port"));
    }
}
