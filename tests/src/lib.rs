//! Helpers for the end-to-end tests: the built binaries, and child processes that are always
//! cleaned up.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::OnceLock;

/// The workspace root.
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ is in the workspace").to_owned()
}

/// Builds (if needed) and returns a binary of the workspace, in the profile the tests run in.
pub fn binary(package: &str, bin: &str) -> PathBuf {
    static BUILT: OnceLock<std::sync::Mutex<Vec<String>>> = OnceLock::new();
    let built = BUILT.get_or_init(Default::default);
    let mut built = built.lock().unwrap_or_else(|e| e.into_inner());
    let target = std::env::var_os("CARGO_TARGET_DIR").map(PathBuf::from).unwrap_or_else(|| workspace().join("target"));
    let path = target.join("debug").join(bin);
    if !built.iter().any(|b| b == bin) {
        let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
        let status = Command::new(cargo)
            .args(["build", "--quiet", "-p", package, "--bin", bin])
            .current_dir(workspace())
            .status()
            .expect("cargo runs");
        assert!(status.success(), "building {package}/{bin} failed");
        built.push(bin.to_owned());
    }
    path
}

/// The `segflow` binary.
pub fn segflow() -> PathBuf {
    binary("segflow-nodes", "segflow")
}

/// A `segflow` command run in the workspace root (where the shipped graphs and data are).
pub fn segflow_cmd() -> Command {
    let mut c = Command::new(segflow());
    c.current_dir(workspace()).env_remove("RUST_LOG");
    c
}

/// Runs a command to completion with captured output.
pub fn output(cmd: &mut Command) -> Output {
    cmd.stdin(Stdio::null()).output().expect("the command starts")
}

/// A child process that is killed when dropped, so a failing test leaves nothing running.
pub struct ChildGuard(Option<Child>);

impl ChildGuard {
    /// Spawns with piped stdout and stderr.
    pub fn spawn(cmd: &mut Command) -> Self {
        ChildGuard(Some(
            cmd.stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("the command starts"),
        ))
    }

    /// The process id.
    pub fn id(&self) -> u32 {
        self.0.as_ref().map(Child::id).unwrap_or(0)
    }

    /// Waits for it and collects its output.
    pub fn wait(mut self) -> Output {
        self.0.take().expect("not yet waited for").wait_with_output().expect("the child can be waited for")
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(child) = self.0.as_mut() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Text of stdout and stderr.
pub fn text(out: &Output) -> (String, String) {
    (String::from_utf8_lossy(&out.stdout).into_owned(), String::from_utf8_lossy(&out.stderr).into_owned())
}
