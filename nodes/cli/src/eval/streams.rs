//! The streams a trial graph's node `source` plays, checked against the dataset's before
//! anything runs: a `replay.trial` asked for a stream that a trial lacks would fail on that
//! trial, so `eval` refuses the graph and says which streams every trial has and how to
//! choose them (`--set 'source.streams=[...]'`).

use std::path::{Path, PathBuf};

use segflow::graph::{Includes, NodeSpec, Override};
use segflow_nodes::dataset::Trial;

use super::trial_name;

/// Refuses `graph` when its node `source` is a `replay.trial` whose `streams` (after the
/// overrides) names a stream that is not in every one of the dataset's `trials`. A graph that
/// does not parse, or whose `streams` is not a list of names, passes: loading it says why.
pub fn check(
    graph: &Path,
    dataset: &Path,
    overrides: &[Override],
    trials: &[PathBuf],
    includes: Includes,
) -> anyhow::Result<()> {
    let Some((wanted, nodes)) = wanted_streams(graph, overrides, includes) else {
        return Ok(());
    };
    let have = TrialStreams::load(trials)?;
    let common = have.common();
    let (keep, missing): (Vec<&String>, Vec<&String>) =
        wanted.iter().partition(|s| common.contains(s));
    if missing.is_empty() {
        return Ok(());
    }
    anyhow::bail!(
        "{}: node `source` (replay.trial) plays the streams {}, and not every trial of {} has \
         them:\n{}{}",
        graph.display(),
        wanted.join(", "),
        dataset.display(),
        have.describe(&missing, &common),
        remedy(&keep, reader(&nodes, &missing))
    )
}

/// The `streams` of node `source` when it is a `replay.trial`, and every node of the graph.
fn wanted_streams(
    graph: &Path,
    overrides: &[Override],
    includes: Includes,
) -> Option<(Vec<String>, Vec<NodeSpec>)> {
    let text = segflow::files::read_text(graph).ok()?;
    let name = graph.display().to_string();
    let parsed = segflow::graph::spec::parse_with(&name, &text, overrides, includes).ok()?;
    let source = parsed
        .spec
        .nodes
        .iter()
        .find(|n| n.id == "source" && n.kind == "replay.trial")?;
    let streams = source
        .fields
        .get("streams")?
        .as_array()?
        .iter()
        .map(|v| v.as_str().map(str::to_owned))
        .collect::<Option<Vec<_>>>()?;
    Some((streams, parsed.spec.nodes))
}

/// Each trial's name and streams (its CSV and WAV files' names without the extension).
struct TrialStreams(Vec<(String, Vec<String>)>);

impl TrialStreams {
    fn load(trials: &[PathBuf]) -> anyhow::Result<Self> {
        let each = trials.iter().map(|dir| {
            let trial = Trial::load(dir)?;
            let streams = trial.csv_streams.into_iter().chain(trial.wav_streams);
            Ok((trial_name(dir), streams.collect()))
        });
        Ok(TrialStreams(each.collect::<anyhow::Result<_>>()?))
    }

    /// The streams every trial has, in the first trial's order.
    fn common(&self) -> Vec<&String> {
        let every = |s: &&String| self.0.iter().all(|(_, streams)| streams.contains(s));
        self.0[0].1.iter().filter(every).collect()
    }

    /// A line per missing stream saying which trials lack it, then the streams they all have.
    fn describe(&self, missing: &[&String], common: &[&String]) -> String {
        let mut s = String::new();
        for stream in missing {
            s.push_str(&format!("  {stream}: {}\n", self.lacking(stream)));
        }
        let common: Vec<&str> = common.iter().map(|c| c.as_str()).collect();
        s.push_str(&format!(
            "the streams every trial has (file names without .csv or .wav): {}\n",
            if common.is_empty() {
                "none".to_owned()
            } else {
                common.join(", ")
            }
        ));
        s
    }

    /// Which trials lack `stream`: none has it, or the first few without it.
    fn lacking(&self, stream: &str) -> String {
        let without: Vec<&str> = self
            .0
            .iter()
            .filter(|(_, streams)| !streams.iter().any(|s| s == stream))
            .map(|(name, _)| name.as_str())
            .collect();
        let trials = self.0.len();
        if without.len() == trials {
            return format!(
                "no trial has it (no {stream}.csv or {stream}.wav in any of the {trials} trial \
                 folders)"
            );
        }
        let shown = without[..without.len().min(5)].join(", ");
        let more = if without.len() > 5 { ", …" } else { "" };
        format!(
            "missing from {} of the {trials} trials ({shown}{more})",
            without.len()
        )
    }
}

/// The first node wired to one of the `missing` streams of `source`, and that wiring.
fn reader<'a>(nodes: &'a [NodeSpec], missing: &[&String]) -> Option<(&'a str, &'a str)> {
    let is_missing = |s: &&str| {
        s.strip_prefix("source.")
            .is_some_and(|port| missing.iter().any(|m| m.as_str() == port))
    };
    nodes.iter().filter(|n| n.id != "source").find_map(|n| {
        let wiring = n.fields.values().flat_map(strings).find(is_missing)?;
        Some((n.id.as_str(), wiring))
    })
}

/// Every string in a TOML value (a wiring, a list of them, a `{ from = ... }` table).
fn strings(value: &toml::Value) -> Box<dyn Iterator<Item = &str> + '_> {
    match value {
        toml::Value::String(s) => Box::new(std::iter::once(s.as_str())),
        toml::Value::Array(items) => Box::new(items.iter().flat_map(strings)),
        toml::Value::Table(table) => Box::new(table.values().flat_map(strings)),
        _ => Box::new(std::iter::empty()),
    }
}

/// How to go on: the `--set` that plays only the streams in `keep`, unless a node reads one of
/// the others (`reader`) or nothing is left to keep.
fn remedy(keep: &[&String], reader: Option<(&str, &str)>) -> String {
    if let Some((node, wiring)) = reader {
        return format!(
            "node `{node}` reads {wiring}, so the graph cannot run without it: evaluate it on \
             trials that have it, or wire `{node}` to a stream they have"
        );
    }
    if keep.is_empty() {
        return "none of the streams it plays is in every trial: evaluate it on trials that \
                have them"
            .to_owned();
    }
    let list: Vec<String> = keep
        .iter()
        .map(|s| toml::Value::String(s.to_string()).to_string())
        .collect();
    format!(
        "to play only those of its streams that every trial has: --set 'source.streams=[{}]'",
        list.join(", ")
    )
}
