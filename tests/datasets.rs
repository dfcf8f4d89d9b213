//! The simulator and the dataset format end to end: `segflow simulate` writes every task as
//! trial folders that load back with their labels, the `sim.*` sources play the same trial
//! the command writes, `replay.trial` plays a folder's streams in time order on ports named
//! after them; bad input is refused with a clear message.

use crate::support;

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

/// A trial folder with one stream `x` of `n` samples every 10 ms, starting at `t0`.
fn tiny_trial(dir: &Path, n: usize, t0: f64) {
    std::fs::create_dir_all(dir).unwrap();
    let mut csv = String::from("t,x[m]\n");
    for k in 0..n {
        csv.push_str(&format!("{:.2},{k}\n", t0 + k as f64 * 0.01));
    }
    std::fs::write(dir.join("x.csv"), csv).unwrap();
}

#[test]
fn replay_dataset_plays_the_trials_one_after_another_on_one_clock() {
    let dir = tempfile::tempdir().unwrap();
    tiny_trial(&dir.path().join("b"), 100, 0.0);
    tiny_trial(&dir.path().join("a"), 50, 0.5);
    std::fs::create_dir_all(dir.path().join("empty")).unwrap();
    let params = format!(
        "path = {:?}\nspacing_s = 2.0\nbatch = 16",
        dir.path().display().to_string()
    );
    let (messages, ports) = play("replay.dataset", &params);
    // Trial `a` (times 0.5 .. 0.99) first, then `b` 2 s after a's last sample.
    let mut times: Vec<i64> = Vec::new();
    let mut trials = Vec::new();
    let mut gaps = Vec::new();
    for (m, port) in messages.iter().zip(&ports) {
        match (&m.body, port) {
            (Body::Samples(s), 0) => times.extend(&s.timestamps_ns),
            (Body::Gap(g), 0) => gaps.push((g.from_ns, g.to_ns, g.reason.clone())),
            (Body::Segment(s), 1) => trials.push((s.label.clone(), s.start_ns, s.end_ns)),
            other => panic!("unexpected {other:?}"),
        }
    }
    assert_eq!(times.len(), 150);
    assert_eq!(times[0], 500_000_000);
    assert_eq!(times[49], 990_000_000);
    assert_eq!(times[50], 2_990_000_000, "b starts 2 s after a ends");
    assert!(times.windows(2).all(|w| w[0] < w[1]), "one clock, in order");
    assert_eq!(
        trials,
        vec![
            ("a".to_owned(), 0, 990_000_000),
            ("b".to_owned(), 2_990_000_000, 2_990_000_000 + 990_000_000)
        ]
    );
    assert_eq!(gaps.len(), 1, "{gaps:?}");
    assert_eq!((gaps[0].0, gaps[0].1), (990_000_000, 2_990_000_000));
    assert!(gaps[0].2.contains("a ended, b starts"), "{:?}", gaps[0]);
    // The gap comes between the trials' samples, and each trial's span after its samples.
    let gap_at = messages.iter().position(|m| matches!(m.body, Body::Gap(_)));
    let first_b = messages
        .iter()
        .position(|m| matches!(&m.body, Body::Samples(s) if s.timestamps_ns[0] >= 2_990_000_000));
    assert!(gap_at < first_b);
    // Choosing trials.
    let (messages, _) = play("replay.dataset", &format!("{params}\ntrials = [\"b\"]"));
    let spans: Vec<_> = messages
        .iter()
        .filter_map(|m| match &m.body {
            Body::Segment(s) => Some(s.label.clone()),
            _ => None,
        })
        .collect();
    assert_eq!(spans, vec!["b"]);
}

#[test]
fn replay_dataset_refuses_what_it_cannot_play() {
    let dir = tempfile::tempdir().unwrap();
    tiny_trial(&dir.path().join("t1"), 10, 0.0);
    tiny_trial(&dir.path().join("t2"), 10, 0.0);
    std::fs::write(dir.path().join("t2/y.csv"), "t,y\n0,1\n").unwrap();
    let path = dir.path().display().to_string();
    let nothing = tempfile::tempdir().unwrap();
    for (params, expected) in [
        (
            format!("path = {path:?}\nstreams = [\"y\"]"),
            "streams: trial ",
        ),
        (format!("path = {path:?}\ntrials = [\"t3\"]"), "trials: "),
        (format!("path = {path:?}\nspacing_s = -1.0"), "spacing_s: "),
        (
            format!("path = {:?}", nothing.path().display().to_string()),
            "holds no trial folder",
        ),
        (
            "path = \"/nonexistent/set\"".to_owned(),
            "cannot read the dataset folder",
        ),
    ] {
        let e = match support::started_node("replay.dataset", &params, &[]) {
            Ok(_) => panic!("accepted {params}"),
            Err(e) => e,
        };
        assert!(e.contains(expected), "{params}: {e}");
    }
    // The missing stream is named, with the trial that lacks it.
    let e = support::started_node(
        "replay.dataset",
        &format!("path = {path:?}\nstreams = [\"y\"]"),
        &[],
    )
    .err()
    .unwrap();
    assert!(e.contains("t1") && e.contains("no stream `y`"), "{e}");
    let e = support::started_node(
        "replay.dataset",
        &format!("path = {path:?}\ntrials = [\"t3\"]"),
        &[],
    )
    .err()
    .unwrap();
    assert!(e.contains("no trial `t3`; it has: t1, t2"), "{e}");
}

#[test]
fn labelled_phases_round_trip_and_malformed_ones_are_located() {
    let dir = tempfile::tempdir().unwrap();
    let trial_dir = dir.path().join("t");
    tiny_trial(&trial_dir, 10, 0.0);
    let labels = "[[point]]\nname = \"p\"\nt = 0.5\nbefore = 0.1\nafter = 0.1\n\n\
                  [[phase]]\nstart = 0.0\nend = 0.5\nname = \"reach\"\n\n\
                  [[phase]]\nstart = 0.5\nend = 2.0\nname = \"grate\"\n";
    std::fs::write(trial_dir.join("labels.toml"), labels).unwrap();
    let mut trial = Trial::load(&trial_dir).unwrap();
    assert_eq!(trial.labels.phase.len(), 2);
    assert_eq!(trial.labels.phase_at(0.2), Some("reach"));
    assert_eq!(trial.labels.phase_at(0.5), Some("grate"));
    assert_eq!(trial.labels.phase_at(2.0), None, "end is exclusive");
    // Written and read back unchanged.
    let copy = dir.path().join("copy");
    trial.dir = copy.clone();
    trial.save_metadata().unwrap();
    assert_eq!(Trial::load(&copy).unwrap().labels, trial.labels);
    for (table, expected) in [
        (
            "[[phase]]\nstart = 0.0\nend = 0.5\nname = \"a\"\n\n[[phase]]\nstart = 1.0\nend = 0.9\nname = \"b\"\n",
            "labels.toml line 6: phase `b`: `start` and `end` must be times in seconds with start < end",
        ),
        (
            "[[phase]]\nstart = 0.0\nend = 0.5\nname = \"a\"\n\n[[phase]]\nstart = 0.4\nend = 0.9\nname = \"b\"\n",
            "labels.toml line 6: phase `b` starts at 0.4 s, before the phase above it ends (0.5 s)",
        ),
        (
            "[[phase]]\nstart = 0.0\nend = 0.5\nname = \" \"\n",
            "labels.toml line 1: phase from 0 s to 0.5 s: `name` (its action class) is empty",
        ),
        (
            "[[phase]]\nstart = 0.0\nend = 0.5\n",
            "labels.toml line 1: missing field `name`",
        ),
        (
            "[[phase]]\nstart = 0.0\nend = 0.5\nname = \"a\"\nclass = 3\n",
            "labels.toml line 5: unknown field `class`",
        ),
    ] {
        std::fs::write(trial_dir.join("labels.toml"), table).unwrap();
        let e = format!("{:#}", Trial::load(&trial_dir).unwrap_err());
        assert!(e.contains(expected), "{table}\n{e}");
    }
}

/// The real demonstrations in the workspace's `shared/` folder (kept out of the repository by
/// their licence): every trial's phases load. Skipped, and said so, where that folder is absent.
#[test]
fn the_real_datasets_phases_load() {
    let real = support::workspace().join("../shared/data/real");
    if !real.is_dir() {
        eprintln!(
            "skipped: {} is absent (the real datasets are not in the repository)",
            real.display()
        );
        return;
    }
    let mut phases = 0;
    for set in ["peeling", "grating"] {
        for dir in std::fs::read_dir(real.join(set)).unwrap() {
            let trial = Trial::load(&dir.unwrap().path()).unwrap();
            assert!(!trial.labels.phase.is_empty(), "{}", trial.dir.display());
            phases += trial.labels.phase.len();
        }
    }
    assert!(phases > 40, "{phases}");
}
