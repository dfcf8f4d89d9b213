//! A third-party node kind, `example.scale`, written outside the segflow crates: the whole
//! recipe is a parameter struct, a `NodeKind` impl and a `Node` impl.

use segflow::prelude::*;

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
pub struct ScaleNode {
    params: ScaleParams,
}

impl NodeKind for ScaleNode {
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
        Ok(ScaleNode { params })
    }
}

impl Node for ScaleNode {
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

#[cfg(test)]
mod tests {
    use super::*;
    use segflow::{Registry, Samples};

    fn context() -> BuildContext {
        BuildContext {
            node_id: "half".into(),
            graph: "test".into(),
            inputs: vec![MessageKind::Samples],
            sources: Vec::new(),
            bus: None,
        }
    }

    fn build(params: &str) -> Result<Box<dyn Node>, ParamError> {
        let mut registry = Registry::new();
        registry.register::<ScaleNode>();
        let table: toml::Table = params.parse().expect("TOML");
        registry
            .get(ScaleNode::KIND)
            .expect("registered")
            .build(table, &context())
    }

    #[test]
    fn scales_every_value_and_marks_the_unit() {
        let mut node = build("factor = 0.5\nunit_suffix = \"/2\"").expect("valid");
        let samples = Samples {
            recv_time_ns: 0,
            channels: vec![segflow::Channel::new("fx", "N")].into(),
            timestamps_ns: vec![0, 10],
            values: vec![2.0, -4.0],
        };
        let mut out = Outputs::collecting(ScaleNode::OUTPUTS);
        node.process(0, Message::new("ft", Body::Samples(samples)), &mut out)
            .expect("scales");
        let sent = out.take(0);
        let Body::Samples(s) = &sent[0].body else {
            panic!("expected samples, got {:?}", sent[0].body)
        };
        assert_eq!(s.values, vec![1.0, -2.0]);
        assert_eq!(s.channels[0].unit, "N/2");
    }

    #[test]
    fn refuses_a_factor_that_is_not_finite() {
        let e = build("factor = inf")
            .err()
            .expect("an infinite factor is refused");
        assert_eq!(e.field.as_deref(), Some("factor"), "{e}");
    }
}
