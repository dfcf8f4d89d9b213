//! Helpers for the end-to-end tests: captured output, and child processes that are always
//! cleaned up. Both test binaries (the command's and the examples') include it.
#![allow(dead_code)] // the examples' binary uses a subset

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

/// The workspace root.
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .find(|dir| dir.join("Cargo.lock").is_file())
        .expect("the package is in the workspace")
        .to_owned()
}

/// Runs a command to completion with captured output.
pub fn output(cmd: &mut Command) -> Output {
    cmd.stdin(Stdio::null())
        .output()
        .expect("the command starts")
}

/// A child process that is killed when dropped, so a failing test leaves nothing running.
pub struct ChildGuard(Option<Child>);

impl ChildGuard {
    /// Spawns with piped stdout and stderr.
    pub fn spawn(cmd: &mut Command) -> Self {
        ChildGuard(Some(
            cmd.stdin(Stdio::null())
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .expect("the command starts"),
        ))
    }

    /// Its standard output, to read while it runs (it is then no longer collected at the end).
    pub fn take_stdout(&mut self) -> Option<std::process::ChildStdout> {
        self.0.as_mut().and_then(|c| c.stdout.take())
    }

    /// Its standard error, to read while it runs (it is then no longer collected at the end).
    pub fn take_stderr(&mut self) -> Option<std::process::ChildStderr> {
        self.0.as_mut().and_then(|c| c.stderr.take())
    }

    /// The process id.
    pub fn id(&self) -> u32 {
        self.0.as_ref().map(Child::id).unwrap_or(0)
    }

    /// Kills it if it is still running, then collects its output.
    pub fn wait_or_kill(mut self) -> Output {
        let mut child = self.0.take().expect("not yet waited for");
        let _ = child.kill();
        child
            .wait_with_output()
            .expect("the child can be waited for")
    }

    /// Waits for it and collects its output.
    pub fn wait(mut self) -> Output {
        self.0
            .take()
            .expect("not yet waited for")
            .wait_with_output()
            .expect("the child can be waited for")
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
    (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// A loopback TCP port that was free a moment ago.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .expect("a loopback port can be bound")
        .local_addr()
        .expect("a bound socket has an address")
        .port()
}

/// A node of `kind` built from TOML `params` (with its wired inputs' kinds) through the
/// registry and started, as the runtime does it; errors as `field: message` or the chain.
pub fn started_node(
    kind: &str,
    params: &str,
    inputs: &[segflow::MessageKind],
) -> Result<(Box<dyn segflow::Node>, segflow::Outputs), String> {
    let registry = segflow_nodes::registry();
    let info = registry.get(kind).expect("registered");
    let ctx = segflow::BuildContext {
        node_id: "n".into(),
        graph: "g".into(),
        inputs: inputs.to_vec(),
        sources: Vec::new(),
        bus: None,
    };
    let table = toml::from_str(params).map_err(|e| e.to_string())?;
    let mut node = info
        .build(table, &ctx)
        .map_err(|e| format!("{}: {}", e.field.unwrap_or_default(), e.message))?;
    let ports = info.outputs_for(&params_table(params)).unwrap_or_default();
    let mut out = segflow::Outputs::collecting_declared(&ports);
    node.start(&mut out).map_err(|e| format!("{e:#}"))?;
    Ok((node, out))
}

fn params_table(params: &str) -> toml::Table {
    toml::from_str(params).unwrap_or_default()
}

/// The rows of the shipped demo recording `data/demo/peg_in_hole/trial01/ft.csv` (a
/// simulated trial: the count is read, not assumed).
pub fn demo_rows() -> usize {
    std::fs::read_to_string(workspace().join("data/demo/peg_in_hole/trial01/ft.csv"))
        .expect("the demo recording")
        .lines()
        .count()
        - 1
}

/// The folder of a `python3` that has the packages of `examples/python/requirements.txt`
/// (eclipse-zenoh), to put first on `PATH`: `None` when the system's `python3` has them, else
/// the virtual environment of [`python_venv_with`].
pub fn python_bin() -> Option<PathBuf> {
    static BIN: std::sync::OnceLock<Option<PathBuf>> = std::sync::OnceLock::new();
    BIN.get_or_init(|| {
        if python_imports(Path::new("python3"), "zenoh") {
            return None;
        }
        Some(python_venv_with(
            "zenoh",
            &workspace().join("examples/python/requirements.txt"),
        ))
    })
    .clone()
}

/// Whether `python` can import `module`.
fn python_imports(python: &Path, module: &str) -> bool {
    Command::new(python)
        .args(["-c", &format!("import {module}")])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// The `bin` folder of the tests' virtual environment under `target/test-python`, made on
/// first use and given the pinned packages of `requirements` unless it can import `module`
/// already (one process at a time, behind a lock file), so that the tests run on a machine
/// where nobody installed anything by hand.
pub fn python_venv_with(module: &str, requirements: &Path) -> PathBuf {
    let venv = workspace().join("target/test-python");
    let bin = venv.join("bin");
    std::fs::create_dir_all(workspace().join("target")).expect("target/ can be made");
    let lock = std::fs::File::create(workspace().join("target/test-python.lock"))
        .expect("the lock file can be made");
    // SAFETY: flock on a file descriptor this function owns for the whole block.
    unsafe { libc::flock(std::os::fd::AsRawFd::as_raw_fd(&lock), libc::LOCK_EX) };
    if python_imports(&bin.join("python3"), module) {
        return bin;
    }
    eprintln!(
        "{} lacks {module}: installing {}",
        venv.display(),
        requirements.display()
    );
    if !bin.join("python3").exists() {
        let made = Command::new("python3")
            .args(["-m", "venv"])
            .arg(&venv)
            .status()
            .is_ok_and(|s| s.success());
        assert!(
            made,
            "python3 -m venv {} failed: is python3 (with venv) installed?",
            venv.display()
        );
    }
    let installed = Command::new(bin.join("python3"))
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            "-r",
        ])
        .arg(requirements)
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        installed,
        "pip could not install {} into {}",
        requirements.display(),
        venv.display()
    );
    bin
}

/// `cmd` with [`python_bin`] first on its `PATH`, so that the `python3` it runs has
/// eclipse-zenoh.
pub fn with_python(cmd: &mut Command) -> &mut Command {
    if let Some(bin) = python_bin() {
        let path = std::env::var_os("PATH").unwrap_or_default();
        let mut dirs = vec![bin];
        dirs.extend(std::env::split_paths(&path));
        cmd.env(
            "PATH",
            std::env::join_paths(dirs).expect("PATH entries join"),
        );
    }
    cmd
}
