//! A node kind written outside the segflow crates gets the whole CLI, and the framework can be
//! embedded in another program.

mod support;

use std::process::Command;

use support::{output, text, workspace};

fn segflow_plus() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_segflow-plus"));
    c.current_dir(workspace());
    c
}

fn values(csv: &str) -> Vec<Vec<f64>> {
    csv.lines()
        .skip(1)
        .map(|l| l.split(',').skip(1).map(|v| v.parse().unwrap()).collect())
        .collect()
}

#[test]
fn the_third_party_kind_is_in_the_catalogue() {
    let out = output(segflow_plus().args(["nodes", "example.scale"]));
    let (stdout, _) = text(&out);
    assert!(out.status.success());
    assert!(stdout.contains("factor (number; required)"), "{stdout}");
    assert!(stdout.contains("Factor applied to every value"), "{stdout}");
    // The built-in kinds are still there.
    let (all, _) = text(&output(segflow_plus().arg("nodes")));
    assert!(
        all.contains("example.scale") && all.contains("replay.csv"),
        "{all}"
    );
}

#[test]
fn a_graph_using_it_runs_and_scales() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scaled.csv");
    let out = output(
        segflow_plus()
            .args(["run", "examples/graphs/scale.toml", "--set"])
            .arg(format!("sink.path={}", path.display())),
    );
    assert!(out.status.success(), "{:?}", text(&out));
    let scaled = std::fs::read_to_string(&path).unwrap();
    assert!(
        scaled.starts_with("t,fx[N×2],fy[N×2],fz[N×2],mx[Nm×2]"),
        "{}",
        &scaled[..80]
    );
    let original =
        std::fs::read_to_string(workspace().join("data/demo/peg_in_hole/trial01/ft.csv")).unwrap();
    let (a, b) = (values(&scaled), values(&original));
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        let doubled: Vec<f64> = y.iter().map(|v| v * 2.0).collect();
        assert_eq!(x, &doubled);
    }
    // Its parameters are checked like a built-in's.
    let out = output(segflow_plus().args([
        "check",
        "examples/graphs/scale.toml",
        "--set",
        "double.factr=3",
    ]));
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out).1.contains("did you mean `factor`?"));
}

#[test]
fn the_embedding_example_runs() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("embed.csv");
    let out = output(
        Command::new(env!("CARGO_BIN_EXE_embed"))
            .current_dir(workspace())
            .arg(&path),
    );
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}{stderr}");
    assert!(stdout.contains("graph `embedded` finished"), "{stdout}");
    assert!(
        stdout.contains("half.out -> sink.input  1500 samples"),
        "{stdout}"
    );
    assert_eq!(
        std::fs::read_to_string(&path).unwrap().lines().count(),
        1501
    );
}
