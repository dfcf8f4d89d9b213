//! `segflow topic list | echo | hz` on a graph running in another process: found through the
//! run's Unix socket (the graph listens on no network endpoint), read-only.

use crate::support;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use support::{ChildGuard, output, text};

/// `segflow` with its Unix sockets in `sockets` (runs of other tests may share a graph name).
fn segflow(sockets: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_segflow"));
    c.current_dir(support::workspace())
        .env_remove("RUST_LOG")
        .env(segflow_runtime::local::DIR_VARIABLE, sockets);
    c
}

/// `src` (a CSV of `rows` rows at 125 Hz, played at its own pace in batches of 5; column `n`
/// counts rows) → `det` (BOCPD) and `sink`; returns the graph file.
fn graph(dir: &Path, rows: usize) -> PathBuf {
    let mut csv = String::from("t,fx[N],n[1]\n");
    for i in 0..rows {
        csv += &format!("{},{},{i}\n", i as f64 * 0.008, (i as f64 * 0.05).sin());
    }
    std::fs::write(dir.join("in.csv"), csv).unwrap();
    let path = dir.join("graph.toml");
    std::fs::write(
        &path,
        format!(
            r#"[graph]
name = "tapped"
[nodes.src]
kind = "replay.csv"
path = "{}"
batch = 5
pace = "recorded"
[nodes.sink]
kind = "sink.csv"
path = "{}"
input = "src.out"
"#,
            dir.join("in.csv").display(),
            dir.join("out.csv").display()
        ),
    )
    .unwrap();
    path
}

/// Starts the graph and waits until `topic list` sees its source running.
fn start(dir: &Path, rows: usize) -> (PathBuf, PathBuf, ChildGuard) {
    let g = graph(dir, rows);
    let sockets = dir.join("sockets");
    let run = ChildGuard::spawn(segflow(&sockets).arg("run").arg(&g));
    for _ in 0..50 {
        let listed = output(segflow(&sockets).args(["topic", "list"]).arg(&g));
        if text(&listed).0.contains("src.out  samples  live") {
            return (g, sockets, run);
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    panic!("the run never showed up: {:?}", text(&run.wait_or_kill()));
}

#[test]
fn list_names_every_output_with_its_key_and_consumers() {
    let dir = tempfile::tempdir().unwrap();
    let (g, sockets, run) = start(dir.path(), 2500);
    let listed = output(segflow(&sockets).args(["topic", "list"]).arg(&g));
    let (stdout, stderr) = text(&listed);
    assert!(listed.status.success(), "{stderr}");
    assert!(
        stdout.contains(
            "src.out  samples  live  segflow/tapped/src/out  -> sink.input  (on default)"
        ),
        "{stdout}"
    );
    drop(run);
    // Once the run is gone nothing is live, and its socket files are gone too.
    std::thread::sleep(Duration::from_millis(300));
    let listed = output(segflow(&sockets).args(["topic", "list"]).arg(&g));
    assert!(
        text(&listed).0.contains("src.out  samples  idle"),
        "{:?}",
        text(&listed)
    );
}

#[test]
fn echo_prints_the_samples_as_they_flow() {
    let dir = tempfile::tempdir().unwrap();
    let (g, sockets, run) = start(dir.path(), 2500);
    let echoed = output(
        segflow(&sockets)
            .args(["topic", "echo"])
            .arg(&g)
            .args(["src.out", "--json", "--count", "4"]),
    );
    let (stdout, stderr) = text(&echoed);
    assert!(echoed.status.success(), "{stderr}");
    let rows: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
        .collect();
    assert_eq!(rows.len(), 4 * 5, "4 messages of 5 samples: {stdout}");
    let mut previous: Option<f64> = None;
    for row in &rows {
        assert_eq!(row["type"], "sample");
        assert_eq!(row["stream"], "in", "named after the file");
        // The values are the file's: row n has t = 0.008 n and fx = sin(0.05 n).
        let n = row["values"]["n[1]"].as_f64().unwrap();
        assert!(
            (row["t"].as_f64().unwrap() - 0.008 * n).abs() < 1e-9,
            "{row}"
        );
        let fx = row["values"]["fx[N]"].as_f64().unwrap();
        assert!((fx - (0.05 * n).sin()).abs() < 1e-12, "{row}");
        // Consecutive, in order: the tap loses nothing between the messages it shows.
        if let Some(p) = previous {
            assert_eq!(n, p + 1.0, "{stdout}");
        }
        previous = Some(n);
    }
    // Read-only: the run's own output is whole.
    let out = run.wait();
    assert!(out.status.success(), "{:?}", text(&out));
    let written = std::fs::read_to_string(dir.path().join("out.csv")).unwrap();
    assert_eq!(written.lines().count(), 2501);
}

#[test]
fn echo_as_text_ends_with_the_end_of_stream() {
    let dir = tempfile::tempdir().unwrap();
    // 5 s of recording: echo sees its end.
    let (g, sockets, run) = start(dir.path(), 625);
    let echoed = output(segflow(&sockets).args(["topic", "echo"]).arg(&g).args([
        "src.out",
        "--duration",
        "10",
    ]));
    let (stdout, stderr) = text(&echoed);
    assert!(echoed.status.success(), "{stderr}");
    assert_eq!(stdout.lines().last(), Some("end of stream"), "{stdout}");
    let row = stdout.lines().next().unwrap();
    assert!(
        row.starts_with("in  t=") && row.contains("  fx[N]="),
        "{row}"
    );
    drop(run);
}

#[test]
fn hz_measures_the_rate() {
    let dir = tempfile::tempdir().unwrap();
    let (g, sockets, run) = start(dir.path(), 2500);
    let measured = output(segflow(&sockets).args(["topic", "hz"]).arg(&g).args([
        "src.out",
        "--window",
        "1",
        "--duration",
        "3.2",
    ]));
    let (stdout, stderr) = text(&measured);
    assert!(measured.status.success(), "{stderr}");
    let lines: Vec<&str> = stdout.lines().collect();
    assert!(lines.len() >= 3, "{stdout}");
    // A whole window in the middle: 125 samples/s in 25 messages/s, 40 ms apart.
    let middle = lines[1];
    let field = |unit: &str| -> f64 {
        let before = middle.split(unit).next().unwrap();
        before.rsplit(' ').next().unwrap().parse().unwrap()
    };
    assert!((100.0..150.0).contains(&field(" samples/s")), "{middle}");
    assert!((20.0..30.0).contains(&field(" messages/s")), "{middle}");
    assert!(middle.contains("between messages 0.04"), "{middle}");
    drop(run);
}

#[test]
fn an_unknown_output_is_refused_with_the_graphs_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let g = graph(dir.path(), 10);
    let out = output(
        segflow(&dir.path().join("sockets"))
            .args(["topic", "echo"])
            .arg(&g)
            .arg("src.output"),
    );
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("the graph has no output `src.output`; its outputs are: src.out"),
        "{stderr}"
    );
}
