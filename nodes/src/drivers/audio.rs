//! `driver.audio`: a contact microphone through the sound card (cpal, behind the cargo feature
//! `audio-device` so that the default build needs no ALSA headers), or the same stream from a
//! WAV file played as if live.

use std::path::PathBuf;

use segflow::prelude::*;

use crate::replay::Pace;
use crate::replay::wav::{self, ReplayWavNode};

/// Parameters of `driver.audio`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Sound-card input: `default`, or a cpal device id such as `alsa:hw:1,0` or
    /// `alsa:pulse`. Needs a segflow built with `--features audio-device`.
    #[serde(default)]
    pub device: Option<String>,
    /// Instead of a device: a WAV file, played at its recorded pace by default.
    #[serde(default)]
    #[schemars(extend("x-segflow-file" = "reads"))]
    pub file: Option<PathBuf>,
    /// Device: sample rate, Hz; default the device's.
    #[serde(default)]
    pub sample_rate: Option<u32>,
    /// Device: channels; default the device's.
    #[serde(default)]
    pub channels: Option<u16>,
    /// File: `recorded` (default, like a live device) or `fast`.
    #[serde(default = "default_pace")]
    pub pace: Pace,
    /// File: its timestamps from its own clock (`file`, default: from 0, or its trial's start)
    /// or from the host's clock when it starts (`host`, as a live microphone's are, so that
    /// it lines up with live sensors).
    #[serde(default)]
    pub clock: FileClock,
    /// Frames per message, 1 to 1000000; default 1024.
    #[serde(default = "default_batch")]
    #[schemars(range(min = 1, max = 1000000))]
    pub batch: usize,
    /// Device: stop after this many frames; default: run until stopped (a file ends by itself).
    #[serde(default)]
    pub samples: Option<u64>,
    /// Device: seconds without audio before the device counts as lost; default 2.
    #[serde(default = "default_seconds")]
    pub timeout_s: f64,
    /// Device: longest wait between reconnection attempts, seconds; default 2.
    #[serde(default = "default_seconds")]
    pub max_backoff_s: f64,
    /// Stream name; default `audio`.
    #[serde(default = "default_stream")]
    pub stream: String,
}

fn default_pace() -> Pace {
    Pace::Recorded
}
fn default_batch() -> usize {
    1024
}
fn default_seconds() -> f64 {
    2.0
}
fn default_stream() -> String {
    "audio".into()
}

/// Where the audio comes from.
/// Where a played file's timestamps start.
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
pub enum FileClock {
    /// The file's own clock.
    #[default]
    File,
    /// The host's clock at the start.
    Host,
}

enum Source {
    File(Box<ReplayWavNode>),
    #[cfg(feature = "audio-device")]
    Device(Box<capture::Capture>),
}

/// The `driver.audio` node.
pub struct AudioNode(Source, FileClock);

impl NodeKind for AudioNode {
    type Params = Params;
    const KIND: &'static str = "driver.audio";
    const SUMMARY: &'static str = "A contact microphone through the sound card (feature `audio-device`), or a WAV file played as if live.";
    const INPUTS: &'static [segflow::InputPort] = &[];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "the audio, channels `ch1`.., full scale 1; host clock for a device, the trial clock for a file",
    }];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        match (&params.device, &params.file) {
            (Some(_), Some(_)) => Err(ParamError::field(
                "file",
                "give either `device` or `file`, not both",
            )),
            (None, None) => Err(ParamError::field(
                "device",
                "give `device` (e.g. \"default\") or `file` (a WAV recording)",
            )),
            (None, Some(file)) => {
                let replay = wav::Params {
                    path: file.clone(),
                    stream: Some(params.stream.clone()),
                    start_s: None,
                    pace: params.pace,
                    batch: params.batch,
                };
                Ok(AudioNode(
                    Source::File(Box::new(ReplayWavNode::build(replay, ctx)?)),
                    params.clock,
                ))
            }
            (Some(device), None) => device_source(device, &params, ctx),
        }
    }
}

#[cfg(not(feature = "audio-device"))]
fn device_source(
    _device: &str,
    _params: &Params,
    _ctx: &BuildContext,
) -> Result<AudioNode, ParamError> {
    Err(ParamError::field(
        "device",
        "this segflow was built without sound-card support: rebuild it with `cargo build \
         --release --features segflow-cli/audio-device` (needs the ALSA headers, Debian's \
         libasound2-dev), or play a recording with `file`",
    ))
}

#[cfg(feature = "audio-device")]
fn device_source(
    device: &str,
    params: &Params,
    ctx: &BuildContext,
) -> Result<AudioNode, ParamError> {
    if params.batch == 0 {
        return Err(ParamError::field("batch", "must be at least 1"));
    }
    let settings = capture::Settings {
        device: device.to_owned(),
        sample_rate: params.sample_rate,
        channels: params.channels,
        batch: params.batch,
        samples: params.samples,
        timeout: super::seconds("timeout_s", params.timeout_s)?,
        max_backoff: super::seconds("max_backoff_s", params.max_backoff_s)?,
        stream: params.stream.clone(),
        node: ctx.node_id.clone(),
    };
    Ok(AudioNode(
        Source::Device(Box::new(capture::Capture::new(settings))),
        FileClock::File,
    ))
}

impl Node for AudioNode {
    fn start(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        match &mut self.0 {
            Source::File(f) => {
                if self.1 == FileClock::Host {
                    f.start_at(segflow::message::ns_to_seconds(segflow::message::now_ns()));
                }
                f.start(out)
            }
            #[cfg(feature = "audio-device")]
            Source::Device(d) => d.start(),
        }
    }

    fn produce(&mut self, out: &mut Outputs) -> Result<Flow, NodeError> {
        match &mut self.0 {
            Source::File(f) => f.produce(out),
            #[cfg(feature = "audio-device")]
            Source::Device(d) => d.produce(out),
        }
    }

    fn summary(&self) -> Option<String> {
        match &self.0 {
            Source::File(f) => f.summary(),
            #[cfg(feature = "audio-device")]
            Source::Device(d) => Some(d.summary()),
        }
    }
}

/// Sound-card capture on cpal. The cpal stream lives on a thread of its own (streams are not
/// `Send` on every platform); blocks and errors come back over a channel.
#[cfg(feature = "audio-device")]
mod capture {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::mpsc;
    use std::time::Duration;

    use anyhow::Context;
    use cpal::traits::{DeviceTrait, HostTrait, StreamTrait};
    use segflow::message::{Body, now_ns};
    use segflow::{Channel, Flow, Message, NodeError, Outputs, Samples};

    use super::super::{READ_SLICE, Recovery};

    /// What to open and how to batch.
    pub struct Settings {
        pub device: String,
        pub sample_rate: Option<u32>,
        pub channels: Option<u16>,
        pub batch: usize,
        pub samples: Option<u64>,
        pub timeout: Duration,
        pub max_backoff: Duration,
        pub stream: String,
        pub node: String,
    }

    enum Event {
        /// Interleaved samples as f32, and the host time the block arrived.
        Block(Vec<f32>, i64),
        Error(String),
    }

    /// An open input stream (its thread), with its format.
    struct Open {
        events: mpsc::Receiver<Event>,
        stop: Arc<AtomicBool>,
        thread: Option<std::thread::JoinHandle<()>>,
        rate: f64,
        channels: usize,
        name: String,
    }

    impl Drop for Open {
        fn drop(&mut self) {
            self.stop.store(true, Ordering::Relaxed);
            if let Some(t) = self.thread.take() {
                let _ = t.join();
            }
        }
    }

    /// The capture source.
    pub struct Capture {
        settings: Settings,
        open: Option<Open>,
        recovery: Recovery,
        channels: Arc<[Channel]>,
        pending: Vec<f64>,
        /// Host time of frame 0 of the current connection, and frames since then.
        anchor_ns: Option<i64>,
        frames_since_anchor: u64,
        last_ns: Option<i64>,
        sent: u64,
        last_block: std::time::Instant,
    }

    fn find_device(name: &str) -> anyhow::Result<cpal::Device> {
        let host = cpal::default_host();
        let device = if name == "default" {
            host.default_input_device()
        } else {
            let id = name
                .parse::<cpal::DeviceId>()
                .with_context(|| format!("`{name}` is not a cpal device id like alsa:hw:1,0"))?;
            host.device_by_id(&id)
        };
        device.ok_or_else(|| {
            let known: Vec<String> = host
                .input_devices()
                .map(|ds| {
                    ds.filter_map(|d| d.id().ok())
                        .map(|i| i.to_string())
                        .collect()
                })
                .unwrap_or_default();
            anyhow::anyhow!(
                "no audio input device `{name}`; inputs here: {}",
                if known.is_empty() {
                    "none".to_owned()
                } else {
                    known.join(", ")
                }
            )
        })
    }

    fn open(settings: &Settings) -> anyhow::Result<Open> {
        let (events_tx, events) = mpsc::channel();
        let (ready_tx, ready) = mpsc::channel::<anyhow::Result<(f64, usize)>>();
        let stop = Arc::new(AtomicBool::new(false));
        let (name, rate, channels) = (
            settings.device.clone(),
            settings.sample_rate,
            settings.channels,
        );
        let thread = {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let started = (|| -> anyhow::Result<(cpal::Stream, f64, usize)> {
                    let device = find_device(&name)?;
                    let default = device
                        .default_input_config()
                        .with_context(|| format!("`{name}` has no input configuration"))?;
                    let config = cpal::StreamConfig {
                        channels: channels.unwrap_or(default.channels()),
                        sample_rate: rate.unwrap_or(default.sample_rate()),
                        buffer_size: cpal::BufferSize::Default,
                    };
                    let errors = events_tx.clone();
                    let blocks = events_tx.clone();
                    let stream = device
                        .build_input_stream::<f32, _, _>(
                            config,
                            move |data: &[f32], _: &cpal::InputCallbackInfo| {
                                let _ = blocks.send(Event::Block(data.to_vec(), now_ns()));
                            },
                            move |e| {
                                let _ = errors.send(Event::Error(e.to_string()));
                            },
                            None,
                        )
                        .with_context(|| {
                            format!(
                                "cannot open `{name}` for input at {} Hz, {} channel(s), f32",
                                config.sample_rate, config.channels
                            )
                        })?;
                    stream.play().context("cannot start the input stream")?;
                    Ok((
                        stream,
                        f64::from(config.sample_rate),
                        usize::from(config.channels),
                    ))
                })();
                match started {
                    Ok((stream, rate, channels)) => {
                        let _ = ready_tx.send(Ok((rate, channels)));
                        while !stop.load(Ordering::Relaxed) {
                            std::thread::sleep(READ_SLICE);
                        }
                        drop(stream);
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                    }
                }
            })
        };
        let (rate, channels) = ready
            .recv()
            .context("the audio thread ended before opening the device")??;
        Ok(Open {
            events,
            stop,
            thread: Some(thread),
            rate,
            channels,
            name: settings.device.clone(),
        })
    }

    impl Capture {
        pub fn new(settings: Settings) -> Self {
            Capture {
                recovery: Recovery::new(settings.max_backoff),
                settings,
                open: None,
                channels: Vec::new().into(),
                pending: Vec::new(),
                anchor_ns: None,
                frames_since_anchor: 0,
                last_ns: None,
                sent: 0,
                last_block: std::time::Instant::now(),
            }
        }

        fn connect(&mut self) -> anyhow::Result<()> {
            let open = open(&self.settings)?;
            if !self.channels.is_empty() && self.channels.len() != open.channels {
                anyhow::bail!(
                    "`{}` came back with {} channel(s) instead of {}",
                    open.name,
                    open.channels,
                    self.channels.len()
                );
            }
            self.channels = (1..=open.channels)
                .map(|c| Channel::new(format!("ch{c}"), ""))
                .collect::<Vec<_>>()
                .into();
            self.pending.clear();
            self.anchor_ns = None;
            self.frames_since_anchor = 0;
            self.last_block = std::time::Instant::now();
            self.open = Some(open);
            Ok(())
        }

        pub fn start(&mut self) -> Result<(), NodeError> {
            self.connect()
        }

        /// Sends up to one batch of the frames pending (only a whole one if `whole`, unless the
        /// sample limit is near); whether it sent anything.
        fn flush(&mut self, out: &mut Outputs, whole: bool) -> bool {
            let open = self.open.as_ref().expect("open");
            let width = open.channels;
            let left = self.settings.samples.map_or(u64::MAX, |n| n - self.sent);
            let frames = (self.pending.len() / width)
                .min(self.settings.batch)
                .min(usize::try_from(left).unwrap_or(usize::MAX));
            if frames == 0 || (whole && frames < self.settings.batch && (frames as u64) < left) {
                return false;
            }
            let anchor = self.anchor_ns.expect("anchored by the first block");
            let timestamps_ns = (0..frames as u64)
                .map(|k| {
                    anchor
                        + ((self.frames_since_anchor + k) as f64 * 1e9 / open.rate).round() as i64
                })
                .collect::<Vec<i64>>();
            self.frames_since_anchor += frames as u64;
            self.last_ns = timestamps_ns.last().copied();
            let values: Vec<f64> = self.pending.drain(..frames * width).collect();
            self.sent += frames as u64;
            out.send_samples(
                0,
                &self.settings.stream,
                Samples {
                    recv_time_ns: now_ns(),
                    channels: self.channels.clone(),
                    timestamps_ns,
                    values,
                },
            );
            true
        }

        fn read(&mut self, out: &mut Outputs) -> anyhow::Result<()> {
            let open = self.open.as_ref().expect("open");
            match open.events.recv_timeout(READ_SLICE) {
                Ok(Event::Block(block, arrived_ns)) => {
                    self.last_block = std::time::Instant::now();
                    if self.anchor_ns.is_none() {
                        // The block's first frame was captured about its length ago.
                        let frames = (block.len() / open.channels) as f64;
                        let mut anchor = arrived_ns - (frames * 1e9 / open.rate).round() as i64;
                        if let Some(last) = self.last_ns {
                            anchor = anchor.max(last + 1);
                        }
                        self.anchor_ns = Some(anchor);
                    }
                    self.pending.extend(block.into_iter().map(f64::from));
                    while self.flush(out, true) {}
                    Ok(())
                }
                Ok(Event::Error(e)) => anyhow::bail!("{e}"),
                Err(mpsc::RecvTimeoutError::Timeout) => {
                    if self.last_block.elapsed() > self.settings.timeout {
                        anyhow::bail!(
                            "no audio for {:.1} s",
                            self.last_block.elapsed().as_secs_f64()
                        );
                    }
                    Ok(())
                }
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    anyhow::bail!("the audio thread ended")
                }
            }
        }

        pub fn produce(&mut self, out: &mut Outputs) -> Result<Flow, NodeError> {
            if self.settings.samples.is_some_and(|n| self.sent >= n) {
                return Ok(Flow::Finished);
            }
            let what = format!("audio input `{}`", self.settings.device);
            if self.recovery.is_lost() {
                if self.recovery.attempt_due() {
                    match self.connect() {
                        Ok(()) => {
                            let gap = self.recovery.recovered(&self.settings.node, &what);
                            out.send(
                                0,
                                Message::new(self.settings.stream.clone(), Body::Gap(gap)),
                            );
                        }
                        Err(e) => self.recovery.failed(&self.settings.node, &e),
                    }
                }
            } else if let Err(e) = self.read(out) {
                if self.open.is_some() {
                    while self.flush(out, false) {}
                }
                self.open = None;
                let since = self.last_ns.unwrap_or_else(now_ns);
                self.recovery
                    .lose(&self.settings.node, &what, format!("{e:#}"), since);
            }
            Ok(Flow::Continue)
        }

        pub fn summary(&self) -> String {
            format!(
                "{} frames from audio input `{}`; reconnected {} time(s)",
                self.sent,
                self.settings.device,
                self.recovery.recovered_count()
            )
        }
    }
}
