//! Sinks: where a graph's results go.

pub mod console;
pub mod csv;
pub mod foxglove;
pub mod json_channels;
pub mod jsonl;
pub mod mcap;
pub mod wav;

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use segflow::prelude::*;

/// A file written as `PATH.partial` and renamed to `PATH` when its sink finishes: a run that
/// dies or fails leaves the previous `PATH` as it was, and what it wrote in `PATH.partial`.
/// Every file sink writes through one ([`OutputFile`] for text lines, `sink.mcap`, `sink.wav`).
#[derive(Debug)]
pub struct PartialFile {
    path: PathBuf,
    partial: PathBuf,
    place: Place,
}

/// Where the output is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Place {
    Partial,
    Committed,
    KeptAside,
}

impl PartialFile {
    /// Creates `PATH.partial` (and the parent folders) and hands back its file to write.
    pub fn create(path: &Path) -> Result<(Self, File), NodeError> {
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)
                .map_err(|e| anyhow::anyhow!("cannot create folder {}: {e}", parent.display()))?;
        }
        let partial = partial_path(path);
        let file = File::create(&partial)
            .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", partial.display()))?;
        let target = PartialFile {
            path: path.to_owned(),
            partial,
            place: Place::Partial,
        };
        Ok((target, file))
    }

    /// The file being written, `PATH.partial`.
    pub fn partial(&self) -> &Path {
        &self.partial
    }

    /// The file it becomes, `PATH`.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Syncs `file` (written completely) and renames it into place.
    pub fn commit(&mut self, file: &File) -> Result<(), NodeError> {
        self.sync(file)?;
        std::fs::rename(&self.partial, &self.path).map_err(|e| {
            anyhow::anyhow!(
                "cannot move {} to {}: {e}",
                self.partial.display(),
                self.path.display()
            )
        })?;
        self.place = Place::Committed;
        Ok(())
    }

    /// Syncs `file` but leaves it as `PATH.partial`: the run failed, and `PATH` keeps what an
    /// earlier run wrote.
    pub fn keep_aside(&mut self, file: &File) -> Result<(), NodeError> {
        self.sync(file)?;
        self.place = Place::KeptAside;
        Ok(())
    }

    fn sync(&self, file: &File) -> Result<(), NodeError> {
        file.sync_all()
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", self.partial.display()))
    }

    /// Where the output is, for a summary.
    pub fn place(&self) -> String {
        match self.place {
            Place::Committed => self.path.display().to_string(),
            Place::Partial => self.partial.display().to_string(),
            Place::KeptAside => format!(
                "{} ({} is as it was: the run failed)",
                self.partial.display(),
                self.path.display()
            ),
        }
    }
}

/// A buffered text file written through a [`PartialFile`], flushed at least once a second (a
/// killed run loses at most a second). A write that fails (a full disk) cuts the file back to
/// its last flushed line, so no line is torn, and the error says how many lines are whole.
pub struct OutputFile {
    target: PartialFile,
    /// `None` once committed, kept aside or failed.
    writer: Option<BufWriter<File>>,
    last_flush: Instant,
    /// Lines and bytes handed to the writer, and those in the file at the last flush.
    lines: u64,
    bytes: u64,
    flushed_lines: u64,
    flushed_bytes: u64,
}

impl OutputFile {
    /// Creates `PATH.partial` (and the parent folders).
    pub fn create(path: &Path) -> Result<Self, NodeError> {
        let (target, file) = PartialFile::create(path)?;
        Ok(OutputFile {
            target,
            writer: Some(BufWriter::with_capacity(1 << 16, file)),
            last_flush: Instant::now(),
            lines: 0,
            bytes: 0,
            flushed_lines: 0,
            flushed_bytes: 0,
        })
    }

    /// Flushes, syncs and renames the file into place.
    pub fn commit(&mut self) -> Result<(), NodeError> {
        match self.close()? {
            Some(file) => self.target.commit(&file),
            None => Ok(()),
        }
    }

    /// Flushes and syncs the file but leaves it as `PATH.partial`: the run failed, and `PATH`
    /// keeps what an earlier run wrote.
    pub fn keep_aside(&mut self) -> Result<(), NodeError> {
        match self.close()? {
            Some(file) => self.target.keep_aside(&file),
            None => Ok(()),
        }
    }

    /// Where the output is, for a summary.
    pub fn place(&self) -> String {
        self.target.place()
    }

    /// Writes one line (a newline is added).
    pub fn line(&mut self, text: &str) -> Result<(), NodeError> {
        let Some(writer) = self.writer.as_mut() else {
            anyhow::bail!("{} is closed", self.target.partial.display());
        };
        let written = writer
            .write_all(text.as_bytes())
            .and_then(|_| writer.write_all(b"\n"));
        if let Err(e) = written {
            return Err(self.cut(e));
        }
        self.lines += 1;
        self.bytes += text.len() as u64 + 1;
        if self.last_flush.elapsed() > Duration::from_secs(1) {
            self.flush()?;
        }
        Ok(())
    }

    /// Flushes to the operating system.
    pub fn flush(&mut self) -> Result<(), NodeError> {
        self.last_flush = Instant::now();
        let Some(writer) = self.writer.as_mut() else {
            return Ok(());
        };
        if let Err(e) = writer.flush() {
            return Err(self.cut(e));
        }
        (self.flushed_lines, self.flushed_bytes) = (self.lines, self.bytes);
        Ok(())
    }

    /// Flushes and hands back the file, once; `None` when it was closed already.
    fn close(&mut self) -> Result<Option<File>, NodeError> {
        self.flush()?;
        Ok(self.writer.take().map(|w| w.into_parts().0))
    }

    /// After a failed write: the file back to its last flushed line (what the writer still
    /// holds is dropped unwritten), and the error that says what is whole.
    fn cut(&mut self, e: std::io::Error) -> NodeError {
        if let Some(writer) = self.writer.take() {
            let (file, _) = writer.into_parts();
            // Best effort: on a device that refuses even this, nothing more can be done.
            let _ = file.set_len(self.flushed_bytes);
        }
        anyhow::anyhow!(
            "writing {}: {e}; it holds the first {} lines, each whole ({} is as it was)",
            self.target.partial.display(),
            self.flushed_lines,
            self.target.path.display()
        )
    }
}

/// Where an output file is written until its sink finishes.
pub fn partial_path(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(".partial");
    PathBuf::from(name)
}

/// Seconds with enough digits to round-trip a nanosecond timestamp.
pub fn seconds(t_ns: i64) -> String {
    // Exact decimal from the integer ns: 2920000000 is "2.92", not 2.9200000000000004.
    let sign = if t_ns < 0 { "-" } else { "" };
    let (whole, frac) = (
        t_ns.unsigned_abs() / 1_000_000_000,
        t_ns.unsigned_abs() % 1_000_000_000,
    );
    if frac == 0 {
        return format!("{sign}{whole}");
    }
    let digits = format!("{frac:09}");
    format!("{sign}{whole}.{}", digits.trim_end_matches('0'))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_replaces_the_previous_one_only_when_its_sink_finishes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.csv");
        let read = |p: &Path| std::fs::read_to_string(p).unwrap();
        std::fs::write(&path, "before\n").unwrap();
        let mut file = OutputFile::create(&path).unwrap();
        file.line("after").unwrap();
        file.flush().unwrap();
        assert_eq!(read(&path), "before\n");
        assert_eq!(read(&partial_path(&path)), "after\n");
        file.commit().unwrap();
        assert_eq!(read(&path), "after\n");
        assert!(!partial_path(&path).exists());
        // A sink that never finishes (its run died) leaves the previous file, and what it
        // wrote beside it.
        let mut file = OutputFile::create(&path).unwrap();
        file.line("lost").unwrap();
        drop(file);
        assert_eq!(read(&path), "after\n");
        assert_eq!(read(&partial_path(&path)), "lost\n");
    }

    #[test]
    fn seconds_are_exact_decimals() {
        assert_eq!(seconds(2_920_000_000), "2.92");
        assert_eq!(seconds(0), "0");
        assert_eq!(seconds(8_000_000), "0.008");
        assert_eq!(seconds(-1_500_000_001), "-1.500000001");
    }
}
