//! The simulator and the dataset format end to end: `segflow simulate` writes every task as
//! trial folders that load back with their labels, the `sim.*` sources play the same trial
//! the command writes, `replay.trial` plays a folder's streams in time order on ports named
//! after them; bad input is refused with a clear message.

mod support;

use std::path::Path;
use std::process::Command;

use segflow::message::Body;
use segflow::{Flow, Message};
use segflow_nodes::dataset::Trial;
use support::{output, text};

fn segflow(args: &[&str]) -> (bool, String, String) {
    let out = output(Command::new(env!("CARGO_BIN_EXE_segflow")).args(args));
    let (stdout, stderr) = text(&out);
    (out.status.success(), stdout, stderr)
}

fn simulate(task: &str, trials: &str, out: &Path) {
    let (ok, stdout, stderr) = segflow(&[
        "simulate",
        task,
        "--trials",
        trials,
        "--seed",
        "4",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{stdout}\n{stderr}");
    assert!(
        stdout.contains(&format!("wrote {trials} {task} trial(s)")),
        "{stdout}"
    );
}

/// Every message a source sends, in order.
fn play(kind: &str, params: &str) -> (Vec<Message>, Vec<usize>) {
    let (mut node, mut out) = support::started_node(kind, params, &[]).unwrap();
    let ports = segflow_nodes::registry()
        .get(kind)
        .unwrap()
        .outputs_for(&toml::from_str(params).unwrap())
        .unwrap()
        .len();
    let mut messages = Vec::new();
    let mut ports_of = Vec::new();
    loop {
        let flow = node.produce(&mut out).unwrap();
        for port in 0..ports {
            for m in out.take(port) {
                messages.push(m);
                ports_of.push(port);
            }
        }
        if flow == Flow::Finished {
            break;
        }
    }
    (messages, ports_of)
}

fn first_time(m: &Message) -> i64 {
    match &m.body {
        Body::Samples(s) => s.timestamps_ns[0],
        other => panic!("expected samples, found {other:?}"),
    }
}

#[test]
fn simulate_writes_each_task_as_labelled_trials_that_load_back() {
    let dir = tempfile::tempdir().unwrap();
    for (task, streams, wavs, points, cues) in [
        ("peg_in_hole", vec!["ft", "pose"], vec![], 4, 0),
        ("bottle_lid", vec!["ft", "pose"], vec![], 4, 0),
        (
            "bimanual_bottle",
            vec!["fsr", "glove_left", "glove_right"],
            vec!["audio"],
            0,
            12,
        ),
    ] {
        let out = dir.path().join(task);
        simulate(task, "2", &out);
        for trial in ["trial01", "trial02"] {
            let t = Trial::load(&out.join(trial)).unwrap();
            assert_eq!(t.csv_streams, streams, "{task}");
            assert_eq!(t.wav_streams, wavs, "{task}");
            assert_eq!(t.info.task.as_deref(), Some(task));
            assert_eq!(t.info.demonstrator.as_deref(), Some("A"));
            assert_eq!((t.labels.point.len(), t.labels.cue.len()), (points, cues));
            assert!(t.labels.point.iter().all(|p| p.t.is_finite() && p.t > 0.5));
        }
        // The two trials differ; the same seed gives the same files.
        let ft = |d: &Path| std::fs::read(d.join(format!("{}.csv", streams[0]))).unwrap();
        assert_ne!(ft(&out.join("trial01")), ft(&out.join("trial02")));
        let again = dir.path().join(format!("{task}-again"));
        simulate(task, "1", &again);
        assert_eq!(ft(&out.join("trial01")), ft(&again.join("trial01")));
    }
    // The peg-in-hole trial has the 8 ms sampling of paper 000 and the tool's channels.
    let ft = std::fs::read_to_string(dir.path().join("peg_in_hole/trial01/ft.csv")).unwrap();
    let mut lines = ft.lines();
    assert_eq!(
        lines.next(),
        Some("t,fx[N],fy[N],fz[N],mx[Nm],my[Nm],mz[Nm]")
    );
    let t: Vec<f64> = lines
        .take(3)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    assert_eq!(t, [0.0, 0.008, 0.016]);
}

#[test]
fn the_sim_source_plays_the_trial_the_command_writes() {
    let dir = tempfile::tempdir().unwrap();
    simulate("bottle_lid", "2", dir.path());
    let (messages, ports) = play("sim.bottle_lid", "seed = 4\ntrial = 1\nbatch = 100");
    let ft: Vec<f64> = messages
        .iter()
        .zip(&ports)
        .filter(|(_, p)| **p == 0)
        .flat_map(|(m, _)| match &m.body {
            Body::Samples(s) => s.values.clone(),
            _ => Vec::new(),
        })
        .collect();
    let csv = std::fs::read_to_string(dir.path().join("trial02/ft.csv")).unwrap();
    let written: Vec<f64> = csv
        .lines()
        .skip(1)
        .flat_map(|l| {
            l.split(',')
                .skip(1)
                .map(|v| v.parse::<f64>().unwrap())
                .collect::<Vec<_>>()
        })
        .collect();
    assert_eq!(ft.len(), written.len());
    // The files keep four decimals of force.
    for (a, b) in ft.iter().zip(&written) {
        assert!((a - b).abs() <= 0.00005 + 1e-12, "{a} vs {b}");
    }
    // Both streams, interleaved in time.
    assert!(ports.contains(&1));
    assert!(
        messages
            .windows(2)
            .all(|w| first_time(&w[0]) <= first_time(&w[1]))
    );
}

#[test]
fn replay_trial_plays_every_stream_on_its_port_in_time_order() {
    let dir = tempfile::tempdir().unwrap();
    simulate("bimanual_bottle", "1", dir.path());
    let trial = dir.path().join("trial01");
    let params = format!("path = {:?}", trial.display().to_string());
    let registry = segflow_nodes::registry();
    let declared = registry
        .get("replay.trial")
        .unwrap()
        .outputs_for(&toml::from_str(&params).unwrap())
        .unwrap();
    let names: Vec<&str> = declared.iter().map(|d| d.port.as_str()).collect();
    assert_eq!(names, ["fsr", "glove_left", "glove_right", "audio"]);
    let (messages, ports) = play("replay.trial", &params);
    assert!(
        messages
            .windows(2)
            .all(|w| first_time(&w[0]) <= first_time(&w[1]))
    );
    let rows = |port: usize| -> usize {
        messages
            .iter()
            .zip(&ports)
            .filter(|(_, p)| **p == port)
            .map(|(m, _)| match &m.body {
                Body::Samples(s) => s.len(),
                _ => 0,
            })
            .sum()
    };
    let csv_rows = |name: &str| {
        std::fs::read_to_string(trial.join(format!("{name}.csv")))
            .unwrap()
            .lines()
            .count()
            - 1
    };
    assert_eq!(rows(0), csv_rows("fsr"));
    assert_eq!(rows(2), csv_rows("glove_right"));
    let wav = hound::WavReader::open(trial.join("audio.wav")).unwrap();
    assert_eq!(rows(3), wav.duration() as usize);
    for (m, &p) in messages.iter().zip(&ports) {
        assert_eq!(m.stream, names[p]);
    }
    // Only some streams, by name.
    let (messages, ports) = play(
        "replay.trial",
        &format!("{params}\nstreams = [\"audio\", \"fsr\"]"),
    );
    assert!(ports.iter().all(|&p| p < 2));
    assert_eq!(messages[0].stream, "fsr");
}

#[test]
fn bad_simulate_and_dataset_input_is_refused_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().unwrap();
    for (args, expected) in [
        (
            vec!["simulate", "juggling", "--out", out],
            "unknown task `juggling`; choose one of peg_in_hole, bottle_lid, bimanual_bottle",
        ),
        (
            vec!["simulate", "peg_in_hole", "--trials", "0", "--out", out],
            "--trials must be 1 to 999",
        ),
        (
            vec![
                "simulate",
                "peg_in_hole",
                "--demonstrator",
                "Z",
                "--out",
                out,
            ],
            "unknown demonstrator `Z`",
        ),
    ] {
        let (ok, _, stderr) = segflow(&args);
        assert!(!ok && stderr.contains(expected), "{args:?}: {stderr}");
    }
    simulate("peg_in_hole", "1", dir.path());
    let (ok, _, stderr) = segflow(&["simulate", "peg_in_hole", "--trials", "1", "--out", out]);
    assert!(
        !ok && stderr.contains("trial01 exists; pass --overwrite"),
        "{stderr}"
    );
    let (ok, _, stderr) = segflow(&[
        "simulate",
        "peg_in_hole",
        "--trials",
        "1",
        "--out",
        out,
        "--overwrite",
    ]);
    assert!(ok, "{stderr}");
    let trial = dir.path().join("trial01");
    for (kind, params, expected) in [
        (
            "replay.trial",
            format!(
                "path = {:?}\nstreams = [\"fsr\"]",
                trial.display().to_string()
            ),
            "streams: ",
        ),
        (
            "replay.trial",
            "path = \"/nonexistent/trial\"".to_owned(),
            "path: cannot read the trial folder /nonexistent/trial",
        ),
        (
            "sim.peg_in_hole",
            "demonstrator = \"Q\"".to_owned(),
            "demonstrator: unknown preset `Q`",
        ),
    ] {
        let e = match support::started_node(kind, &params, &[]) {
            Ok(_) => panic!("{kind} accepted {params}"),
            Err(e) => e,
        };
        assert!(e.starts_with(expected), "{kind}: {e}");
    }
}

/// Through the runtime: a trial's streams on ports named after them feed different nodes,
/// and a simulated source feeds a filter, as a graph file wires them.
#[test]
fn graphs_wire_trial_and_simulator_ports_by_stream_name() {
    let dir = tempfile::tempdir().unwrap();
    let (fsr, ft) = (dir.path().join("fsr.csv"), dir.path().join("ft.csv"));
    let graph = dir.path().join("g.toml");
    std::fs::write(
        &graph,
        format!(
            r#"
[graph]
name = "ports"

[nodes.source]
kind = "replay.trial"
path = {trial:?}
streams = ["fsr", "glove_right"]

[nodes.hands]
kind = "sink.csv"
path = {fsr:?}
input = "source.fsr"

[nodes.right]
kind = "sink.console"
inputs = ["source.glove_right"]

[nodes.sim]
kind = "sim.peg_in_hole"
seed = 3

[nodes.lpf]
kind = "signal.lowpass"
cutoff_hz = 8.0
input = "sim.ft"

[nodes.tool]
kind = "sink.csv"
path = {ft:?}
input = "lpf.out"

[nodes.pose]
kind = "sink.console"
inputs = ["sim.pose"]
"#,
            trial = support::workspace()
                .join("data/demo/bimanual_bottle/trial01")
                .display()
                .to_string(),
            fsr = fsr.display().to_string(),
            ft = ft.display().to_string(),
        ),
    )
    .unwrap();
    let (ok, stdout, stderr) = segflow(&["run", graph.to_str().unwrap()]);
    assert!(ok, "{stdout}\n{stderr}");
    let rows = |p: &Path| std::fs::read_to_string(p).unwrap().lines().count() - 1;
    let shipped = support::workspace().join("data/demo/bimanual_bottle/trial01/fsr.csv");
    assert_eq!(rows(&fsr), rows(&shipped));
    assert!(
        std::fs::read_to_string(&fsr)
            .unwrap()
            .starts_with("t,left_thumb[N],left_index[N]")
    );
    assert!(rows(&ft) > 500, "{stderr}");
    // A port the trial does not have is refused before anything runs, naming it.
    let bad = std::fs::read_to_string(&graph)
        .unwrap()
        .replace("input = \"source.fsr\"", "input = \"source.ft\"");
    std::fs::write(&graph, bad).unwrap();
    let (ok, _, stderr) = segflow(&["run", graph.to_str().unwrap()]);
    assert!(!ok && stderr.contains("source.ft"), "{stderr}");
    // A trial folder that is not there is the one problem reported (not its wirings).
    let missing = std::fs::read_to_string(&graph)
        .unwrap()
        .replace("bimanual_bottle/trial01", "bimanual_bottle/trial99");
    std::fs::write(&graph, missing).unwrap();
    let (ok, _, stderr) = segflow(&["check", graph.to_str().unwrap()]);
    assert!(!ok, "{stderr}");
    assert!(stderr.contains("cannot read the trial folder"), "{stderr}");
    assert!(stderr.contains("1 problem found"), "{stderr}");
}
