//! `sink.wav`: an audio stream (one or more channels) into a WAV file, its sample rate taken
//! from the timestamps; a stream that is not uniform (a dropped sample, a gap) is refused.

use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::sync::Arc;

use segflow::message::Body;
use segflow::prelude::*;

use super::{PartialFile, seconds};
use crate::period::PERIOD_INTERVALS;

/// How the samples are stored.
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
pub enum Format {
    /// 32-bit float, the values as they are (what `replay.wav` reads back unchanged).
    #[default]
    Float32,
    /// 16-bit integer PCM, full scale ±1: values beyond are clipped and NaN written as 0,
    /// both counted in the summary.
    Pcm16,
}

/// Parameters of `sink.wav`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// The WAV file to write (parent folders are created). One channel per channel of the
    /// stream, in its order; the sample rate (an integer in Hz) from the timestamps.
    #[schemars(extend("x-segflow-file" = "writes"))]
    pub path: PathBuf,
    /// `float32` (default) or `pcm16`.
    #[serde(default)]
    pub format: Format,
}

/// The open file.
struct Wav {
    target: PartialFile,
    /// The file itself, to sync once the writer has finished with it.
    file: File,
    writer: hound::WavWriter<BufWriter<File>>,
}

/// The `sink.wav` node.
pub struct SinkWavNode {
    params: Params,
    channels: Option<Arc<[Channel]>>,
    /// Samples held until the rate is known: times and values.
    held: Vec<(i64, Vec<f64>)>,
    rate_hz: u32,
    /// Time of the first sample, and of the last written.
    first_ns: Option<i64>,
    last_ns: i64,
    frames: u64,
    clipped: u64,
    missing: u64,
    wav: Option<Wav>,
    closed: Option<PartialFile>,
}

impl NodeKind for SinkWavNode {
    type Params = Params;
    const KIND: &'static str = "sink.wav";
    const SUMMARY: &'static str = "Writes an audio stream to a WAV file, the sample rate taken from the timestamps (a non-uniform stream is refused).";
    const INPUTS: &'static [InputPort] = &[InputPort::new(
        "input",
        &[MessageKind::Samples],
        "a uniform sample stream (audio), one WAV channel per channel",
    )];
    const OUTPUTS: &'static [OutputPort] = &[];

    fn build(params: Params, _ctx: &BuildContext) -> Result<Self, ParamError> {
        if params.path.as_os_str().is_empty() {
            return Err(ParamError::field("path", "must name the WAV file to write"));
        }
        Ok(SinkWavNode {
            params,
            channels: None,
            held: Vec::new(),
            rate_hz: 0,
            first_ns: None,
            last_ns: 0,
            frames: 0,
            clipped: 0,
            missing: 0,
            wav: None,
            closed: None,
        })
    }
}

/// The sample rate, in whole Hz, of samples at `times`: the mean of their intervals.
fn rate_of(times: &[i64]) -> Option<u32> {
    let span = times.last()? - times.first()?;
    if span <= 0 {
        return None;
    }
    let rate = ((times.len() - 1) as f64 * 1e9 / span as f64).round();
    (1.0..=f64::from(u32::MAX))
        .contains(&rate)
        .then_some(rate as u32)
}

impl SinkWavNode {
    fn name(&self) -> String {
        self.params.path.display().to_string()
    }

    /// Opens the file once the rate is known, and writes what was held.
    fn open(&mut self) -> Result<(), NodeError> {
        let times: Vec<i64> = self.held.iter().map(|(t, _)| *t).collect();
        let Some(rate) = rate_of(&times) else {
            anyhow::bail!(
                "{}: cannot take a sample rate from {} sample(s) at t = {} s: a WAV file needs at least two samples at increasing times",
                self.name(),
                times.len(),
                times
                    .iter()
                    .map(|t| seconds(*t))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        };
        self.rate_hz = rate;
        let width = self.channels.as_ref().map_or(0, |c| c.len());
        let (bits, sample_format) = match self.params.format {
            Format::Float32 => (32, hound::SampleFormat::Float),
            Format::Pcm16 => (16, hound::SampleFormat::Int),
        };
        let spec = hound::WavSpec {
            channels: u16::try_from(width).map_err(|_| {
                anyhow::anyhow!(
                    "{}: {width} channels; a WAV file holds at most 65535",
                    self.name()
                )
            })?,
            sample_rate: rate,
            bits_per_sample: bits,
            sample_format,
        };
        let (target, file) = PartialFile::create(&self.params.path)?;
        let partial = target.partial().display().to_string();
        let kept = file
            .try_clone()
            .map_err(|e| anyhow::anyhow!("writing {partial}: {e}"))?;
        let writer = hound::WavWriter::new(BufWriter::with_capacity(1 << 16, file), spec)
            .map_err(|e| anyhow::anyhow!("writing {partial}: {e}"))?;
        self.wav = Some(Wav {
            target,
            file: kept,
            writer,
        });
        for (t, row) in std::mem::take(&mut self.held) {
            self.frame(t, &row)?;
        }
        Ok(())
    }

    /// Writes one frame after checking that it comes one period after the last one.
    fn frame(&mut self, t: i64, row: &[f64]) -> Result<(), NodeError> {
        let period_ns = 1e9 / f64::from(self.rate_hz);
        if self.first_ns.is_some() {
            let step = (t - self.last_ns) as f64;
            if (step - period_ns).abs() > period_ns / 4.0 {
                anyhow::bail!(
                    "{}: the stream is not uniform: sample {} at t = {} s comes {} s after the one before, its period is {} s ({} Hz, from its first samples); a WAV file holds evenly spaced samples only (put stream.align before sink.wav to resample)",
                    self.name(),
                    self.frames,
                    seconds(t),
                    seconds(t - self.last_ns),
                    crate::period::shown(period_ns * 1e-9),
                    self.rate_hz
                );
            }
        } else {
            self.first_ns = Some(t);
        }
        self.last_ns = t;
        let wav = self.wav.as_mut().expect("opened");
        let partial = wav.target.partial();
        for &v in row {
            let written = match self.params.format {
                Format::Float32 => wav.writer.write_sample(v as f32),
                Format::Pcm16 => {
                    let v = if v.is_nan() {
                        self.missing += 1;
                        0.0
                    } else if v.abs() > 1.0 {
                        self.clipped += 1;
                        v.clamp(-1.0, 1.0)
                    } else {
                        v
                    };
                    wav.writer.write_sample((v * 32767.0).round() as i16)
                }
            };
            written.map_err(|e| anyhow::anyhow!("writing {}: {e}", partial.display()))?;
        }
        self.frames += 1;
        Ok(())
    }

    fn close(
        &mut self,
        place: fn(&mut PartialFile, &File) -> Result<(), NodeError>,
    ) -> Result<(), NodeError> {
        let Some(Wav {
            mut target,
            file,
            writer,
        }) = self.wav.take()
        else {
            return Ok(());
        };
        writer
            .finalize()
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", target.partial().display()))?;
        place(&mut target, &file)?;
        self.closed = Some(target);
        Ok(())
    }
}

impl Node for SinkWavNode {
    fn process(
        &mut self,
        _input: usize,
        msg: Message,
        _out: &mut Outputs,
    ) -> Result<(), NodeError> {
        let s = match &msg.body {
            Body::Samples(s) => s,
            Body::Gap(g) => anyhow::bail!(
                "{}: stream `{}` has a gap from t = {} s to {} s ({}); a WAV file cannot hold one",
                self.name(),
                msg.stream,
                seconds(g.from_ns),
                seconds(g.to_ns),
                g.reason
            ),
            _ => return Ok(()),
        };
        match &self.channels {
            None => self.channels = Some(s.channels.clone()),
            Some(c) if *c == s.channels => {}
            Some(c) => anyhow::bail!(
                "{}: stream `{}` changed its channels from {} to {}; use one sink.wav per stream",
                self.name(),
                msg.stream,
                c.iter()
                    .map(Channel::column_header)
                    .collect::<Vec<_>>()
                    .join(","),
                s.channels
                    .iter()
                    .map(Channel::column_header)
                    .collect::<Vec<_>>()
                    .join(",")
            ),
        }
        for (t, row) in s.rows() {
            if self.wav.is_some() {
                self.frame(t, row)?;
            } else {
                self.held.push((t, row.to_vec()));
                if self.held.len() > PERIOD_INTERVALS {
                    self.open()?;
                }
            }
        }
        Ok(())
    }

    fn finish(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        // A stream shorter than the intervals the rate is taken from.
        if self.wav.is_none() && !self.held.is_empty() {
            self.open()?;
        }
        self.close(PartialFile::commit)
    }

    fn abandon(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        if self.wav.is_none() && self.held.len() > 1 {
            self.open()?;
        }
        self.close(PartialFile::keep_aside)
    }

    fn summary(&self) -> Option<String> {
        let Some(place) = self
            .closed
            .as_ref()
            .or(self.wav.as_ref().map(|w| &w.target))
            .map(PartialFile::place)
        else {
            return Some(format!(
                "received no samples: wrote nothing ({} is as it was)",
                self.name()
            ));
        };
        let mut losses = Vec::new();
        if self.clipped > 0 {
            losses.push(format!("{} values clipped to ±1", self.clipped));
        }
        if self.missing > 0 {
            losses.push(format!("{} missing values written as 0", self.missing));
        }
        let losses = match losses.is_empty() {
            true => String::new(),
            false => format!(" ({})", losses.join(", ")),
        };
        Some(format!(
            "wrote {} frames of {} channels at {} Hz, the first at t = {} s, to {place}{losses}",
            self.frames,
            self.channels.as_ref().map_or(0, |c| c.len()),
            self.rate_hz,
            seconds(self.first_ns.unwrap_or(0))
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sink(path: &std::path::Path, format: Format) -> SinkWavNode {
        let ctx = BuildContext {
            node_id: "wav".into(),
            graph: "g".into(),
            inputs: vec![MessageKind::Samples],
            sources: Vec::new(),
            bus: None,
        };
        let params = Params {
            path: path.to_owned(),
            format,
        };
        SinkWavNode::build(params, &ctx).unwrap()
    }

    fn batch(times: Vec<i64>, width: usize) -> Message {
        let values = (0..times.len() * width)
            .map(|i| (i as f64 * 0.001).sin())
            .collect();
        let channels: Vec<Channel> = (1..=width)
            .map(|c| Channel::new(format!("ch{c}"), ""))
            .collect();
        Message::new(
            "audio",
            Body::Samples(Samples {
                recv_time_ns: 0,
                channels: channels.into(),
                timestamps_ns: times,
                values,
            }),
        )
    }

    #[test]
    fn the_rate_comes_from_the_timestamps_even_when_the_period_is_not_whole_ns() {
        // 44.1 kHz: intervals of 22675 and 22676 ns.
        let times: Vec<i64> = (0..17)
            .map(|i| (i as f64 * 1e9 / 44100.0).round() as i64)
            .collect();
        assert_eq!(rate_of(&times), Some(44100));
        assert_eq!(rate_of(&[5]), None);
        assert_eq!(rate_of(&[5, 5]), None);
    }

    #[test]
    fn a_stream_is_written_with_its_rate_and_read_back_as_it_was() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.wav");
        let mut node = sink(&path, Format::Float32);
        let mut out = Outputs::collecting(SinkWavNode::OUTPUTS);
        let times: Vec<i64> = (0..1000).map(|i| 2_000_000_000 + i * 62_500).collect();
        for chunk in times.chunks(100) {
            node.process(0, batch(chunk.to_vec(), 2), &mut out).unwrap();
        }
        node.finish(&mut out).unwrap();
        let summary = node.summary().unwrap();
        assert!(
            summary
                .starts_with("wrote 1000 frames of 2 channels at 16000 Hz, the first at t = 2 s"),
            "{summary}"
        );
        let mut reader = hound::WavReader::open(&path).unwrap();
        assert_eq!(reader.spec().sample_rate, 16000);
        assert_eq!(reader.spec().channels, 2);
        let read: Vec<f32> = reader.samples::<f32>().map(Result::unwrap).collect();
        assert_eq!(read.len(), 2000);
        assert_eq!(read[3], (3.0f64 * 0.001).sin() as f32);
    }

    #[test]
    fn a_dropped_sample_or_a_gap_is_refused_and_the_previous_file_kept() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.wav");
        std::fs::write(&path, "before").unwrap();
        let mut node = sink(&path, Format::Pcm16);
        let mut out = Outputs::collecting(SinkWavNode::OUTPUTS);
        let mut times: Vec<i64> = (0..40).map(|i| i * 1_000_000).collect();
        times.remove(30);
        let err = node.process(0, batch(times, 1), &mut out).unwrap_err();
        assert!(
            err.to_string().contains(
                "the stream is not uniform: sample 30 at t = 0.031 s comes 0.002 s after the one before, its period is 0.001 s (1000 Hz"
            ),
            "{err}"
        );
        drop(node);
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "before");

        let mut node = sink(&path, Format::Float32);
        let gap = Message::new(
            "audio",
            Body::Gap(segflow::message::Gap {
                from_ns: 1_000_000_000,
                to_ns: 2_000_000_000,
                reason: "artefact".into(),
            }),
        );
        let err = node.process(0, gap, &mut out).unwrap_err();
        assert!(
            err.to_string()
                .contains("has a gap from t = 1 s to 2 s (artefact); a WAV file cannot hold one"),
            "{err}"
        );
    }

    #[test]
    fn pcm16_counts_what_it_clips() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.wav");
        let mut node = sink(&path, Format::Pcm16);
        let mut out = Outputs::collecting(SinkWavNode::OUTPUTS);
        let mut msg = batch((0..20).map(|i| i * 1_000_000).collect(), 1);
        if let Body::Samples(s) = &mut msg.body {
            s.values[0] = 2.0;
            s.values[1] = f64::NAN;
        }
        node.process(0, msg, &mut out).unwrap();
        node.finish(&mut out).unwrap();
        let summary = node.summary().unwrap();
        assert!(
            summary.ends_with("(1 values clipped to ±1, 1 missing values written as 0)"),
            "{summary}"
        );
        let read: Vec<i16> = hound::WavReader::open(&path)
            .unwrap()
            .samples::<i16>()
            .map(Result::unwrap)
            .collect();
        assert_eq!(read[..2], [32767, 0]);
    }
}
