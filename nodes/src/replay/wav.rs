//! `replay.wav`: plays a WAV recording (a trial's audio), its samples stamped on the trial
//! clock from the start time in the trial's `trial.toml`.

use std::path::PathBuf;

use segflow::message::now_ns;
use segflow::prelude::*;

use super::{Pace, Pacer};
use crate::dataset::TrialInfo;

/// Parameters of `replay.wav`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// The WAV file (integer PCM or float). Relative paths are relative to the working
    /// directory.
    #[schemars(extend("x-segflow-file" = "reads"))]
    pub path: PathBuf,
    /// Stream name; default the file name without extension.
    #[serde(default)]
    pub stream: Option<String>,
    /// Trial time of the first sample, seconds; default the `[streams.<name>] start` of a
    /// `trial.toml` beside the file, else 0.
    #[serde(default)]
    pub start_s: Option<f64>,
    /// `fast` or `recorded`; default `fast`.
    #[serde(default)]
    pub pace: Pace,
    /// Samples per message, 1 to 1000000; default 1024.
    #[serde(default = "default_batch")]
    #[schemars(range(min = 1, max = 1000000))]
    pub batch: usize,
}

fn default_batch() -> usize {
    1024
}

/// The `replay.wav` node.
pub struct ReplayWavNode {
    params: Params,
    stream: String,
    reader: Option<hound::WavReader<std::io::BufReader<std::fs::File>>>,
    channels: std::sync::Arc<[Channel]>,
    start_ns: i64,
    rate: f64,
    /// Integer samples are divided by this (full scale 1); 1 for float files.
    full_scale: f64,
    /// Frames read, and sent.
    frames: u64,
    sent: u64,
    pacer: Pacer,
}

const OUT: usize = 0;

/// The latest (and earliest) start time, in seconds, a recording may have.
const MAX_START_S: f64 = 4e9;

impl NodeKind for ReplayWavNode {
    type Params = Params;
    const KIND: &'static str = "replay.wav";
    const SUMMARY: &'static str = "Plays a WAV recording on the trial clock (start from trial.toml), fast or at recorded speed.";
    const INPUTS: &'static [segflow::InputPort] = &[];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "the audio, channels `ch1`.., integer formats scaled to full scale 1",
    }];

    fn build(params: Params, _ctx: &BuildContext) -> Result<Self, ParamError> {
        if params.start_s.is_some_and(|s| !s.is_finite()) {
            return Err(ParamError::field("start_s", "must be a time in seconds"));
        }
        let stream = params.stream.clone().unwrap_or_else(|| {
            params
                .path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "audio".into())
        });
        Ok(ReplayWavNode {
            params,
            stream,
            reader: None,
            channels: Vec::new().into(),
            start_ns: 0,
            rate: 1.0,
            full_scale: 1.0,
            frames: 0,
            sent: 0,
            pacer: Pacer::default(),
        })
    }
}

impl ReplayWavNode {
    /// Stamps the file from `start_s` on (seconds), whatever its parameters say: a file
    /// played as if live is stamped on the host's clock.
    pub fn start_at(&mut self, start_s: f64) {
        self.params.start_s = Some(start_s);
    }

    /// The start time: the parameter, else the trial's `trial.toml`, else 0.
    fn start_s(&self) -> anyhow::Result<f64> {
        if let Some(start) = self.params.start_s {
            return Ok(start);
        }
        let dir = self
            .params
            .path
            .parent()
            .unwrap_or(std::path::Path::new("."));
        let info = crate::dataset::read_trial_info(dir)?;
        Ok(info
            .as_ref()
            .and_then(|i: &TrialInfo| i.streams.get(&self.stream))
            .map_or(0.0, |s| s.start))
    }

    fn read_batch(&mut self) -> Result<Option<Samples>, NodeError> {
        let reader = self.reader.as_mut().expect("started");
        let width = self.channels.len();
        let path = &self.params.path;
        let mut values = Vec::with_capacity(self.params.batch * width);
        let wanted = self.params.batch * width;
        let fail = |e: hound::Error| anyhow::anyhow!("{}: {e}", path.display());
        match reader.spec().sample_format {
            hound::SampleFormat::Float => {
                for v in reader.samples::<f32>().take(wanted) {
                    values.push(f64::from(v.map_err(fail)?));
                }
            }
            hound::SampleFormat::Int => {
                for v in reader.samples::<i32>().take(wanted) {
                    values.push(f64::from(v.map_err(fail)?) / self.full_scale);
                }
            }
        }
        if values.len() % width != 0 {
            anyhow::bail!("{}: the file ends inside a frame", path.display());
        }
        let frames = (values.len() / width) as u64;
        if frames == 0 {
            return Ok(None);
        }
        let timestamps_ns = (self.frames..self.frames + frames)
            .map(|k| {
                self.start_ns
                    .saturating_add((k as f64 * 1e9 / self.rate).round() as i64)
            })
            .collect();
        self.frames += frames;
        Ok(Some(Samples {
            recv_time_ns: now_ns(),
            channels: self.channels.clone(),
            timestamps_ns,
            values,
        }))
    }
}

impl Node for ReplayWavNode {
    fn start(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        let path = &self.params.path;
        let file = segflow::files::open_regular(path)
            .map_err(|e| anyhow::anyhow!("cannot open {}: {e}", path.display()))?;
        let reader = hound::WavReader::new(std::io::BufReader::new(file))
            .map_err(|e| anyhow::anyhow!("cannot read {} as WAV: {e}", path.display()))?;
        let spec = reader.spec();
        if spec.sample_rate == 0 {
            anyhow::bail!(
                "{}: the WAV header gives a sample rate of 0; expected samples per second",
                path.display()
            );
        }
        self.rate = f64::from(spec.sample_rate);
        self.full_scale = match spec.sample_format {
            hound::SampleFormat::Int => 2f64.powi(i32::from(spec.bits_per_sample) - 1),
            hound::SampleFormat::Float => 1.0,
        };
        self.channels = (1..=spec.channels)
            .map(|c| Channel::new(format!("ch{c}"), ""))
            .collect::<Vec<_>>()
            .into();
        let start_s = self.start_s()?;
        // Nanoseconds on an i64 reach ±292 years; host-clock times (seconds since 1970) are
        // below 4e9 until 2096, and a start beyond that is a mistake.
        if start_s.abs() > MAX_START_S {
            anyhow::bail!(
                "{}: a start time of {start_s:e} s is out of range; expected a time within ±{MAX_START_S:e} s (start_s, or the trial's trial.toml)",
                path.display()
            );
        }
        self.start_ns = (start_s * 1e9).round() as i64;
        self.reader = Some(reader);
        Ok(())
    }

    fn produce(&mut self, out: &mut Outputs) -> Result<Flow, NodeError> {
        let next = self
            .pacer
            .held()
            .map(Ok)
            .or_else(|| self.read_batch().transpose());
        let Some(batch) = next.transpose()? else {
            return Ok(Flow::Finished);
        };
        if let Some(batch) = self.pacer.due(self.params.pace, batch) {
            self.sent += batch.len() as u64;
            out.send_samples(OUT, &self.stream, batch);
        }
        Ok(Flow::Continue)
    }

    fn finish(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        // Stopped while a batch waited for its time: what was due goes out.
        if let Some(batch) = self.pacer.due_now() {
            self.sent += batch.len() as u64;
            out.send_samples(OUT, &self.stream, batch);
        }
        Ok(())
    }

    fn progress(&self) -> Option<f64> {
        let total = self.reader.as_ref()?.duration();
        Some(match total {
            0 => 1.0,
            n => (self.frames as f64 / f64::from(n)).min(1.0),
        })
    }

    fn summary(&self) -> Option<String> {
        Some(format!(
            "sent {} frames ({:.3} s) from {}",
            self.sent,
            self.sent as f64 / self.rate,
            self.params.path.display()
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use segflow::message::Body;

    fn play(params: &str) -> Result<Vec<(i64, Vec<f64>)>, String> {
        let params: Params = toml::from_str(params).unwrap();
        let ctx = BuildContext {
            node_id: "wav".into(),
            graph: "g".into(),
            inputs: Vec::new(),
            sources: Vec::new(),
            bus: None,
        };
        let mut node = ReplayWavNode::build(params, &ctx).map_err(|e| e.message)?;
        let mut out = Outputs::collecting(ReplayWavNode::OUTPUTS);
        node.start(&mut out).map_err(|e| format!("{e:#}"))?;
        while node.produce(&mut out).map_err(|e| format!("{e:#}"))? == Flow::Continue {}
        let mut rows = Vec::new();
        for m in out.take(0) {
            if let Body::Samples(s) = &m.body {
                rows.extend(s.rows().map(|(t, r)| (t, r.to_vec())));
            }
        }
        Ok(rows)
    }

    #[test]
    fn plays_on_the_trial_clock_at_full_scale_one() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("audio.wav");
        let spec = hound::WavSpec {
            channels: 2,
            sample_rate: 4000,
            bits_per_sample: 16,
            sample_format: hound::SampleFormat::Int,
        };
        let mut w = hound::WavWriter::create(&path, spec).unwrap();
        for k in 0..3000i32 {
            w.write_sample((k % 100 * 100) as i16).unwrap();
            w.write_sample(-16384i16).unwrap();
        }
        w.finalize().unwrap();
        std::fs::write(
            dir.path().join("trial.toml"),
            "[streams.audio]\nstart = 1.5\n",
        )
        .unwrap();
        let params = format!("path = {:?}\nbatch = 700", path.display().to_string());
        let rows = play(&params).unwrap();
        assert_eq!(rows.len(), 3000);
        assert_eq!(rows[0].0, 1_500_000_000);
        assert_eq!(rows[2999].0, 1_500_000_000 + 2999 * 250_000);
        assert_eq!(rows[1].1, [100.0 / 32768.0, -0.5]);
        let rows = play(&format!("{params}\nstart_s = 0.0")).unwrap();
        assert_eq!(rows[0].0, 0);
        let e = play(&format!("{params}\nstart_s = 1e300")).unwrap_err();
        assert!(e.contains("a start time of 1e300 s is out of range"), "{e}");
        let e = play("path = \"/nonexistent.wav\"").unwrap_err();
        assert!(e.contains("cannot open /nonexistent.wav"), "{e}");
        // The sample rate and byte rate fields of the header (bytes 24..32) set to 0.
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[24..32].fill(0);
        std::fs::write(&path, &bytes).unwrap();
        let e = play(&params).unwrap_err();
        assert!(e.contains("audio.wav"), "{e}");
        assert!(e.contains("sample rate of 0"), "{e}");
        std::fs::write(&path, b"RIFF....not a wav").unwrap();
        let e = play(&params).unwrap_err();
        assert!(e.contains("audio.wav as WAV"), "{e}");
    }
}
