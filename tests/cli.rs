//! The `segflow` command as a user runs it.

use crate::support;

use std::process::{Command, Output};

use support::{ChildGuard, output, text};

#[test]
fn the_readme_run_command_works_and_says_where_the_output_went() {
    let dir = tempfile::tempdir().unwrap();
    let out_csv = dir.path().join("demo.csv");
    let out = output(
        crate::segflow()
            .args(["run", "graphs/demo.toml", "--set"])
            .arg(format!("sink.path={}", out_csv.display())),
    );
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(stderr.contains("graph `demo` finished in"), "{stderr}");
    assert!(
        stderr.contains(&format!(
            "sink: wrote {} rows to {}",
            support::demo_rows(),
            out_csv.display()
        )),
        "{stderr}"
    );
    let written = std::fs::read_to_string(&out_csv).unwrap();
    assert_eq!(written.lines().count(), support::demo_rows() + 1);
    assert!(written.starts_with("t,fx[N],fy[N],fz[N],mx[Nm],my[Nm],mz[Nm]\n"));
}

#[test]
fn set_overrides_parameters_and_json_reports() {
    let dir = tempfile::tempdir().unwrap();
    let run = |cutoff: &str, name: &str| {
        let path = dir.path().join(name);
        let out = output(
            crate::segflow()
                .args([
                    "run",
                    "graphs/demo.toml",
                    "--json",
                    "--set",
                    &format!("lpf.cutoff_hz={cutoff}"),
                    "--set",
                ])
                .arg(format!("sink.path={}", path.display())),
        );
        assert!(out.status.success(), "{:?}", text(&out));
        let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(report["edges"][0]["samples"], support::demo_rows());
        std::fs::read_to_string(path).unwrap()
    };
    let slow = run("0.5", "slow.csv");
    let fast = run("20", "fast.csv");
    assert_ne!(slow, fast, "the cutoff override must change the output");
}

#[test]
fn check_prints_the_plan_and_changes_nothing() {
    let out = output(crate::segflow().args(["check", "graphs/demo.toml"]));
    let (stdout, _) = text(&out);
    assert!(out.status.success());
    assert!(
        stdout.contains("graph `demo`: 3 nodes, 2 edges, 1 machine: OK"),
        "{stdout}"
    );
    assert!(
        stdout.contains("segflow/demo/ft/out  ft.out -> lpf.input"),
        "{stdout}"
    );
    let out = output(crate::segflow().args(["check", "graphs/demo.toml", "--json"]));
    let plan: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(plan["machines"][0]["name"], "default");
    assert_eq!(
        plan["machines"][0]["nodes"][1]["inputs"][0]["key"],
        "segflow/demo/ft/out"
    );
}

#[test]
fn a_bad_graph_is_refused_with_its_location_and_exit_code_2() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    let text_in = std::fs::read_to_string(support::workspace().join("graphs/demo.toml"))
        .unwrap()
        .replace("cutoff_hz", "cutof_hz");
    std::fs::write(&bad, text_in).unwrap();
    for cmd in ["run", "check", "graph"] {
        let out = output(crate::segflow().arg(cmd).arg(&bad));
        let (_, stderr) = text(&out);
        assert_eq!(out.status.code(), Some(2), "{cmd}: {stderr}");
        assert!(
            stderr.contains(&format!("{}:13:1", bad.display())),
            "{cmd}: {stderr}"
        );
        assert!(stderr.contains("did you mean `cutoff_hz`?"), "{stderr}");
    }
    let out = output(crate::segflow().args(["run", "graphs/demo.toml", "--set", "nodot=1"]));
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out).1.contains("--set expects NODE.PARAM=VALUE"));
    let out = output(crate::segflow().args(["run", "no/such/graph.toml"]));
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out)
            .1
            .contains("cannot read graph file no/such/graph.toml")
    );
}

/// A FIFO or a device named as a graph, a settings file or a recording is refused at once
/// (nothing blocks on it), and so is a CSV whose line never ends.
#[test]
fn fifos_devices_and_endless_lines_are_refused_without_hanging() {
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("pipe.toml");
    let made = Command::new("mkfifo").arg(&fifo).status().unwrap();
    assert!(made.success(), "mkfifo");
    let out = output(crate::segflow().arg("check").arg(&fifo));
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("it is a FIFO (named pipe), not a regular file"),
        "{stderr}"
    );
    let out =
        output(crate::segflow().args(["check", "graphs/demo.toml", "--set-file", "/dev/zero"]));
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("it is a device, not a regular file"),
        "{stderr}"
    );
    let out = output(
        crate::segflow()
            .arg("run")
            .arg("graphs/demo.toml")
            .arg("--set")
            .arg(format!("ft.path={}", fifo.display())),
    );
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("node `ft` (replay.csv) failed") && stderr.contains("a FIFO"),
        "{stderr}"
    );
    let endless = dir.path().join("endless.csv");
    let mut body = b"t,fx[N]\n0,".to_vec();
    body.resize(body.len() + (2 << 20), b'1');
    std::fs::write(&endless, body).unwrap();
    let out = output(
        crate::segflow()
            .arg("run")
            .arg("graphs/demo.toml")
            .arg("--set")
            .arg(format!("ft.path={}", endless.display())),
    );
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("line 2 is longer than 1 MiB"), "{stderr}");
}

#[test]
fn a_failing_run_exits_1_naming_the_node() {
    let out = output(crate::segflow().args([
        "run",
        "graphs/demo.toml",
        "--set",
        "ft.path=/nonexistent.csv",
    ]));
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("error: node `ft` (replay.csv) failed: cannot open /nonexistent.csv"),
        "{stderr}"
    );
}

#[test]
fn nodes_lists_and_describes_kinds() {
    let out = output(crate::segflow().arg("nodes"));
    let (stdout, _) = text(&out);
    for kind in [
        "replay.csv",
        "signal.lowpass",
        "sink.csv",
        "sink.jsonl",
        "sink.console",
    ] {
        assert!(stdout.contains(kind), "{kind} missing from {stdout}");
    }
    let out = output(crate::segflow().args(["nodes", "signal.lowpass"]));
    let (stdout, _) = text(&out);
    assert!(
        stdout.contains("input      samples          required"),
        "{stdout}"
    );
    assert!(
        stdout.contains("cutoff_hz (number; required, > 0)"),
        "{stdout}"
    );
    assert!(
        stdout.contains("initial (\"first_sample\" | \"zero\"; default \"first_sample\")"),
        "{stdout}"
    );
    let out = output(crate::segflow().args(["nodes", "signal.lowpas"]));
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out).1.contains("did you mean `signal.lowpass`?"));
}

#[test]
fn graph_draws_dot_and_mermaid() {
    let out = output(crate::segflow().args(["graph", "graphs/demo.toml"]));
    let (dot, _) = text(&out);
    assert!(dot.starts_with("digraph \"demo\" {"), "{dot}");
    assert!(
        dot.contains("\"ft\" -> \"lpf\" [label=\"out → input (samples)\"];"),
        "{dot}"
    );
    let out = output(crate::segflow().args(["graph", "graphs/demo.toml", "--format", "mermaid"]));
    let (mermaid, _) = text(&out);
    assert!(mermaid.starts_with("flowchart LR\n"), "{mermaid}");
    assert!(
        mermaid.contains("  lpf -->|out → input| sink\n"),
        "{mermaid}"
    );
}

#[test]
fn every_command_has_help() {
    for cmd in [
        vec!["--help"],
        vec!["run", "--help"],
        vec!["check", "--help"],
        vec!["nodes", "--help"],
        vec!["graph", "--help"],
        vec!["status", "--help"],
    ] {
        let out = output(crate::segflow().args(&cmd));
        assert!(out.status.success(), "{cmd:?}");
        assert!(text(&out).0.contains("Usage: segflow"), "{cmd:?}");
    }
    let out = output(crate::segflow().args(["run", "--help"]));
    assert!(text(&out).0.contains("--set <NODE.PARAM=VALUE>"));
}

/// Runs the demo at recorded pace, sends `signal` after 1.5 s, and checks that the run
/// drained, flushed everything it read and exited 0.
/// The demo graph replayed at recorded pace in batches of `batch` samples into `out_csv`,
/// sent `signal` after 1.5 s; what it printed when it ended.
fn paced_demo_stopped_by(signal: i32, batch: usize, out_csv: &std::path::Path) -> Output {
    let mut cmd = crate::segflow();
    cmd.args([
        "run",
        "graphs/demo.toml",
        "--set",
        "ft.pace=recorded",
        "--set",
    ])
    .arg(format!("ft.batch={batch}"))
    .arg("--set")
    .arg(format!("sink.path={}", out_csv.display()));
    let child = ChildGuard::spawn(&mut cmd);
    std::thread::sleep(std::time::Duration::from_millis(1500));
    // SAFETY: kill(2) on our own child's pid has no memory-safety preconditions.
    assert_eq!(unsafe { libc::kill(child.id() as i32, signal) }, 0);
    child.wait()
}

fn stops_cleanly_on(signal: i32, name: &str) {
    let dir = tempfile::tempdir().unwrap();
    let out_csv = dir.path().join("partial.csv");
    let out = paced_demo_stopped_by(signal, 8, &out_csv);
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(0), "{name}: {stderr}");
    assert!(
        stderr.contains(&format!("stopping on {name}: sources stopped")),
        "{stderr}"
    );
    assert!(
        stderr.contains("graph `demo` stopped in"),
        "{name}: {stderr}"
    );
    let rows = std::fs::read_to_string(&out_csv).unwrap().lines().count() - 1;
    // About 1.5 s of a 12 s recording at 125 Hz, all of it flushed.
    assert!((50..1000).contains(&rows), "{name}: {rows} rows");
    assert!(
        stderr.contains(&format!("wrote {rows} rows to")),
        "{name}: {stderr}"
    );
}

/// A replay at recorded pace holds a batch until its last sample is due; a stop while it
/// waits sends the samples that were due by then (before, the whole batch was lost).
#[test]
fn ctrl_c_sends_the_due_part_of_a_batch_waiting_for_its_time() {
    let dir = tempfile::tempdir().unwrap();
    let out_csv = dir.path().join("partial.csv");
    // 500 samples of 125 Hz: the first batch is due only 4 s after the start.
    let out = paced_demo_stopped_by(libc::SIGINT, 500, &out_csv);
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    let rows = std::fs::read_to_string(&out_csv).unwrap().lines().count() - 1;
    // Up to 1.5 s of the recording, not the whole 4 s batch, and not nothing.
    assert!((20..=190).contains(&rows), "{rows} rows: {stderr}");
    assert!(
        stderr.contains(&format!("ft: sent {rows} samples")),
        "{stderr}"
    );
}

#[test]
fn ctrl_c_stops_the_sources_flushes_the_sinks_and_exits_0() {
    stops_cleanly_on(libc::SIGINT, "Ctrl-C");
}

#[test]
fn sigterm_and_sighup_stop_a_run_as_ctrl_c_does() {
    stops_cleanly_on(libc::SIGTERM, "SIGTERM");
    stops_cleanly_on(libc::SIGHUP, "SIGHUP");
}

#[test]
fn set_file_applies_a_settings_file_before_set() {
    let dir = tempfile::tempdir().unwrap();
    let settings = dir.path().join("best.toml");
    let check = |file_text: &str, extra: &[&str]| {
        std::fs::write(&settings, file_text).unwrap();
        output(
            crate::segflow()
                .args(["check", "graphs/demo.toml", "--json", "--set-file"])
                .arg(&settings)
                .args(extra),
        )
    };
    let cutoff = |out: &std::process::Output| {
        assert!(out.status.success(), "{:?}", text(out));
        let plan: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        plan["machines"][0]["nodes"][1]["params"]["cutoff_hz"].clone()
    };
    assert_eq!(cutoff(&check("[lpf]\ncutoff_hz = 2.5\n", &[])), 2.5);
    assert_eq!(
        cutoff(&check(
            "[lpf]\ncutoff_hz = 2.5\n",
            &["--set", "lpf.cutoff_hz=3.0"]
        )),
        3.0,
        "--set wins over the file"
    );

    let refused = |file_text: &str, fragments: &[&str]| {
        let out = check(file_text, &[]);
        let (_, stderr) = text(&out);
        assert_eq!(out.status.code(), Some(2), "{stderr}");
        for f in fragments {
            assert!(stderr.contains(f), "`{f}` missing from:\n{stderr}");
        }
    };
    let name = settings.display().to_string();
    refused(
        "lpf = 3\n",
        &[&name, "`lpf` must be a `[lpf]` table of PARAM = VALUE"],
    );
    refused("[lpf\n", &["settings file", &name]);
    refused(
        "[lfp]\ncutoff_hz = 2.5\n",
        &[
            &format!("--set-file {name} names node `lfp`"),
            "did you mean `lpf`?",
        ],
    );
    refused(
        "[lpf]\ncutoff_hz = \"fast\"\n",
        &[&format!("--set-file {name} lpf.cutoff_hz"), "expected f64"],
    );
    let out = output(crate::segflow().args([
        "check",
        "graphs/demo.toml",
        "--set-file",
        "no/such/best.toml",
    ]));
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out)
            .1
            .contains("cannot read the settings file no/such/best.toml")
    );
}

#[test]
fn unset_and_kind_swaps_on_the_command_line() {
    for command in ["run", "check", "graph", "eval", "tune"] {
        let out = output(crate::segflow().args([command, "--help"]));
        assert!(
            text(&out).0.contains("--unset <NODE.PARAM>"),
            "{command} --help"
        );
    }
    let check = |args: &[&str]| {
        output(
            crate::segflow()
                .args(["check", "graphs/changepoint/bocpd.toml"])
                .args(args),
        )
    };
    let out = check(&["--unset", "detector.standardize"]);
    assert!(out.status.success(), "{:?}", text(&out));
    assert!(
        !text(&out).0.contains("standardize"),
        "removed from the plan: {}",
        text(&out).0
    );
    let out = check(&["--unset", "detector.standardise"]);
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("--unset names `standardise` of node `detector`")
            && stderr.contains("did you mean `standardize`?"),
        "{stderr}"
    );
    let out = check(&["--unset", "detector"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out).1.contains("--unset expects NODE.PARAM"));

    // BOCPD's graph, with two settings of its own, as Fearnhead's: refused with the --unsets
    // that make it valid, which do.
    let dir = tempfile::tempdir().unwrap();
    let graph = dir.path().join("bocpd.toml");
    let bocpd = std::fs::read_to_string(support::workspace().join("graphs/changepoint/bocpd.toml"))
        .unwrap()
        .replace(
            "standardize = true",
            "standardize = true\nrule = \"half_drop\"\nlag_s = 0.05",
        );
    std::fs::write(&graph, bocpd).unwrap();
    let check = |args: &[&str]| output(crate::segflow().arg("check").arg(&graph).args(args));
    assert!(check(&[]).status.success());
    let swap = ["--set", "detector.kind=changepoint.fearnhead"];
    let out = check(&swap);
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("leaves parameters `lag_s`, `rule` of changepoint.bocpd"),
        "{stderr}"
    );
    let help = stderr
        .lines()
        .find_map(|l| l.trim().strip_prefix("= help: add "))
        .unwrap_or_else(|| panic!("no help line in:\n{stderr}"));
    assert_eq!(help, "--unset detector.lag_s --unset detector.rule");
    let unsets: Vec<&str> = help.split_whitespace().collect();
    let out = check(&[&swap[..], &unsets].concat());
    assert!(out.status.success(), "{help}: {:?}", text(&out));
    assert!(text(&out).0.contains("detector (changepoint.fearnhead)"));
}

/// What `cmd` writes to stderr when stderr is a terminal (a pseudo-terminal the test reads),
/// with stdout captured apart.
fn stderr_on_a_terminal(cmd: &mut Command) -> (std::process::ExitStatus, String) {
    use std::io::Read as _;
    use std::os::fd::FromRawFd as _;
    let (mut master, mut slave) = (0, 0);
    // SAFETY: openpty writes two descriptors into the integers it is given.
    let made = unsafe {
        libc::openpty(
            &mut master,
            &mut slave,
            std::ptr::null_mut(),
            std::ptr::null(),
            std::ptr::null(),
        )
    };
    assert_eq!(made, 0, "no pseudo-terminal");
    // SAFETY: both descriptors were just opened and are owned here.
    let (mut terminal, child_end) = unsafe {
        (
            std::fs::File::from_raw_fd(master),
            std::fs::File::from_raw_fd(slave),
        )
    };
    let child = cmd
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(child_end)
        .spawn()
        .expect("the command starts");
    // The child holds the terminal's other end now; ours closes with `cmd`'s copy.
    drop(std::mem::replace(cmd, Command::new("true")));
    let reader = std::thread::spawn(move || {
        let mut seen = Vec::new();
        // Ends with EIO once the child has closed its end.
        let _ = terminal.read_to_end(&mut seen);
        String::from_utf8_lossy(&seen).into_owned()
    });
    let done = child
        .wait_with_output()
        .expect("the child can be waited for");
    (done.status, reader.join().unwrap())
}

#[test]
fn a_long_run_draws_progress_on_a_terminal_and_none_into_a_log_file() {
    let dir = tempfile::tempdir().unwrap();
    // 3 s of a trial at its own pace: the bar is redrawn every 200 ms.
    let run = |c: &mut Command| {
        c.args([
            "run",
            "graphs/sugawara/bocpd_ft.toml",
            "--set",
            "source.pace=recorded",
            "--set",
            "source.path=data/demo/peg_in_hole/trial01",
            "--set",
        ])
        .arg(format!("sink.path={}", dir.path().join("cp.csv").display()));
    };
    let mut on_terminal = crate::segflow();
    run(&mut on_terminal);
    let (status, seen) = stderr_on_a_terminal(&mut on_terminal);
    assert!(status.success(), "{seen}");
    assert!(seen.contains("samples read"), "{seen}");
    // The bar moves: several different percentages are drawn before the summary.
    let percents: std::collections::BTreeSet<&str> = seen
        .split(|c: char| c.is_whitespace() || c == '\r')
        .filter(|w| w.ends_with('%') && w.len() > 1)
        .collect();
    assert!(percents.len() >= 3, "{percents:?} in {seen}");
    assert!(seen.contains("graph `bocpd-ft` finished in"), "{seen}");
    // Into a file: the summary alone, without a carriage return or an escape sequence.
    let mut into_file = crate::segflow();
    run(&mut into_file);
    let logged = output(&mut into_file);
    let (_, stderr) = text(&logged);
    assert!(logged.status.success(), "{stderr}");
    assert!(
        stderr.starts_with("graph `bocpd-ft` finished in"),
        "{stderr}"
    );
    assert!(!stderr.contains(['\r', '\x1b']), "{stderr:?}");
}

#[test]
fn stats_and_simulate_write_no_counters_into_a_log_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = output(
        crate::segflow()
            .args([
                "simulate",
                "peg_in_hole",
                "--trials",
                "2",
                "--seed",
                "3",
                "--out",
            ])
            .arg(dir.path()),
    );
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.contains("wrote 2 peg_in_hole trial(s)"), "{stdout}");
    assert!(!stderr.contains(['\r', '\x1b']), "{stderr:?}");
    let out = output(
        crate::segflow()
            .arg("stats")
            .arg(dir.path())
            .args(["--streams", "ft"]),
    );
    let (_, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    assert!(!stderr.contains(['\r', '\x1b']), "{stderr:?}");
    // On a terminal the counter is drawn, and cleared at the end.
    let (status, seen) = stderr_on_a_terminal(
        crate::segflow()
            .args([
                "simulate",
                "peg_in_hole",
                "--trials",
                "3",
                "--seed",
                "3",
                "--overwrite",
                "--out",
            ])
            .arg(dir.path()),
    );
    assert!(status.success(), "{seen}");
    assert!(seen.contains("peg_in_hole trials"), "{seen:?}");
}
