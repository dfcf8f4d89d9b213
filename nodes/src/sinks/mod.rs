//! Sinks: where a graph's results go.

pub mod console;
pub mod csv;
pub mod jsonl;

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use segflow::prelude::*;

/// A buffered output file, written as `PATH.partial` and renamed to `PATH` when the sink
/// finishes: a run that dies leaves the previous `PATH` as it was, and what it wrote in
/// `PATH.partial`, flushed at least once a second (a killed run loses at most a second).
pub struct OutputFile {
    path: PathBuf,
    partial: PathBuf,
    writer: BufWriter<File>,
    last_flush: Instant,
}

impl OutputFile {
    /// Creates `PATH.partial` (and the parent folders).
    pub fn create(path: &Path) -> Result<Self, NodeError> {
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)
                .map_err(|e| anyhow::anyhow!("cannot create folder {}: {e}", parent.display()))?;
        }
        let partial = partial_path(path);
        let file = File::create(&partial)
            .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", partial.display()))?;
        Ok(OutputFile {
            path: path.to_owned(),
            partial,
            writer: BufWriter::with_capacity(1 << 16, file),
            last_flush: Instant::now(),
        })
    }

    /// Flushes, syncs and renames the file into place.
    pub fn commit(mut self) -> Result<(), NodeError> {
        self.flush()?;
        self.writer
            .get_ref()
            .sync_all()
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", self.partial.display()))?;
        std::fs::rename(&self.partial, &self.path).map_err(|e| {
            anyhow::anyhow!(
                "cannot move {} to {}: {e}",
                self.partial.display(),
                self.path.display()
            )
        })
    }

    /// Writes one line (a newline is added).
    pub fn line(&mut self, text: &str) -> Result<(), NodeError> {
        self.writer
            .write_all(text.as_bytes())
            .and_then(|_| self.writer.write_all(b"\n"))
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", self.path.display()))?;
        if self.last_flush.elapsed() > Duration::from_secs(1) {
            self.flush()?;
        }
        Ok(())
    }

    /// Flushes to the operating system.
    pub fn flush(&mut self) -> Result<(), NodeError> {
        self.last_flush = Instant::now();
        self.writer
            .flush()
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", self.path.display()))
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
