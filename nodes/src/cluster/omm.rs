//! `cluster.omm`: action classes from the segments of many demonstrations (paper 001 §5).
//! Every segment is the stretch of the feature stream it covers (paper 001: sliding-DFT
//! coefficients of the audio, the gloves' joints and the fingertip forces, an idle hand's
//! channels held constant by `mask.inactive`); k-OMMs ([`crate::maths::cluster::omm`])
//! groups them into `k` classes, each an Ordered Means Model.
//!
//! Two modes. Fit (no `model`): every segment of the run is kept; at the end of the stream the
//! k models are fitted, every segment's class is sent, and the models are written to `save`.
//! Classify (`model = FILE`, a file `save` wrote): each segment is labelled with its nearest
//! model as soon as it is closed and its samples have arrived, for live use.
//!
//! The channels are standardised before clustering (`standardize`, default on): each one's
//! mean and standard deviation over the fitted segments' samples, kept in the model file so
//! that classification scales new data the same way. Without it, a channel in large units
//! (DFT magnitudes) would outweigh one in small units (joint angles in rad) under the shared
//! isotropic variance.

use std::path::PathBuf;

use segflow::message::{Body, ClusterLabel};
use segflow::prelude::*;

use super::{Gathered, Piece, merge_short};
use crate::maths::cluster::omm::{
    Alignment, Distance, KOmmsConfig, KOmmsFit, OmmConfig, OmmSet, Segment, Variance, k_omms,
};

/// Parameters of `cluster.omm`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Classify with the models of this file (written by `save`) instead of fitting.
    #[serde(default)]
    #[schemars(extend("x-segflow-file" = "reads"))]
    pub model: Option<PathBuf>,
    /// Fit: the number of classes k, ≥ 1 (paper 001: 12).
    #[serde(default)]
    #[schemars(range(min = 1))]
    pub k: Option<usize>,
    /// Fit: states K of each model (its temporal resolution), 1 to 1000; default 30.
    #[serde(default = "default_states")]
    #[schemars(range(min = 1, max = 1000))]
    pub states: usize,
    /// Fit: the models' shared emission variance σ², in standardised units when
    /// `standardize`; > 0, default 1.
    #[serde(default = "one")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub variance: f64,
    /// Fit: re-estimate σ² in every EM step (never below `variance` / 100) instead of keeping
    /// it fixed; default false.
    #[serde(default)]
    pub estimate_variance: bool,
    /// Fit: `non_decreasing` alignments (default; states may repeat, so segments longer than
    /// K fit) or `strict` (each state emits at most once; segments at most K frames).
    #[serde(default)]
    pub alignment: AlignmentParam,
    /// Fit: rounds of assignment and re-estimation at most, ≥ 1; default 50.
    #[serde(default = "default_iterations")]
    #[schemars(range(min = 1))]
    pub iterations: usize,
    /// Fit: the seed of the k-means++ start; default 1.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Fit: k-OMMs runs from different starts (seeds `seed`, `seed + 1`, …), the one with the
    /// lowest objective kept (k-means finds local optima); 1 to 100, default 10.
    #[serde(default = "default_restarts")]
    #[schemars(range(min = 1, max = 100))]
    pub restarts: u64,
    /// Fit: where to write the models at the end of the stream; none by default.
    #[serde(default)]
    #[schemars(extend("x-segflow-file" = "writes"))]
    pub save: Option<PathBuf>,
    /// Fit: standardise each channel over the segments' samples; default true.
    #[serde(default = "yes")]
    pub standardize: bool,
    /// Fit: whose samples a channel's mean and standard deviation come from: `dataset` (every
    /// segment's, default; kept in `save`'s file for classifying) or `trial` (each
    /// demonstration's own segments, which takes out what differs from trial to trial, such
    /// as a resting posture; a file saved so cannot classify live).
    #[serde(default)]
    pub standardize_over: StandardizeOver,
    /// Fit: what happens to a segment shorter than `min_frames`: `drop` (left out and
    /// counted, default) or `merge` (joined to the shorter of the segments it touches in its
    /// demonstration, the earlier on a tie, until it is long enough or touches none).
    #[serde(default)]
    pub short_segments: ShortSegments,
    /// The channels that make the feature (`name*` for every channel starting with `name`);
    /// default every channel.
    #[serde(default)]
    pub channels: Option<Vec<String>>,
    /// Segments with fewer samples than this are too short to cluster (see `short_segments`),
    /// ≥ 1; default 3.
    #[serde(default = "default_min_frames")]
    #[schemars(range(min = 1))]
    pub min_frames: usize,
}

/// Which alignments of frames to states count.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum AlignmentParam {
    /// States may repeat.
    #[default]
    NonDecreasing,
    /// Each state at most once.
    Strict,
}

/// Where standardisation's statistics come from.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum StandardizeOver {
    /// Every segment of the run.
    #[default]
    Dataset,
    /// Each demonstration's segments.
    Trial,
}

/// What becomes of segments too short to cluster.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum ShortSegments {
    /// Left out and counted.
    #[default]
    Drop,
    /// Joined to a neighbour.
    Merge,
}

fn default_states() -> usize {
    30
}
fn one() -> f64 {
    1.0
}
fn default_iterations() -> usize {
    50
}
fn default_seed() -> u64 {
    1
}
fn default_restarts() -> u64 {
    10
}
fn yes() -> bool {
    true
}
fn default_min_frames() -> usize {
    3
}

/// What the model file holds besides the models: how the data were scaled.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelFile {
    /// The channels, in the models' order.
    channels: Vec<String>,
    /// `trial`: each demonstration was scaled by its own statistics, which a live segment's
    /// demonstration does not have yet; such models are refused for classifying.
    #[serde(default)]
    standardize_over: StandardizeOver,
    /// Subtracted from each channel before clustering.
    offset: Vec<f64>,
    /// Then divided by.
    scale: Vec<f64>,
    /// The models (the OMM file format).
    omm: toml::Table,
}

/// The models and the scaling they expect.
struct Models {
    set: OmmSet,
    channels: Vec<String>,
    standardize_over: StandardizeOver,
    scaling: Scaling,
}

/// How a channel's values are scaled: `(x - offset[c]) / scale[c]`.
#[derive(Debug, Clone, PartialEq)]
struct Scaling {
    offset: Vec<f64>,
    scale: Vec<f64>,
}

impl Scaling {
    fn none(d: usize) -> Scaling {
        Scaling {
            offset: vec![0.0; d],
            scale: vec![1.0; d],
        }
    }

    /// Each column's mean and population standard deviation over `rows` of `gathered`.
    fn of(gathered: &Gathered, rows: &[usize], columns: &[usize]) -> Scaling {
        let mut scaling = Scaling::none(columns.len());
        if rows.is_empty() {
            return scaling;
        }
        let n = rows.len() as f64;
        for (j, &c) in columns.iter().enumerate() {
            let value = |r: usize| gathered.row(r)[c];
            let mean = rows.iter().map(|&r| value(r)).sum::<f64>() / n;
            let var = rows.iter().map(|&r| (value(r) - mean).powi(2)).sum::<f64>() / n;
            scaling.offset[j] = mean;
            // A constant channel (an idle hand's, masked) stays as it is: nothing to scale.
            scaling.scale[j] = if var > 1e-24 { var.sqrt() } else { 1.0 };
        }
        scaling
    }
}

impl Models {
    fn load(path: &std::path::Path) -> Result<Self, String> {
        let text = segflow::files::read_text(path).map_err(|e| format!("cannot read it: {e}"))?;
        let file: ModelFile = toml::from_str(&text).map_err(|e| e.message().to_owned())?;
        let omm = toml::to_string(&file.omm).map_err(|e| e.to_string())?;
        let set = OmmSet::from_toml_str(&omm).map_err(|e| e.to_string())?;
        let d = set.dim();
        if file.channels.len() != d || file.offset.len() != d || file.scale.len() != d {
            return Err(format!(
                "`channels`, `offset` and `scale` must have one entry per channel of the models ({d})"
            ));
        }
        if let Some(bad) = file.scale.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
            return Err(format!("scale {bad} is not a positive number"));
        }
        if file.standardize_over == StandardizeOver::Trial {
            return Err(
                "these models were fitted with `standardize_over = \"trial\"`: \
                 each demonstration scaled by its own statistics, which a segment being \
                 classified live does not have; fit with `standardize_over = \"dataset\"` \
                 to classify"
                    .into(),
            );
        }
        Ok(Models {
            set,
            channels: file.channels,
            standardize_over: file.standardize_over,
            scaling: Scaling {
                offset: file.offset,
                scale: file.scale,
            },
        })
    }

    fn to_toml(&self) -> Result<String, String> {
        let omm: toml::Table = toml::from_str(&self.set.to_toml().map_err(|e| e.to_string())?)
            .map_err(|e| e.to_string())?;
        let file = ModelFile {
            channels: self.channels.clone(),
            standardize_over: self.standardize_over,
            offset: self.scaling.offset.clone(),
            scale: self.scaling.scale.clone(),
            omm,
        };
        Ok(format!(
            "# segflow cluster.omm models: channel c is scaled as (x - offset[c]) / scale[c],\n\
             # then each segment takes the class of its nearest OMM.\n{}",
            toml::to_string(&file).map_err(|e| e.to_string())?
        ))
    }
}

/// The `cluster.omm` node.
pub struct OmmNode {
    params: Params,
    gathered: Gathered,
    /// Classify mode: the models, and the columns of the stream they read.
    models: Option<Models>,
    columns: Option<Vec<usize>>,
    /// Classify mode: pieces labelled so far (they come in time order).
    labelled: usize,
    sent: u64,
    short: usize,
    summary: String,
}

const OUT: usize = 0;

impl NodeKind for OmmNode {
    type Params = Params;
    const KIND: &'static str = "cluster.omm";
    const SUMMARY: &'static str = "k-OMMs: segments of many demonstrations grouped into action classes, each an Ordered Means Model; fits them, or classifies live with saved ones.";
    const INPUTS: &'static [InputPort] = super::INPUTS;
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::ClusterLabels,
        doc: "each segment's class: at the end of the stream when fitting, as soon as the segment closes when classifying",
    }];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        let models = match (&params.model, params.k) {
            (Some(_), Some(_)) => {
                return Err(ParamError::field(
                    "k",
                    "give `k` to fit models, or `model` to classify with saved ones, not both",
                ));
            }
            (None, None) => {
                return Err(ParamError::field(
                    "k",
                    "missing: the number of classes to fit (or `model = FILE` to classify)",
                ));
            }
            (Some(path), None) => Some(
                Models::load(path)
                    .map_err(|e| ParamError::field("model", format!("{}: {e}", path.display())))?,
            ),
            (None, Some(0)) => return Err(ParamError::field("k", "must be at least 1")),
            (None, Some(_)) => None,
        };
        if models.is_some() && params.standardize_over == StandardizeOver::Trial {
            return Err(ParamError::field(
                "standardize_over",
                "`trial` needs each demonstration whole, and classifying with `model` labels segments as they close; the model file holds the scaling",
            ));
        }
        if models.is_some() && params.short_segments == ShortSegments::Merge {
            return Err(ParamError::field(
                "short_segments",
                "`merge` joins segments after the stream ends, and classifying with `model` labels each as it closes; use it when fitting",
            ));
        }
        if models.is_some() && params.save.is_some() {
            return Err(ParamError::field(
                "save",
                "classifying with `model` fits nothing to save",
            ));
        }
        if !(params.variance.is_finite() && params.variance > 0.0) {
            return Err(ParamError::field("variance", "must be a positive number"));
        }
        if !(1..=100).contains(&params.restarts) {
            return Err(ParamError::field("restarts", "must be 1 to 100"));
        }
        if params.states == 0 || params.iterations == 0 || params.min_frames == 0 {
            return Err(ParamError::field(
                if params.states == 0 {
                    "states"
                } else if params.iterations == 0 {
                    "iterations"
                } else {
                    "min_frames"
                },
                "must be at least 1",
            ));
        }
        Ok(OmmNode {
            params,
            gathered: Gathered::new(&ctx.node_id),
            models,
            columns: None,
            labelled: 0,
            sent: 0,
            short: 0,
            summary: String::new(),
        })
    }
}

impl OmmNode {
    fn id(&self) -> &str {
        &self.gathered.node
    }

    /// A piece's rows of the chosen columns, scaled, row-major.
    fn values(&self, piece: &Piece, columns: &[usize], scaling: &Scaling) -> Vec<f64> {
        let mut v = Vec::with_capacity(piece.rows.len() * columns.len());
        for r in piece.rows.clone() {
            let row = self.gathered.row(r);
            v.extend(
                columns
                    .iter()
                    .enumerate()
                    .map(|(j, &c)| (row[c] - scaling.offset[j]) / scaling.scale[j]),
            );
        }
        v
    }

    fn label(&self, piece: &Piece, cluster: usize) -> Message {
        Message::new(
            self.gathered.stream.clone(),
            Body::ClusterLabel(ClusterLabel {
                start_ns: piece.start_ns,
                end_ns: piece.end_ns,
                cluster: cluster as i64,
                label: format!("class {cluster}"),
            }),
        )
    }

    /// Classify mode: labels every piece that has closed since the last call.
    fn classify_closed(&mut self, out: &mut Outputs, ended: bool) -> Result<(), NodeError> {
        let Some(models) = &self.models else {
            return Ok(());
        };
        if self.gathered.channels.is_none() {
            return Ok(());
        }
        let columns = match &self.columns {
            Some(c) => c.clone(),
            None => {
                let c = self.gathered.select(Some(&models.channels)).map_err(|e| {
                    e.context(format!(
                        "the models of {} were fitted on channels {}",
                        self.params.model.as_ref().expect("classify mode").display(),
                        models.channels.join(", ")
                    ))
                })?;
                self.columns = Some(c.clone());
                c
            }
        };
        let pieces = self.gathered.pieces(ended);
        let mut labels = Vec::new();
        for piece in pieces.iter().skip(self.labelled) {
            if !piece.closed {
                break;
            }
            self.labelled += 1;
            if piece.rows.len() < self.params.min_frames {
                self.short += 1;
                continue;
            }
            let values = self.values(piece, &columns, &models.scaling);
            let segment = Segment::new(&values, columns.len())
                .map_err(|e| anyhow::anyhow!("node `{}`: {e}", self.id()))?;
            let class = models
                .set
                .classify(&segment)
                .map_err(|e| anyhow::anyhow!("node `{}`: {e}", self.id()))?;
            labels.push(self.label(piece, class.label));
        }
        for m in labels {
            self.sent += 1;
            out.send(OUT, m);
        }
        Ok(())
    }

    /// Fit mode: the models over every segment, each segment's class, the file.
    fn fit(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        let id = self.id().to_owned();
        let columns = self.gathered.select(self.params.channels.as_deref())?;
        let mut all = self.gathered.pieces(true);
        if self.params.short_segments == ShortSegments::Merge {
            all = merge_short(all, self.params.min_frames);
        }
        let (pieces, short): (Vec<Piece>, Vec<Piece>) = all
            .into_iter()
            .partition(|p| p.rows.len() >= self.params.min_frames);
        self.short = short.len();
        let k = self.params.k.expect("fit mode");
        if pieces.len() < k {
            anyhow::bail!(
                "node `{id}`: {} segments with at least {} samples, fewer than the k = {k} classes to fit",
                pieces.len(),
                self.params.min_frames
            );
        }
        let scalings = self.standardisation(&pieces, &columns);
        let values: Vec<Vec<f64>> = pieces
            .iter()
            .map(|p| self.values(p, &columns, &scalings[p.demo]))
            .collect();
        let segments = values
            .iter()
            .map(|v| Segment::new(v, columns.len()))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| anyhow::anyhow!("node `{id}`: {e}"))?;
        let fit = self.best_fit(&segments, k)?;
        for (p, &label) in pieces.iter().zip(&fit.labels) {
            self.sent += 1;
            out.send(OUT, self.label(p, label));
        }
        self.summary = format!(
            "{} segments of {} demonstrations in {k} classes (best of {} starts), {} rounds ({}), mean distance {:.3}",
            pieces.len(),
            self.gathered.demonstrations(true).len(),
            self.params.restarts,
            fit.iterations,
            if fit.converged {
                "converged"
            } else {
                "stopped at `iterations`"
            },
            fit.objective / pieces.len() as f64
        );
        if let Some(path) = &self.params.save {
            let channels = self
                .gathered
                .channels
                .clone()
                .unwrap_or_else(|| vec![].into());
            let over = self.params.standardize_over;
            let models = Models {
                set: fit.models,
                channels: columns.iter().map(|&c| channels[c].name.clone()).collect(),
                standardize_over: over,
                scaling: match over {
                    StandardizeOver::Dataset => {
                        scalings.into_iter().next().expect("a demonstration")
                    }
                    StandardizeOver::Trial => Scaling::none(columns.len()),
                },
            };
            let text = models
                .to_toml()
                .map_err(|e| anyhow::anyhow!("node `{id}`: {e}"))?;
            super::write_file(&id, path, &text, "the models")?;
            self.summary
                .push_str(&format!("; wrote {}", path.display()));
        }
        Ok(())
    }

    /// The scaling of each demonstration's rows: one over every segment (`dataset`), each
    /// demonstration's own (`trial`), or none without `standardize`.
    fn standardisation(&self, pieces: &[Piece], columns: &[usize]) -> Vec<Scaling> {
        let demos = self.gathered.demonstrations(true).len().max(1);
        let rows_of = |keep: &dyn Fn(&Piece) -> bool| -> Vec<usize> {
            pieces
                .iter()
                .filter(|p| keep(p))
                .flat_map(|p| p.rows.clone())
                .collect()
        };
        match (self.params.standardize, self.params.standardize_over) {
            (false, _) => vec![Scaling::none(columns.len()); demos],
            (true, StandardizeOver::Dataset) => {
                let all = Scaling::of(&self.gathered, &rows_of(&|_| true), columns);
                vec![all; demos]
            }
            (true, StandardizeOver::Trial) => (0..demos)
                .map(|d| Scaling::of(&self.gathered, &rows_of(&|p| p.demo == d), columns))
                .collect(),
        }
    }

    /// The fit with the lowest objective over `restarts` seeds.
    fn best_fit(&self, segments: &[Segment<'_>], k: usize) -> Result<KOmmsFit, NodeError> {
        let variance = if self.params.estimate_variance {
            Variance::Estimated {
                initial: self.params.variance,
                min: self.params.variance / 100.0,
            }
        } else {
            Variance::Fixed(self.params.variance)
        };
        let model = OmmConfig {
            states: self.params.states,
            alignment: match self.params.alignment {
                AlignmentParam::NonDecreasing => Alignment::NonDecreasing,
                AlignmentParam::Strict => Alignment::Strict,
            },
            variance,
            distance: Distance::PerFrame,
        };
        let mut best: Option<KOmmsFit> = None;
        for seed in self.params.seed..self.params.seed.saturating_add(self.params.restarts) {
            let config = KOmmsConfig {
                max_iterations: self.params.iterations,
                ..KOmmsConfig::new(k, model, seed)
            };
            let fit = k_omms(segments, &config)
                .map_err(|e| anyhow::anyhow!("node `{}`: {e}", self.id()))?;
            if best.as_ref().is_none_or(|b| fit.objective < b.objective) {
                best = Some(fit);
            }
        }
        Ok(best.expect("at least one start"))
    }
}

impl Node for OmmNode {
    fn process(&mut self, input: usize, msg: Message, out: &mut Outputs) -> Result<(), NodeError> {
        self.gathered.take(input, &msg)?;
        self.classify_closed(out, false)
    }

    fn finish(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        if self.models.is_some() {
            self.classify_closed(out, true)?;
            self.summary = format!("{} segments classified", self.sent);
        } else {
            self.fit(out)?;
        }
        Ok(())
    }

    fn summary(&self) -> Option<String> {
        let short = if self.short > 0 {
            format!(
                "; {} segments shorter than {} samples left out",
                self.short, self.params.min_frames
            )
        } else {
            String::new()
        };
        Some(format!("{}{short}", self.summary))
    }
}
