//! `sink.csv`: one row per sample or event.

use std::path::PathBuf;

use segflow::message::{Body, Channel};
use segflow::prelude::*;

use super::{OutputFile, seconds};

/// Parameters of `sink.csv`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// The CSV file to write (parent folders are created). Samples give `t` and one column per
    /// channel; change points `t,index`; segments `start,end,start_index,end_index,label`;
    /// cluster labels `start,end,cluster,label`. Times are in seconds.
    #[schemars(extend("x-segflow-file" = "writes"))]
    pub path: PathBuf,
    /// What to do with gap events, which no row of the table can hold: `count` (default: a
    /// warning each, counted in the summary) or `file` (one row `from,to,reason` each, times
    /// in seconds, in the side file `PATH.gaps.csv`; the table itself is the same either way).
    #[serde(default)]
    pub gaps: Gaps,
}

/// Where `sink.csv` puts gap events.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Gaps {
    /// Nowhere: each is logged as a warning and counted in the summary.
    #[default]
    Count,
    /// A row `from,to,reason` each in `PATH.gaps.csv`.
    File,
}

/// The side file of `path` that holds its gaps.
pub fn gaps_path(path: &std::path::Path) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(".gaps.csv");
    PathBuf::from(name)
}

/// Which table the file holds; fixed by the first message.
#[derive(Debug, Clone, PartialEq)]
enum Table {
    Samples(std::sync::Arc<[Channel]>),
    ChangePoints,
    Segments,
    ClusterLabels,
}

/// The `sink.csv` node.
pub struct SinkCsvNode {
    path: PathBuf,
    gaps_mode: Gaps,
    file: Option<OutputFile>,
    /// The side file of the gaps, with `gaps = "file"`.
    gaps_file: Option<OutputFile>,
    table: Option<Table>,
    rows: u64,
    gaps: u64,
}

impl NodeKind for SinkCsvNode {
    type Params = Params;
    const KIND: &'static str = "sink.csv";
    const SUMMARY: &'static str = "Writes what arrives to a CSV file, one row per sample or event.";
    const INPUTS: &'static [InputPort] = &[InputPort::new(
        "input",
        &[],
        "samples or events of one kind",
    )];
    const OUTPUTS: &'static [OutputPort] = &[];

    fn build(params: Params, ctx: &BuildContext) -> Result<Self, ParamError> {
        if params.path.as_os_str().is_empty() {
            return Err(ParamError::field("path", "must name the CSV file to write"));
        }
        // Event tables get their header even when no event arrives; sample tables wait for
        // the first batch to learn their channels.
        let table = match ctx.inputs.first() {
            Some(MessageKind::ChangePoints) => Some(Table::ChangePoints),
            Some(MessageKind::Segments) => Some(Table::Segments),
            Some(MessageKind::ClusterLabels) => Some(Table::ClusterLabels),
            Some(MessageKind::Samples) | None => None,
        };
        Ok(SinkCsvNode {
            path: params.path,
            gaps_mode: params.gaps,
            file: None,
            gaps_file: None,
            table,
            rows: 0,
            gaps: 0,
        })
    }
}

fn header(table: &Table) -> String {
    match table {
        Table::Samples(channels) => std::iter::once("t".to_owned())
            .chain(channels.iter().map(|c| field(&c.column_header())))
            .collect::<Vec<_>>()
            .join(","),
        Table::ChangePoints => "t,index".into(),
        Table::Segments => "start,end,start_index,end_index,label".into(),
        Table::ClusterLabels => "start,end,cluster,label".into(),
    }
}

/// Quotes a text field as RFC 4180 requires (a comma, a double quote or a line break in it).
fn field(text: &str) -> String {
    if text.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text.to_owned()
    }
}

impl Node for SinkCsvNode {
    fn start(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        let mut file = OutputFile::create(&self.path)?;
        if let Some(table) = &self.table {
            file.line(&header(table))?;
        }
        self.file = Some(file);
        if self.gaps_mode == Gaps::File {
            let mut gaps = OutputFile::create(&gaps_path(&self.path))?;
            gaps.line("from,to,reason")?;
            self.gaps_file = Some(gaps);
        }
        Ok(())
    }

    fn process(
        &mut self,
        _input: usize,
        msg: Message,
        _out: &mut Outputs,
    ) -> Result<(), NodeError> {
        let table = match &msg.body {
            Body::Samples(s) => Table::Samples(s.channels.clone()),
            Body::ChangePoint(_) => Table::ChangePoints,
            Body::Segment(_) => Table::Segments,
            Body::ClusterLabel(_) => Table::ClusterLabels,
            Body::Gap(g) => {
                self.gaps += 1;
                match self.gaps_file.as_mut() {
                    Some(file) => file.line(&format!(
                        "{},{},{}",
                        seconds(g.from_ns),
                        seconds(g.to_ns),
                        field(&g.reason)
                    ))?,
                    None => tracing::warn!(
                        "{}: gap in stream `{}` ({}); a CSV cannot mark it (gaps = \"file\" writes it to {})",
                        self.path.display(),
                        msg.stream,
                        g.reason,
                        gaps_path(&self.path).display()
                    ),
                }
                return Ok(());
            }
            Body::EndOfStream => return Ok(()),
        };
        let file = self.file.as_mut().expect("started");
        match &self.table {
            None => {
                file.line(&header(&table))?;
                self.table = Some(table);
            }
            Some(t) if *t == table => {}
            Some(t) => anyhow::bail!(
                "{}: stream `{}` sent rows with columns `{}` into a file whose columns are `{}`; use one sink per kind of stream",
                self.path.display(),
                msg.stream,
                header(&table),
                header(t)
            ),
        }
        let mut line = String::new();
        match &msg.body {
            Body::Samples(s) => {
                use std::fmt::Write as _;
                for (t, row) in s.rows() {
                    line.clear();
                    line.push_str(&seconds(t));
                    for v in row {
                        let _ = write!(line, ",{v}");
                    }
                    file.line(&line)?;
                    self.rows += 1;
                }
                return Ok(());
            }
            Body::ChangePoint(c) => line = format!("{},{}", seconds(c.t_ns), c.index),
            Body::Segment(s) => {
                line = format!(
                    "{},{},{},{},{}",
                    seconds(s.start_ns),
                    seconds(s.end_ns),
                    s.start_index,
                    s.end_index,
                    field(&s.label)
                )
            }
            Body::ClusterLabel(c) => {
                line = format!(
                    "{},{},{},{}",
                    seconds(c.start_ns),
                    seconds(c.end_ns),
                    c.cluster,
                    field(&c.label)
                )
            }
            Body::Gap(_) | Body::EndOfStream => {}
        }
        file.line(&line)?;
        self.rows += 1;
        Ok(())
    }

    fn finish(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        for file in [&mut self.gaps_file, &mut self.file].into_iter().flatten() {
            file.commit()?;
        }
        Ok(())
    }

    fn abandon(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        for file in [&mut self.gaps_file, &mut self.file].into_iter().flatten() {
            file.keep_aside()?;
        }
        Ok(())
    }

    fn summary(&self) -> Option<String> {
        let gaps = match (&self.gaps_file, self.gaps) {
            (Some(file), n) => format!(" and {n} gaps to {}", file.place()),
            (None, 0) => String::new(),
            (None, n) => format!(" ({n} gaps not representable)"),
        };
        Some(format!(
            "wrote {} rows to {}{gaps}",
            self.rows,
            self.file
                .as_ref()
                .map_or_else(|| self.path.display().to_string(), OutputFile::place)
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::StreamCsv;

    #[test]
    fn names_that_need_quotes_are_quoted_and_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.csv");
        let ctx = BuildContext {
            node_id: "sink".into(),
            graph: "g".into(),
            inputs: vec![MessageKind::Samples],
            sources: Vec::new(),
            bus: None,
        };
        let params = Params {
            path: path.clone(),
            gaps: Gaps::Count,
        };
        let mut sink = SinkCsvNode::build(params, &ctx).unwrap();
        let mut out = Outputs::collecting(SinkCsvNode::OUTPUTS);
        let channels: std::sync::Arc<[Channel]> = vec![
            Channel::new("grip, left", "N"),
            Channel::new("say \"hi\"", ""),
        ]
        .into();
        let samples = Samples {
            recv_time_ns: 0,
            channels: channels.clone(),
            timestamps_ns: vec![0, 500_000_000],
            values: vec![1.0, 2.0, 3.0, 4.0],
        };
        sink.start(&mut out).unwrap();
        sink.process(0, Message::new("s", Body::Samples(samples)), &mut out)
            .unwrap();
        sink.finish(&mut out).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            text.starts_with("t,\"grip, left[N]\",\"say \"\"hi\"\"\"\n"),
            "{text}"
        );
        let (read, times, values) = StreamCsv::read_all(&path).unwrap();
        assert_eq!(read, &channels[..]);
        assert_eq!(times, [0.0, 0.5]);
        assert_eq!(values, [1.0, 2.0, 3.0, 4.0]);
    }
}
