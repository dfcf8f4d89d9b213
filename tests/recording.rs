//! Recording and replay: `sink.mcap`, `replay.mcap`, `segflow record` and `segflow recover`,
//! and what other MCAP readers (the Python `mcap` package) see in a recording.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use crate::support::{self, ChildGuard, output, text};

/// Runs `segflow ARGS` and insists it succeeds; its stdout and stderr.
fn segflow_ok(args: &[&str]) -> (String, String) {
    let out = output(crate::segflow().args(args));
    let (stdout, stderr) = text(&out);
    assert!(
        out.status.success(),
        "segflow {args:?}:\n{stdout}\n{stderr}"
    );
    (stdout, stderr)
}

fn arg(path: &Path) -> &str {
    path.to_str().expect("temporary paths are UTF-8")
}

/// A simulated peg-in-hole trial through a derivative and BOCPD, change points to `cp`.
fn detector_graph(dir: &Path, source: &str, ft: &str, cp: &Path) -> PathBuf {
    let path = dir.join(format!(
        "detect-{}.toml",
        cp.file_stem().unwrap().to_string_lossy()
    ));
    let text = format!(
        r#"
[graph]
name = "detect"

{source}

[nodes.derivative]
kind = "signal.derivative"
input = "{ft}"

[nodes.detector]
kind = "changepoint.bocpd"
input = "derivative.out"
model = "normal_gamma"
segment_s = 0.8
standardize = true

[nodes.sink]
kind = "sink.csv"
path = "{}"
input = "detector.out"
"#,
        cp.display()
    );
    std::fs::write(&path, text).unwrap();
    path
}

const SIM_SOURCE: &str = r#"[nodes.source]
kind = "sim.peg_in_hole"
seed = 3"#;

fn replay_source(mcap: &Path) -> String {
    format!(
        "[nodes.rec]\nkind = \"replay.mcap\"\npath = \"{}\"",
        mcap.display()
    )
}

/// A graph that plays `edge` of recording `mcap` into a CSV file `csv`.
fn replay_to_csv(dir: &Path, mcap: &Path, edge: &str, csv: &Path) -> String {
    let graph = dir.join(format!(
        "to-{}.toml",
        csv.file_stem().unwrap().to_string_lossy()
    ));
    std::fs::write(
        &graph,
        format!(
            "{}\n\n[nodes.sink]\nkind = \"sink.csv\"\npath = \"{}\"\ninput = \"rec.{edge}\"\n",
            replay_source(mcap),
            csv.display()
        ),
    )
    .unwrap();
    let (_, stderr) = segflow_ok(&["run", arg(&graph)]);
    stderr
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn a_recording_replayed_through_the_detector_gives_the_live_change_points_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let (live_cp, rec) = (dir.path().join("live.csv"), dir.path().join("run.mcap"));
    let live = detector_graph(dir.path(), SIM_SOURCE, "source.ft", &live_cp);
    let (_, stderr) = segflow_ok(&["record", arg(&live), "--out", arg(&rec)]);
    assert!(
        stderr.contains("record: wrote")
            && stderr.contains(&format!("4 topics to {}", rec.display())),
        "{stderr}"
    );
    let live_points = read(&live_cp);
    assert!(
        live_points.lines().count() > 2,
        "the detector must find change points: {live_points}"
    );
    // The raw stream replayed through the same derivative and detector, twice.
    for run in ["replay1", "replay2"] {
        let cp = dir.path().join(format!("{run}.csv"));
        let replay = detector_graph(dir.path(), &replay_source(&rec), "rec.source.ft", &cp);
        segflow_ok(&["run", arg(&replay)]);
        assert_eq!(read(&cp), live_points, "{run}");
    }
    // The recorded change points are the live ones too.
    let recorded = dir.path().join("recorded.csv");
    replay_to_csv(dir.path(), &rec, "detector.out", &recorded);
    assert_eq!(read(&recorded), live_points);
}

#[test]
fn every_message_kind_comes_back_as_it_went_in_gaps_segments_and_batches_included() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("dataset.mcap");
    // Two trials on one clock: a gap between them on every stream, each trial's span a
    // segment; a JSON line per sample and event, with its sequence number, per edge.
    let graph = |source: &str, prefix: &str, name: &str| {
        let path = dir.path().join(format!("{name}.toml"));
        let jsonl = |edge: &str| dir.path().join(format!("{name}-{edge}.jsonl"));
        std::fs::write(
            &path,
            format!(
                r#"{source}

[nodes.ft]
kind = "sink.jsonl"
path = "{}"
inputs = ["{prefix}ft"]

[nodes.trials]
kind = "sink.jsonl"
path = "{}"
inputs = ["{prefix}trials"]
"#,
                jsonl("ft").display(),
                jsonl("trials").display()
            ),
        )
        .unwrap();
        (path, jsonl("ft"), jsonl("trials"))
    };
    let dataset = format!(
        "[nodes.source]\nkind = \"replay.dataset\"\npath = \"{}\"\nstreams = [\"ft\"]\ntrials = [\"trial01\", \"trial02\"]\nbatch = 50",
        support::workspace().join("data/demo/peg_in_hole").display()
    );
    let (live, live_ft, live_trials) = graph(&dataset, "source.", "live");
    segflow_ok(&["record", arg(&live), "--out", arg(&rec)]);
    let (replay, replay_ft, replay_trials) = graph(&replay_source(&rec), "rec.source.", "replay");
    segflow_ok(&["run", arg(&replay)]);
    let ft = read(&live_ft);
    assert!(ft.contains("\"type\":\"gap\""), "a gap between the trials");
    assert_eq!(read(&replay_ft), ft);
    let trials = read(&live_trials);
    assert_eq!(trials.matches("\"type\":\"segment\"").count(), 2);
    assert_eq!(read(&replay_trials), trials);
}

#[test]
fn record_refuses_an_edge_the_graph_does_not_have_and_says_which_it_has() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("x.mcap");
    for (edges, says) in [
        (
            "lpf.outt",
            "names output `outt` of node `lpf`, which has only `out`; did you mean `lpf.out`?",
        ),
        (
            "lfp.out",
            "names node `lfp`, which the graph does not have; did you mean `lpf.out`?",
        ),
        ("sink.out", "which has no outputs (a sink)"),
        ("ft.out,ft.out", "names `ft.out` twice"),
    ] {
        let out = output(crate::segflow().args([
            "record",
            "graphs/demo.toml",
            "--out",
            arg(&rec),
            "--edges",
            edges,
        ]));
        let (_, stderr) = text(&out);
        assert_eq!(out.status.code(), Some(2), "{edges}: {stderr}");
        assert!(stderr.contains(says), "{edges}: {stderr}");
        if !edges.contains(',') {
            assert!(
                stderr.contains("the graph's edges: ft.out, lpf.out"),
                "{stderr}"
            );
        }
    }
    assert!(!rec.exists() && !dir.path().join("x.mcap.partial").exists());
}

#[test]
fn record_takes_only_the_chosen_edges() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("lpf.mcap");
    let (_, stderr) = segflow_ok(&[
        "record",
        "graphs/demo.toml",
        "--out",
        arg(&rec),
        "--edges",
        "lpf.out",
        "--set",
        &format!("sink.path={}", dir.path().join("demo.csv").display()),
    ]);
    assert!(stderr.contains("on 1 topics to"), "{stderr}");
    let (stdout, _) = segflow_ok(&["check", arg(&replay_graph_file(dir.path(), &rec))]);
    assert!(stdout.contains("rec.lpf.out"), "{stdout}");
    assert!(!stdout.contains("rec.ft.out"), "{stdout}");
}

/// A graph that plays every sample edge of `mcap` into sink.console (for `check`).
fn replay_graph_file(dir: &Path, mcap: &Path) -> PathBuf {
    let path = dir.join("replay-check.toml");
    std::fs::write(
        &path,
        format!(
            "{}\n\n[nodes.sink]\nkind = \"sink.console\"\ninputs = [\"rec.lpf.out\"]\n",
            replay_source(mcap)
        ),
    )
    .unwrap();
    path
}

/// `segflow record` of the demo at recorded pace (6 s), the raw stream only.
fn paced_recording(rec: &Path, csv: &Path) -> ChildGuard {
    ChildGuard::spawn(crate::segflow().args([
        "record",
        "graphs/demo.toml",
        "--out",
        arg(rec),
        "--edges",
        "ft.out",
        "--set",
        "ft.pace=recorded",
        "--set",
        "ft.batch=8",
        "--set",
        &format!("sink.path={}", csv.display()),
    ]))
}

/// Waits until `path` holds at least `bytes`.
fn wait_for_bytes(path: &Path, bytes: u64) {
    let started = Instant::now();
    while std::fs::metadata(path).map_or(0, |m| m.len()) < bytes {
        assert!(
            started.elapsed() < Duration::from_secs(20),
            "{} never grew to {bytes} bytes",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The demo's rows as `replay.csv` reads them and sink.csv writes them (the reference).
fn demo_rows_as_csv(dir: &Path) -> Vec<String> {
    let csv = dir.join("reference.csv");
    let graph = dir.join("reference.toml");
    std::fs::write(
        &graph,
        format!(
            "[nodes.ft]\nkind = \"replay.csv\"\npath = \"{}\"\n\n[nodes.sink]\nkind = \"sink.csv\"\npath = \"{}\"\ninput = \"ft.out\"\n",
            support::workspace()
                .join("data/demo/peg_in_hole/trial01/ft.csv")
                .display(),
            csv.display()
        ),
    )
    .unwrap();
    segflow_ok(&["run", arg(&graph)]);
    read(&csv).lines().map(str::to_owned).collect()
}

#[test]
fn sigterm_during_a_recording_leaves_a_complete_file() {
    let dir = tempfile::tempdir().unwrap();
    let (rec, csv) = (dir.path().join("run.mcap"), dir.path().join("demo.csv"));
    let child = paced_recording(&rec, &csv);
    wait_for_bytes(&dir.path().join("run.mcap.partial"), 2000);
    // SAFETY: kill(2) on our own child's pid has no memory-safety preconditions.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGTERM) }, 0);
    let out = child.wait();
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    // Complete (summary, footer): replay.mcap opens it, and it holds what was sent.
    let rows = dir.path().join("rows.csv");
    replay_to_csv(dir.path(), &rec, "ft.out", &rows);
    let rows = read(&rows).lines().count() - 1;
    assert!(
        stderr.contains(&format!("ft: sent {rows} samples")) && rows > 0,
        "{rows} rows: {stderr}"
    );
    assert!(rows < support::demo_rows(), "stopped early: {rows} rows");
}

#[test]
fn a_recording_killed_with_sigkill_is_recovered_up_to_its_last_flushed_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let (rec, csv) = (dir.path().join("run.mcap"), dir.path().join("demo.csv"));
    let partial = dir.path().join("run.mcap.partial");
    let child = paced_recording(&rec, &csv);
    // Chunks are flushed once a second: wait for the second one.
    wait_for_bytes(&partial, 2000);
    std::thread::sleep(Duration::from_millis(1500));
    // SAFETY: kill(2) on our own child's pid has no memory-safety preconditions.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGKILL) }, 0);
    child.wait();
    assert!(!rec.exists(), "a killed recorder renames nothing");
    // replay.mcap refuses the cut file and says what to do.
    let graph = dir.path().join("cut.toml");
    std::fs::write(
        &graph,
        format!(
            "{}\n\n[nodes.sink]\nkind = \"sink.console\"\ninputs = [\"rec.ft.out\"]\n",
            replay_source(&partial)
        ),
    )
    .unwrap();
    let out = output(crate::segflow().args(["check", arg(&graph)]));
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("has no summary: its recording was cut short")
            && stderr.contains("segflow recover"),
        "{stderr}"
    );
    let fixed = dir.path().join("fixed.mcap");
    let (stdout, _) = segflow_ok(&["recover", arg(&partial), "--out", arg(&fixed)]);
    assert!(stdout.starts_with("recovered "), "{stdout}");
    let messages: usize = stdout["recovered ".len()..]
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(messages > 0, "{stdout}");
    let rows = dir.path().join("rows.csv");
    replay_to_csv(dir.path(), &fixed, "ft.out", &rows);
    let rows: Vec<String> = read(&rows).lines().map(str::to_owned).collect();
    assert_eq!(rows.len() - 1, messages, "one message per sample");
    let reference = demo_rows_as_csv(dir.path());
    assert!(rows.len() < reference.len(), "killed early");
    assert_eq!(
        rows[..],
        reference[..rows.len()],
        "a prefix of the recording"
    );
}

#[test]
fn a_truncated_recording_is_recovered_up_to_the_cut() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("full.mcap");
    // Small chunks, as a long recording has many.
    let graph = dir.path().join("small-chunks.toml");
    std::fs::write(
        &graph,
        format!(
            "[nodes.ft]\nkind = \"replay.csv\"\npath = \"{}\"\n\n[nodes.rec]\nkind = \"sink.mcap\"\npath = \"{}\"\nchunk_kib = 8\ntopics = [\"ft.out\"]\ninputs = [\"ft.out\"]\n",
            support::workspace()
                .join("data/demo/peg_in_hole/trial01/ft.csv")
                .display(),
            rec.display()
        ),
    )
    .unwrap();
    segflow_ok(&["run", arg(&graph)]);
    // Cut through the middle of the file, as a killed recorder leaves it.
    let bytes = std::fs::read(&rec).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let fixed = dir.path().join("fixed.mcap");
    let (stdout, _) = segflow_ok(&["recover", arg(&cut), "--out", arg(&fixed)]);
    assert!(stdout.contains("the rest is unreadable"), "{stdout}");
    // A reader that does not seek gets the same messages from the cut file itself.
    let counted = output(
        Command::new(python_with_mcap())
            .arg(support::workspace().join("tests/fixtures/recording/count_messages.py"))
            .arg(&cut),
    );
    let (count, stderr) = text(&counted);
    assert!(counted.status.success(), "{stderr}");
    assert!(
        stdout.starts_with(&format!("recovered {} messages", count.trim())),
        "{stdout} / python: {count} {stderr}"
    );
    // What it recovered reads back and is a prefix of the recorded stream.
    let full_rows = dir.path().join("full-rows.csv");
    replay_to_csv(dir.path(), &rec, "ft.out", &full_rows);
    let fixed_rows = dir.path().join("fixed-rows.csv");
    replay_to_csv(dir.path(), &fixed, "ft.out", &fixed_rows);
    let (full, fixed) = (read(&full_rows), read(&fixed_rows));
    let recovered = fixed.lines().count();
    assert!(recovered > 100, "{stdout}: {recovered} rows");
    assert!(recovered < full.lines().count(), "{stdout}");
    assert!(full.starts_with(&fixed), "a prefix");
}

#[test]
fn a_failed_run_keeps_the_previous_recording_and_leaves_a_complete_partial_file() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.csv");
    let mut text_csv = String::from("t,x\n");
    for i in 0..300 {
        text_csv.push_str(&format!("{},{}\n", i as f64 * 0.01, i));
    }
    text_csv.push_str("3.0,oops\n");
    std::fs::write(&bad, text_csv).unwrap();
    let graph = dir.path().join("bad.toml");
    std::fs::write(
        &graph,
        format!(
            "[nodes.source]\nkind = \"replay.csv\"\npath = \"{}\"\nbatch = 10\n\n[nodes.sink]\nkind = \"sink.console\"\ninputs = [\"source.out\"]\n",
            bad.display()
        ),
    )
    .unwrap();
    let rec = dir.path().join("run.mcap");
    std::fs::write(&rec, "the previous recording").unwrap();
    let out = output(crate::segflow().args(["record", arg(&graph), "--out", arg(&rec)]));
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("run.mcap is as it was: the run failed"),
        "{stderr}"
    );
    assert_eq!(read(&rec), "the previous recording");
    // The partial file is complete: replay.mcap reads its summary and all 300 samples.
    let rows = dir.path().join("rows.csv");
    replay_to_csv(
        dir.path(),
        &dir.path().join("run.mcap.partial"),
        "source.out",
        &rows,
    );
    assert_eq!(read(&rows).lines().count() - 1, 300);
}

#[test]
fn replay_mcap_refuses_a_file_that_is_not_a_recording_with_its_name() {
    let dir = tempfile::tempdir().unwrap();
    let not = dir.path().join("not.mcap");
    std::fs::write(&not, "t,x\n0,1\n").unwrap();
    let graph = dir.path().join("g.toml");
    std::fs::write(
        &graph,
        format!(
            "{}\n\n[nodes.sink]\nkind = \"sink.console\"\ninputs = [\"rec.x.out\"]\n",
            replay_source(&not)
        ),
    )
    .unwrap();
    let out = output(crate::segflow().args(["check", arg(&graph)]));
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("node `rec` (replay.mcap): parameter `path`")
            && stderr.contains(&format!("{} is not an MCAP file", not.display())),
        "{stderr}"
    );
}

/// The pinned Python `mcap` reader, in the tests' virtual environment.
fn python_with_mcap() -> PathBuf {
    support::python_venv_with(
        "mcap",
        &support::workspace().join("tests/fixtures/recording/requirements.txt"),
    )
    .join("python3")
}

#[test]
fn the_python_mcap_package_reads_the_channels_counts_values_and_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("demo.mcap");
    let csv = dir.path().join("demo.csv");
    segflow_ok(&[
        "record",
        "graphs/demo.toml",
        "--out",
        arg(&rec),
        "--set",
        "lpf.cutoff_hz=4",
        "--set",
        &format!("sink.path={}", csv.display()),
    ]);
    let out: Output = output(
        Command::new(python_with_mcap())
            .arg(support::workspace().join("tests/fixtures/recording/read_mcap.py"))
            .arg(&rec),
    );
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let rows = support::demo_rows();
    for topic in ["ft.out", "lpf.out"] {
        let channel = &report["channels"][topic];
        assert_eq!(channel["count"], rows, "{topic}");
        assert_eq!(channel["message_encoding"], "json");
        assert_eq!(channel["schema_encoding"], "jsonschema");
        assert_eq!(channel["metadata"]["segflow.kind"], "samples");
        let units: serde_json::Value =
            serde_json::from_str(channel["metadata"]["segflow.channels"].as_str().unwrap())
                .unwrap();
        assert_eq!(units[0], serde_json::json!({"name": "fx", "unit": "N"}));
        assert_eq!(channel["schema_fields"][0], "t");
        assert_eq!(channel["schema_fields"][1], "fx");
    }
    // The low-passed values are those sink.csv wrote, row by row, and logged at their times.
    let written = read(&csv);
    let csv_rows: Vec<Vec<f64>> = written
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    let messages = report["channels"]["lpf.out"]["messages"]
        .as_array()
        .unwrap();
    assert_eq!(messages.len(), csv_rows.len());
    for (m, row) in messages.iter().zip(&csv_rows) {
        assert_eq!(
            m["log_time"].as_u64().unwrap(),
            (row[0] * 1e9).round() as u64
        );
        assert_eq!(m["data"]["t"].as_f64().unwrap(), row[0]);
        assert_eq!(m["data"]["fx"].as_f64().unwrap(), row[1]);
        assert_eq!(m["data"]["mz"].as_f64().unwrap(), row[6]);
    }
    let metadata = &report["metadata"];
    assert_eq!(metadata["segflow.edges"]["lpf.out"], "samples");
    assert_eq!(metadata["segflow.settings"]["lpf.cutoff_hz"], "4");
    assert_eq!(
        metadata["segflow.graph"]["text"].as_str().unwrap(),
        read(&support::workspace().join("graphs/demo.toml"))
    );
    assert_eq!(metadata["segflow.graph"]["file"], "graphs/demo.toml");
}

/// Plays `wav` into a CSV file; that file's text.
fn wav_as_csv(dir: &Path, wav: &Path, name: &str) -> String {
    let csv = dir.join(format!("{name}.csv"));
    let graph = dir.join(format!("{name}.toml"));
    std::fs::write(
        &graph,
        format!(
            "[nodes.audio]\nkind = \"replay.wav\"\npath = \"{}\"\nstart_s = 0.0\n\n[nodes.sink]\nkind = \"sink.csv\"\npath = \"{}\"\ninput = \"audio.out\"\n",
            wav.display(),
            csv.display()
        ),
    )
    .unwrap();
    segflow_ok(&["run", arg(&graph)]);
    read(&csv)
}

#[test]
fn sink_wav_writes_an_audio_stream_that_replay_wav_reads_back_unchanged() {
    let dir = tempfile::tempdir().unwrap();
    let original = support::workspace().join("data/demo/bimanual_bottle/trial01/audio.wav");
    let copy = dir.path().join("copy.wav");
    let graph = dir.path().join("copy.toml");
    std::fs::write(
        &graph,
        format!(
            "[nodes.audio]\nkind = \"replay.wav\"\npath = \"{}\"\nbatch = 333\n\n[nodes.sink]\nkind = \"sink.wav\"\npath = \"{}\"\ninput = \"audio.out\"\n",
            original.display(),
            copy.display()
        ),
    )
    .unwrap();
    let (_, stderr) = segflow_ok(&["run", arg(&graph)]);
    let spec = hound::WavReader::open(&original).unwrap().spec();
    assert!(
        stderr.contains(&format!(
            "channels at {} Hz, the first at t = 0 s, to {}",
            spec.sample_rate,
            copy.display()
        )),
        "{stderr}"
    );
    assert_eq!(
        hound::WavReader::open(&copy).unwrap().spec().sample_rate,
        spec.sample_rate
    );
    assert_eq!(
        wav_as_csv(dir.path(), &copy, "copy"),
        wav_as_csv(dir.path(), &original, "original")
    );
}

#[test]
fn sink_wav_refuses_a_stream_that_is_not_uniform() {
    let dir = tempfile::tempdir().unwrap();
    let uneven = dir.path().join("uneven.csv");
    let mut rows = String::from("t,x\n");
    for i in 0..50 {
        // One sample missing at 0.030 s.
        if i != 30 {
            rows.push_str(&format!("{},{}\n", i as f64 / 1000.0, i));
        }
    }
    std::fs::write(&uneven, rows).unwrap();
    let wav = dir.path().join("x.wav");
    let graph = dir.path().join("uneven.toml");
    std::fs::write(
        &graph,
        format!(
            "[nodes.source]\nkind = \"replay.csv\"\npath = \"{}\"\n\n[nodes.sink]\nkind = \"sink.wav\"\npath = \"{}\"\ninput = \"source.out\"\n",
            uneven.display(),
            wav.display()
        ),
    )
    .unwrap();
    let out = output(crate::segflow().args(["run", arg(&graph)]));
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("the stream is not uniform: sample 30 at t = 0.031 s")
            && stderr.contains("put stream.align before sink.wav"),
        "{stderr}"
    );
    assert!(!wav.exists());
}

#[test]
fn sink_csv_marks_gaps_in_a_side_file_and_its_table_still_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let run = |gaps: &str| {
        let csv = dir.path().join(format!("ft-{gaps}.csv"));
        let graph = dir.path().join(format!("gaps-{gaps}.toml"));
        std::fs::write(
            &graph,
            format!(
                "[nodes.source]\nkind = \"replay.dataset\"\npath = \"{}\"\nstreams = [\"ft\"]\ntrials = [\"trial01\", \"trial02\"]\n\n[nodes.sink]\nkind = \"sink.csv\"\npath = \"{}\"\ninput = \"source.ft\"\ngaps = \"{gaps}\"\n",
                support::workspace().join("data/demo/peg_in_hole").display(),
                csv.display()
            ),
        )
        .unwrap();
        let (_, stderr) = segflow_ok(&["run", arg(&graph)]);
        (csv, stderr)
    };
    let (counted, stderr) = run("count");
    assert!(stderr.contains("(1 gaps not representable)"), "{stderr}");
    let (marked, stderr) = run("file");
    let side = dir.path().join("ft-file.csv.gaps.csv");
    assert!(
        stderr.contains(&format!("and 1 gaps to {}", side.display())),
        "{stderr}"
    );
    // The table is the same either way, and replay.csv (the reader eval and report share)
    // reads it.
    assert_eq!(read(&marked), read(&counted));
    let back = dir.path().join("back.csv");
    let graph = dir.path().join("back.toml");
    std::fs::write(
        &graph,
        format!(
            "[nodes.source]\nkind = \"replay.csv\"\npath = \"{}\"\n\n[nodes.sink]\nkind = \"sink.csv\"\npath = \"{}\"\ninput = \"source.out\"\n",
            marked.display(),
            back.display()
        ),
    )
    .unwrap();
    segflow_ok(&["run", arg(&graph)]);
    assert_eq!(read(&back), read(&marked));
    // One gap between the two trials: it starts at the last sample of the first trial.
    let gaps = read(&side);
    let lines: Vec<&str> = gaps.lines().collect();
    assert_eq!(lines.len(), 2, "{gaps}");
    assert_eq!(lines[0], "from,to,reason");
    let table = read(&marked);
    let first_trial_rows = read(&support::workspace().join("data/demo/peg_in_hole/trial01/ft.csv"))
        .lines()
        .count()
        - 1;
    let last_of_first = table.lines().nth(first_trial_rows).unwrap();
    let first_of_second = table.lines().nth(first_trial_rows + 1).unwrap();
    let fields: Vec<&str> = lines[1].splitn(3, ',').collect();
    assert_eq!(fields[0], last_of_first.split(',').next().unwrap());
    assert_eq!(fields[1], first_of_second.split(',').next().unwrap());
    assert!(!fields[2].is_empty());
}
