//! `kind = "external"`: a Python node (eclipse-zenoh + examples/python) between Rust nodes, in
//! one process and across two, a failing program with and without restarts, and a program
//! that cannot start. Needs `python3`; where it lacks `eclipse-zenoh==1.10.2` the tests make a virtual environment
//! with it under `target/` (see `support::python_bin`).

use crate::support;

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use support::{ChildGuard, output, text, workspace};

fn segflow_plus() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_segflow-plus"));
    c.current_dir(workspace()).env_remove("RUST_LOG");
    support::with_python(&mut c);
    c
}

/// Runs to success; returns stderr, where the run report goes.
fn run_ok(cmd: &mut Command) -> String {
    let out = output(cmd);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    stderr
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn a_python_node_between_rust_nodes_matches_the_rust_twin() {
    let dir = tempfile::tempdir().unwrap();
    let (rust, python) = (dir.path().join("rust.csv"), dir.path().join("python.csv"));
    run_ok(
        segflow_plus()
            .args(["run", "examples/graphs/scale.toml", "--set"])
            .arg(format!("sink.path={}", rust.display())),
    );
    let report = run_ok(
        segflow_plus()
            .args(["run", "examples/graphs/python_scale.toml", "--set"])
            .arg(format!("sink.path={}", python.display())),
    );
    assert!(
        report.contains(&format!(
            "double.out -> sink.input  {} samples",
            support::demo_rows()
        )),
        "{report}"
    );
    let (r, p) = (read(&rust), read(&python));
    assert_eq!(r.lines().count(), support::demo_rows() + 1);
    assert_eq!(
        r, p,
        "the Python node's output differs from example.scale's"
    );
}

#[test]
fn a_python_node_on_another_machine_reaches_both_neighbours() {
    let dir = tempfile::tempdir().unwrap();
    let sink = dir.path().join("out.csv");
    let port = support::free_port();
    let graph = dir.path().join("graph.toml");
    let original = read(&workspace().join("examples/graphs/python_scale.toml"));
    let placed = original
        .replace(
            "[nodes.double]\n",
            "[nodes.double]\nmachine = \"analysis\"\n",
        )
        .replace(
            "[nodes.ft]\nkind = \"replay.csv\"\npath = \"",
            &format!(
                "[nodes.ft]\nkind = \"replay.csv\"\npath = \"{}/",
                workspace().display()
            ),
        )
        .replace(
            "command = [\"python3\", \"",
            &format!("command = [\"python3\", \"{}/", workspace().display()),
        )
        + &format!(
            "\n[zenoh.default]\nlisten = [\"tcp/127.0.0.1:{port}\"]\n[zenoh.analysis]\nconnect = [\"tcp/127.0.0.1:{port}\"]\n"
        );
    std::fs::write(&graph, placed).unwrap();
    let set_sink = format!("sink.path={}", sink.display());
    let analysis = ChildGuard::spawn(segflow_plus().arg("run").arg(&graph).args([
        "--machine",
        "analysis",
        "--set",
        &set_sink,
    ]));
    let lab = ChildGuard::spawn(segflow_plus().arg("run").arg(&graph).args([
        "--machine",
        "default",
        "--set",
        &set_sink,
    ]));
    let (lab, analysis) = (lab.wait(), analysis.wait());
    assert!(lab.status.success(), "{:?}", text(&lab));
    assert!(analysis.status.success(), "{:?}", text(&analysis));
    let rows: Vec<String> = read(&sink).lines().map(str::to_owned).collect();
    assert_eq!(rows.len(), support::demo_rows() + 1);
    assert!(rows[0].starts_with("t,fx[N×2]"), "{}", rows[0]);
}

/// `replay (recorded pace) → flaky (external) → sink`, the flaky program failing after
/// `fail_after` messages on its first start.
fn flaky_graph(dir: &Path, restart: &str) -> std::path::PathBuf {
    let input = dir.join("in.csv");
    let mut csv = String::from("t,x[V]\n");
    for i in 0..300 {
        csv += &format!("{},{i}\n", i as f64 * 0.01);
    }
    std::fs::write(&input, csv).unwrap();
    let graph = dir.join("flaky.toml");
    std::fs::write(
        &graph,
        format!(
            r#"[graph]
name = "flaky"
[nodes.src]
kind = "replay.csv"
path = "{input}"
pace = "recorded"
batch = 10
[nodes.flaky]
kind = "external"
command = ["python3", "tests/programs/flaky_node.py"]
inputs = ["src.out"]
outputs = {{ out = "samples" }}
params = {{ fail_after = 5, marker = "{marker}" }}
restart = "{restart}"
[nodes.sink]
kind = "sink.csv"
path = "{out}"
input = "flaky.out"
"#,
            input = input.display(),
            marker = dir.join("failed-once").display(),
            out = dir.join("out.csv").display(),
        ),
    )
    .unwrap();
    graph
}

#[test]
fn a_failing_program_fails_the_run_and_the_sink_keeps_what_came_before() {
    let dir = tempfile::tempdir().unwrap();
    let graph = flaky_graph(dir.path(), "never");
    let started = Instant::now();
    let out = output(segflow_plus().arg("run").arg(&graph));
    let (stdout, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(1), "{stdout}\n{stderr}");
    assert!(
        stderr.contains("node `flaky` (external) failed")
            && stderr.contains("exited with exit status: 3"),
        "{stderr}"
    );
    // Stopped at the failure, not after the whole 3 s recording.
    assert!(started.elapsed() < Duration::from_secs(10));
    let rows = read(&dir.path().join("out.csv")).lines().count() - 1;
    assert_eq!(
        rows, 50,
        "the 5 batches passed before the failure are all kept"
    );
}

#[test]
fn a_restarted_program_carries_on_after_a_gap() {
    let dir = tempfile::tempdir().unwrap();
    let graph = flaky_graph(dir.path(), "on_failure");
    let out = output(segflow_plus().arg("run").arg(&graph));
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(
        stderr.contains("starting it again") && stderr.contains("1 of 3 restarts"),
        "{stderr}"
    );
    let csv = read(&dir.path().join("out.csv"));
    let values: Vec<f64> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    // The first 50 samples, then a hole while it restarted, then the rest to the end.
    assert_eq!(values[..50], (0..50).map(f64::from).collect::<Vec<_>>()[..]);
    assert!(
        values.len() < 300,
        "{} rows: nothing was missing?",
        values.len()
    );
    assert!(
        values.len() > 100,
        "{} rows: it did not carry on",
        values.len()
    );
    assert_eq!(values.last(), Some(&299.0));
    assert!(values.windows(2).all(|w| w[0] < w[1]));
}

#[test]
fn a_program_that_cannot_start_is_named_at_once() {
    let started = Instant::now();
    let out = output(segflow_plus().args([
        "run",
        "examples/graphs/python_scale.toml",
        "--set",
        "double.command=[\"no-such-program-xyz\"]",
        "--set",
        "sink.path=/dev/null",
    ]));
    assert_eq!(out.status.code(), Some(1));
    let (_, stderr) = text(&out);
    assert!(
        stderr.contains("node `double` (external) failed: cannot start `no-such-program-xyz`"),
        "{stderr}"
    );
    assert!(started.elapsed() < Duration::from_secs(10));
}

/// `segflow check` of the Python graph with one `--set`: must fail; returns stderr.
fn check_fails(set: &str) -> String {
    let out =
        output(segflow_plus().args(["check", "examples/graphs/python_scale.toml", "--set", set]));
    assert_eq!(out.status.code(), Some(2), "{set}");
    text(&out).1
}

#[test]
fn external_nodes_are_checked_like_any_other() {
    let stderr = check_fails("double.outputs={ out = \"sample\" }");
    assert!(
        stderr.contains("--set double.outputs={ out = \"sample\" }:1:16"),
        "{stderr}"
    );
    assert!(stderr.contains("unknown variant `sample`"), "{stderr}");
    // One mistake, one message: wirings to its outputs are not reported as well.
    assert!(stderr.contains("1 problem found"), "{stderr}");
    // A wiring to an output it does not declare.
    let stderr = check_fails("sink.input=\"double.scaled\"");
    assert!(stderr.contains("expected one of: double.out"), "{stderr}");
    // No program.
    assert!(check_fails("double.command=[]").contains("must name a program"));
}
