//! `mask.inactive`: while the contact segmentation says a hand touches nothing, its channels
//! are set to a constant (paper 001 §5: patterns of an idle hand should not shape the learned
//! models). The segments come from `changepoint.fearnhead` with the threshold models, labelled
//! by contact pattern (`lR`: left hand free, right hand in contact; `Lr/ar2` for a sub-segment).

use std::collections::VecDeque;
use std::sync::Arc;

use segflow::message::{Body, now_ns};
use segflow::prelude::*;

use crate::batch::{Rows, check_width, pick_channels};
use crate::maths::changepoint::threshold::parse_pattern;

/// Parameters of `mask.inactive`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// The channels of each hand, by name, hands in the order of the contact models (left,
    /// right for two hands), e.g. `[["glove_l1", "fsr_l1"], ["glove_r1", "fsr_r1"]]`; a name
    /// ending in `*` stands for every channel that starts with the rest (`"left_*"`).
    pub hands: Vec<Vec<String>>,
    /// The constant an inactive hand's channels take; default 0.
    #[serde(default)]
    pub value: f64,
}

/// The `mask.inactive` node.
pub struct MaskInactiveNode {
    id: String,
    params: Params,
    width: Option<usize>,
    channels: Option<Arc<[Channel]>>,
    stream: String,
    /// Channel indices of each hand.
    hand_channels: Vec<Vec<usize>>,
    /// Known segments, in time order: first sample's time, last sample's time, contact flags.
    segments: Vec<(i64, i64, Vec<bool>)>,
    /// Samples waiting for the segment that covers them.
    times: VecDeque<i64>,
    values: VecDeque<f64>,
    /// Gaps waiting for the samples before them.
    gaps: VecDeque<Message>,
    unlabelled: u64,
    masked: u64,
    rows: Rows,
    row: Vec<f64>,
}

const OUT: usize = 0;
const SAMPLES: usize = 0;

impl NodeKind for MaskInactiveNode {
    type Params = Params;
    const KIND: &'static str = "mask.inactive";
    const SUMMARY: &'static str = "Sets the channels of a hand to a constant while the contact segments say that hand touches nothing.";
    const INPUTS: &'static [InputPort] = &[
        InputPort::new("input", &[MessageKind::Samples], "the stream to mask"),
        InputPort::new(
            "segments",
            &[MessageKind::Segments],
            "contact segments labelled by pattern (changepoint.fearnhead with the threshold models)",
        ),
    ];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "the stream, each sample sent once the segment covering it is known; samples no segment covers pass unchanged and are counted",
    }];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        if params.hands.is_empty() || params.hands.len() > 8 {
            return Err(ParamError::field(
                "hands",
                "list the channels of 1 to 8 hands",
            ));
        }
        if !params.value.is_finite() {
            return Err(ParamError::field("value", "must be a finite number"));
        }
        Ok(MaskInactiveNode {
            id: ctx.node_id.clone(),
            params,
            width: None,
            channels: None,
            stream: String::new(),
            hand_channels: Vec::new(),
            segments: Vec::new(),
            times: VecDeque::new(),
            values: VecDeque::new(),
            gaps: VecDeque::new(),
            unlabelled: 0,
            masked: 0,
            rows: Rows::default(),
            row: Vec::new(),
        })
    }
}

impl MaskInactiveNode {
    fn resolve_hands(&self, channels: &[Channel]) -> Result<Vec<Vec<usize>>, NodeError> {
        let names: Vec<&str> = channels.iter().map(|c| c.name.as_str()).collect();
        self.params
            .hands
            .iter()
            .map(|hand| {
                pick_channels(&names, hand).map_err(|e| {
                    anyhow::anyhow!("node `{}`: parameter `hands`: the stream has {e}", self.id)
                })
            })
            .collect()
    }

    /// The contact flags at `t`: the segment that starts at or before `t` and before the
    /// next one starts. `Some(None)` when no segment covers `t` (before the first, or after
    /// the last once the segments have ended); `None` when it is not known yet.
    fn flags_at(&self, t: i64, ended: bool) -> Option<Option<&[bool]>> {
        let after = self.segments.partition_point(|(start, _, _)| *start <= t);
        if after == 0 {
            return (!self.segments.is_empty() || ended).then_some(None);
        }
        let (_, end, flags) = &self.segments[after - 1];
        if after < self.segments.len() || t <= *end {
            return Some(Some(flags));
        }
        ended.then_some(None)
    }

    /// Sends every waiting sample whose segment is known, and the gaps between them in order.
    fn release(&mut self, out: &mut Outputs, ended: bool) {
        let w = self.width.unwrap_or(0);
        while let Some(&t) = self.times.front() {
            let Some(flags) = self.flags_at(t, ended) else {
                break;
            };
            let flags = flags.map(<[bool]>::to_vec);
            self.send_gaps_before(out, t);
            self.times.pop_front();
            self.row.clear();
            self.row.extend(self.values.drain(..w));
            match flags {
                None => self.unlabelled += 1,
                Some(flags) => {
                    for (hand, contact) in self.hand_channels.iter().zip(flags) {
                        if !contact {
                            hand.iter().for_each(|&c| self.row[c] = self.params.value);
                        }
                    }
                    self.masked += 1;
                }
            }
            self.rows.push(t, &self.row);
        }
        self.send_rows(out);
        if self.times.is_empty() {
            self.send_gaps_before(out, i64::MAX);
        }
    }

    fn send_rows(&mut self, out: &mut Outputs) {
        if let Some(channels) = &self.channels {
            self.rows.send(out, OUT, &self.stream, channels, now_ns());
        }
    }

    /// The waiting gaps that began before `t`, after the rows gathered so far.
    fn send_gaps_before(&mut self, out: &mut Outputs, t: i64) {
        while let Some(Body::Gap(gap)) = self.gaps.front().map(|m| &m.body)
            && gap.from_ns < t
        {
            self.send_rows(out);
            if let Some(gap) = self.gaps.pop_front() {
                out.send(OUT, gap);
            }
        }
    }
}

impl Node for MaskInactiveNode {
    fn process(&mut self, input: usize, msg: Message, out: &mut Outputs) -> Result<(), NodeError> {
        match &msg.body {
            Body::Samples(s) if input == SAMPLES => {
                check_width(&mut self.width, &self.id, s.channels.len())?;
                if self.channels.is_none() {
                    self.hand_channels = self.resolve_hands(&s.channels)?;
                    self.channels = Some(s.channels.clone());
                    self.stream = msg.stream.clone();
                }
                self.times.extend(&s.timestamps_ns);
                self.values.extend(&s.values);
            }
            Body::Segment(seg) => {
                let hands = self.params.hands.len();
                let pattern = seg.label.split('/').next().unwrap_or("");
                let flags = parse_pattern(pattern, hands).ok_or_else(|| {
                    anyhow::anyhow!(
                        "node `{}`: segment label `{}` is not a contact pattern of {hands} hands (like {}); wire the segments of changepoint.fearnhead with `model = \"threshold\"` and `hands = {hands}`",
                        self.id,
                        seg.label,
                        if hands == 2 { "lr, Lr, lR, LR" } else { "h1H2" }
                    )
                })?;
                if self
                    .segments
                    .last()
                    .is_some_and(|(start, _, _)| seg.start_ns <= *start)
                {
                    anyhow::bail!(
                        "node `{}`: segments must arrive in time order; `{}` starts at {} ns, not after the one before",
                        self.id,
                        seg.label,
                        seg.start_ns
                    );
                }
                self.segments.push((seg.start_ns, seg.end_ns, flags));
            }
            Body::Gap(_) if input == SAMPLES => self.gaps.push_back(msg),
            _ => {}
        }
        self.release(out, false);
        Ok(())
    }

    fn finish(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        self.release(out, true);
        Ok(())
    }

    fn summary(&self) -> Option<String> {
        let note = if self.unlabelled > 0 {
            format!(
                "; {} samples outside every segment passed unchanged",
                self.unlabelled
            )
        } else {
            String::new()
        };
        Some(format!(
            "{} samples masked by {} segments{note}",
            self.masked,
            self.segments.len()
        ))
    }
}
