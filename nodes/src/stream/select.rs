//! `stream.select`: picks channels by name, in a chosen order, and renames them.

use std::collections::BTreeMap;
use std::sync::Arc;

use segflow::prelude::*;

/// Parameters of `stream.select`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// The channels to keep, by name, in output order; default all of them.
    #[serde(default)]
    pub channels: Option<Vec<String>>,
    /// New names: `{ old = "new" }`.
    #[serde(default)]
    pub rename: BTreeMap<String, String>,
    /// Put before every output channel's name (after `rename`), e.g. `left_` to tell two
    /// gloves' joints apart; default none.
    #[serde(default)]
    pub prefix: String,
    /// New stream name; default the incoming one.
    #[serde(default)]
    pub stream: Option<String>,
}

/// The `stream.select` node.
pub struct SelectNode {
    id: String,
    params: Params,
    layout: Option<Layout>,
}

/// For one set of input channels: where each output channel comes from, and the output's.
struct Layout {
    input: Arc<[Channel]>,
    picks: Vec<usize>,
    output: Arc<[Channel]>,
}

const OUT: usize = 0;

impl NodeKind for SelectNode {
    type Params = Params;
    const KIND: &'static str = "stream.select";
    const SUMMARY: &'static str =
        "Picks channels by name, in a chosen order, and renames channels or the stream.";
    const INPUTS: &'static [InputPort] = &[InputPort::new(
        "input",
        &[MessageKind::Samples],
        "the stream to pick from",
    )];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "the chosen channels",
    }];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        if params.channels.as_ref().is_some_and(Vec::is_empty) {
            return Err(ParamError::field("channels", "name at least one channel"));
        }
        Ok(SelectNode {
            id: ctx.node_id.clone(),
            params,
            layout: None,
        })
    }
}

impl SelectNode {
    fn layout_for(
        &self,
        input: &Arc<[Channel]>,
    ) -> Result<(Vec<usize>, Arc<[Channel]>), NodeError> {
        let names: Vec<&str> = input.iter().map(|c| c.name.as_str()).collect();
        let picks: Vec<usize> = match &self.params.channels {
            None => (0..input.len()).collect(),
            Some(wanted) => wanted
                .iter()
                .map(|w| {
                    names.iter().position(|n| n == w).ok_or_else(|| {
                        let close = names
                            .iter()
                            .map(|n| (strsim::levenshtein(n, w), n))
                            .filter(|(d, _)| *d <= 2)
                            .min()
                            .map(|(_, n)| format!(" (did you mean `{n}`?)"))
                            .unwrap_or_default();
                        anyhow::anyhow!(
                            "node `{}`: parameter `channels`: the stream has no channel `{w}`{close}; it has: {}",
                            self.id,
                            names.join(", ")
                        )
                    })
                })
                .collect::<Result<_, _>>()?,
        };
        if let Some(old) = self
            .params
            .rename
            .keys()
            .find(|old| !names.contains(&old.as_str()))
        {
            anyhow::bail!(
                "node `{}`: parameter `rename`: the stream has no channel `{old}`; it has: {}",
                self.id,
                names.join(", ")
            );
        }
        let out: Vec<Channel> = picks
            .iter()
            .map(|&i| {
                let c = &input[i];
                let name = self.params.rename.get(&c.name).unwrap_or(&c.name);
                Channel::new(format!("{}{name}", self.params.prefix), c.unit.clone())
            })
            .collect();
        if let Some(dup) = out
            .iter()
            .enumerate()
            .find(|(i, c)| out[..*i].iter().any(|d| d.name == c.name))
        {
            anyhow::bail!(
                "node `{}`: the output would have channel `{}` twice",
                self.id,
                dup.1.name
            );
        }
        Ok((picks, out.into()))
    }
}

impl Node for SelectNode {
    fn process(
        &mut self,
        _input: usize,
        mut msg: Message,
        out: &mut Outputs,
    ) -> Result<(), NodeError> {
        if let Body::Samples(s) = &mut msg.body {
            if self.layout.as_ref().is_none_or(|l| l.input != s.channels) {
                let (picks, output) = self.layout_for(&s.channels)?;
                self.layout = Some(Layout {
                    input: s.channels.clone(),
                    picks,
                    output,
                });
            }
            let Some(Layout { picks, output, .. }) = &self.layout else {
                return Ok(());
            };
            let width = s.channels.len();
            let values: Vec<f64> = s
                .values
                .chunks_exact(width)
                .flat_map(|row| picks.iter().map(move |&i| row[i]))
                .collect();
            s.values = values;
            s.channels = output.clone();
        }
        if let Some(stream) = &self.params.stream {
            msg.stream = stream.clone();
        }
        out.send(OUT, msg);
        Ok(())
    }
}
