//! `sink.jsonl`: one JSON object per line, per sample or event.

use std::path::PathBuf;

use segflow::message::to_json;
use segflow::prelude::*;

use super::OutputFile;

/// Parameters of `sink.jsonl`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// The file to write (parent folders are created). Each line is an object with `type`
    /// (`sample`, `change_point`, `segment`, `cluster_label`, `gap`), `stream`, `seq` and the
    /// fields of the sample or event; times in seconds, missing values as `null`.
    #[schemars(extend("x-segflow-file" = "writes"))]
    pub path: PathBuf,
}

/// The `sink.jsonl` node.
pub struct SinkJsonlNode {
    path: PathBuf,
    file: Option<OutputFile>,
    lines: u64,
}

impl NodeKind for SinkJsonlNode {
    type Params = Params;
    const KIND: &'static str = "sink.jsonl";
    const SUMMARY: &'static str = "Writes every sample and event as one JSON object per line.";
    const INPUTS: &'static [InputPort] =
        &[InputPort::list("inputs", &[], "any streams, mixed freely")];
    const OUTPUTS: &'static [OutputPort] = &[];

    fn build(params: Params, _ctx: &BuildContext) -> Result<Self, ParamError> {
        if params.path.as_os_str().is_empty() {
            return Err(ParamError::field("path", "must name the file to write"));
        }
        Ok(SinkJsonlNode {
            path: params.path,
            file: None,
            lines: 0,
        })
    }
}

impl Node for SinkJsonlNode {
    fn start(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        self.file = Some(OutputFile::create(&self.path)?);
        Ok(())
    }

    fn process(
        &mut self,
        _input: usize,
        msg: Message,
        _out: &mut Outputs,
    ) -> Result<(), NodeError> {
        let file = self.file.as_mut().expect("started");
        for object in to_json(&msg) {
            file.line(&object.to_string())?;
            self.lines += 1;
        }
        Ok(())
    }

    fn finish(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        self.file.as_mut().map_or(Ok(()), OutputFile::commit)
    }

    fn abandon(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        self.file.as_mut().map_or(Ok(()), OutputFile::keep_aside)
    }

    fn summary(&self) -> Option<String> {
        Some(format!(
            "wrote {} lines to {}",
            self.lines,
            self.file
                .as_ref()
                .map_or_else(|| self.path.display().to_string(), OutputFile::place)
        ))
    }
}
