//! Clustering: segflow's DBSCAN against scikit-learn's, label by label and in time, and the
//! speed and accuracy of k-OMMs, in one run.
//!
//! ```sh
//! pip install -r nodes/benches/peers/requirements.txt     # scikit-learn (the DBSCAN peer)
//! cargo bench -p segflow-nodes --bench cluster
//! ```
//!
//! 1. Agreement: 20 seeded random data sets (1 to 4 dims, Gaussian blobs plus uniform noise,
//!    300 to 3000 points, eps and min_samples set so that every set has clusters, border points
//!    and noise) are clustered here and by `nodes/benches/peers/dbscan_time.py` (sklearn's
//!    `DBSCAN(eps, min_samples).fit(X)`, run as a child process on the same raw f64 file), and
//!    the labels compared one for one, not up to a renaming.
//! 2. Time: 100 000 3-D points (10 blobs of sd 1 in a 100-unit cube, 10 % uniform noise),
//!    eps 0.3, min_samples 10; segflow's median of 5 runs against sklearn's median of 3, timed by
//!    the script around `fit` only, both single-threaded.
//! 3. k-OMMs: 500 time-warped noisy instances of 8 class templates, 200 frames × 20 dims,
//!    k = 8, K = 30 states, all cores; wall time of the whole fit for seeds 1, 2, 3, rounds, and
//!    the adjusted Rand index against the planted classes.
//!
//! Without python3 or scikit-learn, parts 1 and 2 are skipped (with the install line) and part 3
//! still runs. The process exits non-zero if any DBSCAN labels differ from sklearn's.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use segflow_nodes::maths::cluster::dbscan::{Dbscan, NOISE, dbscan};
use segflow_nodes::maths::cluster::omm::{KOmmsConfig, OmmConfig, Segment, k_omms};
use segflow_nodes::maths::cluster::score::adjusted_rand_index;

mod common;

use common::Rng;

const INSTALL: &str = "pip install -r nodes/benches/peers/requirements.txt";

/// A generator whose stream does not depend on how small the seed is.
fn rng(seed: u64) -> Rng {
    Rng(seed.wrapping_add(1).wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1)
}

/// A whole number in `lo..=hi`.
fn between(rng: &mut Rng, lo: usize, hi: usize) -> usize {
    (lo + (rng.uniform() * (hi - lo + 1) as f64) as usize).min(hi)
}

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("in the workspace")
        .to_owned()
}

/// The checksum `dbscan_time.py` prints: Σ (i + 1)(label + 1) mod 2⁶⁴.
fn checksum(labels: &[i64]) -> u64 {
    labels.iter().enumerate().fold(0u64, |h, (i, &l)| {
        h.wrapping_add((i as u64 + 1).wrapping_mul((l + 1) as u64))
    })
}

fn write_f64(path: &Path, values: &[f64]) {
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(path, bytes).expect("temp file written");
}

fn read_i64(path: &Path) -> Vec<i64> {
    std::fs::read(path)
        .expect("labels written by the peer")
        .chunks_exact(8)
        .map(|c| i64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect()
}

/// What sklearn said about one data set.
struct Sklearn {
    seconds: f64,
    checksum: u64,
    core: usize,
    labels: Vec<i64>,
}

/// Runs `dbscan_time.py` on `points`, `repeats` timed fits, labels read back.
fn sklearn_dbscan(
    dir: &Path,
    points: &[f64],
    dims: usize,
    eps: f64,
    min_samples: usize,
    repeats: usize,
) -> Result<Sklearn, String> {
    let input = dir.join("points.f64");
    let output = dir.join("labels.i64");
    write_f64(&input, points);
    let _ = std::fs::remove_file(&output);
    let out = Command::new("python3")
        .arg(workspace().join("nodes/benches/peers/dbscan_time.py"))
        .arg(&input)
        .args([
            dims.to_string(),
            eps.to_string(),
            min_samples.to_string(),
            repeats.to_string(),
        ])
        .arg(&output)
        .output()
        .map_err(|e| format!("cannot start python3: {e}"))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        return Err(err.lines().last().unwrap_or("failed").to_owned());
    }
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).map_err(|e| format!("unreadable output: {e}"))?;
    Ok(Sklearn {
        seconds: v["seconds"].as_f64().unwrap_or(f64::NAN),
        checksum: v["checksum"].as_u64().unwrap_or(0),
        core: v["core"].as_u64().unwrap_or(0) as usize,
        labels: read_i64(&output),
    })
}

/// Whether python3 can import scikit-learn, or why not.
fn sklearn_available() -> Result<String, String> {
    match Command::new("python3")
        .args(["-c", "import numpy, sklearn; print(sklearn.__version__)"])
        .output()
    {
        Err(e) => Err(format!("python3 not found ({e})")),
        Ok(out) if !out.status.success() => Err(format!(
            "python3 cannot import scikit-learn ({})",
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .last()
                .unwrap_or("import failed")
        )),
        Ok(out) => Ok(String::from_utf8_lossy(&out.stdout).trim().to_owned()),
    }
}

/// Volume of the unit ball in `d` dimensions.
fn unit_ball(d: usize) -> f64 {
    let pi = std::f64::consts::PI;
    match d {
        1 => 2.0,
        2 => pi,
        3 => 4.0 * pi / 3.0,
        _ => pi * pi / 2.0,
    }
}

/// Rounds to three significant digits, so that the printed eps is the one used.
fn three_digits(x: f64) -> f64 {
    format!("{x:.2e}").parse().expect("a number")
}

/// One agreement data set: 2 to 6 blobs (sd 0.5 to 1.5) in a box, 5 to 15 % uniform noise over
/// it, in random order. eps is chosen so that the centre of a blob of sd 1 has 2 to 5 ×
/// min_samples expected neighbours: its core is dense, its fringe border or noise.
fn agreement_set(seed: u64) -> (Vec<f64>, usize, f64, usize) {
    let mut r = rng(seed);
    let dims = 1 + (seed as usize % 4);
    let n = between(&mut r, 300, 3000);
    let blobs = between(&mut r, 2, 6);
    let side = 20.0;
    let centres: Vec<Vec<f64>> = (0..blobs)
        .map(|_| (0..dims).map(|_| side * r.uniform()).collect())
        .collect();
    let sds: Vec<f64> = (0..blobs).map(|_| 0.5 + r.uniform()).collect();
    let noise = 0.05 + 0.1 * r.uniform();
    let mut points = Vec::with_capacity(n * dims);
    for _ in 0..n {
        if r.uniform() < noise {
            points.extend((0..dims).map(|_| side * r.uniform()));
        } else {
            let b = between(&mut r, 0, blobs - 1);
            points.extend((0..dims).map(|a| centres[b][a] + sds[b] * r.normal()));
        }
    }
    let min_samples = between(&mut r, 4, 12);
    let per_blob = n as f64 * (1.0 - noise) / blobs as f64;
    let sd = 1.0; // a typical blob's
    let target = (2.0 + 3.0 * r.uniform()) * min_samples as f64;
    let density = per_blob * (std::f64::consts::TAU * sd * sd).powf(-(dims as f64) / 2.0);
    let eps = three_digits((target / (density * unit_ball(dims))).powf(1.0 / dims as f64));
    (points, dims, eps, min_samples)
}

/// (clusters, core, border, noise) of a result.
fn census(d: &Dbscan) -> (usize, usize, usize, usize) {
    let core = d.core.iter().filter(|&&c| c).count();
    let noise = d.labels.iter().filter(|&&l| l == NOISE).count();
    (d.clusters(), core, d.labels.len() - core - noise, noise)
}

/// Part 1; returns whether every set agreed.
fn agreement(dir: &Path, version: &str) -> bool {
    const SETS: u64 = 20;
    println!("### DBSCAN labels against scikit-learn {version}, 20 random data sets\n");
    println!(
        "| set | n | dims | eps | min_samples | clusters | core | border | noise | identical |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    let mut same = 0;
    for set in 0..SETS {
        let (points, dims, eps, min_samples) = agreement_set(set + 1);
        let n = points.len() / dims;
        let ours = dbscan(&points, dims, eps, min_samples).expect("valid input");
        let (clusters, core, border, noise) = census(&ours);
        let verdict = match sklearn_dbscan(dir, &points, dims, eps, min_samples, 1) {
            Err(why) => format!("peer failed: {why}"),
            Ok(peer) => {
                let differ = ours
                    .labels
                    .iter()
                    .zip(&peer.labels)
                    .filter(|(a, b)| a != b)
                    .count();
                if peer.labels.len() == n && differ == 0 && peer.core == core {
                    same += 1;
                    "yes".to_owned()
                } else {
                    format!(
                        "**no**: {differ} labels differ, {} labels from sklearn, core {} there",
                        peer.labels.len(),
                        peer.core
                    )
                }
            }
        };
        println!(
            "| {} | {n} | {dims} | {eps} | {min_samples} | {clusters} | {core} | {border} | {noise} | {verdict} |",
            set + 1
        );
    }
    println!(
        "\nDBSCAN agreement: {same}/{SETS} identical to scikit-learn {version} (labels one for one, and the number of core points)\n"
    );
    same == SETS as usize
}

/// 100 000 points in 3-D: 10 blobs of sd 1 in a 100-unit cube, 10 % uniform noise.
fn big_set() -> Vec<f64> {
    let mut r = rng(2026);
    let side = 100.0;
    let centres: Vec<[f64; 3]> = (0..10)
        .map(|_| [0; 3].map(|_| side * r.uniform()))
        .collect();
    let mut points = Vec::with_capacity(300_000);
    for _ in 0..100_000 {
        if r.uniform() < 0.1 {
            points.extend([0; 3].map(|_| side * r.uniform()));
        } else {
            let c = centres[between(&mut r, 0, 9)];
            points.extend(c.map(|x| x + r.normal()));
        }
    }
    points
}

/// Part 2; returns whether the labels agreed.
fn timing(dir: &Path, version: &str) -> bool {
    let points = big_set();
    let (dims, eps, min_samples) = (3, 0.3, 10);
    let mut times = Vec::new();
    let mut ours = None;
    for _ in 0..5 {
        let started = Instant::now();
        let d = dbscan(&points, dims, eps, min_samples).expect("valid input");
        times.push(started.elapsed().as_secs_f64());
        ours = Some(d);
    }
    let ours = ours.expect("ran");
    let seconds = median(&mut times);
    let (clusters, core, border, noise) = census(&ours);
    let sum = checksum(&ours.labels);
    println!(
        "### DBSCAN time, 100 000 points in 3-D (10 blobs, sd 1, in a 100-unit cube, 10 % uniform noise), eps 0.3, min_samples 10\n"
    );
    println!(
        "{clusters} clusters, {core} core, {border} border, {noise} noise points; labels checksum {sum}.\n"
    );
    println!("| implementation | seconds (median) | runs | sklearn / segflow | labels |");
    println!("|---|---|---|---|---|");
    println!("| segflow (kiddo k-d tree, one thread) | {seconds:.4} | 5 | | |");
    match sklearn_dbscan(dir, &points, dims, eps, min_samples, 3) {
        Err(why) => {
            println!("| scikit-learn {version} | not run | | | {why} |");
            println!("\nDBSCAN 100k: segflow {seconds:.3} s; scikit-learn failed: {why}\n");
            false
        }
        Ok(peer) => {
            let identical = peer.labels == ours.labels;
            let agreed = identical && peer.checksum == sum;
            println!(
                "| scikit-learn {version} (k-d tree, one thread) | {:.4} | 3 | {:.2}× | checksum {} ({}), labels identical: {} |",
                peer.seconds,
                peer.seconds / seconds,
                peer.checksum,
                if peer.checksum == sum {
                    "equal"
                } else {
                    "**differs**"
                },
                if identical { "yes" } else { "**no**" }
            );
            println!(
                "\nDBSCAN 100k: segflow {seconds:.3} s, scikit-learn {:.3} s, sklearn/segflow {:.2}×, labels {}\n",
                peer.seconds,
                peer.seconds / seconds,
                if agreed { "identical" } else { "DIFFER" }
            );
            agreed
        }
    }
}

const FRAMES: usize = 200;
const DIM: usize = 20;
const CLASSES: usize = 8;

/// A class template: 4 to 8 random levels per channel, held piecewise and smoothed by an
/// 11-frame moving average.
fn template(r: &mut Rng) -> Vec<f64> {
    let pieces = between(r, 4, 8);
    let mut cuts: Vec<usize> = (0..pieces - 1).map(|_| between(r, 1, FRAMES - 1)).collect();
    cuts.sort_unstable();
    let levels: Vec<Vec<f64>> = (0..pieces)
        .map(|_| (0..DIM).map(|_| r.normal()).collect())
        .collect();
    let raw: Vec<f64> = (0..FRAMES)
        .flat_map(|t| levels[cuts.iter().filter(|&&c| c <= t).count()].clone())
        .collect();
    let half = 5;
    let mut out = Vec::with_capacity(FRAMES * DIM);
    for t in 0..FRAMES {
        let (lo, hi) = (t.saturating_sub(half), (t + half).min(FRAMES - 1));
        for d in 0..DIM {
            out.push((lo..=hi).map(|s| raw[s * DIM + d]).sum::<f64>() / (hi - lo + 1) as f64);
        }
    }
    out
}

/// The template under a random monotone time warp (log-rate an AR(1)), plus Gaussian noise.
fn instance(template: &[f64], noise: f64, r: &mut Rng) -> Vec<f64> {
    let mut rate = 0.0;
    let mut position = vec![0.0];
    for _ in 1..FRAMES {
        rate = 0.9 * rate + 0.3 * r.normal();
        let last = position[position.len() - 1];
        position.push(last + f64::exp(rate));
    }
    let end = position[FRAMES - 1];
    let mut out = Vec::with_capacity(FRAMES * DIM);
    for p in position {
        let p = p / end * (FRAMES - 1) as f64;
        let lo = (p.floor() as usize).min(FRAMES - 1);
        let hi = (lo + 1).min(FRAMES - 1);
        let f = p - lo as f64;
        for d in 0..DIM {
            let v = template[lo * DIM + d] * (1.0 - f) + template[hi * DIM + d] * f;
            out.push(v + noise * r.normal());
        }
    }
    out
}

/// Part 3, one case; returns the median seconds.
fn omm_case(segments_n: usize, noise: f64, variance: f64) -> f64 {
    let mut r = rng(77);
    let templates: Vec<Vec<f64>> = (0..CLASSES).map(|_| template(&mut r)).collect();
    let truth: Vec<usize> = (0..segments_n).map(|i| i % CLASSES).collect();
    let data: Vec<Vec<f64>> = truth
        .iter()
        .map(|&c| instance(&templates[c], noise, &mut r))
        .collect();
    let segments: Vec<Segment> = data
        .iter()
        .map(|d| Segment::new(d, DIM).expect("whole frames"))
        .collect();
    let mut times = Vec::new();
    let mut aris = Vec::new();
    for seed in 1..=3 {
        let config = KOmmsConfig::new(CLASSES, OmmConfig::new(30, variance), seed);
        let started = Instant::now();
        let fit = k_omms(&segments, &config).expect("k-OMMs fit");
        let seconds = started.elapsed().as_secs_f64();
        let ari = adjusted_rand_index(&fit.labels, &truth).expect("same samples");
        println!(
            "| {noise} | {variance} | {seed} | {seconds:.3} | {} | {} | {:.3} | {ari:.4} |",
            fit.iterations,
            if fit.converged { "yes" } else { "no" },
            fit.objective
        );
        times.push(seconds);
        aris.push(ari);
    }
    let seconds = median(&mut times);
    let worst = aris.iter().copied().fold(f64::INFINITY, f64::min);
    let best = aris.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    println!(
        "| {noise} | {variance} | **median** | **{seconds:.3}** | | | | {worst:.4} … {best:.4} |"
    );
    seconds
}

fn omms() {
    let cores = common::machine();
    println!(
        "### k-OMMs, 500 segments of 200 frames × 20 dims, k = 8, K = 30 states, all {cores} cores\n"
    );
    println!(
        "Each segment is one of 8 class templates (4–8 smoothed random levels per channel) under a random time warp, plus Gaussian noise; the same segments for the three seeds of a case. Time: the whole `k_omms` call (k-means++ start, all rounds, EM iterations {}).\n",
        KOmmsConfig::new(CLASSES, OmmConfig::new(30, 0.1), 1).em_iterations
    );
    println!(
        "| noise sd | σ² | seed | seconds | rounds | converged | objective | ARI vs planted |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    let easy = omm_case(500, 0.3, 0.1);
    let hard = omm_case(500, 1.0, 1.0);
    let verdict = |s: f64| if s < 1.0 { "met" } else { "not met" };
    println!(
        "\nk-OMMs: noise 0.3 / σ² 0.1 median {easy:.3} s, noise 1.0 / σ² 1 median {hard:.3} s (target under 1 s: {}, {})\n",
        verdict(easy),
        verdict(hard)
    );
}

fn main() {
    println!("## Clustering: DBSCAN and k-OMMs\n");
    println!(
        "Machine: {}. Release build. Wall-clock times.\n",
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    let dir = tempfile::tempdir().expect("temp dir");
    let mut ok = true;
    match sklearn_available() {
        Ok(version) => {
            ok &= agreement(dir.path(), &version);
            ok &= timing(dir.path(), &version);
        }
        Err(why) => {
            println!(
                "**scikit-learn parts skipped**: {why}. Install the peers with\n\n    {INSTALL}\n"
            );
            println!("DBSCAN agreement: skipped (no scikit-learn)\n");
            println!("DBSCAN 100k: skipped (no scikit-learn)\n");
        }
    }
    omms();
    if !ok {
        eprintln!("cluster bench: segflow's DBSCAN labels differ from scikit-learn's");
        std::process::exit(1);
    }
}
