//! What every serial driver shares: opening the port, asking and waiting for an answer,
//! stamping samples on the host clock, and riding out a device that vanishes (reconnect with
//! backoff, then a gap event) so that the rest of the graph keeps running.

use std::io::{Read, Write};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use segflow::message::{Body, Gap, now_ns};
use segflow::{Channel, Flow, Message, Node, NodeError, Outputs, Samples};

/// How long one read waits, so that `produce` returns promptly for Ctrl-C.
const READ_SLICE: Duration = Duration::from_millis(50);
/// First wait before reopening a lost device; doubled up to the link's `max_backoff`.
const FIRST_BACKOFF: Duration = Duration::from_millis(100);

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
    let seconds = |field: &str, v: f64| {
        if v.is_finite() && v > 0.0 && v <= 3600.0 {
            Ok(Duration::from_secs_f64(v))
        } else {
            Err(segflow::ParamError::field(
                field,
                format!("must be a time in seconds in (0, 3600], found {v}"),
            ))
        }
    };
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

/// A device that went away, and when to look for it again.
struct Lost {
    reason: String,
    since_ns: i64,
    attempts: u32,
    backoff: Duration,
    next_attempt: Instant,
}

/// Host-clock stamps for samples that arrive in bursts: the last sample of a read gets the
/// receive time, earlier ones are spaced back by the running estimate of the sample period,
/// and stamps always increase.
#[derive(Debug, Default)]
pub(crate) struct Stamper {
    last_ns: Option<i64>,
    period_ns: Option<f64>,
}

impl Stamper {
    /// Stamps for `count` samples completed by a read at `now_ns`.
    pub fn stamps(&mut self, count: usize, now_ns: i64) -> Vec<i64> {
        if count == 0 {
            return Vec::new();
        }
        if let Some(last) = self.last_ns {
            let observed = ((now_ns - last) as f64 / count as f64).max(0.0);
            self.period_ns = Some(match self.period_ns {
                None => observed,
                // A pause (device gone, host busy) says nothing about the rate.
                Some(p) if observed > 10.0 * p => p,
                Some(p) => 0.9 * p + 0.1 * observed,
            });
        }
        let period = self.period_ns.unwrap_or(0.0);
        let mut stamps = Vec::with_capacity(count);
        for k in 0..count {
            let back = (count - 1 - k) as f64 * period;
            let mut t = now_ns - back.round() as i64;
            if let Some(last) = stamps.last().copied().or(self.last_ns) {
                t = t.max(last + 1);
            }
            stamps.push(t);
        }
        self.last_ns = stamps.last().copied();
        stamps
    }

    /// The newest stamp given.
    pub fn last_ns(&self) -> Option<i64> {
        self.last_ns
    }
}

/// A source node reading a serial device through protocol `P`.
pub(crate) struct SerialSource<P> {
    pub protocol: P,
    link: Link,
    node: String,
    stream: String,
    port: Option<Port>,
    lost: Option<Lost>,
    channels: Arc<[Channel]>,
    stamper: Stamper,
    last_data: Instant,
    buf: Vec<u8>,
    sent: u64,
    gaps: u64,
    warned_corrupt: u64,
}

const OUT: usize = 0;

impl<P: Protocol> SerialSource<P> {
    /// A source for `protocol` on `link`; `node` (the node id) prefixes its warnings.
    pub fn new(protocol: P, link: Link, node: &str, stream: String) -> Self {
        SerialSource {
            protocol,
            link,
            node: node.to_owned(),
            stream,
            port: None,
            lost: None,
            channels: Vec::new().into(),
            stamper: Stamper::default(),
            last_data: Instant::now(),
            buf: vec![0; 4096],
            sent: 0,
            gaps: 0,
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

    fn lose(&mut self, reason: String) {
        tracing::warn!(
            "{}: lost {}: {reason}; reconnecting",
            self.node,
            self.path()
        );
        self.port = None;
        self.lost = Some(Lost {
            reason,
            since_ns: self.stamper.last_ns().unwrap_or_else(now_ns),
            attempts: 0,
            backoff: FIRST_BACKOFF,
            next_attempt: Instant::now() + FIRST_BACKOFF,
        });
    }

    /// One reconnection attempt when it is due; a gap event once the device is back.
    fn reconnect(&mut self, out: &mut Outputs) {
        let lost = self.lost.as_mut().expect("lost");
        let now = Instant::now();
        if now < lost.next_attempt {
            std::thread::sleep((lost.next_attempt - now).min(READ_SLICE));
            return;
        }
        lost.attempts += 1;
        match self.connect() {
            Ok(()) => {
                let lost = self.lost.take().expect("lost");
                self.gaps += 1;
                tracing::info!(
                    "{}: {} is back after {} attempt(s)",
                    self.node,
                    self.path(),
                    lost.attempts
                );
                let gap = Gap {
                    from_ns: lost.since_ns,
                    to_ns: now_ns(),
                    reason: format!(
                        "{} was lost ({}), then reconnected",
                        self.path(),
                        lost.reason
                    ),
                };
                out.send(OUT, Message::new(self.stream.clone(), Body::Gap(gap)));
            }
            Err(e) => {
                let lost = self.lost.as_mut().expect("lost");
                if lost.attempts.is_power_of_two() {
                    tracing::warn!(
                        "{}: attempt {} to reconnect failed: {e:#}",
                        self.node,
                        lost.attempts
                    );
                }
                lost.backoff = (lost.backoff * 2).min(self.link.max_backoff);
                lost.next_attempt = Instant::now() + lost.backoff;
            }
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
        if self.lost.is_some() {
            self.reconnect(out);
        } else if let Err(e) = self.read(out) {
            self.lose(format!("{e:#}"));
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
            self.gaps,
            if extra.is_empty() { "" } else { "; " },
            extra
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_increase_and_spread_bursts_by_the_period() {
        let mut s = Stamper::default();
        assert_eq!(s.stamps(1, 1_000), [1_000]);
        assert_eq!(s.stamps(1, 2_000), [2_000]);
        // A burst of three at 5000: period estimate 0.9·1000 + 0.1·1000 = 1000.
        assert_eq!(s.stamps(3, 5_000), [3_000, 4_000, 5_000]);
        // A long pause does not change the period; stamps never go back.
        assert_eq!(s.stamps(2, 1_000_000), [999_000, 1_000_000]);
        assert_eq!(s.stamps(2, 999_000), [1_000_001, 1_000_002]);
        assert_eq!(s.last_ns(), Some(1_000_002));
    }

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
