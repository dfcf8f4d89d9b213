//! `plan.scurve`: a robot's command trajectory through subgoals (paper 000 §III-C, Fig. 16):
//! from `origin` through the subgoals in their most probable order, rest to rest, each leg a
//! jerk-limited S-curve ([`crate::maths::scurve`]), sampled every `period_s`. The subgoals come
//! from a file `cluster.dbscan` wrote (`file`), or from its `subgoals` port.

use std::path::PathBuf;
use std::sync::Arc;

use segflow::message::{Body, now_ns, seconds_to_ns};
use segflow::prelude::*;

use crate::maths::cluster::subgoals::Subgoals;
use crate::maths::scurve::{AxisLimits, Limits, Path};

/// One limit for every axis, or one per axis.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(untagged)]
pub enum Limit {
    /// The same on every axis.
    Every(f64),
    /// Axis by axis, in the subgoals' axis order.
    PerAxis(Vec<f64>),
}

impl Limit {
    fn of(&self, axis: usize) -> Option<f64> {
        match self {
            Limit::Every(v) => Some(*v),
            Limit::PerAxis(v) => v.get(axis).copied(),
        }
    }

    fn count(&self) -> Option<usize> {
        match self {
            Limit::Every(_) => None,
            Limit::PerAxis(v) => Some(v.len()),
        }
    }
}

/// Parameters of `plan.scurve`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// A subgoals file written by `cluster.dbscan`; or wire input `subgoals` instead.
    #[serde(default)]
    #[schemars(extend("x-segflow-file" = "reads"))]
    pub file: Option<PathBuf>,
    /// Velocity limit, in the subgoals' unit per second: one number or one per axis, > 0.
    pub velocity: Limit,
    /// Acceleration limit, unit/s², one number or one per axis, > 0.
    pub acceleration: Limit,
    /// Jerk limit, unit/s³, one number or one per axis, > 0.
    pub jerk: Limit,
    /// Sample period, s, > 0; default 0.01.
    #[serde(default = "default_period")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub period_s: f64,
    /// Rest at every intermediate subgoal, s, ≥ 0; default 0.
    #[serde(default)]
    #[schemars(range(min = 0.0))]
    pub dwell_s: f64,
    /// Added to every subgoal: where the robot starts when the subgoals are relative to where
    /// the demonstrations started; default the origin.
    #[serde(default)]
    pub origin: Option<Vec<f64>>,
    /// Start at `origin` (default), or at the first subgoal (subgoals in absolute
    /// coordinates, `cluster.dbscan` with `relative = false`).
    #[serde(default = "yes")]
    pub from_origin: bool,
    /// Samples per message, 1 to 1000000; default 256.
    #[serde(default = "default_batch")]
    #[schemars(range(min = 1, max = 1000000))]
    pub batch: usize,
}

fn default_period() -> f64 {
    0.01
}
fn default_batch() -> usize {
    256
}
fn yes() -> bool {
    true
}

/// The `plan.scurve` node.
pub struct ScurveNode {
    id: String,
    params: Params,
    /// Subgoals from upstream, in order: axis names, then one row each.
    upstream: Option<(Arc<[Channel]>, Vec<f64>)>,
    wired: bool,
    sent: u64,
    duration_s: f64,
    goals: usize,
}

const OUT: usize = 0;

impl NodeKind for ScurveNode {
    type Params = Params;
    const KIND: &'static str = "plan.scurve";
    const SUMMARY: &'static str = "A jerk-limited S-curve command trajectory (position, velocity, acceleration) through subgoals, rest to rest.";
    const INPUTS: &'static [InputPort] = &[InputPort {
        name: "subgoals",
        accepts: &[MessageKind::Samples],
        multiple: false,
        required: false,
        doc: "the subgoals in order, one sample each (cluster.dbscan's `subgoals`); or give the file in parameter `file`",
    }];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "per axis: position, `v_` velocity, `a_` acceleration; and `leg`, the leg being travelled (1 = the first); time from the start",
    }];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        let wired = !ctx.inputs.is_empty();
        match (&params.file, wired) {
            (Some(_), true) => {
                return Err(ParamError::field(
                    "file",
                    "give the subgoals either as a file or through input `subgoals`, not both",
                ));
            }
            (None, false) => {
                return Err(ParamError::field(
                    "file",
                    "missing: name a subgoals file (written by cluster.dbscan) or wire input `subgoals`",
                ));
            }
            _ => {}
        }
        for (name, limit) in [
            ("velocity", &params.velocity),
            ("acceleration", &params.acceleration),
            ("jerk", &params.jerk),
        ] {
            let values: Vec<f64> = match limit {
                Limit::Every(v) => vec![*v],
                Limit::PerAxis(v) if v.is_empty() => {
                    return Err(ParamError::field(name, "the list of limits is empty"));
                }
                Limit::PerAxis(v) => v.clone(),
            };
            if let Some(bad) = values.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
                return Err(ParamError::field(
                    name,
                    format!("{bad} is not a positive limit"),
                ));
            }
        }
        if !(params.period_s.is_finite() && params.period_s > 0.0) {
            return Err(ParamError::field(
                "period_s",
                "must be a positive time in s",
            ));
        }
        if !(params.dwell_s.is_finite() && params.dwell_s >= 0.0) {
            return Err(ParamError::field("dwell_s", "must be a time in s, ≥ 0"));
        }
        if let Some(bad) = params.origin.iter().flatten().find(|v| !v.is_finite()) {
            return Err(ParamError::field(
                "origin",
                format!("{bad} is not a coordinate"),
            ));
        }
        Ok(ScurveNode {
            id: ctx.node_id.clone(),
            params,
            upstream: None,
            wired,
            sent: 0,
            duration_s: 0.0,
            goals: 0,
        })
    }
}

impl ScurveNode {
    /// The axes (with units) and the subgoals in order, row-major.
    fn waypoints(&mut self) -> Result<(Vec<Channel>, Vec<f64>), NodeError> {
        if self.wired {
            let Some((channels, rows)) = self.upstream.take() else {
                anyhow::bail!(
                    "node `{}`: input `subgoals` ended without a subgoal; no trajectory",
                    self.id
                );
            };
            return Ok((channels.to_vec(), rows));
        }
        let path = self.params.file.clone().expect("checked in build");
        let text = segflow::files::read_text(&path).map_err(|e| {
            anyhow::anyhow!(
                "node `{}`: cannot read the subgoals file {}: {e}",
                self.id,
                path.display()
            )
        })?;
        let goals = Subgoals::from_toml_str(&text)
            .map_err(|e| anyhow::anyhow!("node `{}`: {}: {e}", self.id, path.display()))?;
        let axes = goals
            .axes
            .iter()
            .map(|a| Channel::from_column_header(a))
            .collect();
        let rows = goals.ordered_centres().concat();
        if rows.is_empty() {
            anyhow::bail!(
                "node `{}`: {} holds no subgoal (every segment was noise?); no trajectory",
                self.id,
                path.display()
            );
        }
        Ok((axes, rows))
    }

    /// The limits per axis, checked against the number of axes.
    fn limits(&self, axes: &[Channel]) -> Result<Limits, NodeError> {
        let p = &self.params;
        for (name, limit) in [
            ("velocity", &p.velocity),
            ("acceleration", &p.acceleration),
            ("jerk", &p.jerk),
        ] {
            if let Some(n) = limit.count()
                && n != axes.len()
            {
                anyhow::bail!(
                    "node `{}`: parameter `{name}` gives {n} limits for the {} axes {}; give one per axis or one number",
                    self.id,
                    axes.len(),
                    axes.iter()
                        .map(|a| a.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                );
            }
        }
        Ok(Limits::PerAxis(
            (0..axes.len())
                .map(|a| AxisLimits {
                    velocity: p.velocity.of(a).expect("counted"),
                    acceleration: p.acceleration.of(a).expect("counted"),
                    jerk: p.jerk.of(a).expect("counted"),
                })
                .collect(),
        ))
    }
}

/// The output's channels: each axis's position, velocity, acceleration, then the leg.
fn channels(axes: &[Channel]) -> Vec<Channel> {
    let with = |unit: &str, suffix: &str| {
        if unit.is_empty() {
            String::new()
        } else {
            format!("{unit}{suffix}")
        }
    };
    let mut out: Vec<Channel> = axes.to_vec();
    out.extend(
        axes.iter()
            .map(|a| Channel::new(format!("v_{}", a.name), with(&a.unit, "/s"))),
    );
    out.extend(
        axes.iter()
            .map(|a| Channel::new(format!("a_{}", a.name), with(&a.unit, "/s^2"))),
    );
    out.push(Channel::new("leg", ""));
    out
}

impl Node for ScurveNode {
    fn process(
        &mut self,
        _input: usize,
        msg: Message,
        _out: &mut Outputs,
    ) -> Result<(), NodeError> {
        if let Body::Samples(s) = &msg.body {
            let (channels, rows) = self
                .upstream
                .get_or_insert_with(|| (s.channels.clone(), Vec::new()));
            if channels.len() != s.channels.len() {
                anyhow::bail!(
                    "node `{}`: the subgoals changed from {} to {} axes",
                    self.id,
                    channels.len(),
                    s.channels.len()
                );
            }
            rows.extend(&s.values);
        }
        Ok(())
    }

    fn finish(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        let (axes, mut rows) = self.waypoints()?;
        let dims = axes.len();
        let origin = self
            .params
            .origin
            .clone()
            .unwrap_or_else(|| vec![0.0; dims]);
        if origin.len() != dims {
            anyhow::bail!(
                "node `{}`: parameter `origin` has {} coordinates for the {dims} axes {}",
                self.id,
                origin.len(),
                axes.iter()
                    .map(|a| a.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        for row in rows.chunks_exact_mut(dims) {
            row.iter_mut().zip(&origin).for_each(|(v, o)| *v += o);
        }
        let mut waypoints: Vec<&[f64]> = Vec::new();
        if self.params.from_origin {
            waypoints.push(&origin);
        }
        waypoints.extend(rows.chunks_exact(dims));
        let limits = self.limits(&axes)?;
        let path = Path::plan(&waypoints, &limits, self.params.dwell_s)
            .map_err(|e| anyhow::anyhow!("node `{}`: {e}", self.id))?;
        let trajectory = path
            .sample(self.params.period_s)
            .map_err(|e| anyhow::anyhow!("node `{}`: {e}", self.id))?;
        self.duration_s = path.duration();
        self.goals = rows.len() / dims;
        let channels: Arc<[Channel]> = channels(&axes).into();
        let samples: Vec<_> = trajectory.samples().collect();
        for chunk in samples.chunks(self.params.batch) {
            let mut values = Vec::with_capacity(chunk.len() * channels.len());
            for s in chunk {
                values.extend_from_slice(s.position);
                values.extend_from_slice(s.velocity);
                values.extend_from_slice(s.acceleration);
                values.push((s.leg + 1) as f64);
            }
            self.sent += chunk.len() as u64;
            out.send_samples(
                OUT,
                "trajectory",
                Samples {
                    recv_time_ns: now_ns(),
                    channels: channels.clone(),
                    timestamps_ns: chunk.iter().map(|s| seconds_to_ns(s.time)).collect(),
                    values,
                },
            );
        }
        Ok(())
    }

    fn summary(&self) -> Option<String> {
        Some(format!(
            "{} samples through {} subgoals in {:.3} s",
            self.sent, self.goals, self.duration_s
        ))
    }
}
