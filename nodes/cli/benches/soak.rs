//! Soak: a live four-node graph left running, to show that memory stays flat and that every
//! sample is delivered or counted as dropped.
//!
//! `cargo bench -p segflow-cli --bench soak` (10 minutes; `-- --seconds N` for another length).
//!
//! A simulated 6-channel sensor sends one sample per message at 1 kHz of wall-clock time into a
//! consumer that takes 2 ms per message behind a `drop_oldest` queue (so about half the
//! samples are dropped there, on purpose), then a low-pass, then a CSV sink behind blocking
//! queues. Every 10 s the process's resident memory is sampled. At the end the edge counts
//! are checked: on the lossy edge, delivered + dropped = sent + 1 (end-of-stream); downstream
//! nothing is lost; the file holds every row that reached the sink. The process exits 1 when a
//! check fails.

use std::time::{Duration, Instant};

use segflow::graph::{load_str, plan::plan};
use segflow::message::now_ns;
use segflow::{
    BuildContext, Channel, Flow, InputPort, Message, MessageKind, Node, NodeError, NodeKind,
    OutputPort, Outputs, ParamError, Registry, Samples,
};
use segflow_runtime::runtime::{LocalEdges, RunOptions, StopSignal, run};

const RATE_HZ: u64 = 1000;

/// The simulated sensor: 6 channels of a slow sine at `RATE_HZ`, paced by the wall clock.
struct Sensor {
    started: Option<Instant>,
    sent: u64,
}

#[derive(serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct NoParams {}

impl NodeKind for Sensor {
    type Params = NoParams;
    const KIND: &'static str = "soak.sensor";
    const SUMMARY: &'static str = "a simulated 6-channel sensor at 1 kHz of wall-clock time";
    const INPUTS: &'static [InputPort] = &[];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "one sample per message",
    }];
    fn build(_: NoParams, _: &BuildContext) -> Result<Self, ParamError> {
        Ok(Sensor {
            started: None,
            sent: 0,
        })
    }
}

impl Node for Sensor {
    fn produce(&mut self, out: &mut Outputs) -> Result<Flow, NodeError> {
        let started = *self.started.get_or_insert_with(Instant::now);
        let due = started + Duration::from_micros(self.sent * 1_000_000 / RATE_HZ);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let t = self.sent as f64 / RATE_HZ as f64;
        let channels: std::sync::Arc<[Channel]> = ["fx", "fy", "fz", "tx", "ty", "tz"]
            .iter()
            .map(|n| Channel::new(*n, "N"))
            .collect::<Vec<_>>()
            .into();
        out.send_samples(
            0,
            "ft",
            Samples {
                recv_time_ns: now_ns(),
                channels,
                timestamps_ns: vec![(self.sent * 1_000_000_000 / RATE_HZ) as i64],
                values: (0..6).map(|c| (t + c as f64).sin()).collect(),
            },
        );
        self.sent += 1;
        Ok(Flow::Continue)
    }

    fn summary(&self) -> Option<String> {
        Some(format!("sent {} samples", self.sent))
    }
}

/// A consumer slower than the sensor: 2 ms per message.
struct Slow;

impl NodeKind for Slow {
    type Params = NoParams;
    const KIND: &'static str = "soak.slow";
    const SUMMARY: &'static str = "passes messages on, 2 ms each";
    const INPUTS: &'static [InputPort] = &[InputPort::new("input", &[MessageKind::Samples], "")];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "",
    }];
    fn build(_: NoParams, _: &BuildContext) -> Result<Self, ParamError> {
        Ok(Slow)
    }
}

impl Node for Slow {
    fn process(&mut self, _: usize, msg: Message, out: &mut Outputs) -> Result<(), NodeError> {
        std::thread::sleep(Duration::from_millis(2));
        out.send(0, msg);
        Ok(())
    }
}

/// The process's resident memory in KiB (Linux).
fn rss_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmRSS:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        })
        .unwrap_or(0)
}

fn seconds_arg() -> u64 {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == "--seconds")
        .and_then(|i| args.get(i + 1))
        .map(|s| s.parse().expect("--seconds takes a whole number"))
        .unwrap_or(600)
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let seconds = seconds_arg();
    let dir = tempfile::tempdir().expect("a scratch folder");
    let out_csv = dir.path().join("soak.csv");
    let graph = format!(
        r#"
[nodes.sensor]
kind = "soak.sensor"
[nodes.slow]
kind = "soak.slow"
input = {{ from = "sensor.out", queue_size = 64, queue_policy = "drop_oldest" }}
[nodes.lowpass]
kind = "signal.lowpass"
cutoff_hz = 8.0
input = "slow.out"
[nodes.sink]
kind = "sink.csv"
path = "{}"
input = "lowpass.out"
"#,
        out_csv.display()
    );
    let mut registry: Registry = segflow_nodes::registry();
    registry.register::<Sensor>().register::<Slow>();
    let graph = load_str("soak.toml", &graph, &[], &registry).expect("the soak graph checks");
    let deployment = plan(&graph);
    let stop = StopSignal::new();
    let options = RunOptions {
        stop: stop.clone(),
        local_edges: LocalEdges::Direct,
        ..RunOptions::default()
    };
    println!(
        "soak: {seconds} s of a 1 kHz sensor -> 2 ms/message consumer (drop_oldest) -> low-pass -> CSV"
    );
    let sampler = tokio::spawn(async move {
        let started = Instant::now();
        let mut samples = vec![(0u64, rss_kib())];
        while started.elapsed() < Duration::from_secs(seconds) {
            tokio::time::sleep(Duration::from_secs(10).min(Duration::from_secs(seconds))).await;
            let at = started.elapsed().as_secs();
            samples.push((at, rss_kib()));
            println!("  {at:>4} s  RSS {} KiB", rss_kib());
        }
        stop.request();
        samples
    });
    let report = run(&deployment, &registry, options)
        .await
        .expect("the soak run ends cleanly");
    let rss = sampler.await.expect("the sampler ends");
    println!("{report}");

    let mut failures = Vec::new();
    let edge = |to: &str| report.edges.iter().find(|e| e.to == to).cloned();
    let (Some(lossy), Some(kept), Some(last)) = (
        edge("slow.input"),
        edge("lowpass.input"),
        edge("sink.input"),
    ) else {
        panic!("the report names every edge: {report}");
    };
    let sent = report
        .summaries
        .iter()
        .find(|(id, _)| id == "sensor")
        .and_then(|(_, s)| s.split_whitespace().nth(1)?.parse::<u64>().ok())
        .expect("the sensor says how many it sent");
    if lossy.messages + lossy.dropped != sent + 1 {
        failures.push(format!(
            "lossy edge: {} delivered + {} dropped != {} sent + end-of-stream",
            lossy.messages, lossy.dropped, sent
        ));
    }
    if kept.dropped != 0 || last.dropped != 0 || kept.messages != lossy.messages {
        failures.push(format!("blocking edges lost messages: {kept:?} {last:?}"));
    }
    let rows = std::fs::read_to_string(&out_csv)
        .map(|t| t.lines().count().saturating_sub(1) as u64)
        .unwrap_or(0);
    if rows != last.samples {
        failures.push(format!(
            "the file holds {rows} rows, the sink received {}",
            last.samples
        ));
    }
    // After the first minute (allocator and queues warmed up) memory must stay flat.
    let warm: Vec<u64> = rss
        .iter()
        .filter(|(at, _)| *at >= 60.min(seconds / 2))
        .map(|(_, kib)| *kib)
        .collect();
    let (low, high) = (
        warm.iter().copied().min().unwrap_or(0),
        warm.iter().copied().max().unwrap_or(0),
    );
    let spread = if low > 0 {
        (high - low) as f64 / low as f64
    } else {
        0.0
    };
    println!(
        "sent {sent}, delivered past the lossy queue {}, dropped there {}, rows in the file {rows}; RSS after warm-up {low}..{high} KiB ({:.1} % spread)",
        lossy.messages,
        lossy.dropped,
        spread * 100.0
    );
    if spread > 0.10 {
        failures.push(format!("RSS grew {:.1} % after warm-up", spread * 100.0));
    }
    if failures.is_empty() {
        println!("soak: all checks hold");
    } else {
        for f in &failures {
            eprintln!("soak: FAILED: {f}");
        }
        std::process::exit(1);
    }
}
