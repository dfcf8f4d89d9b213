//! `replay.csv`: plays a CSV recording (`t` in seconds, then channels named `name[unit]`).

use std::path::PathBuf;

use segflow::message::now_ns;

use super::{Pace, Pacer};
use crate::dataset::StreamCsv;
use segflow::prelude::*;

/// Parameters of `replay.csv`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// The CSV file: first column `t` (seconds), then one column per channel named like `fx[N]`.
    /// Relative paths are relative to the working directory.
    #[schemars(extend("x-segflow-file" = "reads"))]
    pub path: PathBuf,
    /// Stream name carried by every message; default: the file name without extension.
    #[serde(default)]
    pub stream: Option<String>,
    /// `fast` or `recorded`; default `fast`.
    #[serde(default)]
    pub pace: Pace,
    /// Samples per message, 1 to 1000000; default 64.
    #[serde(default = "default_batch")]
    #[schemars(range(min = 1, max = 1000000))]
    pub batch: usize,
}

fn default_batch() -> usize {
    64
}

/// The `replay.csv` node.
pub struct ReplayCsvNode {
    params: Params,
    stream: String,
    reader: Option<StreamCsv>,
    channels: std::sync::Arc<[Channel]>,
    pacer: Pacer,
    rows: u64,
    /// A bad row's error, returned once the rows read before it are sent.
    failed: Option<NodeError>,
}

const OUT: usize = 0;

impl NodeKind for ReplayCsvNode {
    type Params = Params;
    const KIND: &'static str = "replay.csv";
    const SUMMARY: &'static str = "Plays a CSV recording (t in seconds, channels named like fx[N]) fast or at recorded speed.";
    const INPUTS: &'static [segflow::InputPort] = &[];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "the recorded samples",
    }];

    fn build(params: Params, _ctx: &BuildContext) -> Result<Self, ParamError> {
        if params.path.as_os_str().is_empty() {
            return Err(ParamError::field("path", "must name a CSV file"));
        }
        let stream = params.stream.clone().unwrap_or_else(|| {
            params
                .path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "csv".into())
        });
        Ok(ReplayCsvNode {
            params,
            stream,
            reader: None,
            channels: Vec::new().into(),
            pacer: Pacer::default(),
            rows: 0,
            failed: None,
        })
    }
}

impl ReplayCsvNode {
    /// Reads up to `batch` rows; `None` at the end of the file.
    fn read_batch(&mut self) -> Result<Option<Samples>, NodeError> {
        let width = self.channels.len();
        let mut timestamps_ns = Vec::with_capacity(self.params.batch);
        let mut values = Vec::with_capacity(self.params.batch * width);
        if let Some(e) = self.failed.take() {
            return Err(e);
        }
        let reader = self.reader.as_mut().expect("started");
        match reader.read(self.params.batch, &mut timestamps_ns, &mut values) {
            Ok(0) => return Ok(None),
            Ok(_) => {}
            Err(e) if timestamps_ns.is_empty() => return Err(e),
            // The rows before a bad one go out first; the error follows.
            Err(e) => self.failed = Some(e),
        }
        Ok(Some(Samples {
            recv_time_ns: now_ns(),
            channels: self.channels.clone(),
            timestamps_ns,
            values,
        }))
    }
}

impl Node for ReplayCsvNode {
    fn start(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        let reader = StreamCsv::open(&self.params.path)?;
        self.channels = reader.channels().into();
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
            self.rows += batch.len() as u64;
            out.send_samples(OUT, &self.stream, batch);
        }
        Ok(Flow::Continue)
    }

    fn finish(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        // Stopped while a batch waited for its time: what was due goes out.
        if let Some(batch) = self.pacer.due_now() {
            self.rows += batch.len() as u64;
            out.send_samples(OUT, &self.stream, batch);
        }
        Ok(())
    }

    fn progress(&self) -> Option<f64> {
        // Rows read but held for their time are not sent yet; close enough for a bar.
        Some(self.reader.as_ref().map_or(0.0, StreamCsv::fraction_read))
    }

    fn summary(&self) -> Option<String> {
        Some(format!(
            "sent {} samples from {}",
            self.rows,
            self.params.path.display()
        ))
    }
}
