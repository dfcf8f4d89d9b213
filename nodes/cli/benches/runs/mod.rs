//! What the command-line benchmarks share: the release binary, running it, copying datasets.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Instant;

/// The workspace root.
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The release `segflow` next to this bench (target/release/deps/classes-… →
/// target/release/segflow), built if missing.
pub fn segflow_binary() -> Result<PathBuf, String> {
    let exe = std::env::current_exe().map_err(|e| format!("cannot find the bench: {e}"))?;
    let release = exe
        .parent()
        .and_then(Path::parent)
        .map(Path::to_owned)
        .unwrap_or_else(|| workspace().join("target/release"));
    let binary = release.join(format!("segflow{}", std::env::consts::EXE_SUFFIX));
    if !binary.exists() {
        eprintln!("building {} …", binary.display());
        let built = Command::new(env!("CARGO"))
            .args(["build", "--release", "-q", "--bin", "segflow"])
            .current_dir(workspace())
            .status();
        if !matches!(built, Ok(s) if s.success()) || !binary.exists() {
            return Err(format!("{} is missing and did not build", binary.display()));
        }
    }
    Ok(binary)
}

/// Runs `cmd` from the workspace root; its output if it succeeded, else its last stderr lines.
pub fn run(cmd: &mut Command, what: &str) -> Result<(Output, f64), String> {
    let started = Instant::now();
    let out = cmd
        .current_dir(workspace())
        .env_remove("RUST_LOG")
        .stdin(std::process::Stdio::null())
        .output()
        .map_err(|e| format!("{what}: cannot start: {e}"))?;
    let seconds = started.elapsed().as_secs_f64();
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let tail: Vec<&str> = err.lines().rev().take(6).collect();
        let tail: Vec<&str> = tail.into_iter().rev().collect();
        return Err(format!(
            "{what} failed ({}):\n    {}",
            out.status,
            tail.join("\n    ")
        ));
    }
    Ok((out, seconds))
}

/// Copies a folder of trial folders; files come out writable.
pub fn copy_dir(from: &Path, to: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(to)?;
    for entry in std::fs::read_dir(from)? {
        let entry = entry?;
        let target = to.join(entry.file_name());
        if entry.file_type()?.is_dir() {
            copy_dir(&entry.path(), &target)?;
        } else {
            std::fs::write(&target, std::fs::read(entry.path())?)?;
        }
    }
    Ok(())
}
