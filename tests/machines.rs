//! One graph split over several OS processes ("machines") on loopback: identical results,
//! no loss when a machine starts late, a lost machine noticed within 2 s with every sink
//! flushed, a clear error when a peer never comes, and links over mutual TLS that take the
//! graph's machines and no other peer.

use crate::support;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use support::{ChildGuard, output, text};

fn write_input(dir: &Path, rows: usize) -> PathBuf {
    let path = dir.join("in.csv");
    let mut s = String::from("t,fx[N],fz[N]\n");
    for i in 0..rows {
        s.push_str(&format!(
            "{},{},{}\n",
            i as f64 * 0.008,
            (i as f64 * 0.1).sin(),
            i
        ));
    }
    std::fs::write(&path, s).unwrap();
    path
}

/// `src → lpf → filtered`, and `src → raw` (a fan-out across machines), placed on `machines`
/// (for src, lpf and both sinks), chained over loopback: each machine listens on its own port
/// and connects to the previous machines.
fn graph(dir: &Path, input: &Path, machines: [&str; 3], pace: &str) -> String {
    let mut distinct: Vec<&str> = Vec::new();
    for m in machines {
        if !distinct.contains(&m) {
            distinct.push(m);
        }
    }
    let ports: Vec<u16> = distinct.iter().map(|_| support::free_port()).collect();
    let mut g = String::from("[graph]\nname = \"split\"\n");
    for (i, m) in distinct.iter().enumerate() {
        let connect: Vec<String> = ports[..i]
            .iter()
            .map(|p| format!("\"tcp/127.0.0.1:{p}\""))
            .collect();
        g += &format!(
            "[zenoh.{m}]\nlisten = [\"tcp/127.0.0.1:{}\"]\nconnect = [{}]\n",
            ports[i],
            connect.join(", ")
        );
    }
    let [src, lpf, sinks] = machines;
    g += &format!(
        r#"
[nodes.src]
kind = "replay.csv"
machine = "{src}"
path = "{}"
batch = 16
pace = "{pace}"
[nodes.lpf]
kind = "signal.lowpass"
machine = "{lpf}"
cutoff_hz = 4.0
input = "src.out"
[nodes.filtered]
kind = "sink.csv"
machine = "{sinks}"
path = "{}"
input = "lpf.out"
[nodes.raw]
kind = "sink.csv"
machine = "{sinks}"
path = "{}"
input = "src.out"
"#,
        input.display(),
        dir.join("filtered.csv").display(),
        dir.join("raw.csv").display()
    );
    let path = dir.join("graph.toml");
    std::fs::write(&path, &g).unwrap();
    g
}

fn run_machine(graph: &Path, machine: &str) -> ChildGuard {
    ChildGuard::spawn(
        crate::segflow()
            .args(["run"])
            .arg(graph)
            .args(["--machine", machine]),
    )
}

fn outputs(dir: &Path) -> (String, String) {
    (
        std::fs::read_to_string(dir.join("filtered.csv")).unwrap(),
        std::fs::read_to_string(dir.join("raw.csv")).unwrap(),
    )
}

#[test]
fn one_two_and_three_processes_give_identical_output() {
    let base = tempfile::tempdir().unwrap();
    let input = write_input(base.path(), 3000);
    let mut results = Vec::new();
    for split in [["a", "a", "a"], ["a", "b", "b"], ["a", "b", "c"]] {
        let dir = base.path().join(split.join(""));
        std::fs::create_dir_all(&dir).unwrap();
        graph(&dir, &input, split, "fast");
        let g = dir.join("graph.toml");
        let mut machines: Vec<&str> = split.to_vec();
        machines.dedup();
        if machines.len() == 1 {
            let out = output(crate::segflow().arg("run").arg(&g).args(["--machine", "*"]));
            assert!(out.status.success(), "{:?}", text(&out));
        } else {
            // Consumers first, so the producer also waits for them: either order must work.
            let children: Vec<ChildGuard> =
                machines.iter().rev().map(|m| run_machine(&g, m)).collect();
            for (m, child) in machines.iter().rev().zip(children) {
                let out = child.wait();
                assert!(out.status.success(), "machine {m}: {:?}", text(&out));
            }
        }
        results.push(outputs(&dir));
    }
    assert_eq!(results[0].0.lines().count(), 3001);
    assert_eq!(results[0].1.lines().count(), 3001);
    assert_eq!(results[0], results[1], "two processes differ from one");
    assert_eq!(results[0], results[2], "three processes differ from one");
}

#[test]
fn a_machine_started_5_s_late_still_gets_every_sample() {
    let dir = tempfile::tempdir().unwrap();
    let input = write_input(dir.path(), 2000);
    graph(dir.path(), &input, ["a", "b", "b"], "fast");
    let g = dir.path().join("graph.toml");
    let producer = run_machine(&g, "a");
    std::thread::sleep(Duration::from_secs(5));
    let consumer = run_machine(&g, "b");
    let (p, c) = (producer.wait(), consumer.wait());
    assert!(p.status.success(), "{:?}", text(&p));
    assert!(c.status.success(), "{:?}", text(&c));
    let (filtered, raw) = outputs(dir.path());
    assert_eq!(filtered.lines().count(), 2001);
    let rows: Vec<&str> = raw.lines().skip(1).collect();
    assert_eq!(rows.len(), 2000);
    for (i, row) in rows.iter().enumerate() {
        assert_eq!(
            row.split(',').nth(2).unwrap(),
            i.to_string(),
            "row {i}: {row}"
        );
    }
    let summary = text(&c).1;
    let edges: Vec<&str> = summary.lines().filter(|l| l.contains(" -> ")).collect();
    assert_eq!(edges.len(), 3, "{summary}");
    assert!(
        edges
            .iter()
            .all(|l| l.contains("2000 samples") && l.ends_with("0 dropped")),
        "{summary}"
    );
}

/// Which machine's end [`signal_mid_run`] times.
#[derive(PartialEq)]
enum Watch {
    Signalled,
    Other,
}

/// Runs the split graph with a slow source, sends `signal` to machine `target` mid-run, and
/// returns the watched machine's output, how long it took to end after the signal, and the
/// run's folder.
fn signal_mid_run(
    target: &str,
    signal: i32,
    watch: Watch,
) -> (std::process::Output, Duration, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let input = write_input(dir.path(), 20_000);
    graph(dir.path(), &input, ["a", "b", "b"], "recorded");
    let g = dir.path().join("graph.toml");
    let (producer, consumer) = (run_machine(&g, "a"), run_machine(&g, "b"));
    let (signalled, other) = if target == "a" {
        (producer, consumer)
    } else {
        (consumer, producer)
    };
    std::thread::sleep(Duration::from_millis(2500));
    // SAFETY: kill(2) on our own child's pid has no memory-safety preconditions.
    assert_eq!(unsafe { libc::kill(signalled.id() as i32, signal) }, 0);
    let (watched, rest) = if watch == Watch::Signalled {
        (signalled, other)
    } else {
        (other, signalled)
    };
    let at = Instant::now();
    let out = watched.wait();
    let took = at.elapsed();
    drop(rest.wait_or_kill());
    (out, took, dir)
}

/// A machine killed mid-run: the other machine's output.
fn kill_mid_run(victim: &str) -> (std::process::Output, Duration, tempfile::TempDir) {
    signal_mid_run(victim, libc::SIGKILL, Watch::Other)
}

/// The rows of `raw.csv`, checked to be the input's first rows in order (its counter column
/// counts from 0 without a hole).
fn rows_in_order(dir: &Path) -> usize {
    let raw = std::fs::read_to_string(dir.join("raw.csv")).unwrap();
    let rows: Vec<&str> = raw.lines().skip(1).collect();
    for (i, row) in rows.iter().enumerate() {
        assert_eq!(
            row.split(',').nth(2).unwrap(),
            i.to_string(),
            "row {i}: {row}"
        );
    }
    rows.len()
}

#[test]
fn a_killed_producer_is_noticed_within_2_s_and_the_consumer_flushes() {
    let (out, took, dir) = kill_mid_run("a");
    let (_, stderr) = text(&out);
    assert!(took < Duration::from_secs(2), "took {took:?}: {stderr}");
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("lost node `src` on machine `a` before it finished"),
        "{stderr}"
    );
    // Everything received before the loss is on disk, in order, without holes.
    let rows = rows_in_order(dir.path());
    assert!(rows > 100, "only {rows} rows");
}

#[test]
fn a_killed_consumer_stops_the_producer() {
    let (out, took, _dir) = kill_mid_run("b");
    let (_, stderr) = text(&out);
    assert!(took < Duration::from_secs(2), "took {took:?}: {stderr}");
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("on machine `b` before it finished"),
        "{stderr}"
    );
}

#[test]
fn ctrl_c_on_a_machine_without_sources_ends_its_run_after_a_bounded_drain() {
    let (out, took, dir) = signal_mid_run("b", libc::SIGINT, Watch::Signalled);
    let (_, stderr) = text(&out);
    // The 3 s drain, then the sinks flush.
    assert!(took < Duration::from_secs(6), "took {took:?}: {stderr}");
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    assert!(stderr.contains("stopping on Ctrl-C"), "{stderr}");
    for ended in ["raw.input (from `src`)", "lpf.input (from `src`)"] {
        assert!(stderr.contains(ended), "{ended}: {stderr}");
    }
    assert!(stderr.contains("after a 3 s drain"), "{stderr}");
    // What arrived is on disk, in order, without holes.
    let rows = rows_in_order(dir.path());
    assert!(rows > 300, "only {rows} rows");
}

#[test]
fn a_peer_that_never_comes_is_named_with_the_endpoints_tried() {
    let dir = tempfile::tempdir().unwrap();
    let input = write_input(dir.path(), 10);
    graph(dir.path(), &input, ["a", "b", "b"], "fast");
    let g = dir.path().join("graph.toml");
    let started = Instant::now();
    let out = output(crate::segflow().arg("run").arg(&g).args([
        "--machine",
        "b",
        "--wait-timeout",
        "1.5",
    ]));
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(started.elapsed() < Duration::from_secs(10));
    assert!(
        stderr.contains("waiting for nodes on other machines: node `src` on machine `a`"),
        "{stderr}"
    );
    assert!(
        stderr.contains("This machine (`b`) listens on [tcp/127.0.0.1:"),
        "{stderr}"
    );
    assert!(
        stderr.contains("and connects to [tcp/127.0.0.1:"),
        "{stderr}"
    );
}

#[test]
fn record_on_one_machine_takes_its_own_edges_and_names_the_machine_of_another() {
    let dir = tempfile::tempdir().unwrap();
    let input = write_input(dir.path(), 3000);
    graph(dir.path(), &input, ["a", "b", "b"], "fast");
    let g = dir.path().join("graph.toml");
    let recording = dir.path().join("b.mcap");

    // An edge produced on a is not b's to take: a runs the graph without the recorder.
    let out = output(
        crate::segflow()
            .arg("record")
            .arg(&g)
            .args(["--machine", "b", "--edges", "src.out", "--out"])
            .arg(dir.path().join("refused.mcap")),
    );
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(
            "`src.out` is produced on machine `a`, not `b`; take it there (`--machine a`)"
        ),
        "{stderr}"
    );

    // b records what its own nodes produce (lpf.out, fed from a); a runs as usual.
    let recorder = ChildGuard::spawn(
        crate::segflow()
            .arg("record")
            .arg(&g)
            .args(["--machine", "b", "--out"])
            .arg(&recording),
    );
    let producer = run_machine(&g, "a");
    for (m, child) in [("b", recorder), ("a", producer)] {
        let out = child.wait();
        assert!(out.status.success(), "machine {m}: {:?}", text(&out));
    }

    // Played back, the recording is what b's sink wrote, bit for bit.
    let replayed = dir.path().join("replayed.csv");
    let replay = dir.path().join("replay.toml");
    std::fs::write(
        &replay,
        format!(
            "[nodes.rec]\nkind = \"replay.mcap\"\npath = \"{}\"\n[nodes.out]\nkind = \"sink.csv\"\npath = \"{}\"\ninput = \"rec.lpf.out\"\n",
            recording.display(),
            replayed.display()
        ),
    )
    .unwrap();
    let out = output(crate::segflow().arg("run").arg(&replay));
    assert!(out.status.success(), "{:?}", text(&out));
    let (filtered, _) = outputs(dir.path());
    assert_eq!(filtered.lines().count(), 3001);
    assert_eq!(std::fs::read_to_string(&replayed).unwrap(), filtered);
}

#[test]
fn status_lists_every_node_alive_or_missing_and_each_edges_rate() {
    let dir = tempfile::tempdir().unwrap();
    let input = write_input(dir.path(), 20_000);
    graph(dir.path(), &input, ["a", "b", "b"], "recorded");
    let g = dir.path().join("graph.toml");
    // Runs of other tests may share the graph's name: this one's sockets are its own.
    let sockets = dir.path().join("sockets");
    let with_sockets = |mut c: Command| {
        c.env(segflow_runtime::local::DIR_VARIABLE, &sockets);
        c
    };
    let producer = ChildGuard::spawn(
        with_sockets(crate::segflow())
            .args(["run"])
            .arg(&g)
            .args(["--machine", "a"]),
    );
    let consumer = ChildGuard::spawn(
        with_sockets(crate::segflow())
            .args(["run"])
            .arg(&g)
            .args(["--machine", "b"]),
    );
    std::thread::sleep(Duration::from_millis(1500));
    let out = output(with_sockets(crate::segflow()).arg("status").arg(&g));
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}{stderr}");
    assert!(stdout.contains("4 of 4 nodes alive"), "{stdout}");
    assert!(
        stdout.contains("  lpf       signal.lowpass  alive    on b"),
        "{stdout}"
    );
    // The source plays 125 samples/s in batches of 16: about 7.8 messages/s.
    let edge = stdout
        .lines()
        .find(|l| l.trim_start().starts_with("src.out -> lpf.input"))
        .unwrap_or_else(|| panic!("no line for src.out -> lpf.input: {stdout}"));
    let rate: f64 = edge
        .split_whitespace()
        .nth(3)
        .and_then(|r| r.parse().ok())
        .unwrap_or_else(|| panic!("no rate in {edge}"));
    assert!((80.0..170.0).contains(&rate), "{edge}");
    assert!(
        edge.contains("samples/s") && edge.contains("(on b)"),
        "{edge}"
    );
    assert!(edge.contains(", 0 dropped"), "{edge}");
    drop((producer, consumer));
    std::thread::sleep(Duration::from_millis(300));
    let out = output(with_sockets(crate::segflow()).arg("status").arg(&g));
    let (stdout, _) = text(&out);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stdout.contains("  src       replay.csv      missing  on a"),
        "{stdout}"
    );
    assert!(stdout.contains("0 of 4 nodes alive"), "{stdout}");
}

#[test]
fn with_on_peer_loss_wait_a_lost_producer_leaves_a_gap_and_may_come_back() {
    let dir = tempfile::tempdir().unwrap();
    let input = write_input(dir.path(), 20_000);
    let (pa, pb) = (support::free_port(), support::free_port());
    let text_of = |pace: &str| {
        format!(
            r#"[graph]
name = "waiting"
on_peer_loss = "wait"
[zenoh.a]
listen = ["tcp/127.0.0.1:{pa}"]
[zenoh.b]
listen = ["tcp/127.0.0.1:{pb}"]
connect = ["tcp/127.0.0.1:{pa}"]
[nodes.src]
kind = "replay.csv"
machine = "a"
path = "{}"
pace = "{pace}"
[nodes.log]
kind = "sink.jsonl"
machine = "b"
path = "{}"
inputs = ["src.out"]
"#,
            input.display(),
            dir.path().join("log.jsonl").display()
        )
    };
    let g = dir.path().join("graph.toml");
    std::fs::write(&g, text_of("recorded")).unwrap();
    let consumer = run_machine(&g, "b");
    let first = run_machine(&g, "a");
    std::thread::sleep(Duration::from_millis(2000));
    // SAFETY: kill(2) on our own child's pid has no memory-safety preconditions.
    assert_eq!(unsafe { libc::kill(first.id() as i32, libc::SIGKILL) }, 0);
    drop(first.wait_or_kill());
    std::thread::sleep(Duration::from_millis(1000));
    // The producer comes back (at full speed this time) and the consumer carries on.
    std::fs::write(&g, text_of("fast")).unwrap();
    let second = run_machine(&g, "a");
    let (s, c) = (second.wait(), consumer.wait());
    assert!(s.status.success(), "{:?}", text(&s));
    assert!(c.status.success(), "{:?}", text(&c));
    let log = std::fs::read_to_string(dir.path().join("log.jsonl")).unwrap();
    let gaps: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("\"type\":\"gap\""))
        .collect();
    assert_eq!(gaps.len(), 1, "{gaps:?}");
    assert!(
        gaps[0].contains("producer `src` on machine `a` lost"),
        "{}",
        gaps[0]
    );
    let samples = log
        .lines()
        .filter(|l| l.contains("\"type\":\"sample\""))
        .count();
    assert!(
        samples > 20_000,
        "the second run's 20000 samples follow the first run's: {samples}"
    );
}

/// Two network namespaces joined by a veth pair: two hosts with their own addresses on this
/// machine. Deleted (with the veth) on drop.
struct TwoHosts {
    names: [String; 2],
    addresses: [String; 2],
}

impl TwoHosts {
    fn create() -> Result<TwoHosts, String> {
        let id = std::process::id() % 100_000;
        let names = [format!("sf{id}a"), format!("sf{id}b")];
        let subnet = 1 + id % 250;
        let addresses = [format!("10.213.{subnet}.1"), format!("10.213.{subnet}.2")];
        let hosts = TwoHosts { names, addresses };
        let [a, b] = &hosts.names;
        let steps: Vec<Vec<String>> = vec![
            vec!["netns".into(), "add".into(), a.clone()],
            vec!["netns".into(), "add".into(), b.clone()],
            vec![
                "link".into(),
                "add".into(),
                format!("{a}0"),
                "type".into(),
                "veth".into(),
                "peer".into(),
                "name".into(),
                format!("{b}0"),
            ],
            vec![
                "link".into(),
                "set".into(),
                format!("{a}0"),
                "netns".into(),
                a.clone(),
            ],
            vec![
                "link".into(),
                "set".into(),
                format!("{b}0"),
                "netns".into(),
                b.clone(),
            ],
        ];
        let mut all = steps;
        for (ns, addr) in hosts.names.iter().zip(&hosts.addresses) {
            let dev = format!("{ns}0");
            all.push(vec![
                "-n".into(),
                ns.clone(),
                "addr".into(),
                "add".into(),
                format!("{addr}/30"),
                "dev".into(),
                dev.clone(),
            ]);
            all.push(vec![
                "-n".into(),
                ns.clone(),
                "link".into(),
                "set".into(),
                dev,
                "up".into(),
            ]);
            all.push(vec![
                "-n".into(),
                ns.clone(),
                "link".into(),
                "set".into(),
                "lo".into(),
                "up".into(),
            ]);
        }
        for args in all {
            let out = Command::new("ip")
                .args(&args)
                .output()
                .map_err(|e| format!("cannot run ip: {e}"))?;
            if !out.status.success() {
                return Err(format!(
                    "`ip {}` failed: {}",
                    args.join(" "),
                    String::from_utf8_lossy(&out.stderr).trim()
                ));
            }
        }
        Ok(hosts)
    }

    fn exec(&self, host: usize) -> Command {
        let mut c = Command::new("ip");
        c.args([
            "netns",
            "exec",
            &self.names[host],
            env!("CARGO_BIN_EXE_segflow"),
        ])
        .current_dir(support::workspace())
        .env_remove("RUST_LOG");
        c
    }
}

impl Drop for TwoHosts {
    fn drop(&mut self) {
        for ns in &self.names {
            let _ = Command::new("ip").args(["netns", "del", ns]).output();
        }
    }
}

#[test]
fn a_graph_runs_across_two_hosts_in_network_namespaces() {
    let hosts = match TwoHosts::create() {
        Ok(h) => h,
        Err(why) => {
            // CI runs as root with iproute2 installed (.ci/run): there it must not be skipped.
            assert!(
                std::env::var_os("CI").is_none(),
                "network namespaces cannot be made under CI: {why}"
            );
            eprintln!("skipped: network namespaces cannot be made here ({why})");
            return;
        }
    };
    let dir = tempfile::tempdir().unwrap();
    let input = write_input(dir.path(), 2000);
    let [a, b] = &hosts.addresses;
    let g = dir.path().join("graph.toml");
    std::fs::write(
        &g,
        format!(
            r#"[graph]
name = "two-hosts"
[zenoh.a]
listen = ["tcp/{a}:7447"]
[zenoh.b]
connect = ["tcp/{a}:7447"]
[nodes.src]
kind = "replay.csv"
machine = "a"
path = "{}"
[nodes.lpf]
kind = "signal.lowpass"
machine = "b"
cutoff_hz = 4.0
input = "src.out"
[nodes.sink]
kind = "sink.csv"
machine = "b"
path = "{}"
input = "lpf.out"
"#,
            input.display(),
            dir.path().join("out.csv").display()
        ),
    )
    .unwrap();
    // The hosts cannot reach each other's loopback: the data must cross the veth link.
    assert_ne!(a, b);
    let consumer = ChildGuard::spawn(hosts.exec(1).arg("run").arg(&g).args(["--machine", "b"]));
    let producer = ChildGuard::spawn(hosts.exec(0).arg("run").arg(&g).args(["--machine", "a"]));
    let (p, c) = (producer.wait(), consumer.wait());
    assert!(p.status.success(), "{:?}", text(&p));
    assert!(c.status.success(), "{:?}", text(&c));
    let out = std::fs::read_to_string(dir.path().join("out.csv")).unwrap();
    assert_eq!(out.lines().count(), 2001);
    // And the same graph in one process gives the same file.
    let single = dir.path().join("single.csv");
    let one = output(
        crate::segflow()
            .arg("run")
            .arg(&g)
            .args(["--machine", "*", "--set"])
            .arg(format!("sink.path={}", single.display())),
    );
    assert!(one.status.success(), "{:?}", text(&one));
    assert_eq!(std::fs::read_to_string(single).unwrap(), out);
}

/// `src` on machine `lab` (listening on `tls/127.0.0.1:port`) → `sink` on `analysis`
/// (connecting to it), both with `tls = { dir = DIR/certs }`; returns the graph file.
fn tls_graph(dir: &Path, input: &Path, port: u16) -> PathBuf {
    let certs = dir.join("certs").display().to_string();
    let zenoh = format!(
        "[zenoh.lab]\nlisten = [\"tls/127.0.0.1:{port}\"]\ntls = {{ dir = {certs:?} }}\n\
         [zenoh.analysis]\nconnect = [\"tls/127.0.0.1:{port}\"]\ntls = {{ dir = {certs:?} }}\n"
    );
    lab_to_analysis(dir, "tls", &zenoh, input, &dir.join("out.csv"))
}

/// Graph `name`: `src` (`input` at its own pace, on machine `lab`) → `sink` (`out`, on
/// `analysis`), with the `[zenoh.*]` tables `zenoh`; returns the graph file.
fn lab_to_analysis(dir: &Path, name: &str, zenoh: &str, input: &Path, out: &Path) -> PathBuf {
    let path = dir.join("graph.toml");
    std::fs::write(
        &path,
        format!(
            r#"[graph]
name = "{name}"
{zenoh}[nodes.src]
kind = "replay.csv"
machine = "lab"
path = "{input}"
batch = 5
pace = "recorded"
[nodes.sink]
kind = "sink.csv"
machine = "analysis"
path = "{out}"
input = "src.out"
"#,
            input = input.display(),
            out = out.display(),
        ),
    )
    .unwrap();
    path
}

/// `segflow certs GRAPH --out DIR`, which must succeed.
fn make_certs(graph: &Path, out: &Path) {
    let made = output(
        crate::segflow()
            .arg("certs")
            .arg(graph)
            .arg("--out")
            .arg(out),
    );
    assert!(made.status.success(), "{:?}", text(&made));
}

/// A Zenoh session of the test with `settings` (a `[zenoh.<machine>]` table as `machine`'s),
/// counting the samples it receives on the graph's keys.
struct Listener {
    _session: zenoh::Session,
    _subscriber: zenoh::pubsub::Subscriber<()>,
    samples: std::sync::Arc<std::sync::atomic::AtomicUsize>,
}

impl Listener {
    fn open(machine: &str, settings: &str) -> Listener {
        use zenoh::Wait as _;
        let table: toml::Table = settings.parse().expect("valid TOML");
        let config = segflow_runtime::transport::session_config(machine, &table, None)
            .expect("a valid configuration");
        let session = zenoh::open(config).wait().expect("a session opens");
        let samples = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let counter = samples.clone();
        let subscriber = session
            .declare_subscriber("segflow/tls/**")
            .callback(move |_| {
                counter.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            })
            .wait()
            .expect("a subscriber");
        Listener {
            _session: session,
            _subscriber: subscriber,
            samples,
        }
    }

    fn samples(&self) -> usize {
        self.samples.load(std::sync::atomic::Ordering::Relaxed)
    }
}

#[test]
fn tls_links_take_the_graphs_machines_and_no_other_peer() {
    let dir = tempfile::tempdir().unwrap();
    // 5 s of recording at its own pace, for the strangers to try their way in meanwhile.
    let input = write_input(dir.path(), 625);
    let port = support::free_port();
    let g = tls_graph(dir.path(), &input, port);
    let certs = dir.path().join("certs");
    make_certs(&g, &certs);
    // A stranger's certificates: the same machine names, another authority.
    let other = dir.path().join("other");
    make_certs(&g, &other);
    let ca = certs.join("analysis/ca.pem");
    let endpoint = format!("127.0.0.1:{port}");
    let strangers = [
        (
            "plain TCP",
            Listener::open("analysis", &format!("connect = [\"tcp/{endpoint}\"]")),
        ),
        (
            "TLS trusting the graph's authority, without a certificate",
            Listener::open(
                "analysis",
                &format!(
                    "connect = [\"tls/{endpoint}\"]\n\
                     transport.link.tls.root_ca_certificate = {:?}",
                    ca.display().to_string()
                ),
            ),
        ),
        (
            "TLS with another authority's certificate",
            Listener::open(
                "analysis",
                &format!(
                    "connect = [\"tls/{endpoint}\"]\ntls = {{ dir = {:?} }}",
                    other.display().to_string()
                ),
            ),
        ),
    ];
    // The control: a peer with the graph's certificate does receive the data.
    let insider = Listener::open(
        "analysis",
        &format!(
            "connect = [\"tls/{endpoint}\"]\ntls = {{ dir = {:?} }}",
            certs.display().to_string()
        ),
    );
    let consumer = run_machine(&g, "analysis");
    let producer = run_machine(&g, "lab");
    let (p, c) = (producer.wait(), consumer.wait());
    assert!(p.status.success(), "{:?}", text(&p));
    assert!(c.status.success(), "{:?}", text(&c));
    let out = std::fs::read_to_string(dir.path().join("out.csv")).unwrap();
    assert_eq!(out.lines().count(), 626, "every row over the TLS link");
    assert!(
        insider.samples() > 0,
        "a peer with the graph's certificate receives the data"
    );
    for (who, stranger) in &strangers {
        assert_eq!(stranger.samples(), 0, "{who} received the run's data");
    }
}

#[test]
fn missing_certificates_are_named_with_their_machine() {
    let dir = tempfile::tempdir().unwrap();
    let input = write_input(dir.path(), 10);
    let g = tls_graph(dir.path(), &input, support::free_port());
    let certs = dir.path().join("certs");
    // Before `segflow certs`, check says where the files should be and what writes them.
    let out = output(crate::segflow().arg("check").arg(&g));
    assert_eq!(out.status.code(), Some(2), "{:?}", text(&out));
    assert!(
        text(&out)
            .1
            .contains("`segflow certs GRAPH --out DIR` writes them"),
        "{:?}",
        text(&out)
    );
    make_certs(&g, &certs);
    // `status` must connect as one of the machines, with its certificate.
    let out = output(crate::segflow().arg("status").arg(&g));
    assert_eq!(out.status.code(), Some(2), "{:?}", text(&out));
    assert!(
        text(&out)
            .1
            .contains("pass --machine NAME to connect with that machine's certificate"),
        "{:?}",
        text(&out)
    );
    // Made once: a second run refuses to replace them.
    let again = output(
        crate::segflow()
            .arg("certs")
            .arg(&g)
            .arg("--out")
            .arg(&certs),
    );
    assert_eq!(again.status.code(), Some(1), "{:?}", text(&again));
    assert!(
        text(&again).1.contains("pass --force to replace them"),
        "{:?}",
        text(&again)
    );
    // A machine's folder with a file missing: check names the machine and the file.
    let key = certs.join("analysis/key.pem");
    std::fs::remove_file(&key).unwrap();
    let out = output(crate::segflow().arg("check").arg(&g));
    assert_eq!(out.status.code(), Some(2), "{:?}", text(&out));
    let message = format!(
        "[zenoh.analysis] `tls`: the private key {} does not exist",
        key.display()
    );
    assert!(text(&out).1.contains(&message), "{:?}", text(&out));
    // A machine whose folder is elsewhere passes check here but cannot run here.
    std::fs::remove_dir_all(certs.join("analysis")).unwrap();
    let out = output(crate::segflow().arg("check").arg(&g));
    assert!(out.status.success(), "{:?}", text(&out));
    let out = output(
        crate::segflow()
            .arg("run")
            .arg(&g)
            .args(["--machine", "analysis"]),
    );
    assert_eq!(out.status.code(), Some(1), "{:?}", text(&out));
    let message = format!(
        "[zenoh.analysis] `tls`: the certificate authority {} does not exist",
        certs.join("analysis/ca.pem").display()
    );
    assert!(text(&out).1.contains(&message), "{:?}", text(&out));
}

#[test]
fn a_machine_with_another_authoritys_certificate_cannot_join() {
    let dir = tempfile::tempdir().unwrap();
    let input = write_input(dir.path(), 10);
    let g = tls_graph(dir.path(), &input, support::free_port());
    let certs = dir.path().join("certs");
    make_certs(&g, &certs);
    // The analysis machine's folder from another run of `segflow certs`.
    let other = dir.path().join("other");
    make_certs(&g, &other);
    std::fs::remove_dir_all(certs.join("analysis")).unwrap();
    std::fs::rename(other.join("analysis"), certs.join("analysis")).unwrap();
    let run = |machine: &str| {
        ChildGuard::spawn(crate::segflow().arg("run").arg(&g).args([
            "--machine",
            machine,
            "--wait-timeout",
            "2",
        ]))
    };
    let (producer, consumer) = (run("lab"), run("analysis"));
    let (p, c) = (producer.wait(), consumer.wait());
    assert_eq!(p.status.code(), Some(1), "{:?}", text(&p));
    assert_eq!(c.status.code(), Some(1), "{:?}", text(&c));
    assert!(
        text(&c).1.contains(
            "connects to [tls/127.0.0.1:"
        ) && text(&c).1.contains(
            "over mutual TLS (every machine needs its own folder from the same `segflow certs` run"
        ),
        "{:?}",
        text(&c)
    );
}

/// A stranger's Zenoh session on a graph's open `tcp/` listener, which puts forged rows and a
/// forged end-of-stream on the edge `src.out` of graph `forge` until dropped.
struct Forger {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<usize>>,
}

impl Forger {
    const FORGED_VALUE: f64 = 12345.0;

    fn start(endpoint: &str) -> Forger {
        use segflow::message::{Body, Channel, Message, Samples};
        use zenoh::Wait as _;
        let table: toml::Table = format!("connect = [{endpoint:?}]").parse().unwrap();
        let config = segflow_runtime::transport::session_config("stranger", &table, None)
            .expect("a valid configuration");
        let session = zenoh::open(config).wait().expect("a session opens");
        let rows = Samples {
            recv_time_ns: 0,
            channels: vec![Channel::new("fx", "N"), Channel::new("fz", "N")].into(),
            timestamps_ns: vec![0],
            values: vec![Self::FORGED_VALUE; 2],
        };
        let forged = [
            segflow::wire::encode(&Message::new("src", Body::Samples(rows))).unwrap(),
            segflow::wire::encode(&Message::new("src", Body::EndOfStream)).unwrap(),
        ];
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let stopped = stop.clone();
        let thread = std::thread::spawn(move || {
            let mut sent = 0;
            while !stopped.load(std::sync::atomic::Ordering::Relaxed) {
                for bytes in &forged {
                    session
                        .put("segflow/forge/src/out", bytes.clone())
                        .wait()
                        .unwrap();
                    sent += 1;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            sent
        });
        Forger {
            stop,
            thread: Some(thread),
        }
    }

    /// Stops forging; returns how many messages were put.
    fn finish(mut self) -> usize {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap()
    }
}

impl Drop for Forger {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
    }
}

#[test]
fn a_forged_publisher_on_a_graph_key_changes_nothing_and_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    // 5 s of recording at its own pace, for the forger to put its messages meanwhile.
    let input = write_input(dir.path(), 625);
    let (lab, analysis) = (support::free_port(), support::free_port());
    let zenoh = format!(
        "[zenoh.lab]\nlisten = [\"tcp/127.0.0.1:{lab}\"]\n[zenoh.analysis]\n\
         listen = [\"tcp/127.0.0.1:{analysis}\"]\nconnect = [\"tcp/127.0.0.1:{lab}\"]\n"
    );
    let g = lab_to_analysis(
        dir.path(),
        "forge",
        &zenoh,
        &input,
        &dir.path().join("raw.csv"),
    );
    let forger = Forger::start(&format!("tcp/127.0.0.1:{analysis}"));
    let consumer = run_machine(&g, "analysis");
    let producer = run_machine(&g, "lab");
    let (p, c) = (producer.wait(), consumer.wait());
    let forged = forger.finish();
    assert!(p.status.success(), "{:?}", text(&p));
    let (stdout, stderr) = text(&c);
    assert!(c.status.success(), "{stdout}{stderr}");
    assert!(forged > 100, "only {forged} forged messages were put");
    // Every row of the producer, in order, and none of the forger's; the forged end-of-stream
    // ended nothing early.
    let out = std::fs::read_to_string(dir.path().join("raw.csv")).unwrap();
    assert!(
        !out.contains(&Forger::FORGED_VALUE.to_string()),
        "a forged row reached the sink"
    );
    assert_eq!(rows_in_order(dir.path()), 625, "{stdout}{stderr}");
    // The summary counts what was refused on the edge, and says why.
    let refused: u64 = stderr
        .lines()
        .find(|l| l.contains("src.out -> sink.input"))
        .and_then(|l| l.split(", ").find(|p| p.ends_with(" refused")))
        .and_then(|p| p.trim_end_matches(" refused").parse().ok())
        .unwrap_or_else(|| panic!("no refused count in the summary: {stderr}"));
    assert!(refused > 50, "{stderr}");
    assert!(
        stderr.contains("came from a Zenoh session that never ran their producer"),
        "{stderr}"
    );
}
