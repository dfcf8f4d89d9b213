//! Every Table I graph and every graph of `graphs/segflow/` on the real demonstrations (peeling,
//! grating) and two simulated sets, scored by `segflow eval`, beside ruptures (PELT and binary
//! segmentation, `l2` and `normal` costs, BIC-like penalty) on the same trials in the same run,
//! scored by the same protocol (`nodes/benches/peers/ruptures_trials.py`).
//!
//! ```sh
//! pip install -r nodes/benches/peers/requirements.txt    # ruptures 1.1.10, for its rows
//! cargo bench -p segflow-cli --bench real                # SEGFLOW_PEER_PYTHON picks the python
//! ```
//!
//! The real sets are read from ../shared/data/real (their licence keeps them out of the
//! repository) and copied to a scratch folder, where `segflow stats` gives them their
//! statistics; without them only the simulated columns are filled.

#[path = "../../benches/common/mod.rs"]
mod common;
mod runs;

use std::path::{Path, PathBuf};
use std::process::Command;

use runs::{copy_dir, run, segflow_binary, workspace};

/// A dataset: its name, folder, the streams its trials have and whether it has F/T.
struct Set {
    name: &'static str,
    dir: PathBuf,
    streams: &'static str,
    has_ft: bool,
}

/// Paper 000's Table I graphs, and whether each needs F/T.
const TABLE_I: [(&str, bool); 8] = [
    ("zvc_pos", false),
    ("zvc_ft", true),
    ("bocpd_pos", false),
    ("bocpd_ft", true),
    ("bocpd_vel", false),
    ("bocpd_pos_ft", true),
    ("bocpd_all", true),
    ("proposed", true),
];

/// The graphs a set with (or without) F/T can run.
fn graphs(has_ft: bool) -> Vec<String> {
    let mut list: Vec<String> = TABLE_I
        .iter()
        .filter(|(_, needs_ft)| has_ft || !needs_ft)
        .map(|(g, _)| format!("graphs/sugawara/{g}.toml"))
        .collect();
    if has_ft {
        list.push("graphs/segflow/ft_pose.toml".into());
    }
    list.push("graphs/segflow/pose.toml".into());
    list
}

/// The sets, made ready in `scratch`: the real ones copied, the simulated ones written.
fn sets(segflow: &Path, scratch: &Path) -> Result<Vec<Set>, String> {
    let mut sets = Vec::new();
    let real = workspace().join("../shared/data/real");
    for (name, streams, has_ft) in [
        ("peeling", "ft,pose,ft_passive,pose_passive", true),
        ("grating", "pose", false),
    ] {
        let from = real.join(name);
        if !from.is_dir() {
            println!("({} not found: its column is left out)\n", from.display());
            continue;
        }
        let dir = scratch.join(name);
        copy_dir(&from, &dir).map_err(|e| format!("copying {}: {e}", from.display()))?;
        sets.push(Set {
            name,
            dir,
            streams,
            has_ft,
        });
    }
    for (name, task) in [
        ("peg-in-hole (sim)", "peg_in_hole"),
        ("bottle lid (sim)", "bottle_lid"),
    ] {
        let dir = scratch.join(task);
        let dir_arg = dir.display().to_string();
        run(
            Command::new(segflow)
                .args(["simulate", task, "--trials", "20", "--seed", "100"])
                .args(["--out", &dir_arg]),
            "segflow simulate",
        )?;
        sets.push(Set {
            name,
            dir,
            streams: "ft,pose",
            has_ft: true,
        });
    }
    for set in &sets {
        let dir = set.dir.display().to_string();
        run(
            Command::new(segflow).args(["stats", &dir, "--streams", set.streams]),
            "segflow stats",
        )?;
    }
    Ok(sets)
}

/// "F / recall / FP per point" of a result object.
fn cell(m: &serde_json::Value) -> String {
    let get = |k: &str| m[k].as_f64().unwrap_or(f64::NAN);
    format!(
        "{:.3} / {:.2} / {:.2}",
        get("f_score"),
        get("recall"),
        get("false_positives_per_point")
    )
}

/// Each graph's cell on one set, by graph file.
fn segflow_cells(segflow: &Path, set: &Set) -> Result<Vec<(String, String)>, String> {
    let list = graphs(set.has_ft);
    let dir = set.dir.display().to_string();
    let mut cmd = Command::new(segflow);
    cmd.args(["eval", "--json", "--jobs", "1", "--dataset", &dir])
        .args(&list);
    if !set.has_ft {
        cmd.args(["--set", "source.streams=[\"pose\"]"]);
    }
    let (out, _) = run(&mut cmd, "segflow eval")?;
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).map_err(|e| e.to_string())?;
    let methods = json["methods"].as_array().cloned().unwrap_or_default();
    Ok(list.into_iter().zip(methods.iter().map(cell)).collect())
}

/// ruptures' cells on one set, by method, or why there are none.
fn ruptures_cells(set: &Set) -> Result<Vec<(String, String)>, String> {
    let python = std::env::var("SEGFLOW_PEER_PYTHON").unwrap_or_else(|_| "python3".into());
    let script = workspace().join("nodes/benches/peers/ruptures_trials.py");
    let streams = if set.has_ft { "ft,pose" } else { "pose" };
    let (out, _) = run(
        Command::new(python).arg(script).arg(&set.dir).arg(streams),
        "ruptures_trials.py",
    )?;
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).map_err(|e| e.to_string())?;
    let methods = json.as_object().cloned().unwrap_or_default();
    Ok(methods
        .iter()
        .map(|(name, m)| (format!("ruptures {name} (BIC-like, {streams})"), cell(m)))
        .collect())
}

fn main() {
    println!("## Real demonstrations: Table I, segflow's graphs and ruptures\n");
    println!(
        "Machine: {}. F-score / recall / false positives per labelled point.\n",
        common::machine()
    );
    let scratch = tempfile::tempdir().expect("a scratch folder");
    let segflow = segflow_binary().unwrap_or_else(|e| panic!("{e}"));
    let sets = sets(&segflow, scratch.path()).unwrap_or_else(|e| panic!("{e}"));
    let mut rows: Vec<(String, Vec<String>)> = Vec::new();
    for (column, set) in sets.iter().enumerate() {
        let mut found = segflow_cells(&segflow, set).unwrap_or_else(|e| panic!("{e}"));
        match ruptures_cells(set) {
            Ok(cells) => found.extend(cells),
            Err(e) => println!("ruptures on {}: not run ({e})\n", set.name),
        }
        for (name, value) in found {
            let at = rows.iter().position(|r| r.0 == name).unwrap_or_else(|| {
                rows.push((name.clone(), vec![String::new(); sets.len()]));
                rows.len() - 1
            });
            rows[at].1[column] = value;
        }
    }
    let names: Vec<&str> = sets.iter().map(|s| s.name).collect();
    println!("| graph | {} |", names.join(" | "));
    println!("|---|{}", "---|".repeat(names.len()));
    for (name, cells) in rows {
        println!("| {name} | {} |", cells.join(" | "));
    }
}
