//! Nodes that reshape streams: pick and rename channels, join streams.

pub mod align;
pub mod merge;
pub mod select;

use std::sync::Arc;

use segflow::prelude::*;

use crate::batch::check_width;

/// What an input of a joining node has shown of itself: its stream's name and channels.
#[derive(Debug, Default)]
pub(crate) struct Seen {
    pub stream: String,
    pub channels: Option<Arc<[Channel]>>,
    pub width: Option<usize>,
}

impl Seen {
    /// Takes note of a batch; refuses a change of channel count.
    pub fn note(&mut self, node: &str, stream: &str, s: &Samples) -> Result<(), NodeError> {
        check_width(&mut self.width, node, s.channels.len())?;
        if self.channels.is_none() {
            self.channels = Some(s.channels.clone());
            self.stream = stream.to_owned();
        }
        Ok(())
    }
}

/// The channels of every input side by side, in input order, once each has sent a batch; a
/// name that two inputs share is refused (downstream nodes find channels by name).
pub(crate) fn joined<'a>(
    node: &str,
    inputs: impl Iterator<Item = &'a Seen>,
) -> Result<Option<Arc<[Channel]>>, NodeError> {
    let mut all: Vec<Channel> = Vec::new();
    for seen in inputs {
        let Some(channels) = &seen.channels else {
            return Ok(None);
        };
        for c in channels.iter() {
            if all.iter().any(|a| a.name == c.name) {
                anyhow::bail!(
                    "node `{node}`: channel `{}` comes from more than one input (again from stream `{}`); rename one with stream.select's `rename`",
                    c.name,
                    seen.stream
                );
            }
            all.push(c.clone());
        }
    }
    Ok(Some(all.into()))
}
