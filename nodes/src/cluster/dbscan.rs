//! `cluster.dbscan`: subgoals from many demonstrations (paper 000 §III-C). Every segment
//! becomes one point, the feature stream's value where the segment ends (relative to where its
//! demonstration started) or its mean; DBSCAN ([`crate::maths::cluster::dbscan`]) clusters the
//! points of all demonstrations together; at the end of the stream each segment's cluster is
//! sent, the subgoals (centres, spreads, transition probabilities, the most probable order) are
//! written to a file and their centres sent in that order on port `subgoals`.

use std::path::PathBuf;
use std::sync::Arc;

use segflow::message::{Body, ClusterLabel, now_ns};
use segflow::prelude::*;

use super::{Gathered, Piece};
use crate::maths::cluster::dbscan::{NOISE, dbscan};
use crate::maths::cluster::subgoals::{Demonstration, Subgoals};

/// Which value of the feature stream stands for a segment.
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
pub enum Feature {
    /// Its last sample (paper 000: where a primitive ends is a subgoal).
    #[default]
    End,
    /// The mean over its samples.
    Mean,
}

/// Parameters of `cluster.dbscan`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Neighbourhood radius, in the features' unit (Euclidean, inclusive), ≥ 0.
    #[schemars(range(min = 0.0))]
    pub eps: f64,
    /// Points within `eps` (the point itself included) that make a core point, ≥ 1; default 5
    /// (scikit-learn's).
    #[serde(default = "default_min_samples")]
    #[schemars(range(min = 1))]
    pub min_samples: usize,
    /// `end` (default) or `mean`.
    #[serde(default)]
    pub feature: Feature,
    /// Subtract the demonstration's first sample, so that demonstrations started in different
    /// places agree; default true.
    #[serde(default = "yes")]
    pub relative: bool,
    /// The channels that make the feature, e.g. `["px", "py", "pz"]` (`name*` for every
    /// channel starting with `name`); default every channel.
    #[serde(default)]
    pub channels: Option<Vec<String>>,
    /// Where to write the subgoals (TOML) at the end of the stream; none by default.
    #[serde(default)]
    #[schemars(extend("x-segflow-file" = "writes"))]
    pub subgoals: Option<PathBuf>,
}

fn default_min_samples() -> usize {
    5
}
fn yes() -> bool {
    true
}

/// The `cluster.dbscan` node.
pub struct DbscanNode {
    params: Params,
    gathered: Gathered,
    summary: Option<String>,
}

const OUT: usize = 0;
const SUBGOALS: usize = 1;

impl NodeKind for DbscanNode {
    type Params = Params;
    const KIND: &'static str = "cluster.dbscan";
    const SUMMARY: &'static str = "DBSCAN over where segments end (or their means) across demonstrations: a cluster per segment, and the subgoals in their most probable order.";
    const INPUTS: &'static [InputPort] = super::INPUTS;
    const OUTPUTS: &'static [OutputPort] = &[
        OutputPort {
            name: "out",
            kind: MessageKind::ClusterLabels,
            doc: "each segment's cluster (-1: noise), at the end of the stream",
        },
        OutputPort {
            name: "subgoals",
            kind: MessageKind::Samples,
            doc: "the subgoals' centres in their most probable order, one sample each (timestamp = rank, ns)",
        },
    ];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        if !(params.eps.is_finite() && params.eps >= 0.0) {
            return Err(ParamError::field("eps", "must be a distance ≥ 0"));
        }
        if params.min_samples == 0 {
            return Err(ParamError::field(
                "min_samples",
                "must be at least 1 (the point itself)",
            ));
        }
        if params.channels.as_ref().is_some_and(Vec::is_empty) {
            return Err(ParamError::field(
                "channels",
                "the list of channels is empty",
            ));
        }
        Ok(DbscanNode {
            params,
            gathered: Gathered::new(&ctx.node_id),
            summary: None,
        })
    }
}

impl DbscanNode {
    /// One feature row per piece, `dims` values each.
    fn features(&self, pieces: &[Piece], columns: &[usize]) -> Vec<f64> {
        let g = &self.gathered;
        let demos = g.demonstrations(true);
        let origin: Vec<Option<usize>> = demos.iter().map(|d| g.first_row_of(d)).collect();
        let mut out = Vec::with_capacity(pieces.len() * columns.len());
        for p in pieces {
            for &c in columns {
                let value = match self.params.feature {
                    Feature::End => g.row(p.rows.end - 1)[c],
                    Feature::Mean => {
                        p.rows.clone().map(|r| g.row(r)[c]).sum::<f64>() / p.rows.len() as f64
                    }
                };
                let base = match (self.params.relative, origin[p.demo]) {
                    (true, Some(first)) => g.row(first)[c],
                    _ => 0.0,
                };
                out.push(value - base);
            }
        }
        out
    }

    /// One cluster label per segment, noise labelled as such.
    fn send_labels(&self, pieces: &[Piece], labels: &[i64], out: &mut Outputs) {
        for (p, &cluster) in pieces.iter().zip(labels) {
            let label = if cluster == NOISE {
                "noise".into()
            } else {
                format!("subgoal {cluster}")
            };
            let body = Body::ClusterLabel(ClusterLabel {
                start_ns: p.start_ns,
                end_ns: p.end_ns,
                cluster,
                label,
            });
            out.send(OUT, Message::new(self.gathered.stream.clone(), body));
        }
    }
}

/// Each demonstration's segment features and labels, in order, for the transition counts.
fn by_demonstration(
    demos: usize,
    pieces: &[Piece],
    features: &[f64],
    labels: &[i64],
    dims: usize,
) -> Vec<Demonstration> {
    (0..demos)
        .map(|d| {
            let mine: Vec<usize> = (0..pieces.len()).filter(|&k| pieces[k].demo == d).collect();
            Demonstration {
                features: mine
                    .iter()
                    .flat_map(|&k| features[k * dims..(k + 1) * dims].iter().copied())
                    .collect(),
                labels: mine.iter().map(|&k| labels[k]).collect(),
            }
        })
        .collect()
}

impl Node for DbscanNode {
    fn process(&mut self, input: usize, msg: Message, _out: &mut Outputs) -> Result<(), NodeError> {
        self.gathered.take(input, &msg)
    }

    fn finish(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        let id = self.gathered.node.clone();
        let pieces = self.gathered.pieces(true);
        let columns = self.gathered.select(self.params.channels.as_deref())?;
        let channels = self
            .gathered
            .channels
            .clone()
            .unwrap_or_else(|| Arc::from(vec![]));
        let axes: Vec<Channel> = columns.iter().map(|&c| channels[c].clone()).collect();
        let features = self.features(&pieces, &columns);
        let dims = columns.len().max(1);
        let result = dbscan(&features, dims, self.params.eps, self.params.min_samples)
            .map_err(|e| anyhow::anyhow!("node `{id}`: {e}"))?;
        self.send_labels(&pieces, &result.labels, out);
        let demos = self.gathered.demonstrations(true);
        let per_demo = by_demonstration(demos.len(), &pieces, &features, &result.labels, dims);
        let goals =
            Subgoals::from_labelled(axes.iter().map(Channel::column_header).collect(), &per_demo)
                .map_err(|e| anyhow::anyhow!("node `{id}`: {e}"))?;
        let centres = goals.ordered_centres();
        if !centres.is_empty() {
            out.send_samples(
                SUBGOALS,
                "subgoals",
                Samples {
                    recv_time_ns: now_ns(),
                    channels: axes.clone().into(),
                    timestamps_ns: (0..centres.len() as i64).collect(),
                    values: centres.concat(),
                },
            );
        }
        let noise = result.labels.iter().filter(|&&l| l == NOISE).count();
        let mut summary = format!(
            "{} segments of {} demonstrations: {} subgoals, {noise} noise, order {:?}",
            pieces.len(),
            demos.len(),
            goals.subgoals.len(),
            goals.transitions.sequence
        );
        if let Some(path) = &self.params.subgoals {
            let text = goals
                .to_toml()
                .map_err(|e| anyhow::anyhow!("node `{id}`: {e}"))?;
            super::write_file(&id, path, &text, "the subgoals")?;
            summary.push_str(&format!("; wrote {}", path.display()));
        }
        let empty = self.gathered.empty_pieces(true);
        if empty > 0 {
            summary.push_str(&format!(
                "; {empty} segments without feature samples left out"
            ));
        }
        self.summary = Some(summary);
        Ok(())
    }

    fn summary(&self) -> Option<String> {
        self.summary.clone()
    }
}
