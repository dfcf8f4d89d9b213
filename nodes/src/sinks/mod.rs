//! Sinks: where a graph's results go.

pub mod console;
pub mod csv;
pub mod jsonl;

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use segflow::prelude::*;

/// A buffered output file that is flushed at least once a second, so a long live run loses
/// at most a second of output if the process is killed.
pub struct OutputFile {
    path: PathBuf,
    writer: BufWriter<File>,
    last_flush: Instant,
}

impl OutputFile {
    /// Creates the file (and its parent folders).
    pub fn create(path: &Path) -> Result<Self, NodeError> {
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)
                .map_err(|e| anyhow::anyhow!("cannot create folder {}: {e}", parent.display()))?;
        }
        let file = File::create(path)
            .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", path.display()))?;
        Ok(OutputFile {
            path: path.to_owned(),
            writer: BufWriter::with_capacity(1 << 16, file),
            last_flush: Instant::now(),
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
    #[test]
    fn seconds_are_exact_decimals() {
        assert_eq!(super::seconds(2_920_000_000), "2.92");
        assert_eq!(super::seconds(0), "0");
        assert_eq!(super::seconds(8_000_000), "0.008");
        assert_eq!(super::seconds(-1_500_000_001), "-1.500000001");
    }
}
