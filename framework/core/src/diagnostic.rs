//! User-facing errors about graph files: where (file, line, column), what was found, what was
//! expected, and how to fix it.

use std::fmt;
use std::ops::Range;

use codespan_reporting::diagnostic::{Diagnostic as Report, Label};
use codespan_reporting::files::{Files, SimpleFiles};
use codespan_reporting::term;

/// A byte range in one of the [`Sources`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Span {
    /// Index of the source (the graph file, or a `--set` argument).
    pub source: usize,
    /// Byte range within it.
    pub range: Range<usize>,
}

/// The texts that spans point into: the graph file and each `--set` override.
#[derive(Debug, Clone, Default)]
pub struct Sources {
    files: SimpleFiles<String, String>,
}

/// A resolved position.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Location {
    /// The file name (or `--set …` argument).
    pub name: String,
    /// 1-based line.
    pub line: usize,
    /// 1-based column.
    pub column: usize,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}:{}", self.name, self.line, self.column)
    }
}

impl Sources {
    /// Adds a text and returns its index.
    pub fn add(&mut self, name: impl Into<String>, text: impl Into<String>) -> usize {
        self.files.add(name.into(), text.into())
    }

    /// The name of source `index`.
    pub fn name(&self, index: usize) -> String {
        self.files
            .get(index)
            .map(|f| f.name().clone())
            .unwrap_or_default()
    }

    /// File, line and column of the start of `span`.
    pub fn location(&self, span: &Span) -> Option<Location> {
        let loc = self.files.location(span.source, span.range.start).ok()?;
        Some(Location {
            name: self.name(span.source),
            line: loc.line_number,
            column: loc.column_number,
        })
    }
}

/// One problem found in a graph.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Diagnostic {
    /// What is wrong, e.g. "unknown node kind `signal.lowpas`".
    pub message: String,
    /// Where, when it can be pinned down.
    pub span: Option<Span>,
    /// Text under the marked span: what was expected there.
    pub expected: String,
    /// Suggestions ("did you mean …", how to fix).
    pub help: Vec<String>,
}

impl Diagnostic {
    /// A problem at `span`.
    pub fn new(message: impl Into<String>, span: Option<Span>) -> Self {
        Diagnostic {
            message: message.into(),
            span,
            expected: String::new(),
            help: Vec::new(),
        }
    }

    /// Says what was expected at the span.
    pub fn expected(mut self, expected: impl Into<String>) -> Self {
        self.expected = expected.into();
        self
    }

    /// Adds a suggestion.
    pub fn help(mut self, help: impl Into<String>) -> Self {
        self.help.push(help.into());
        self
    }

    /// Adds "did you mean `x`?" when there is a close candidate.
    pub fn did_you_mean(self, candidate: Option<&str>) -> Self {
        match candidate {
            Some(c) => self.help(format!("did you mean `{c}`?")),
            None => self,
        }
    }

    /// Renders with the source line and a caret, without colour.
    pub fn render(&self, sources: &Sources) -> String {
        let mut report = Report::error().with_message(&self.message);
        let mut notes = Vec::new();
        if let Some(span) = &self.span {
            let label = if self.expected.is_empty() {
                String::new()
            } else {
                format!("expected {}", self.expected)
            };
            report = report.with_labels(vec![
                Label::primary(span.source, span.range.clone()).with_message(label),
            ]);
        } else if !self.expected.is_empty() {
            notes.push(format!("expected {}", self.expected));
        }
        notes.extend(self.help.iter().map(|h| format!("help: {h}")));
        report = report.with_notes(notes);
        let mut out = term::termcolor::NoColor::new(Vec::new());
        let config = term::Config::default();
        match term::emit(&mut out, &config, &sources.files, &report) {
            Ok(()) => String::from_utf8_lossy(&out.into_inner()).into_owned(),
            Err(_) => self.plain(sources),
        }
    }

    /// One line: `file:line:col: message (expected …)`.
    pub fn plain(&self, sources: &Sources) -> String {
        let place = self
            .span
            .as_ref()
            .and_then(|s| sources.location(s))
            .map(|l| format!("{l}: "))
            .unwrap_or_default();
        let expected = if self.expected.is_empty() {
            String::new()
        } else {
            format!(" (expected {})", self.expected)
        };
        let help: String = self.help.iter().map(|h| format!("; {h}")).collect();
        format!("{place}{}{expected}{help}", self.message)
    }
}

/// A graph that could not be loaded: every problem found, with the texts to show them in.
#[derive(Debug, Clone)]
pub struct LoadError {
    /// The graph file and overrides.
    pub sources: Sources,
    /// Every problem found.
    pub diagnostics: Vec<Diagnostic>,
}

impl LoadError {
    /// The messages alone, for tests and logs.
    pub fn messages(&self) -> Vec<String> {
        self.diagnostics
            .iter()
            .map(|d| d.plain(&self.sources))
            .collect()
    }
}

impl fmt::Display for LoadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for d in &self.diagnostics {
            writeln!(f, "{}", d.render(&self.sources).trim_end())?;
        }
        let n = self.diagnostics.len();
        write!(
            f,
            "{n} problem{} found; nothing was run",
            if n == 1 { "" } else { "s" }
        )
    }
}

impl std::error::Error for LoadError {}
