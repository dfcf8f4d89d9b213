//! `signal.normalize`: each channel divided by a standard deviation (paper 000 divides by the
//! standard deviation over all trials), given in the graph or read from the statistics file
//! that `segflow stats` writes.

use std::path::PathBuf;
use std::sync::Arc;

use segflow::prelude::*;

use crate::batch::check_width;
use crate::dataset::DatasetStats;

/// Parameters of `signal.normalize`: `std` or `stats`, not both.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Standard deviation of each channel, in order, in the channel's units, all > 0.
    #[serde(default)]
    pub std: Option<Vec<f64>>,
    /// Mean of each channel, subtracted first; default none subtracted.
    #[serde(default)]
    pub mean: Option<Vec<f64>>,
    /// A statistics file from `segflow stats`; channels are found by name.
    #[serde(default)]
    #[schemars(extend("x-segflow-file" = "reads"))]
    pub stats: Option<PathBuf>,
    /// With `stats`: the stream whose statistics apply; default the incoming stream's name.
    #[serde(default)]
    pub stream: Option<String>,
    /// With `stats`: subtract the dataset mean too; default false (paper 000 only divides).
    #[serde(default)]
    pub center: bool,
}

/// Where the standard deviations come from.
enum Source {
    /// Per channel (mean, std), from the graph.
    Given(Vec<(f64, f64)>),
    /// A statistics file, loaded at start.
    File {
        path: PathBuf,
        stats: Option<DatasetStats>,
        stream: Option<String>,
        center: bool,
    },
}

/// The `signal.normalize` node.
pub struct NormalizeNode {
    id: String,
    source: Source,
    width: Option<usize>,
    /// Per channel: (mean, std), fixed at the first batch; the channels without units.
    scale: Vec<(f64, f64)>,
    channels: Option<Arc<[Channel]>>,
}

const OUT: usize = 0;

impl NodeKind for NormalizeNode {
    type Params = Params;
    const KIND: &'static str = "signal.normalize";
    const SUMMARY: &'static str = "Divides each channel by a standard deviation, given or from a `segflow stats` file; NaN stays NaN.";
    const INPUTS: &'static [InputPort] = &[InputPort::new(
        "input",
        &[MessageKind::Samples],
        "the stream to normalise",
    )];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "the normalised stream, same channels (dimensionless)",
    }];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        match (&params.std, &params.stats) {
            (None, None) => {
                return Err(ParamError::node(
                    "give `std = [...]` (one per channel) or `stats = \"FILE\"` (from `segflow stats`)",
                ));
            }
            (Some(_), Some(_)) => {
                return Err(ParamError::field(
                    "stats",
                    "give `std` or `stats`, not both",
                ));
            }
            _ => {}
        }
        if let Some(std) = &params.std
            && let Some(bad) = std.iter().find(|s| !(s.is_finite() && **s > 0.0))
        {
            return Err(ParamError::field(
                "std",
                format!("every standard deviation must be a positive number, found {bad}"),
            ));
        }
        if let Some(mean) = &params.mean {
            if params.std.is_none() {
                return Err(ParamError::field(
                    "mean",
                    "goes with `std`; with `stats`, `center = true` subtracts the file's means",
                ));
            }
            if mean.len() != params.std.as_ref().map_or(0, Vec::len) {
                return Err(ParamError::field(
                    "mean",
                    "needs one value per entry of `std`",
                ));
            }
        }
        let source = match (params.std, params.stats) {
            (Some(std), _) => {
                let mean = params.mean.unwrap_or_else(|| vec![0.0; std.len()]);
                Source::Given(mean.into_iter().zip(std).collect())
            }
            (None, path) => Source::File {
                path: path.unwrap_or_default(),
                stats: None,
                stream: params.stream,
                center: params.center,
            },
        };
        Ok(NormalizeNode {
            id: ctx.node_id.clone(),
            source,
            width: None,
            scale: Vec::new(),
            channels: None,
        })
    }
}

impl NormalizeNode {
    /// The (mean, std) of every channel of the first batch.
    fn scale_for(&self, stream: &str, s: &Samples) -> Result<Vec<(f64, f64)>, NodeError> {
        let id = &self.id;
        let names = || {
            s.channels
                .iter()
                .map(|c| c.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        };
        let (path, stats, stream, center) = match &self.source {
            Source::Given(scale) if scale.len() != s.channels.len() => anyhow::bail!(
                "node `{id}`: `std` has {} values, the stream `{stream}` has {} channels ({})",
                scale.len(),
                s.channels.len(),
                names()
            ),
            Source::Given(scale) => return Ok(scale.clone()),
            Source::File {
                path,
                stats,
                stream: chosen,
                center,
            } => {
                let stats = stats.as_ref().ok_or_else(|| {
                    anyhow::anyhow!("node `{id}`: {} was not loaded", path.display())
                })?;
                (path, stats, chosen.as_deref().unwrap_or(stream), *center)
            }
        };
        s.channels
            .iter()
            .map(|c| {
                let st = stats
                    .channel(path, stream, &c.name)
                    .map_err(|e| anyhow::anyhow!("node `{id}`: {e}"))?;
                if !(st.std.is_finite() && st.std > 0.0) {
                    anyhow::bail!(
                        "node `{id}`: {}: channel `{}` of `{stream}` has standard deviation {}; it cannot be divided by",
                        path.display(),
                        c.name,
                        st.std
                    );
                }
                Ok((if center { st.mean } else { 0.0 }, st.std))
            })
            .collect()
    }
}

impl Node for NormalizeNode {
    fn start(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        if let Source::File { path, stats, .. } = &mut self.source {
            *stats = Some(DatasetStats::load(path)?);
        }
        Ok(())
    }

    fn process(
        &mut self,
        _input: usize,
        mut msg: Message,
        out: &mut Outputs,
    ) -> Result<(), NodeError> {
        if let Body::Samples(s) = &mut msg.body {
            if self.width.is_none() {
                self.scale = self.scale_for(&msg.stream, s)?;
                let unitless = s.channels.iter().map(|c| Channel::new(c.name.clone(), ""));
                self.channels = Some(unitless.collect());
            }
            check_width(&mut self.width, &self.id, s.channels.len())?;
            for row in s.values.chunks_exact_mut(self.scale.len()) {
                for (v, (mean, std)) in row.iter_mut().zip(&self.scale) {
                    *v = (*v - mean) / std;
                }
            }
            if let Some(channels) = &self.channels {
                s.channels = channels.clone();
            }
        }
        out.send(OUT, msg);
        Ok(())
    }
}
