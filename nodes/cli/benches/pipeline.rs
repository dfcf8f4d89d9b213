//! Framework overhead against raw Zenoh, side by side in one run.
//!
//! `cargo bench -p segflow-cli --bench pipeline` (add `-- --quick` for a short run).
//!
//! For chains of 1, 4 and 16 pass-through nodes and batches of 1, 64 and 1024 samples of 6
//! channels it measures throughput (back-to-back sending) and latency (paced sending) through
//! the segflow runtime, and through raw Zenoh with the same shape: a publisher, the same number
//! of forwarders (subscriber → bounded queue → thread → publisher) and a final subscriber, with
//! payloads of the same size. It then times `segflow run` of a three-node graph over a small
//! CSV as a whole process.

use std::sync::Mutex;
use std::time::{Duration, Instant};

use segflow::graph::{load_str, plan::plan};
use segflow::message::Body;
use segflow::wire;
use segflow::{
    BuildContext, Channel, Flow, InputPort, Message, MessageKind, Node, NodeError, NodeKind,
    OutputPort, Outputs, ParamError, Registry, Samples,
};
use segflow_runtime::runtime::{LocalEdges, RunOptions, run};
use zenoh::Wait;

const CHANNELS: usize = 6;

/// Host wall-clock ns: comparable between the two processes of the cross-process part.
fn clock() -> i64 {
    segflow::message::now_ns()
}

fn template(batch: usize) -> Samples {
    Samples {
        recv_time_ns: 0,
        channels: (0..CHANNELS)
            .map(|i| Channel::new(format!("c{i}"), "N"))
            .collect::<Vec<_>>()
            .into(),
        timestamps_ns: (0..batch as i64).map(|i| i * 8_000_000).collect(),
        values: (0..batch * CHANNELS).map(|i| i as f64 * 0.5).collect(),
    }
}

/// What a sink saw.
#[derive(Default, Clone)]
struct Seen {
    samples: u64,
    /// Receive time of the first message: throughput is timed from there, so connection
    /// set-up does not count.
    first_ns: i64,
    /// Samples in the first message.
    first_batch: u64,
    last_ns: i64,
    latencies_ns: Vec<i64>,
}

static SEEN: Mutex<Option<Seen>> = Mutex::new(None);

#[derive(serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct SourceParams {
    /// Messages to send.
    messages: u64,
    /// Samples per message.
    batch: usize,
    /// Pause between messages, µs (0: back to back).
    interval_us: u64,
}

struct BenchSource {
    params: SourceParams,
    template: Samples,
    sent: u64,
}

impl NodeKind for BenchSource {
    type Params = SourceParams;
    const KIND: &'static str = "bench.source";
    const SUMMARY: &'static str = "benchmark source";
    const INPUTS: &'static [InputPort] = &[];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "",
    }];
    fn build(params: SourceParams, _: &BuildContext) -> Result<Self, ParamError> {
        Ok(BenchSource {
            template: template(params.batch),
            params,
            sent: 0,
        })
    }
}

impl Node for BenchSource {
    fn produce(&mut self, out: &mut Outputs) -> Result<Flow, NodeError> {
        if self.sent == self.params.messages {
            return Ok(Flow::Finished);
        }
        if self.params.interval_us > 0 {
            std::thread::sleep(Duration::from_micros(self.params.interval_us));
        }
        // A fresh batch per message, as a sensor driver makes one.
        let mut batch = self.template.clone();
        batch.recv_time_ns = clock();
        out.send_samples(0, "bench", batch);
        self.sent += 1;
        Ok(Flow::Continue)
    }
}

struct Pass;

#[derive(serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct NoParams {}

impl NodeKind for Pass {
    type Params = NoParams;
    const KIND: &'static str = "bench.pass";
    const SUMMARY: &'static str = "pass-through";
    const INPUTS: &'static [InputPort] = &[InputPort::new("input", &[MessageKind::Samples], "")];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "",
    }];
    fn build(_: NoParams, _: &BuildContext) -> Result<Self, ParamError> {
        Ok(Pass)
    }
}

impl Node for Pass {
    fn process(&mut self, _: usize, msg: Message, out: &mut Outputs) -> Result<(), NodeError> {
        out.send(0, msg);
        Ok(())
    }
}

struct BenchSink(Seen);

impl NodeKind for BenchSink {
    type Params = NoParams;
    const KIND: &'static str = "bench.sink";
    const SUMMARY: &'static str = "benchmark sink";
    const INPUTS: &'static [InputPort] = &[InputPort::new("input", &[], "")];
    const OUTPUTS: &'static [OutputPort] = &[];
    fn build(_: NoParams, _: &BuildContext) -> Result<Self, ParamError> {
        Ok(BenchSink(Seen::default()))
    }
}

impl Node for BenchSink {
    fn process(&mut self, _: usize, msg: Message, _: &mut Outputs) -> Result<(), NodeError> {
        if let Body::Samples(s) = &msg.body {
            let now = clock();
            if self.0.samples == 0 {
                self.0.first_ns = now;
                self.0.first_batch = s.len() as u64;
            }
            self.0.samples += s.len() as u64;
            self.0.last_ns = now;
            self.0.latencies_ns.push(now - s.recv_time_ns);
        }
        Ok(())
    }
    fn finish(&mut self, _: &mut Outputs) -> Result<(), NodeError> {
        *SEEN.lock().unwrap() = Some(std::mem::take(&mut self.0));
        Ok(())
    }
}

fn registry() -> Registry {
    let mut r = Registry::new();
    r.register::<BenchSource>()
        .register::<Pass>()
        .register::<BenchSink>();
    r
}

fn chain_graph(hops: usize, messages: u64, batch: usize, interval_us: u64) -> String {
    let mut g = format!(
        "[graph]\nname = \"bench\"\n[nodes.src]\nkind = \"bench.source\"\nmessages = {messages}\nbatch = {batch}\ninterval_us = {interval_us}\n"
    );
    let mut prev = "src".to_owned();
    for i in 0..hops {
        g += &format!("[nodes.p{i}]\nkind = \"bench.pass\"\ninput = \"{prev}.out\"\n");
        prev = format!("p{i}");
    }
    g += &format!("[nodes.sink]\nkind = \"bench.sink\"\ninput = \"{prev}.out\"\n");
    g
}

async fn framework(
    local_edges: LocalEdges,
    hops: usize,
    messages: u64,
    batch: usize,
    interval_us: u64,
) -> Seen {
    let registry = registry();
    let graph = load_str(
        "bench.toml",
        &chain_graph(hops, messages, batch, interval_us),
        &[],
        &registry,
    )
    .expect("valid");
    let options = RunOptions {
        local_edges,
        ..RunOptions::default()
    };
    run(&plan(&graph), &registry, options).await.expect("runs");
    SEEN.lock().unwrap().take().expect("the sink reported")
}

fn hermetic_config() -> zenoh::Config {
    segflow_runtime::transport::session_config("bench", &toml::Table::new(), None).expect("valid")
}

/// The same chain in raw Zenoh: publisher, `hops` forwarders, subscriber; payloads of `size`
/// bytes whose first 8 bytes carry the send time.
fn raw(hops: usize, messages: u64, batch: u64, size: usize, interval_us: u64) -> Seen {
    let session = zenoh::open(hermetic_config()).wait().expect("zenoh opens");
    let key = |i: usize| format!("raw/{i}");
    let mut threads = Vec::new();
    let mut subscribers = Vec::new();
    for i in 0..=hops {
        let (tx, rx) = flume::bounded::<zenoh::sample::Sample>(64);
        subscribers.push(
            session
                .declare_subscriber(key(i))
                .callback(move |s| {
                    let _ = tx.send(s);
                })
                .wait()
                .expect("subscribes"),
        );
        if i < hops {
            let publisher = session
                .declare_publisher(key(i + 1))
                .wait()
                .expect("publishes");
            threads.push(std::thread::spawn(move || {
                for _ in 0..messages {
                    let s = rx.recv().expect("forwarded");
                    publisher.put(s.payload().clone()).wait().expect("put");
                }
                Seen::default()
            }));
        } else {
            threads.push(std::thread::spawn(move || {
                let mut seen = Seen::default();
                for m in 0..messages {
                    let s = rx.recv().expect("delivered");
                    let now = clock();
                    let bytes = s.payload().to_bytes();
                    let sent = i64::from_le_bytes(bytes[..8].try_into().expect("8 bytes"));
                    if m == 0 {
                        seen.first_ns = now;
                        seen.first_batch = batch;
                    }
                    seen.last_ns = now;
                    seen.latencies_ns.push(now - sent);
                }
                seen
            }));
        }
    }
    let publisher = session.declare_publisher(key(0)).wait().expect("publishes");
    publish_raw(&publisher, messages, size, interval_us);
    let seen = threads
        .into_iter()
        .map(|t| t.join().expect("joins"))
        .next_back()
        .expect("a last thread");
    drop(subscribers);
    session.close().wait().expect("closes");
    seen
}

fn percentile(sorted: &[i64], p: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i] as f64 / 1e3
}

struct Row {
    throughput: f64,
    p50_us: f64,
    p99_us: f64,
}

struct Sizes {
    /// Messages for a throughput run.
    messages: u64,
    /// Messages for a latency run.
    latency_messages: u64,
    /// Encoded size of one batch, the raw payload size.
    size: usize,
}

/// About `samples` samples per throughput run, between 2000 and `max_messages` messages.
fn sizes(batch: usize, quick: bool, samples: usize, max_messages: u64) -> Sizes {
    let messages = if quick {
        2_000
    } else {
        ((samples / batch) as u64).clamp(2_000, max_messages)
    };
    let size = wire::encode(&Message::new("bench", Body::Samples(template(batch))))
        .expect("encodes")
        .len();
    Sizes {
        messages,
        latency_messages: if quick { 200 } else { 1_000 },
        size,
    }
}

/// A benchmark variant: sends `messages` (paced by `interval_us` when non-zero) and reports
/// what its sink saw.
type Variant<'a> = Box<dyn FnMut(u64, u64) -> Seen + 'a>;

/// Runs the variants back to back, interleaved, `repeats` times each for throughput, then once
/// paced for latency; one row per variant.
fn compare<const N: usize>(
    mut variants: [Variant<'_>; N],
    messages: u64,
    latency_messages: u64,
    batch: usize,
    repeats: usize,
) -> [Row; N] {
    let samples = messages * batch as u64;
    let mut runs: [Vec<f64>; N] = std::array::from_fn(|_| Vec::new());
    for _ in 0..repeats {
        for (variant, runs) in variants.iter_mut().zip(runs.iter_mut()) {
            runs.push(rate(&variant(messages, 0), samples));
        }
    }
    let mut i = 0;
    runs.map(|mut r| {
        let row = summarise(&mut r, &variants[i](latency_messages, 1000));
        i += 1;
        row
    })
}

/// A framework run's result, after checking that nothing was lost.
fn checked(seen: Seen, messages: u64, batch: usize) -> Seen {
    assert_eq!(
        seen.samples,
        messages * batch as u64,
        "the framework lost samples"
    );
    seen
}

fn summarise(throughput_runs: &mut [f64], latency: &Seen) -> Row {
    throughput_runs.sort_by(f64::total_cmp);
    let mut l = latency.latencies_ns.clone();
    l.sort_unstable();
    Row {
        throughput: throughput_runs[throughput_runs.len() / 2],
        p50_us: percentile(&l, 0.5),
        p99_us: percentile(&l, 0.99),
    }
}

fn rate(seen: &Seen, samples: u64) -> f64 {
    (samples - seen.first_batch) as f64 / ((seen.last_ns - seen.first_ns) as f64 * 1e-9)
}

fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|c| {
            c.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_owned())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    format!(
        "{} cores, {cpu}",
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(0)
    )
}

fn startup(quick: bool) {
    let bin = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/release/segflow");
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    if !bin.exists() {
        println!("\n(start-up not measured: build `cargo build --release --bin segflow` first)");
        return;
    }
    let out = tempfile::tempdir().expect("temp dir");
    let runs = if quick { 5 } else { 20 };
    let mut walls = Vec::new();
    for _ in 0..runs {
        let started = Instant::now();
        let status = std::process::Command::new(&bin)
            .current_dir(&root)
            .args(["run", "graphs/demo.toml", "--set"])
            .arg(format!("sink.path={}", out.path().join("o.csv").display()))
            .stderr(std::process::Stdio::null())
            .status()
            .expect("segflow runs");
        walls.push(started.elapsed().as_secs_f64() * 1e3);
        assert!(status.success());
    }
    walls.sort_by(f64::total_cmp);
    let started = Instant::now();
    let session = zenoh::open(hermetic_config()).wait().expect("zenoh opens");
    let open_ms = started.elapsed().as_secs_f64() * 1e3;
    session.close().wait().expect("closes");
    println!(
        "\n### Start-up: `segflow run graphs/demo.toml` (3 nodes, 1500-sample CSV), whole process, {runs} runs\n"
    );
    println!("| min | median | max | zenoh::open alone |");
    println!("|---|---|---|---|");
    println!(
        "| {:.1} ms | {:.1} ms | {:.1} ms | {open_ms:.1} ms |",
        walls[0],
        walls[walls.len() / 2],
        walls[walls.len() - 1]
    );
}

/// The publishing side of the cross-process part, run in a child process.
fn child(role: &str) {
    let parts: Vec<&str> = role.split('|').collect();
    match parts.as_slice() {
        ["framework", graph_path] => {
            let registry = registry();
            let text = std::fs::read_to_string(graph_path).expect("graph written");
            let graph = load_str("bench.toml", &text, &[], &registry).expect("valid");
            let options = RunOptions {
                machine: "a".into(),
                ..RunOptions::default()
            };
            let rt = tokio::runtime::Builder::new_multi_thread()
                .enable_all()
                .build()
                .expect("tokio");
            rt.block_on(run(&plan(&graph), &registry, options))
                .expect("runs");
        }
        ["raw", endpoint, messages, size, interval_us] => {
            let mut settings = toml::Table::new();
            settings.insert(
                "listen".into(),
                toml::Value::Array(vec![(*endpoint).into()]),
            );
            let config = segflow_runtime::transport::session_config("bench", &settings, None)
                .expect("valid");
            let session = zenoh::open(config).wait().expect("zenoh opens");
            let publisher = session
                .declare_publisher("raw/x")
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .wait()
                .expect("publishes");
            while !publisher
                .matching_status()
                .wait()
                .expect("status")
                .matching()
            {
                std::thread::sleep(Duration::from_millis(5));
            }
            let (messages, size, interval_us): (u64, usize, u64) = (
                messages.parse().unwrap(),
                size.parse().unwrap(),
                interval_us.parse().unwrap(),
            );
            publish_raw(&publisher, messages, size, interval_us);
            // Stay until the subscriber has everything.
            while publisher
                .matching_status()
                .wait()
                .expect("status")
                .matching()
            {
                std::thread::sleep(Duration::from_millis(5));
            }
        }
        _ => panic!("unknown child role {role}"),
    }
}

/// Raw Zenoh's source: a fresh `size`-byte payload per message, its send time in the first 8
/// bytes, `interval_us` apart (0: back to back).
fn publish_raw(
    publisher: &zenoh::pubsub::Publisher<'_>,
    messages: u64,
    size: usize,
    interval_us: u64,
) {
    let template = vec![7u8; size];
    for _ in 0..messages {
        if interval_us > 0 {
            std::thread::sleep(Duration::from_micros(interval_us));
        }
        let mut payload = template.clone();
        payload[..8].copy_from_slice(&clock().to_le_bytes());
        publisher.put(payload).wait().expect("put");
    }
}

const CHILD: &str = "SEGFLOW_BENCH_CHILD";

fn spawn_child(role: String) -> std::process::Child {
    std::process::Command::new(std::env::current_exe().expect("own path"))
        .env(CHILD, role)
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("child starts")
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Source on machine `a` (a child process), sink on machine `b` (this process), over TCP on
/// loopback.
fn framework_two_processes(
    rt: &tokio::runtime::Runtime,
    messages: u64,
    batch: usize,
    interval_us: u64,
) -> Seen {
    let port = free_port();
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("graph.toml");
    let text = format!(
        "[graph]\nname = \"cross\"\n[zenoh.a]\nlisten = [\"tcp/127.0.0.1:{port}\"]\n[zenoh.b]\nconnect = [\"tcp/127.0.0.1:{port}\"]\n[nodes.src]\nkind = \"bench.source\"\nmachine = \"a\"\nmessages = {messages}\nbatch = {batch}\ninterval_us = {interval_us}\n[nodes.sink]\nkind = \"bench.sink\"\nmachine = \"b\"\ninput = \"src.out\"\n"
    );
    std::fs::write(&path, &text).expect("graph written");
    let mut child = spawn_child(format!("framework|{}", path.display()));
    let registry = registry();
    let graph = load_str("bench.toml", &text, &[], &registry).expect("valid");
    let options = RunOptions {
        machine: "b".into(),
        ..RunOptions::default()
    };
    rt.block_on(run(&plan(&graph), &registry, options))
        .expect("runs");
    child.wait().expect("child ends");
    SEEN.lock().unwrap().take().expect("the sink reported")
}

fn raw_two_processes(messages: u64, batch: u64, size: usize, interval_us: u64) -> Seen {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut child = spawn_child(format!("raw|{endpoint}|{messages}|{size}|{interval_us}"));
    let mut settings = toml::Table::new();
    settings.insert("connect".into(), toml::Value::Array(vec![endpoint.into()]));
    let session = zenoh::open(
        segflow_runtime::transport::session_config("bench", &settings, None).expect("valid"),
    )
    .wait()
    .expect("opens");
    let (tx, rx) = flume::bounded::<zenoh::sample::Sample>(64);
    let subscriber = session
        .declare_subscriber("raw/x")
        .callback(move |s| {
            let _ = tx.send(s);
        })
        .wait()
        .expect("subscribes");
    let mut seen = Seen::default();
    for m in 0..messages {
        let s = rx.recv().expect("delivered");
        let now = clock();
        let sent = i64::from_le_bytes(s.payload().to_bytes()[..8].try_into().expect("8 bytes"));
        if m == 0 {
            seen.first_ns = now;
            seen.first_batch = batch;
        }
        seen.last_ns = now;
        seen.latencies_ns.push(now - sent);
    }
    drop(subscriber);
    child.wait().expect("child ends");
    session.close().wait().expect("closes");
    seen
}

fn two_processes(rt: &tokio::runtime::Runtime, quick: bool, repeats: usize) {
    println!("\n## Two processes on loopback (TCP), against raw Zenoh\n");
    println!(
        "A source in a child process, a sink in this one; raw Zenoh: a publisher in a child process, a subscriber here, same payload sizes. Ratios are segflow / raw.\n"
    );
    println!(
        "| batch | payload | raw zenoh samples/s | segflow samples/s (ratio) | latency p50 / p99 µs: raw · segflow |"
    );
    println!("|---|---|---|---|---|");
    for batch in [1usize, 64, 1024] {
        let Sizes {
            messages,
            latency_messages,
            size,
        } = sizes(batch, quick, 2_000_000, 50_000);
        let [r, f] = compare(
            [
                Box::new(|m, interval| raw_two_processes(m, batch as u64, size, interval)),
                Box::new(|m, interval| {
                    checked(framework_two_processes(rt, m, batch, interval), m, batch)
                }),
            ],
            messages,
            latency_messages,
            batch,
            repeats,
        );
        println!(
            "| {batch} | {size} B | {:.3e} | {:.3e} ({:.2}) | {:.0} / {:.0} · {:.0} / {:.0} |",
            r.throughput,
            f.throughput,
            f.throughput / r.throughput,
            r.p50_us,
            r.p99_us,
            f.p50_us,
            f.p99_us
        );
    }
}

fn main() {
    if let Ok(role) = std::env::var(CHILD) {
        child(&role);
        return;
    }
    let quick = std::env::args().any(|a| a == "--quick");
    let repeats = if quick { 1 } else { 5 };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .expect("tokio");
    println!("## Pipeline overhead against raw Zenoh\n");
    println!(
        "Machine: {}. Throughput: median of {repeats} back-to-back runs, timed from the first message received to the last. Latency: paced sending (1 message per ms), sink receive time minus source send time.\n",
        machine()
    );
    println!(
        "Variants: raw Zenoh; segflow with `direct` same-process edges (the default); segflow with `--local-edges zenoh` (every edge encoded and sent through Zenoh, as between machines). Ratios are segflow / raw, higher is better.\n"
    );
    println!(
        "| hops | batch | payload | raw zenoh samples/s | segflow direct samples/s (ratio) | segflow over zenoh samples/s (ratio) | latency p50 / p99 µs: raw · direct · over zenoh |"
    );
    println!("|---|---|---|---|---|---|---|");
    for hops in [1usize, 4, 16] {
        for batch in [1usize, 64, 1024] {
            let Sizes {
                messages,
                latency_messages,
                size,
            } = sizes(batch, quick, 4_000_000, 100_000);
            let [r, d, z] = compare(
                [
                    Box::new(|m, interval| raw(hops, m, batch as u64, size, interval)),
                    Box::new(|m, interval| {
                        checked(
                            rt.block_on(framework(LocalEdges::Direct, hops, m, batch, interval)),
                            m,
                            batch,
                        )
                    }),
                    Box::new(|m, interval| {
                        checked(
                            rt.block_on(framework(LocalEdges::Zenoh, hops, m, batch, interval)),
                            m,
                            batch,
                        )
                    }),
                ],
                messages,
                latency_messages,
                batch,
                repeats,
            );
            println!(
                "| {hops} | {batch} | {size} B | {:.3e} | {:.3e} ({:.2}) | {:.3e} ({:.2}) | {:.0} / {:.0} · {:.0} / {:.0} · {:.0} / {:.0} |",
                r.throughput,
                d.throughput,
                d.throughput / r.throughput,
                z.throughput,
                z.throughput / r.throughput,
                r.p50_us,
                r.p99_us,
                d.p50_us,
                d.p99_us,
                z.p50_us,
                z.p99_us
            );
        }
    }
    two_processes(&rt, quick, repeats);
    startup(quick);
}
