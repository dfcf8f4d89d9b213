//! The preprocessing chains of both papers against real time, node by node as the runtime
//! runs them (each node's output is the next one's input, in one thread), and the DFT against
//! numpy's rfft on the same windows in the same run.
//!
//! ```sh
//! cargo bench -p segflow-nodes --bench signal        # numpy needed for the rfft row only
//! ```

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use segflow::message::Body;
use segflow::{Channel, Message, Node, Outputs, Samples};
use segflow_nodes::maths::dft::{SlidingDft, Taper};

mod common;

use common::{Rng, node};

/// Batches of `batch` samples of `width` channels at `rate` Hz from `value(i, c)`.
fn batches(
    n: usize,
    width: usize,
    rate: f64,
    batch: usize,
    mut value: impl FnMut(usize, usize) -> f64,
) -> Vec<Message> {
    let channels: std::sync::Arc<[Channel]> = (0..width)
        .map(|c| Channel::new(format!("c{c}"), "N"))
        .collect();
    (0..n)
        .step_by(batch)
        .map(|start| {
            let end = (start + batch).min(n);
            let samples = Samples {
                recv_time_ns: 0,
                channels: channels.clone(),
                timestamps_ns: (start..end)
                    .map(|i| (i as f64 / rate * 1e9).round() as i64)
                    .collect(),
                values: (start..end)
                    .flat_map(|i| (0..width).map(move |c| (i, c)))
                    .map(|(i, c)| value(i, c))
                    .collect(),
            };
            Message::new("s", Body::Samples(samples))
        })
        .collect()
}

/// Runs `input` through the chain of (kind, params) nodes; the seconds taken and the samples
/// that came out of the last node.
fn chain(stages: &[(&str, &str)], input: &[Message]) -> (f64, usize) {
    let mut nodes: Vec<(Box<dyn Node>, Outputs)> = stages.iter().map(|(k, p)| node(k, p)).collect();
    let mut messages = input.to_vec();
    let started = Instant::now();
    for (node, out) in &mut nodes {
        for msg in messages {
            node.process(0, msg, out).expect("processes");
        }
        node.finish(out).expect("finishes");
        messages = out.take(0);
    }
    let seconds = started.elapsed().as_secs_f64();
    let samples = messages
        .iter()
        .map(|m| {
            if let Body::Samples(s) = &m.body {
                s.len()
            } else {
                0
            }
        })
        .sum();
    (seconds, samples)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn row(name: &str, duration: f64, repeats: usize, stages: &[(&str, &str)], input: &[Message]) {
    let mut out = 0;
    let seconds = median(
        (0..repeats)
            .map(|_| {
                let (s, n) = chain(stages, input);
                out = n;
                s
            })
            .collect(),
    );
    println!(
        "| {name} | {seconds:.4} | {:.0}× | {out} |",
        duration / seconds
    );
}

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("in the workspace")
        .to_owned()
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let repeats = if quick { 3 } else { 7 };
    let duration = 30.0;
    println!("## Signal and feature nodes\n");
    println!(
        "Machine: {} cores, {}. Release build, one thread, median of {repeats} runs; every node runs through its `process` as in a graph, messages handed from node to node in memory.\n",
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        cpu_name()
    );
    println!("### 30 s of input through each chain\n");
    println!("| chain | seconds | × real time | samples out |");
    println!("|---|---|---|---|");
    let mut rng = Rng(5);
    let force = batches(3750, 6, 125.0, 64, |i, c| {
        (i as f64 * 0.01 * (c + 1) as f64).sin() * 10.0 + rng.uniform()
    });
    let force_chain = [
        ("signal.lowpass", "cutoff_hz = 8.0"),
        ("signal.derivative", ""),
        ("signal.normalize", "std = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]"),
    ];
    row(
        "paper 000 force: lowpass 8 Hz → derivative → normalize, 6 ch × 125 Hz",
        duration,
        repeats,
        &force_chain,
        &force,
    );
    let force_sg = [
        ("signal.lowpass", "cutoff_hz = 8.0"),
        (
            "signal.derivative",
            "method = \"savitzky_golay\"\nhalf_width_s = 0.024\norder = 2",
        ),
        ("signal.normalize", "std = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]"),
    ];
    row(
        "the same with a Savitzky-Golay derivative (7 samples, order 2)",
        duration,
        repeats,
        &force_sg,
        &force,
    );
    let n_audio = 44_100 * 30;
    let mut rng = Rng(9);
    let audio = batches(n_audio, 1, 44_100.0, 1024, |i, _| {
        let click = if i % 100_000 == 5 { 5.0 } else { 0.0 };
        0.3 * (i as f64 * 0.02).sin() + 0.1 * (rng.uniform() - 0.5) + click
    });
    // 256 and 128 samples of the audio subsampled to a quarter of 44.1 kHz.
    let dft = format!(
        "window_s = {}\nhop_s = {}\ncoefficients = 10",
        256.0 / 11_025.0,
        128.0 / 11_025.0
    );
    let audio_chain = [
        (
            "audio.normalize",
            "rho = 12.0\nrate_hz = 11025.0\nartefact_threshold = 1.0\nfull_scale = 1.0",
        ),
        ("features.dft", dft.as_str()),
    ];
    row(
        "paper 001 audio: artefacts, ÷4 anti-aliased, scale → DFT 256/128, 10 coefficients, 44.1 kHz",
        duration,
        repeats,
        &audio_chain,
        &audio,
    );
    let audio_full = [
        (
            "audio.normalize",
            "rho = 12.0\nrate_hz = 11025.0\nartefact_threshold = 1.0",
        ),
        ("features.dft", dft.as_str()),
    ];
    row(
        "the same with the peak measured over the stream (emitted at its end)",
        duration,
        repeats,
        &audio_full,
        &audio,
    );
    println!();
    dft_against_numpy(n_audio / 4, repeats);
}

/// segflow's sliding DFT and numpy's rfft on the same windows of the subsampled audio.
fn dft_against_numpy(n: usize, repeats: usize) {
    let (window, hop, keep) = (256, 128, 10);
    let mut rng = Rng(11);
    let signal: Vec<f64> = (0..n)
        .map(|i| (i as f64 * 0.08).sin() + 0.2 * rng.uniform())
        .collect();
    let mut ours = Vec::new();
    let seconds = median(
        (0..repeats)
            .map(|_| {
                let mut dft = SlidingDft::new(window, hop, keep, Taper::Hann);
                ours.clear();
                let started = Instant::now();
                for (i, v) in signal.iter().enumerate() {
                    dft.push(i as i64, std::slice::from_ref(v), &mut |_, m| {
                        ours.extend_from_slice(m)
                    });
                }
                started.elapsed().as_secs_f64()
            })
            .collect(),
    );
    let windows = ours.len() / keep;
    println!(
        "### Sliding DFT against numpy {} on the same {windows} windows ({window} samples, hop {hop}, Hann, {keep} magnitudes)\n",
        numpy_version()
    );
    println!("| implementation | seconds | numpy / segflow | largest difference |");
    println!("|---|---|---|---|");
    println!(
        "| segflow `SlidingDft` (realfft), one window at a time as samples arrive | {seconds:.4} | | |"
    );
    let dir = std::env::temp_dir().join(format!("segflow-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let (input, output) = (dir.join("signal.f64"), dir.join("numpy.f64"));
    std::fs::write(
        &input,
        signal
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect::<Vec<u8>>(),
    )
    .expect("written");
    let run = Command::new("python3")
        .arg(workspace().join("nodes/benches/peers/rfft.py"))
        .arg(&input)
        .args([window, hop, keep].map(|v| v.to_string()))
        .arg(&output)
        .output();
    match run {
        Ok(r) if r.status.success() => {
            let numpy: f64 = String::from_utf8_lossy(&r.stdout)
                .trim()
                .parse()
                .unwrap_or(f64::NAN);
            let theirs: Vec<f64> = std::fs::read(&output)
                .expect("numpy wrote its output")
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes")))
                .collect();
            let same_count = theirs.len() == ours.len();
            let largest = ours
                .iter()
                .zip(&theirs)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            println!(
                "| numpy `rfft` of all windows at once (`sliding_window_view`, one call) | {numpy:.4} | {:.2}× | {largest:.1e}{} |",
                numpy / seconds,
                if same_count {
                    ""
                } else {
                    " (window counts differ)"
                }
            );
        }
        Ok(r) => println!(
            "| numpy | not run | | {} |",
            String::from_utf8_lossy(&r.stderr)
                .lines()
                .last()
                .unwrap_or("failed")
        ),
        Err(e) => println!("| numpy | not run | | python3: {e} |"),
    }
    let _ = std::fs::remove_dir_all(&dir);
    println!();
}

fn numpy_version() -> String {
    Command::new("python3")
        .args(["-c", "import numpy; print(numpy.__version__)"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
        .unwrap_or_else(|| "(not installed)".into())
}

fn cpu_name() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_owned())
        })
        .unwrap_or_else(|| "unknown CPU".into())
}
