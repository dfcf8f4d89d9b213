//! Emulated serial devices on pseudo-terminal pairs. The driver opens a symbolic link (as it
//! would a `/dev/serial/by-id/` link); "unplugging" closes the pty and, after a pause, points
//! the link at a fresh one, as a USB device that re-enumerates.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serialport::{SerialPort, TTYPort};

/// A device's behaviour, bytes in and bytes out.
pub trait Device: Send + 'static {
    /// Bytes the driver wrote; returns the reply.
    fn request(&mut self, bytes: &[u8]) -> Vec<u8>;
    /// The frame of sample `k` if one is due (streaming, or asked for); `None` otherwise.
    fn sample(&mut self, k: usize) -> Option<Vec<u8>>;
    /// After a power cycle.
    fn reset(&mut self);
    /// Damages a frame so that the driver must notice: by default one byte in the middle is
    /// changed (caught by a checksum).
    fn corrupt(&self, frame: &mut Vec<u8>) {
        let mid = frame.len() / 2;
        frame[mid] ^= 0x5A;
    }
}

/// What goes wrong, and when.
#[derive(Debug, Clone, Default)]
pub struct Script {
    /// Samples to send in all.
    pub samples: usize,
    /// Time between samples.
    pub period: Duration,
    /// This sample's frame is sent with a damaged byte.
    pub corrupt: Option<usize>,
    /// The device disappears after sending this many samples, for `away`.
    pub vanish_after: Option<usize>,
    /// How long it stays away.
    pub away: Duration,
    /// Never answers anything.
    pub mute: bool,
}

/// A pseudo-terminal whose slave is reachable at `link`.
struct Pty {
    master: TTYPort,
    /// Held open so that the master does not read EIO before the driver opens the slave.
    _slave: TTYPort,
}

impl Pty {
    fn at(link: &Path) -> Pty {
        let (mut master, slave) = TTYPort::pair().expect("a pseudo-terminal pair");
        master.set_timeout(Duration::from_millis(5)).unwrap();
        let name = slave.name().expect("the slave has a name");
        let tmp = link.with_extension("new");
        let _ = std::fs::remove_file(&tmp);
        std::os::unix::fs::symlink(&name, &tmp).unwrap();
        std::fs::rename(&tmp, link).unwrap();
        Pty {
            master,
            _slave: slave,
        }
    }
}

/// A running emulator; stops and closes its pty when dropped.
pub struct Emulator {
    /// The path the driver opens.
    pub link: PathBuf,
    stop: Arc<AtomicBool>,
    sent: Arc<AtomicUsize>,
    thread: Option<JoinHandle<()>>,
}

impl Emulator {
    /// Starts `device` behind a link in `dir`.
    pub fn start(dir: &Path, mut device: impl Device, script: Script) -> Emulator {
        let link = dir.join("device");
        let mut pty = Some(Pty::at(&link));
        let stop = Arc::new(AtomicBool::new(false));
        let sent = Arc::new(AtomicUsize::new(0));
        let thread = {
            let (stop, sent, link) = (stop.clone(), sent.clone(), link.clone());
            std::thread::spawn(move || {
                let mut next = Instant::now();
                let mut k = 0;
                let mut buf = [0u8; 256];
                while !stop.load(Ordering::Relaxed) {
                    let Some(p) = pty.as_mut() else {
                        break;
                    };
                    if let Ok(n) = p.master.read(&mut buf)
                        && n > 0
                        && !script.mute
                    {
                        let reply = device.request(&buf[..n]);
                        let _ = p.master.write_all(&reply);
                    }
                    if k >= script.samples || Instant::now() < next {
                        continue;
                    }
                    let Some(mut frame) = device.sample(k) else {
                        continue;
                    };
                    if script.corrupt == Some(k) {
                        device.corrupt(&mut frame);
                    }
                    let _ = p.master.write_all(&frame);
                    k += 1;
                    sent.store(k, Ordering::Relaxed);
                    next += script.period;
                    if script.vanish_after == Some(k) {
                        // Let the driver read the last frame, then pull the plug.
                        std::thread::sleep(Duration::from_millis(50));
                        drop(pty.take());
                        std::thread::sleep(script.away);
                        device.reset();
                        pty = Some(Pty::at(&link));
                        next = Instant::now();
                    }
                }
            })
        };
        Emulator {
            link,
            stop,
            sent,
            thread: Some(thread),
        }
    }

    /// Samples sent so far.
    pub fn sent(&self) -> usize {
        self.sent.load(Ordering::Relaxed)
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// An emulated Motive server on UDP loopback (ports from the OS): answers NAT_CONNECT with its
/// server info and then streams `frame(k)` datagrams to the client that connected (unicast)
/// or to a multicast group on the loopback interface. Follows `script` (`corrupt` sends that
/// frame cut short; while "away" it neither streams nor answers).
pub struct Motive {
    /// The command address the driver connects to.
    pub address: std::net::SocketAddr,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Motive {
    /// Starts a server speaking `version` whose k-th frame datagram is `frame(k)`.
    pub fn start(
        version: natnet::Version,
        multicast: bool,
        script: Script,
        frame: impl Fn(usize) -> Vec<u8> + Send + 'static,
    ) -> Motive {
        let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(1)))
            .unwrap();
        let address = socket.local_addr().unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        const GROUP: [u8; 4] = [239, 255, 42, 99];
        let data_port = if multicast {
            std::net::UdpSocket::bind("127.0.0.1:0")
                .unwrap()
                .local_addr()
                .unwrap()
                .port()
        } else {
            1511
        };
        let group = std::net::SocketAddr::from((GROUP, data_port));
        if multicast {
            // Multicast out of the loopback interface only (std has no setter for it).
            use std::os::fd::AsRawFd;
            let interface = libc::in_addr {
                s_addr: u32::from_ne_bytes([127, 0, 0, 1]),
            };
            let set = unsafe {
                libc::setsockopt(
                    socket.as_raw_fd(),
                    libc::IPPROTO_IP,
                    libc::IP_MULTICAST_IF,
                    (&interface as *const libc::in_addr).cast(),
                    std::mem::size_of::<libc::in_addr>() as libc::socklen_t,
                )
            };
            assert_eq!(set, 0, "IP_MULTICAST_IF");
        }
        let info = natnet::ServerInfo {
            application_name: "Motive (emulated)".into(),
            server_version: natnet::Version::new(3, 1, 0, 0),
            protocol_version: version,
            high_res_clock_frequency: 1_000_000,
            connection: natnet::ConnectionInfo {
                data_port,
                multicast,
                multicast_group: GROUP,
            },
        }
        .to_datagram()
        .unwrap();
        let thread = {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut client = None;
                let mut k = 0;
                let mut next = Instant::now();
                let mut back_at: Option<Instant> = None;
                let mut buf = [0u8; 2048];
                while !stop.load(Ordering::Relaxed) {
                    let away = back_at.is_some_and(|t| Instant::now() < t);
                    if let Ok((n, from)) = socket.recv_from(&mut buf)
                        && n >= 4
                        && u16::from_le_bytes([buf[0], buf[1]]) == natnet::NAT_CONNECT
                        && !script.mute
                        && !away
                    {
                        socket.send_to(&info, from).unwrap();
                        client = Some(from);
                        // A multicast client joins the group after the handshake.
                        next =
                            Instant::now() + Duration::from_millis(if multicast { 100 } else { 0 });
                    }
                    let Some(mut to) = client else {
                        continue;
                    };
                    if multicast {
                        to = group;
                    }
                    if k >= script.samples || Instant::now() < next {
                        continue;
                    }
                    let mut datagram = frame(k);
                    if script.corrupt == Some(k) {
                        datagram.truncate(datagram.len() / 2);
                    }
                    let _ = socket.send_to(&datagram, to);
                    k += 1;
                    next += script.period;
                    if script.vanish_after == Some(k) {
                        client = None;
                        back_at = Some(Instant::now() + script.away);
                    }
                }
            })
        };
        Motive {
            address,
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for Motive {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
