//! `signal.lowpass`: first-order low-pass per channel, the period taken from the timestamps.

use segflow::prelude::*;

use crate::maths::lowpass::{Initial, LowPass};

/// Parameters of `signal.lowpass`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Cutoff frequency in Hz, > 0 (paper 000: 8 on raw force, 1 after differentiation).
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub cutoff_hz: f64,
    /// Where the state starts: `first_sample` (default) or `zero`.
    #[serde(default)]
    pub initial: Initial,
}

/// The `signal.lowpass` node.
pub struct LowPassNode {
    params: Params,
    filter: LowPass,
}

const OUT: usize = 0;

impl NodeKind for LowPassNode {
    type Params = Params;
    const KIND: &'static str = "signal.lowpass";
    const SUMMARY: &'static str =
        "First-order low-pass filter per channel; the sampling period comes from the timestamps.";
    const INPUTS: &'static [InputPort] = &[InputPort::new(
        "input",
        &[MessageKind::Samples],
        "the stream to filter",
    )];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "the filtered stream, same channels",
    }];

    fn build(params: Params, _ctx: &BuildContext) -> Result<Self, ParamError> {
        if !params.cutoff_hz.is_finite() {
            return Err(ParamError::field(
                "cutoff_hz",
                "must be a finite frequency in Hz",
            ));
        }
        Ok(LowPassNode {
            filter: LowPass::new(params.cutoff_hz, params.initial),
            params,
        })
    }
}

impl Node for LowPassNode {
    fn process(
        &mut self,
        _input: usize,
        mut msg: Message,
        out: &mut Outputs,
    ) -> Result<(), NodeError> {
        match &mut msg.body {
            Body::Samples(s) => {
                let width = s.channels.len();
                self.filter.run(&s.timestamps_ns, &mut s.values, width);
            }
            // What comes after a hole starts afresh rather than decaying from before it.
            Body::Gap(_) => self.filter = LowPass::new(self.params.cutoff_hz, self.params.initial),
            _ => {}
        }
        out.send(OUT, msg);
        Ok(())
    }
}
