//! `driver.natnet`: rigid bodies from OptiTrack Motive over NatNet (UDP; protocol 3.x and
//! 4.x, multicast or unicast as the server says), as position in m and roll/pitch/yaw in rad,
//! stamped with the frame's own timestamp. The wire format is the `natnet` crate's.

use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use natnet::Decoder;
use natnet::net::{CommandClient, DataClient, MIN_DATA_BUFFER, RawCommandClient};
use segflow::message::{Body, now_ns};
use segflow::prelude::*;

use super::{READ_SLICE, Recovery, seconds};
use crate::protocol::natnet::{self as natnet_protocol, FrameClock};

/// How often a unicast client tells the server it is still there (as the crate's probe).
const KEEPALIVE: Duration = Duration::from_millis(250);

/// Which clock stamps the samples.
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
pub enum Clock {
    /// The frame's timestamp (seconds since Motive started); align with other streams by
    /// `stream.align` with `clock = "estimate"`.
    #[default]
    Frame,
    /// The host's receive time.
    Host,
}

/// Parameters of `driver.natnet`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// The Motive host's IPv4 address; default 127.0.0.1.
    #[serde(default = "default_server")]
    pub server: Ipv4Addr,
    /// Motive's command port; default 1510.
    #[serde(default = "default_command_port")]
    pub command_port: u16,
    /// Local IPv4 interface for the command socket and the multicast join; default 0.0.0.0.
    #[serde(default = "default_interface")]
    pub interface: Ipv4Addr,
    /// Rigid-body streaming ids to output, in order; default `[1]`. One body gives channels
    /// `px[m]`..`yaw[rad]`; several give `b<id>_px[m]`, ….
    #[serde(default = "default_bodies")]
    pub bodies: Vec<i32>,
    /// `frame` (the frame's timestamp, default) or `host`.
    #[serde(default)]
    pub clock: Clock,
    /// Seconds Motive may take to answer or stay silent before it counts as lost; default 2.
    #[serde(default = "default_seconds")]
    pub timeout_s: f64,
    /// Longest wait between reconnection attempts, seconds; default 2.
    #[serde(default = "default_seconds")]
    pub max_backoff_s: f64,
    /// Stop after this many frames; default: run until stopped.
    #[serde(default)]
    pub samples: Option<u64>,
    /// Stream name; default `pose`.
    #[serde(default = "default_stream")]
    pub stream: String,
}

fn default_server() -> Ipv4Addr {
    Ipv4Addr::LOCALHOST
}
fn default_command_port() -> u16 {
    1510
}
fn default_interface() -> Ipv4Addr {
    Ipv4Addr::UNSPECIFIED
}
fn default_bodies() -> Vec<i32> {
    vec![1]
}
fn default_seconds() -> f64 {
    2.0
}
fn default_stream() -> String {
    "pose".into()
}

/// Where frames arrive.
enum Data {
    /// On the command socket, kept alive by keepalives.
    Unicast,
    /// On a socket joined to the server's group.
    Multicast(DataClient),
}

/// One connection to Motive.
struct Session {
    decoder: Decoder,
    command: RawCommandClient,
    data: Data,
    last_keepalive: Instant,
    /// The first frame of a session may re-base the clock (Motive restarted).
    fresh: bool,
}

/// The `driver.natnet` node.
pub struct NatNetNode {
    params: Params,
    node: String,
    timeout: Duration,
    channels: Arc<[Channel]>,
    session: Option<Session>,
    recovery: Recovery,
    clock: FrameClock,
    last_frame: Instant,
    buf: Vec<u8>,
    sent: u64,
    bad: u64,
    late: u64,
    untracked: u64,
    last_error: Option<String>,
}

const OUT: usize = 0;

impl NatNetNode {
    fn server(&self) -> SocketAddrV4 {
        SocketAddrV4::new(self.params.server, self.params.command_port)
    }

    fn connect(&self) -> anyhow::Result<Session> {
        let server = self.server();
        let mut client = CommandClient::bind(self.params.interface, server)
            .with_context(|| format!("cannot open a UDP socket on {}", self.params.interface))?;
        let info = client.connect_handshake(self.timeout).map_err(|e| {
            anyhow::anyhow!(
                "no answer to NAT_CONNECT from Motive at {server} within {:.1} s ({e}): is \
                 Motive running with streaming on, and this the right address?",
                self.timeout.as_secs_f64()
            )
        })?;
        let decoder = Decoder::new(info.protocol_version)?;
        let data = if info.connection.multicast {
            let group = info.multicast_group();
            let port = info.connection.data_port;
            let data = DataClient::bind_multicast(self.params.interface, group, port)
                .with_context(|| format!("cannot join Motive's multicast group {group}:{port}"))?;
            data.set_read_timeout(Some(READ_SLICE))?;
            Data::Multicast(data)
        } else {
            Data::Unicast
        };
        let command = client.into_raw();
        command.set_read_timeout(Some(READ_SLICE))?;
        tracing::info!(
            "{}: {} {:?} at {server}, NatNet {}.{}, {}",
            self.node,
            info.application_name,
            info.server_version,
            info.protocol_version.major,
            info.protocol_version.minor,
            if info.connection.multicast {
                "multicast"
            } else {
                "unicast"
            }
        );
        Ok(Session {
            decoder,
            command,
            data,
            last_keepalive: Instant::now() - KEEPALIVE,
            fresh: true,
        })
    }

    /// One datagram, if any arrives within a read slice.
    fn receive(&mut self) -> anyhow::Result<Option<(usize, SocketAddr)>> {
        let session = self.session.as_mut().expect("connected");
        if matches!(session.data, Data::Unicast) && session.last_keepalive.elapsed() >= KEEPALIVE {
            session
                .command
                .send(&natnet::command::keepalive_datagram())
                .context("cannot send a keepalive")?;
            session.last_keepalive = Instant::now();
        }
        let got = match &session.data {
            Data::Unicast => session.command.recv(&mut self.buf),
            Data::Multicast(data) => data.recv(&mut self.buf),
        };
        match got {
            Ok(got) => Ok(Some(got)),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                Ok(None)
            }
            Err(e) => Err(e).context("cannot receive from Motive"),
        }
    }

    fn read(&mut self, out: &mut Outputs) -> anyhow::Result<()> {
        let Some((len, source)) = self.receive()? else {
            if self.last_frame.elapsed() > self.timeout {
                anyhow::bail!(
                    "no frames for {:.1} s",
                    self.last_frame.elapsed().as_secs_f64()
                );
            }
            return Ok(());
        };
        if source.ip() != std::net::IpAddr::V4(self.params.server) {
            return Ok(());
        }
        let session = self.session.as_mut().expect("connected");
        let poses =
            match natnet_protocol::poses(session.decoder, &self.buf[..len], &self.params.bodies) {
                Ok(Some(poses)) => poses,
                Ok(None) => return Ok(()),
                Err(e) => {
                    self.bad += 1;
                    if self.bad.is_power_of_two() {
                        tracing::warn!(
                            "{}: skipped a malformed NatNet datagram ({e}); {} so far",
                            self.node,
                            self.bad
                        );
                    }
                    self.last_error = Some(e.to_string());
                    return Ok(());
                }
            };
        self.last_frame = Instant::now();
        let t_ns = match self.params.clock {
            Clock::Frame => poses.t_ns,
            Clock::Host => now_ns(),
        };
        let fresh = std::mem::take(&mut session.fresh);
        let Some(t_ns) = self.clock.stamp(t_ns, fresh) else {
            self.late += 1;
            return Ok(());
        };
        self.untracked += poses.untracked;
        self.sent += 1;
        out.send_samples(
            OUT,
            &self.params.stream,
            Samples {
                recv_time_ns: now_ns(),
                channels: self.channels.clone(),
                timestamps_ns: vec![t_ns],
                values: poses.values,
            },
        );
        Ok(())
    }
}

impl NodeKind for NatNetNode {
    type Params = Params;
    const KIND: &'static str = "driver.natnet";
    const SUMMARY: &'static str = "OptiTrack Motive rigid bodies over NatNet 3/4 (UDP, unicast or multicast): position in m, roll/pitch/yaw in rad, the frame's timestamp.";
    const INPUTS: &'static [segflow::InputPort] = &[];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "px[m] py[m] pz[m] roll[rad] pitch[rad] yaw[rad] per body (NaN while untracked); a gap event after a reconnection",
    }];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        if params.bodies.is_empty() {
            return Err(ParamError::field(
                "bodies",
                "must list at least one rigid-body id",
            ));
        }
        let timeout = seconds("timeout_s", params.timeout_s)?;
        let max_backoff = seconds("max_backoff_s", params.max_backoff_s)?;
        let names = ["px", "py", "pz", "roll", "pitch", "yaw"];
        let units = ["m", "m", "m", "rad", "rad", "rad"];
        let single = params.bodies.len() == 1;
        let channels: Vec<Channel> = params
            .bodies
            .iter()
            .flat_map(|id| {
                names.iter().zip(units).map(move |(n, u)| {
                    if single {
                        Channel::new(*n, u)
                    } else {
                        Channel::new(format!("b{id}_{n}"), u)
                    }
                })
            })
            .collect();
        Ok(NatNetNode {
            node: ctx.node_id.clone(),
            timeout,
            recovery: Recovery::new(max_backoff),
            channels: channels.into(),
            params,
            session: None,
            clock: FrameClock::default(),
            last_frame: Instant::now(),
            buf: vec![0; MIN_DATA_BUFFER],
            sent: 0,
            bad: 0,
            late: 0,
            untracked: 0,
            last_error: None,
        })
    }
}

impl Node for NatNetNode {
    fn start(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        self.session = Some(self.connect()?);
        self.last_frame = Instant::now();
        Ok(())
    }

    fn produce(&mut self, out: &mut Outputs) -> Result<Flow, NodeError> {
        if self.params.samples.is_some_and(|n| self.sent >= n) {
            if let Some(session) = &self.session {
                let _ = session
                    .command
                    .send(&natnet::command::disconnect_datagram());
            }
            return Ok(Flow::Finished);
        }
        let what = format!("Motive at {}", self.server());
        if self.recovery.is_lost() {
            if self.recovery.attempt_due() {
                match self.connect() {
                    Ok(session) => {
                        self.session = Some(session);
                        self.last_frame = Instant::now();
                        let gap = self.recovery.recovered(&self.node, &what);
                        out.send(
                            OUT,
                            Message::new(self.params.stream.clone(), Body::Gap(gap)),
                        );
                    }
                    Err(e) => self.recovery.failed(&self.node, &e),
                }
            }
        } else if let Err(e) = self.read(out) {
            self.session = None;
            let since = self.clock.last_ns().unwrap_or_else(now_ns);
            self.recovery
                .lose(&self.node, &what, format!("{e:#}"), since);
        }
        Ok(Flow::Continue)
    }

    fn summary(&self) -> Option<String> {
        let mut s = format!(
            "{} frames from Motive at {}; {} malformed datagram(s) skipped, {} late; {} body \
             pose(s) untracked (NaN); reconnected {} time(s)",
            self.sent,
            self.server(),
            self.bad,
            self.late,
            self.untracked,
            self.recovery.recovered_count()
        );
        if let Some(e) = &self.last_error {
            s.push_str(&format!("; last malformed: {e}"));
        }
        Some(s)
    }
}
