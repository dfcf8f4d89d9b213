//! A third-party node kind, `example.scale`, written outside the segflow crates: the whole
//! recipe is a parameter struct, a `NodeKind` impl and a `Node` impl.

use segflow::message::Body;
use segflow::{
    BuildContext, InputPort, Message, MessageKind, Node, NodeError, NodeKind, OutputPort, Outputs,
    ParamError,
};

/// Parameters of `example.scale`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ScaleParams {
    /// Factor applied to every value (dimensionless).
    pub factor: f64,
    /// Suffix added to each channel's unit, e.g. `×2`; default: none.
    #[serde(default)]
    pub unit_suffix: String,
}

/// Multiplies every value by a constant.
pub struct Scale {
    params: ScaleParams,
}

impl NodeKind for Scale {
    type Params = ScaleParams;
    const KIND: &'static str = "example.scale";
    const SUMMARY: &'static str =
        "Multiplies every sample by a constant factor (a third-party node).";
    const INPUTS: &'static [InputPort] = &[InputPort::new(
        "input",
        &[MessageKind::Samples],
        "any sample stream",
    )];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "the scaled stream",
    }];

    fn build(params: ScaleParams, _ctx: &BuildContext) -> Result<Self, ParamError> {
        if !params.factor.is_finite() {
            return Err(ParamError::field("factor", "must be a finite number"));
        }
        Ok(Scale { params })
    }
}

impl Node for Scale {
    fn process(
        &mut self,
        _input: usize,
        mut msg: Message,
        out: &mut Outputs,
    ) -> Result<(), NodeError> {
        if let Body::Samples(s) = &mut msg.body {
            s.values.iter_mut().for_each(|v| *v *= self.params.factor);
            if !self.params.unit_suffix.is_empty() {
                s.channels = s
                    .channels
                    .iter()
                    .map(|c| {
                        segflow::Channel::new(
                            c.name.clone(),
                            format!("{}{}", c.unit, self.params.unit_suffix),
                        )
                    })
                    .collect::<Vec<_>>()
                    .into();
            }
        }
        out.send(0, msg);
        Ok(())
    }
}

/// The built-in kinds plus this crate's.
pub fn registry() -> segflow::Registry {
    let mut r = segflow_nodes::registry();
    r.register::<Scale>();
    r
}
