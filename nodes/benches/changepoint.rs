//! The change-point engine's speed, and its peers on the same data in the same run.
//!
//! ```sh
//! pip install -r nodes/benches/peers/requirements.txt     # Python peers (optional)
//! cargo bench -p segflow-nodes --bench changepoint          # add `-- --quick`, `-- --slow`
//! ```
//!
//! Peers run as separate processes on a CSV written here: `nodes/benches/peers/peers.py`
//! (bayescd 0.4, ruptures 1.1.10) and `nodes/benches/peers/changepoint-crate` (the Rust
//! `changepoint` crate 0.15, built here on first use into `target/peers`). A peer that cannot
//! run is reported as not run, with the reason. `--slow` adds bayescd's offline recursion on
//! 3000 samples (about ten minutes). Times are wall-clock medians; segflow runs on one core.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use segflow_nodes::maths::changepoint::autoregressive::Autoregressive;
use segflow_nodes::maths::changepoint::bocpd::{Bocpd, Rule};
use segflow_nodes::maths::changepoint::fearnhead::Fearnhead;
use segflow_nodes::maths::changepoint::model::ObservationModel;
use segflow_nodes::maths::changepoint::normal_gamma::NormalGamma;
use segflow_nodes::maths::changepoint::zero_mean::ZeroMean;

mod common;

use common::{Rng, node};
use segflow::message::Body;
use segflow::{Flow, Message};

/// Zero-mean noise, `channels` wide, whose per-channel scale (uniform in 0.2..3) changes at
/// five evenly spaced points: the reference's test signal.
fn scale_changes(n: usize, channels: usize, seed: u64) -> (Vec<f64>, Vec<usize>) {
    let mut rng = Rng(seed);
    let changes: Vec<usize> = (1..6).map(|k| k * n / 6).collect();
    let mut data = Vec::with_capacity(n * channels);
    let mut scales = vec![1.0; channels];
    for t in 0..n {
        if t == 0 || changes.contains(&t) {
            scales
                .iter_mut()
                .for_each(|s| *s = 0.2 + 2.8 * rng.uniform());
        }
        for s in &scales {
            data.push(s * rng.normal());
        }
    }
    (data, changes)
}

/// Audio-like AR signal whose coefficients change every `n / 8` samples.
fn ar_audio(n: usize, seed: u64) -> Vec<f64> {
    let mut rng = Rng(seed);
    let regimes = [(1.6, -0.8), (-0.9, 0.0), (0.5, 0.3), (0.0, -0.7)];
    let (mut y1, mut y2) = (0.0, 0.0);
    (0..n)
        .map(|t| {
            let (a, b) = regimes[(t * 8 / n) % regimes.len()];
            let y = a * y1 + b * y2 + 0.1 * rng.normal();
            (y2, y1) = (y1, y);
            y
        })
        .collect()
}

fn median_time<R>(repeats: usize, mut f: impl FnMut() -> R) -> (f64, R) {
    let mut times = Vec::new();
    let mut last = None;
    for _ in 0..repeats.max(1) {
        let started = Instant::now();
        last = Some(f());
        times.push(started.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    (times[times.len() / 2], last.expect("ran at least once"))
}

fn bocpd_changes<M: ObservationModel>(
    model: M,
    data: &[f64],
    channels: usize,
    lambda: f64,
    prune: Option<f64>,
) -> (Vec<u64>, usize) {
    let mut b = Bocpd::new(model, channels, lambda, Rule::HalfDrop, prune);
    let mut most = 0;
    let changes = data
        .chunks_exact(channels)
        .filter_map(|row| {
            let c = b.step(row).change;
            most = most.max(b.live_runs());
            c
        })
        .collect();
    (changes, most)
}

/// How many of `truth` have a detection within `margin` samples, and how many detections.
fn hits(found: &[u64], truth: &[usize], margin: u64) -> String {
    let hit = truth
        .iter()
        .filter(|t| found.iter().any(|f| f.abs_diff(**t as u64) <= margin))
        .count();
    format!(
        "{hit}/{} true within {margin}, {} reported",
        truth.len(),
        found.len()
    )
}

fn write_csv(path: &Path, data: &[f64], channels: usize) {
    let mut s: String = (0..channels)
        .map(|c| format!("c{c}"))
        .collect::<Vec<_>>()
        .join(",");
    s.push('\n');
    for row in data.chunks_exact(channels) {
        s += &row
            .iter()
            .map(|v| v.to_string())
            .collect::<Vec<_>>()
            .join(",");
        s.push('\n');
    }
    std::fs::write(path, s).expect("temp file written");
}

/// A peer's answer, or why it did not run.
enum Peer {
    Ran {
        seconds: f64,
        changes: Vec<u64>,
        note: String,
    },
    NotRun(String),
}

fn run_peer(cmd: &mut Command) -> Peer {
    match cmd.output() {
        Err(e) => Peer::NotRun(format!("cannot start: {e}")),
        Ok(out) if !out.status.success() => {
            let err = String::from_utf8_lossy(&out.stderr);
            Peer::NotRun(err.lines().last().unwrap_or("failed").to_owned())
        }
        Ok(out) => match serde_json::from_slice::<serde_json::Value>(&out.stdout) {
            Ok(v) => Peer::Ran {
                seconds: v["seconds"].as_f64().unwrap_or(f64::NAN),
                changes: serde_json::from_value(v["changes"].clone()).unwrap_or_default(),
                note: v["note"].as_str().unwrap_or("").to_owned(),
            },
            Err(e) => Peer::NotRun(format!("unreadable output: {e}")),
        },
    }
}

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("in the workspace")
        .to_owned()
}

fn python_peer(task: &str, data: &Path, lambda: f64) -> Peer {
    python_peer_with(Path::new("python3"), task, data, lambda)
}

/// The PyTorch peer, from its own environment (`nodes/benches/peers/requirements-torch.txt`).
fn torch_peer(task: &str, data: &Path, lambda: f64) -> Peer {
    let python = workspace().join("target/peers/torch-venv/bin/python");
    if !python.exists() {
        return Peer::NotRun(
            "needs PyTorch in target/peers/torch-venv (nodes/benches/peers/requirements-torch.txt says how)".into(),
        );
    }
    python_peer_with(&python, task, data, lambda)
}

fn python_peer_with(python: &Path, task: &str, data: &Path, lambda: f64) -> Peer {
    run_peer(
        Command::new(python)
            .arg(workspace().join("nodes/benches/peers/peers.py"))
            .args([task, &data.display().to_string(), &lambda.to_string()]),
    )
}

fn crate_peer(variant: &str, data: &Path, lambda: f64) -> Peer {
    let root = workspace();
    let binary = root.join("target/peers/release/changepoint-peer");
    if !binary.exists() {
        let built = Command::new(env!("CARGO"))
            .args(["build", "--release", "-q", "--manifest-path"])
            .arg(root.join("nodes/benches/peers/changepoint-crate/Cargo.toml"))
            .env("CARGO_TARGET_DIR", root.join("target/peers"))
            .status();
        if !matches!(built, Ok(s) if s.success()) {
            return Peer::NotRun("the changepoint crate peer did not build".into());
        }
    }
    run_peer(Command::new(binary).args([variant, &data.display().to_string(), &lambda.to_string()]))
}

/// One table row per implementation; `ours` is the segflow time the ratio refers to.
fn peer_row(name: &str, peer: Peer, ours: f64, truth: &[usize]) {
    match peer {
        Peer::Ran {
            seconds,
            changes,
            note,
        } => {
            let found = if changes.is_empty() {
                "(not compared)".to_owned()
            } else {
                hits(&changes, truth, 10)
            };
            println!(
                "| {name} | {:.3} | {:.0}× | {found} | {note} |",
                seconds,
                seconds / ours
            );
        }
        Peer::NotRun(why) => println!("| {name} | not run | | | {why} |"),
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let quick = args.iter().any(|a| a == "--quick");
    let slow = args.iter().any(|a| a == "--slow");
    let repeats = if quick { 1 } else { 5 };
    // `--only online|offline|audio|scaling|two-stage` runs one section (for profiling).
    let only = args
        .iter()
        .position(|a| a == "--only")
        .and_then(|i| args.get(i + 1))
        .cloned();
    let wanted = |section: &str| only.as_deref().is_none_or(|o| o == section);
    let dir = tempfile::tempdir().expect("temp dir");

    println!("## Change-point engine\n");
    println!(
        "Machine: {}. segflow: release build, one thread, median of {repeats} runs. Peers: one run each, wall time of the detection call only (data loading excluded).\n",
        common::machine()
    );

    if wanted("online") {
        online(repeats, dir.path());
    }
    if wanted("offline") {
        offline(repeats, dir.path(), slow);
    }
    if wanted("audio") {
        audio(repeats, quick);
    }
    if wanted("scaling") {
        scaling(quick);
    }
    if wanted("two-stage") {
        two_stage(repeats, quick);
    }
}

/// Online BOCPD, 6 × 3750 (30 s at 125 Hz), hazard 1/250.
fn online(repeats: usize, dir: &Path) {
    let (data, truth) = scale_changes(3750, 6, 7);
    let csv = dir.join("online.csv");
    write_csv(&csv, &data, 6);
    let lambda = 250.0;
    println!("### Online BOCPD, 6 channels × 3750 samples, λ = 250, five true changes\n");
    println!(
        "| implementation | seconds | peer / segflow | change points (half-drop rule where the peer reports them) | notes |"
    );
    println!("|---|---|---|---|---|");
    // (label, Normal-Gamma rather than zero-mean, pruning): each run against the exact run
    // of its model.
    let runs: [(&str, bool, Option<f64>); 5] = [
        ("zero-mean, exact", false, None),
        ("zero-mean, pruned 1e-10", false, Some(1e-10)),
        ("zero-mean, pruned 1e-6", false, Some(1e-6)),
        ("Normal-Gamma, exact", true, None),
        ("Normal-Gamma, pruned 1e-10", true, Some(1e-10)),
    ];
    let mut exact_found: [Vec<u64>; 2] = Default::default();
    let mut times = Vec::new();
    for (label, normal_gamma, prune) in runs {
        let (seconds, (found, most)) = median_time(repeats, || {
            if normal_gamma {
                bocpd_changes(
                    NormalGamma::new(0.0, 1.0, 1.0, 1.0, 6),
                    &data,
                    6,
                    lambda,
                    prune,
                )
            } else {
                bocpd_changes(ZeroMean::new(1.0, 1.0, 6), &data, 6, lambda, prune)
            }
        });
        let note = match prune {
            None => {
                exact_found[normal_gamma as usize] = found.clone();
                format!("{most} run lengths at the end")
            }
            Some(_) => format!(
                "at most {most} live run lengths; same change points as exact: {}",
                found == exact_found[normal_gamma as usize]
            ),
        };
        println!(
            "| segflow, {label} | {seconds:.4} | | {} | {note} |",
            hits(&found, &truth, 10)
        );
        times.push(seconds);
    }
    let (ng_exact, ng_pruned) = (times[3], times[4]);
    peer_row(
        "bayescd 0.4 (NumPy), product of StudentT over channels",
        python_peer("bayescd-online", &csv, lambda),
        ng_exact,
        &truth,
    );
    peer_row(
        "changepoint crate 0.15, Bocpd, NormalGamma(0,1,1,1)",
        crate_peer("exact", &csv, lambda),
        ng_exact,
        &truth,
    );
    peer_row(
        "changepoint crate 0.15, BocpdTruncated",
        crate_peer("truncated", &csv, lambda),
        ng_pruned,
        &truth,
    );
    peer_row(
        "ruptures 1.1.10 PELT \"normal\" (offline, penalised)",
        python_peer("ruptures-pelt", &csv, lambda),
        ng_exact,
        &truth,
    );
    peer_row(
        "bayesian-changepoint 1.2.1 (PyTorch, CPU), StudentT per channel",
        torch_peer("bcp-online", &csv, lambda),
        ng_exact,
        &truth,
    );
    println!(
        "\nRatios of the Normal-Gamma peers are against segflow's Normal-Gamma run of the same kind (exact or pruned).\n"
    );
}

/// Offline Fearnhead, 1 × 3000.
fn offline(repeats: usize, dir: &Path, slow: bool) {
    let (data1, truth1) = scale_changes(3000, 1, 8);
    let csv1 = dir.join("offline.csv");
    write_csv(&csv1, &data1, 1);
    println!("### Offline Fearnhead, 1 channel × 3000 samples, zero-mean model, p = 1/250\n");
    println!("| implementation | seconds | peer / segflow | change points | notes |");
    println!("|---|---|---|---|---|");
    let exact = Fearnhead {
        p: 1.0 / 250.0,
        prune_nats: None,
    };
    let pruned = Fearnhead {
        p: 1.0 / 250.0,
        prune_nats: Some(20.0),
    };
    let (f_exact, seg) = median_time(repeats, || {
        exact.segment(&mut [ZeroMean::new(1.0, 1.0, 1)], &[], &data1, 1)
    });
    let (f_pruned, seg_p) = median_time(repeats, || {
        pruned.segment(&mut [ZeroMean::new(1.0, 1.0, 1)], &[], &data1, 1)
    });
    println!(
        "| segflow, exact (MAP, evidence and change probabilities) | {f_exact:.4} | | {} | |",
        hits(&as_u64(&seg.changes), &truth1, 10)
    );
    println!(
        "| segflow, pruned 20 nats (MAP and evidence) | {f_pruned:.4} | | {} | same MAP as exact: {} |",
        hits(&as_u64(&seg_p.changes), &truth1, 10),
        seg_p.changes == seg.changes
    );
    if slow {
        peer_row(
            "bayescd 0.4 offline, StudentT, truncate=-40",
            python_peer("bayescd-offline", &csv1, 250.0),
            f_exact,
            &truth1,
        );
    } else {
        println!(
            "| bayescd 0.4 offline, StudentT, truncate=-40 | not run | | | about 10 minutes; `-- --slow` runs it (the reference measured 603 s) |"
        );
    }
    peer_row(
        "ruptures 1.1.10 PELT \"ar\" order 2 (penalised)",
        python_peer("ruptures-ar", &csv1, 250.0),
        f_exact,
        &truth1,
    );
    peer_row(
        "bayesian-changepoint 1.2.1 (PyTorch, CPU), exact, StudentT",
        torch_peer("bcp-offline", &csv1, 250.0),
        f_exact,
        &truth1,
    );
    println!();
}

fn ar_models() -> Vec<Autoregressive> {
    (1..=3)
        .map(|p| Autoregressive::new(p, 2.0, 0.2, 1.0, 1))
        .collect()
}

fn as_u64(v: &[usize]) -> Vec<u64> {
    v.iter().map(|c| *c as u64).collect()
}

const AUDIO: Fearnhead = Fearnhead {
    p: 1e-5,
    prune_nats: Some(20.0),
};

/// Pruned Fearnhead with AR(1..3) on 30 s of 4 kHz audio.
fn audio(repeats: usize, quick: bool) {
    let n_audio = if quick { 40_000 } else { 120_000 };
    let audio = ar_audio(n_audio, 9);
    let (t_audio, seg_a) = median_time(repeats.min(3), || {
        AUDIO.segment(&mut ar_models(), &[], &audio, 1)
    });
    let truth_a: Vec<usize> = (1..8).map(|k| k * n_audio / 8).collect();
    println!(
        "### Pruned Fearnhead, AR(1), AR(2), AR(3), {n_audio} audio samples (4 kHz), p = 1e-5\n"
    );
    let tight = Fearnhead {
        prune_nats: Some(10.0),
        ..AUDIO
    };
    let (t_tight, seg_t) = median_time(repeats.min(3), || {
        tight.segment(&mut ar_models(), &[], &audio, 1)
    });
    println!("| pruning | seconds | change points | most live candidate starts |");
    println!("|---|---|---|---|");
    println!(
        "| 20 nats | {t_audio:.3} | {} | {} |",
        hits(&as_u64(&seg_a.changes), &truth_a, 40),
        seg_a.peak_candidates
    );
    println!(
        "| 10 nats | {t_tight:.3} | {}; same as 20 nats: {} | {} |\n",
        hits(&as_u64(&seg_t.changes), &truth_a, 40),
        seg_t.changes == seg_a.changes,
        seg_t.peak_candidates
    );
}

/// How the cost grows with the input length.
fn scaling(quick: bool) {
    let exact = Fearnhead {
        p: 1.0 / 250.0,
        prune_nats: None,
    };
    println!("### Cost against input length (seconds)\n");
    println!(
        "| samples | BOCPD 6 ch exact | BOCPD 6 ch pruned | Fearnhead 1 ch exact | Fearnhead AR(1..3) 1 ch pruned |"
    );
    println!("|---|---|---|---|---|");
    let sizes: &[usize] = if quick {
        &[1_000, 3_000, 10_000]
    } else {
        &[1_000, 3_000, 10_000, 30_000, 100_000]
    };
    for &n in sizes {
        let (d6, _) = scale_changes(n, 6, 10);
        let (d1, _) = scale_changes(n, 1, 11);
        let a1 = ar_audio(n, 12);
        let cell = |limit: usize, f: &mut dyn FnMut()| -> String {
            if n > limit {
                return "(quadratic: skipped)".into();
            }
            format!("{:.4}", median_time(1, f).0)
        };
        let b_exact = cell(30_000, &mut || {
            bocpd_changes(ZeroMean::new(1.0, 1.0, 6), &d6, 6, 250.0, None);
        });
        let b_pruned = cell(usize::MAX, &mut || {
            bocpd_changes(ZeroMean::new(1.0, 1.0, 6), &d6, 6, 250.0, Some(1e-10));
        });
        let f_ex = cell(10_000, &mut || {
            exact.segment(&mut [ZeroMean::new(1.0, 1.0, 1)], &[], &d1, 1);
        });
        let f_pr = cell(usize::MAX, &mut || {
            AUDIO.segment(&mut ar_models(), &[], &a1, 1);
        });
        println!("| {n} | {b_exact} | {b_pruned} | {f_ex} | {f_pr} |");
    }
}

/// Everything a source node of the registry sends on its first output.
fn drain(kind: &str, params: &str) -> Vec<Message> {
    let (mut source, mut out) = node(kind, params);
    while source.produce(&mut out).expect("reads") == Flow::Continue {}
    out.take(0)
}

/// `messages` through a node's input `port`.
fn feed(
    node: &mut dyn segflow::Node,
    out: &mut segflow::Outputs,
    port: usize,
    messages: &[Message],
) {
    for m in messages {
        node.process(port, m.clone(), out).expect("processes");
    }
}

/// Stream indices of the change points among `messages`.
fn change_indices(messages: &[Message]) -> Vec<u64> {
    messages
        .iter()
        .filter_map(|m| match &m.body {
            Body::ChangePoint(c) => Some(c.index),
            _ => None,
        })
        .collect()
}

/// The parameters of node `id` of a graph file, without its kind and wiring, as TOML.
fn node_params(graph: &Path, id: &str) -> String {
    let text = std::fs::read_to_string(graph).expect("the graph");
    let graph: toml::Table = toml::from_str(&text).expect("TOML");
    let mut params = graph["nodes"][id].as_table().expect("the node").clone();
    for wiring in ["kind", "input", "within"] {
        params.remove(wiring);
    }
    toml::to_string(&params).expect("TOML")
}

/// Paper 001's second stage as `graphs/bimanual/two_stage.toml` runs it on the demo trials
/// (the graph's own settings: Fearnhead with AR(1..3) on the normalised audio inside each
/// contact segment, λ = 1e8, pruned at 20 nats); its change points against the exact run's
/// (`--quick` skips it).
fn two_stage(repeats: usize, quick: bool) {
    let graph = workspace().join("graphs/bimanual/two_stage.toml");
    let pruned_params = node_params(&graph, "sub");
    let exact_params = {
        let mut table: toml::Table = toml::from_str(&pruned_params).expect("TOML");
        table.remove("prune_nats");
        toml::to_string(&table).expect("TOML")
    };
    println!("### Paper 001's two stages on the demo trials (`graphs/bimanual/two_stage.toml`)\n");
    println!(
        "| trial | normalised audio samples | contact stage (s) | AR stage, 20 nats (s) | change points | same as exact | exact AR stage (s) |"
    );
    println!("|---|---|---|---|---|---|---|");
    let trials = workspace().join("data/demo/bimanual_bottle");
    for trial in ["trial01", "trial02"] {
        let dir = trials.join(trial);
        let fsr = drain("replay.csv", &format!("path = {:?}", dir.join("fsr.csv")));
        let audio = drain("replay.wav", &format!("path = {:?}", dir.join("audio.wav")));
        let (mut normalize, mut normalized) =
            node("audio.normalize", &node_params(&graph, "normalize"));
        feed(normalize.as_mut(), &mut normalized, 0, &audio);
        normalize.finish(&mut normalized).expect("finishes");
        let normalized = normalized.take(0);
        let contact_params = node_params(&graph, "contact");
        let (t_contact, contacts) = median_time(repeats, || {
            let (mut contact, mut out) = node("changepoint.fearnhead", &contact_params);
            feed(contact.as_mut(), &mut out, 0, &fsr);
            contact.finish(&mut out).expect("finishes");
            out.take(1)
        });
        let sub_stage = |params: &str| {
            let (mut sub, mut out) = node("changepoint.fearnhead", params);
            feed(sub.as_mut(), &mut out, 0, &normalized);
            feed(sub.as_mut(), &mut out, 1, &contacts);
            sub.finish(&mut out).expect("finishes");
            change_indices(&out.take(0))
        };
        let (t_pruned, pruned) = median_time(repeats, || sub_stage(&pruned_params));
        let (exact_cell, same) = if quick {
            ("not run (`--quick`)".to_owned(), "not checked".to_owned())
        } else {
            let (t_exact, exact) = median_time(1, || sub_stage(&exact_params));
            (format!("{t_exact:.1}"), (exact == pruned).to_string())
        };
        let samples: usize = normalized
            .iter()
            .map(|m| match &m.body {
                Body::Samples(s) => s.timestamps_ns.len(),
                _ => 0,
            })
            .sum();
        println!(
            "| {trial} | {samples} | {t_contact:.3} | {t_pruned:.3} | {} | {same} | {exact_cell} |",
            pruned.len()
        );
    }
    println!();
}
