//! Graphs run in-process over Zenoh: data arrives whole, end-of-stream ends the run, queues
//! keep their policy, failures name the node, and a stop request drains and flushes.

use std::path::Path;
use std::time::Duration;

use segflow::graph::{Override, load_str, plan::plan};
use segflow::message::{Body, Channel, now_ns};
use segflow::{
    BuildContext, Flow, InputPort, Message, MessageKind, Node, NodeError, NodeKind, OutputPort,
    Outputs, ParamError, Registry, Samples,
};
use segflow_runtime::runtime::{LocalEdges, RunError, RunOptions, RunReport, StopSignal, run};

/// Emits `count` batches of one sample (`count = 0`: forever), each value its index.
struct Counter {
    count: u64,
    sent: u64,
}

#[derive(serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct CounterParams {
    /// Batches to send; 0 sends until stopped.
    count: u64,
}

impl NodeKind for Counter {
    type Params = CounterParams;
    const KIND: &'static str = "test.counter";
    const SUMMARY: &'static str = "counts";
    const INPUTS: &'static [InputPort] = &[];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "",
    }];
    fn build(p: CounterParams, _: &BuildContext) -> Result<Self, ParamError> {
        Ok(Counter {
            count: p.count,
            sent: 0,
        })
    }
}

impl Node for Counter {
    fn produce(&mut self, out: &mut Outputs) -> Result<Flow, NodeError> {
        if self.count > 0 && self.sent == self.count {
            return Ok(Flow::Finished);
        }
        let channels: std::sync::Arc<[Channel]> = vec![Channel::new("n", "")].into();
        out.send_samples(
            0,
            "count",
            Samples {
                recv_time_ns: now_ns(),
                channels,
                timestamps_ns: vec![self.sent as i64 * 1000],
                values: vec![self.sent as f64],
            },
        );
        self.sent += 1;
        if self.count == 0 {
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(Flow::Continue)
    }
}

/// Passes messages on; fails at message `fail_at` (by error or by panic), sleeps `delay_ms`
/// per message.
struct Faulty {
    fail_at: u64,
    panic: bool,
    delay_ms: u64,
    seen: u64,
}

#[derive(serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct FaultyParams {
    /// Message number that fails; 0 never fails.
    #[serde(default)]
    fail_at: u64,
    /// Panic instead of returning an error.
    #[serde(default)]
    panic: bool,
    /// Delay per message in ms.
    #[serde(default)]
    delay_ms: u64,
}

impl NodeKind for Faulty {
    type Params = FaultyParams;
    const KIND: &'static str = "test.faulty";
    const SUMMARY: &'static str = "fails on purpose";
    const INPUTS: &'static [InputPort] = &[InputPort::new("input", &[MessageKind::Samples], "")];
    const OUTPUTS: &'static [OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::Samples,
        doc: "",
    }];
    fn build(p: FaultyParams, _: &BuildContext) -> Result<Self, ParamError> {
        Ok(Faulty {
            fail_at: p.fail_at,
            panic: p.panic,
            delay_ms: p.delay_ms,
            seen: 0,
        })
    }
}

impl Node for Faulty {
    fn process(&mut self, _: usize, msg: Message, out: &mut Outputs) -> Result<(), NodeError> {
        self.seen += 1;
        if self.seen == self.fail_at {
            if self.panic {
                panic!("exploded at message {}", self.seen);
            }
            anyhow::bail!("refused message {}", self.seen);
        }
        std::thread::sleep(Duration::from_millis(self.delay_ms));
        out.send(0, msg);
        Ok(())
    }
}

fn registry() -> Registry {
    let mut r = segflow_nodes::registry();
    r.register::<Counter>().register::<Faulty>();
    r
}

async fn run_text(text: &str, overrides: &[&str], stop: StopSignal) -> Result<RunReport, RunError> {
    run_with(text, overrides, stop, LocalEdges::Direct).await
}

async fn run_with(
    text: &str,
    overrides: &[&str],
    stop: StopSignal,
    local_edges: LocalEdges,
) -> Result<RunReport, RunError> {
    let registry = registry();
    let overrides: Vec<Override> = overrides
        .iter()
        .map(|o| Override::parse(o).unwrap())
        .collect();
    let graph =
        load_str("test.toml", text, &overrides, &registry).unwrap_or_else(|e| panic!("{e}"));
    let deployment = plan(&graph);
    let options = RunOptions {
        stop,
        local_edges,
        ..RunOptions::default()
    };
    run(&deployment, &registry, options).await
}

const BOTH: [LocalEdges; 2] = [LocalEdges::Direct, LocalEdges::Zenoh];

fn write_csv(path: &Path, rows: usize) {
    let mut s = String::from("t,fx[N],fy[N]\n");
    for i in 0..rows {
        s.push_str(&format!(
            "{},{},{}\n",
            i as f64 * 0.008,
            (i as f64).sin(),
            -(i as f64) * 0.5
        ));
    }
    std::fs::write(path, s).unwrap();
}

fn lines(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(str::to_owned)
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replay_to_sinks_carries_every_sample_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("ft.csv");
    write_csv(&input, 1000);
    let graph = format!(
        r#"
[nodes.ft]
kind = "replay.csv"
path = "{}"
batch = 7
[nodes.csv]
kind = "sink.csv"
path = "{}"
input = "ft.out"
[nodes.json]
kind = "sink.jsonl"
path = "{}"
inputs = ["ft.out"]
"#,
        input.display(),
        dir.path().join("out.csv").display(),
        dir.path().join("out.jsonl").display()
    );
    let report = run_text(&graph, &[], StopSignal::new()).await.unwrap();
    // CSV out equals CSV in, value for value.
    let parse = |p: &Path| -> Vec<Vec<f64>> {
        lines(p)
            .iter()
            .skip(1)
            .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
            .collect()
    };
    let (written, read) = (parse(&dir.path().join("out.csv")), parse(&input));
    assert_eq!(written.len(), read.len());
    for (w, r) in written.iter().zip(&read) {
        // Times travel as whole nanoseconds; values bit for bit.
        assert!((w[0] - r[0]).abs() < 1e-9, "{w:?} {r:?}");
        assert_eq!(w[1..], r[1..]);
    }
    assert_eq!(lines(&dir.path().join("out.csv"))[0], "t,fx[N],fy[N]");
    let json = lines(&dir.path().join("out.jsonl"));
    assert_eq!(json.len(), 1000);
    let last: serde_json::Value = serde_json::from_str(&json[999]).unwrap();
    assert_eq!(last["values"]["fy[N]"], serde_json::json!(-499.5));
    assert_eq!(last["type"], "sample");
    // 1000 samples in batches of 7: 143 data messages plus end-of-stream.
    for e in &report.edges {
        assert_eq!((e.samples, e.messages, e.dropped), (1000, 144, 0), "{e:?}");
    }
    assert!(!report.stopped);
    let summary = report.to_string();
    assert!(summary.contains("wrote 1000 rows to"), "{summary}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn same_input_same_output_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("ft.csv");
    write_csv(&input, 500);
    let graph = format!(
        "[nodes.ft]\nkind = \"replay.csv\"\npath = \"{}\"\n[nodes.lpf]\nkind = \"signal.lowpass\"\ncutoff_hz = 3.0\ninput = \"ft.out\"\n[nodes.sink]\nkind = \"sink.csv\"\npath = \"{}/a.csv\"\ninput = \"lpf.out\"\n",
        input.display(),
        dir.path().display()
    );
    run_text(&graph, &[], StopSignal::new()).await.unwrap();
    let b = format!("sink.path={}/b.csv", dir.path().display());
    run_text(&graph, &[&b, "ft.batch=1"], StopSignal::new())
        .await
        .unwrap();
    let a = std::fs::read(dir.path().join("a.csv")).unwrap();
    assert_eq!(a, std::fs::read(dir.path().join("b.csv")).unwrap());
    assert_eq!(lines(&dir.path().join("a.csv")).len(), 501);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_failing_node_is_named_and_downstream_still_flushes() {
    for (panic, edges) in [
        (false, LocalEdges::Direct),
        (true, LocalEdges::Direct),
        (false, LocalEdges::Zenoh),
        (true, LocalEdges::Zenoh),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let graph = format!(
            "[nodes.src]\nkind = \"test.counter\"\ncount = 100\n[nodes.bad]\nkind = \"test.faulty\"\nfail_at = 10\npanic = {panic}\ninput = \"src.out\"\n[nodes.sink]\nkind = \"sink.csv\"\npath = \"{}/out.csv\"\ninput = \"bad.out\"\n",
            dir.path().display()
        );
        let err = run_with(&graph, &[], StopSignal::new(), edges)
            .await
            .unwrap_err();
        let text = err.to_string();
        let cause = if panic {
            "panicked: exploded at message 10"
        } else {
            "refused message 10"
        };
        let out = dir.path().join("out.csv");
        assert_eq!(
            text,
            format!(
                "node `bad` (test.faulty) failed: {cause}\nwhat the nodes did:\n  sink: wrote 9 rows to {}.partial ({} is as it was: the run failed)",
                out.display(),
                out.display()
            )
        );
        // The nine messages before the failure reached the file, kept beside the output.
        assert_eq!(lines(&dir.path().join("out.csv.partial")).len(), 1 + 9);
        assert!(!out.exists());
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn drop_oldest_queues_drop_and_count_block_queues_lose_nothing() {
    for edges in BOTH {
        drop_oldest_case(edges).await;
    }
}

async fn drop_oldest_case(edges: LocalEdges) {
    let dir = tempfile::tempdir().unwrap();
    let graph = format!(
        r#"
[nodes.src]
kind = "test.counter"
count = 300
[nodes.slow]
kind = "test.faulty"
delay_ms = 2
input = {{ from = "src.out", queue_size = 2, queue_policy = "drop_oldest" }}
[nodes.sink]
kind = "sink.csv"
path = "{0}/dropped.csv"
input = "slow.out"
[nodes.slow2]
kind = "test.faulty"
delay_ms = 1
input = {{ from = "src.out", queue_size = 2 }}
[nodes.sink2]
kind = "sink.csv"
path = "{0}/kept.csv"
input = "slow2.out"
"#,
        dir.path().display()
    );
    let report = run_with(&graph, &[], StopSignal::new(), edges)
        .await
        .unwrap();
    let edge = |to: &str| report.edges.iter().find(|e| e.to == to).unwrap().clone();
    let lossy = edge("slow.input");
    assert!(lossy.dropped > 0, "{lossy:?}");
    // Every message was either delivered or counted as dropped; end-of-stream is never dropped.
    assert_eq!(lossy.messages + lossy.dropped, 301, "{lossy:?}");
    assert_eq!(
        lines(&dir.path().join("dropped.csv")).len() as u64,
        1 + lossy.messages - 1
    );
    let kept = edge("slow2.input");
    assert_eq!((kept.messages, kept.dropped), (301, 0));
    assert_eq!(lines(&dir.path().join("kept.csv")).len(), 301);
    assert!(
        report
            .to_string()
            .contains("messages were dropped by drop_oldest queues")
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stop_request_drains_and_flushes() {
    let dir = tempfile::tempdir().unwrap();
    let graph = format!(
        "[nodes.src]\nkind = \"test.counter\"\ncount = 0\n[nodes.sink]\nkind = \"sink.csv\"\npath = \"{}/out.csv\"\ninput = \"src.out\"\n",
        dir.path().display()
    );
    let stop = StopSignal::new();
    let stopper = stop.clone();
    tokio::spawn(async move {
        tokio::time::sleep(Duration::from_millis(300)).await;
        stopper.request();
    });
    let report = tokio::time::timeout(Duration::from_secs(10), run_text(&graph, &[], stop))
        .await
        .expect("the run stops")
        .unwrap();
    assert!(report.stopped);
    let rows = lines(&dir.path().join("out.csv"));
    let delivered = report.edges[0].samples as usize;
    assert!(delivered > 10, "{delivered}");
    assert_eq!(
        rows.len(),
        delivered + 1,
        "every delivered sample is in the file"
    );
    // Rows are the counter's values in order, none missing.
    for (i, row) in rows.iter().skip(1).enumerate() {
        assert_eq!(row.split(',').nth(1).unwrap(), i.to_string());
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_multi_input_sink_waits_for_every_stream() {
    let dir = tempfile::tempdir().unwrap();
    let graph = format!(
        "[nodes.a]\nkind = \"test.counter\"\ncount = 50\n[nodes.b]\nkind = \"test.counter\"\ncount = 70\n[nodes.sink]\nkind = \"sink.jsonl\"\npath = \"{}/out.jsonl\"\ninputs = [\"a.out\", \"b.out\"]\n",
        dir.path().display()
    );
    run_text(&graph, &[], StopSignal::new()).await.unwrap();
    assert_eq!(lines(&dir.path().join("out.jsonl")).len(), 120);
}

/// A full disk (here /dev/full behind the sink's working file) fails the run naming the sink,
/// the file and how many of its lines are whole; the earlier output stays as it was.
#[tokio::test(flavor = "multi_thread")]
async fn a_full_disk_names_the_sink_and_what_is_whole() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("ft.csv");
    std::fs::write(&input, "t,fx[N]\n0,1\n0.008,2\n").unwrap();
    let out = dir.path().join("o.csv");
    std::fs::write(&out, "earlier\n").unwrap();
    std::os::unix::fs::symlink("/dev/full", dir.path().join("o.csv.partial")).unwrap();
    let graph = format!(
        "[nodes.ft]\nkind = \"replay.csv\"\npath = \"{}\"\n[nodes.sink]\nkind = \"sink.csv\"\npath = \"{}\"\ninput = \"ft.out\"\n",
        input.display(),
        out.display()
    );
    let err = run_text(&graph, &[], StopSignal::new())
        .await
        .unwrap_err()
        .to_string();
    assert!(
        err.starts_with("node `sink` (sink.csv) failed: writing ")
            && err.contains("o.csv.partial: No space left on device")
            && err.contains("it holds the first 0 lines, each whole"),
        "{err}"
    );
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "earlier\n");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bad_csv_names_file_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("ft.csv");
    std::fs::write(&input, "t,fx[N]\n0,1\n0.008,abc\n").unwrap();
    let graph = format!(
        "[nodes.ft]\nkind = \"replay.csv\"\npath = \"{}\"\n[nodes.sink]\nkind = \"sink.csv\"\npath = \"{}/o.csv\"\ninput = \"ft.out\"\n",
        input.display(),
        dir.path().display()
    );
    let err = run_text(&graph, &[], StopSignal::new())
        .await
        .unwrap_err()
        .to_string();
    assert!(err.starts_with("node `ft` (replay.csv) failed: "), "{err}");
    assert!(
        err.contains("ft.csv line 3: column `fx[N]`: expected a number, found a cell of 3 characters that is not one"),
        "{err}"
    );
    // The bad cell's text is not echoed: the file need not be the one the user meant.
    assert!(!err.contains("abc"), "{err}");
    // The row read before the bad one reached the sink, whose file stays aside: the run
    // failed, so an earlier o.csv is not replaced by a partial one.
    assert!(err.contains("what the nodes did:\n  ft: "), "{err}");
    assert!(
        err.contains("sink: wrote 1 rows to ")
            && err.contains("o.csv is as it was: the run failed"),
        "{err}"
    );
    assert_eq!(
        std::fs::read_to_string(dir.path().join("o.csv.partial")).unwrap(),
        "t,fx[N]\n0,1\n"
    );
    assert!(!dir.path().join("o.csv").exists());
    std::fs::write(dir.path().join("o.csv"), "earlier\n").unwrap();
    run_text(&graph, &[], StopSignal::new()).await.unwrap_err();
    assert_eq!(
        std::fs::read_to_string(dir.path().join("o.csv")).unwrap(),
        "earlier\n",
        "a failed run leaves the earlier file as it was"
    );

    std::fs::write(&input, "time,fx[N]\n0,1\n").unwrap();
    let err = run_text(&graph, &[], StopSignal::new())
        .await
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("line 1: the first column must be `t`"),
        "{err}"
    );

    let missing = graph.replace(&input.display().to_string(), "/nonexistent/x.csv");
    let err = run_text(&missing, &[], StopSignal::new())
        .await
        .unwrap_err()
        .to_string();
    assert!(err.contains("cannot open /nonexistent/x.csv"), "{err}");
}

#[test]
fn nodes_can_be_driven_without_a_runtime() {
    // The node contract is usable directly: what a golden-file test or a benchmark does.
    let registry = registry();
    let info = registry.get("signal.lowpass").unwrap();
    let table: toml::Table = toml::from_str("cutoff_hz = 1.0\ninitial = \"zero\"").unwrap();
    let ctx = BuildContext {
        node_id: "lpf".into(),
        graph: "g".into(),
        inputs: vec![MessageKind::Samples],
        sources: Vec::new(),
        bus: None,
    };
    let mut node = info.build(table, &ctx).unwrap();
    let mut out = Outputs::collecting(info.outputs);
    let batch = Samples {
        recv_time_ns: 0,
        channels: vec![Channel::new("x", "")].into(),
        timestamps_ns: vec![0, 1_000_000_000],
        values: vec![1.0, 1.0],
    };
    node.process(0, Message::new("s", Body::Samples(batch)), &mut out)
        .unwrap();
    let sent = out.take(0);
    let Body::Samples(s) = &sent[0].body else {
        panic!("samples expected")
    };
    let expected = 1.0 - (-2.0 * std::f64::consts::PI).exp();
    assert_eq!(s.values[0], 0.0);
    assert!((s.values[1] - expected).abs() < 1e-12);
}

#[test]
fn every_stage_is_a_plain_serde_type() {
    let registry = registry();
    let text = "[graph]\nname = \"g\"\n[nodes.src]\nkind = \"test.counter\"\ncount = 3\n[nodes.sink]\nkind = \"sink.csv\"\npath = \"x.csv\"\ninput = { from = \"src.out\", queue_size = 8, queue_policy = \"drop_oldest\" }\n";
    let parsed = segflow::graph::spec::parse("g.toml", text, &[]).unwrap();
    let spec_json = serde_json::to_string(&parsed.spec).unwrap();
    assert_eq!(
        serde_json::from_str::<segflow::graph::GraphSpec>(&spec_json).unwrap(),
        parsed.spec
    );
    let graph = segflow::graph::check::check(parsed, &registry).unwrap();
    let back: segflow::graph::Graph =
        serde_json::from_str(&serde_json::to_string(&graph).unwrap()).unwrap();
    assert_eq!(back, graph);
    let deployment = plan(&graph);
    let back: segflow::graph::Deployment =
        serde_json::from_str(&serde_json::to_string(&deployment).unwrap()).unwrap();
    assert_eq!(back, deployment);
    let input = &deployment.machines[0].nodes[1].inputs[0];
    assert_eq!(
        (input.key.as_str(), input.queue_size),
        ("segflow/g/src/out", 8)
    );
    assert_eq!(input.queue_policy, segflow::graph::QueuePolicy::DropOldest);
    // A producer whose every consumer drops old data does not block on the network either.
    assert_eq!(
        deployment.machines[0].nodes[0].outputs[0].congestion,
        segflow::graph::plan::Congestion::Drop
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn direct_and_zenoh_edges_give_identical_results() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("ft.csv");
    write_csv(&input, 777);
    let graph = format!(
        "[nodes.ft]\nkind = \"replay.csv\"\npath = \"{}\"\nbatch = 10\n[nodes.lpf]\nkind = \"signal.lowpass\"\ncutoff_hz = 3.0\ninput = \"ft.out\"\n[nodes.csv]\nkind = \"sink.csv\"\npath = \"out.csv\"\ninput = \"lpf.out\"\n[nodes.json]\nkind = \"sink.jsonl\"\npath = \"out.jsonl\"\ninputs = [\"lpf.out\", \"ft.out\"]\n",
        input.display()
    );
    let mut results = Vec::new();
    for edges in BOTH {
        let sub = dir.path().join(format!("{edges:?}"));
        let csv = format!("csv.path={}/out.csv", sub.display());
        let json = format!("json.path={}/out.jsonl", sub.display());
        let report = run_with(&graph, &[&csv, &json], StopSignal::new(), edges)
            .await
            .unwrap();
        let counts: Vec<_> = report
            .edges
            .iter()
            .map(|e| {
                (
                    e.from.clone(),
                    e.to.clone(),
                    e.messages,
                    e.samples,
                    e.dropped,
                )
            })
            .collect();
        let mut json_lines = lines(&sub.join("out.jsonl"));
        // Two inputs interleave in arrival order; compare them as sets.
        json_lines.sort();
        results.push((
            std::fs::read(sub.join("out.csv")).unwrap(),
            json_lines,
            counts,
        ));
    }
    assert_eq!(results[0], results[1]);
    assert_eq!(results[0].1.len(), 2 * 777);
}
