//! Helpers for the end-to-end tests: captured output, and child processes that are always
//! cleaned up. Each test file includes it with `mod support;`.
#![allow(dead_code)] // each test file uses its own subset

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

/// The workspace root.
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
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
