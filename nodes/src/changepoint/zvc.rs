//! `changepoint.zvc`: the zero-velocity-crossing baseline of paper 000.

use segflow::prelude::*;

use super::{change, check_width, skipped_note};
use crate::maths::changepoint::zvc::Zvc;

/// Parameters of `changepoint.zvc`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Speed threshold, in the channels' units per second, > 0.
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub threshold: f64,
    /// Cutoff of the low-pass applied to the derivative, Hz, > 0 (paper 000: 1).
    #[serde(default = "default_cutoff")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub cutoff_hz: f64,
}

fn default_cutoff() -> f64 {
    1.0
}

/// The `changepoint.zvc` node.
pub struct ZvcNode {
    id: String,
    detector: Zvc,
    channels: Option<usize>,
    seen: u64,
    skipped: u64,
    changes: u64,
}

impl NodeKind for ZvcNode {
    type Params = Params;
    const KIND: &'static str = "changepoint.zvc";
    const SUMMARY: &'static str = "Zero-velocity crossing: a change where any channel's low-passed speed crosses a threshold.";
    const INPUTS: &'static [InputPort] = &[InputPort::new(
        "input",
        &[MessageKind::Samples],
        "positions or forces",
    )];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::ChangePoints,
        doc: "the sample at each crossing",
    }];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        if !params.threshold.is_finite() {
            return Err(ParamError::field("threshold", "must be a finite speed"));
        }
        if !params.cutoff_hz.is_finite() {
            return Err(ParamError::field(
                "cutoff_hz",
                "must be a finite frequency in Hz",
            ));
        }
        Ok(ZvcNode {
            id: ctx.node_id.clone(),
            detector: Zvc::new(params.threshold, params.cutoff_hz),
            channels: None,
            seen: 0,
            skipped: 0,
            changes: 0,
        })
    }
}

impl Node for ZvcNode {
    fn process(&mut self, _input: usize, msg: Message, out: &mut Outputs) -> Result<(), NodeError> {
        let Body::Samples(s) = &msg.body else {
            return Ok(());
        };
        check_width(&mut self.channels, &self.id, s.channels.len())?;
        for (t, row) in s.rows() {
            let index = self.seen;
            self.seen += 1;
            if !row.iter().all(|v| v.is_finite()) {
                self.skipped += 1;
            } else if self.detector.step(t, row) {
                self.changes += 1;
                out.send(0, change(&msg.stream, t, index, 0.0, f64::NAN));
            }
        }
        Ok(())
    }

    fn summary(&self) -> Option<String> {
        Some(format!(
            "{} change points in {} samples{}",
            self.changes,
            self.seen,
            skipped_note(self.skipped)
        ))
    }
}
