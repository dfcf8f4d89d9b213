//! A report renders in a real browser: Debian's headless Chromium opens the page written by
//! `segflow eval --report` (no network: the page fetches nothing) and takes a screenshot,
//! which must show the figures, not a blank page.

use crate::support;

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use support::{output, text};

/// Chromium: `SEGFLOW_CHROMIUM`, or Debian's (`.ci/run` installs the `chromium` package).
/// Where there is none the screenshot is skipped and said so, except under CI, which must
/// have it.
fn chromium() -> Option<PathBuf> {
    let path = std::env::var_os("SEGFLOW_CHROMIUM")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/usr/bin/chromium"));
    if path.is_file() {
        return Some(path);
    }
    let why = format!(
        "{} not found: install Debian's chromium package (.ci/run does) or set SEGFLOW_CHROMIUM",
        path.display()
    );
    assert!(std::env::var_os("CI").is_none(), "{why}");
    eprintln!("skipped the screenshot: {why}");
    None
}

/// Screenshots `page` at 1000 × `height` px; Chromium and its helpers run in their own
/// process group, which is killed afterwards whatever happens.
fn screenshot(page: &Path, height: u32, dir: &Path) -> Option<png::OutputInfo> {
    let shot = dir.join("shot.png");
    let mut child = Command::new(chromium()?)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--hide-scrollbars",
        ])
        .arg(format!("--user-data-dir={}", dir.join("profile").display()))
        .arg(format!("--window-size=1000,{height}"))
        .arg(format!("--screenshot={}", shot.display()))
        .arg(format!("file://{}", page.display()))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .process_group(0)
        .spawn()
        .expect("chromium starts");
    let group = child.id() as i32;
    let started = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break Some(status);
        }
        if started.elapsed() > Duration::from_secs(90) {
            break None;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    // SAFETY: signals the process group this test created.
    unsafe {
        libc::kill(-group, libc::SIGKILL);
    }
    let _ = child.wait();
    assert!(
        status.is_some_and(|s| s.success()),
        "chromium did not take the screenshot in 90 s ({status:?})"
    );
    let decoder = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(&shot).expect("a screenshot was written"),
    ));
    let mut reader = decoder.read_info().unwrap();
    let mut pixels = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut pixels).unwrap();
    pixels.truncate(info.buffer_size());
    let channels = info.color_type.samples();
    let (mut ink, mut colours) = (0usize, std::collections::HashSet::new());
    for px in pixels.chunks(channels) {
        if px.iter().take(3).any(|&c| c < 200) {
            ink += 1;
        }
        colours.insert(px.iter().take(3).copied().collect::<Vec<u8>>());
    }
    let total = (info.width * info.height) as usize;
    assert!(
        ink * 50 > total,
        "the screenshot is nearly blank: {ink} of {total} pixels inked"
    );
    assert!(
        colours.len() > 20,
        "only {} colours: no charts drawn",
        colours.len()
    );
    Some(info)
}

fn eval_report(graphs: &[&str], dataset: &str, report: &Path) {
    let out = output(
        Command::new(env!("CARGO_BIN_EXE_segflow"))
            .current_dir(support::workspace())
            .arg("eval")
            .args(graphs)
            .args(["--dataset", dataset, "--report"])
            .arg(report),
    );
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
}

#[test]
fn the_methods_report_of_the_demo_renders_in_chromium() {
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("peg.html");
    eval_report(
        &[
            "graphs/sugawara/proposed.toml",
            "graphs/sugawara/bocpd_ft.toml",
            "graphs/sugawara/zvc_ft.toml",
        ],
        "data/demo/peg_in_hole",
        &report,
    );
    let html = std::fs::read_to_string(&report).unwrap();
    assert!(html.contains("Detection rates") && html.contains("<td>proposed</td>"));
    if let Some(info) = screenshot(&report, 1600, dir.path()) {
        assert_eq!((info.width, info.height), (1000, 1600));
    }
}

#[test]
fn the_two_stage_report_draws_both_stages_and_renders() {
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("bimanual.html");
    eval_report(
        &["graphs/bimanual/two_stage.toml"],
        "data/demo/bimanual_bottle/trial01",
        &report,
    );
    let html = std::fs::read_to_string(&report).unwrap();
    for stage in ["contacts", "segments"] {
        assert!(
            html.contains(&format!(">{stage}</text>")),
            "stage `{stage}` not drawn"
        );
    }
    assert!(html.contains("Mean timing error [s]") && html.contains("Borders per cue window"));
    screenshot(&report, 1400, dir.path());
}

#[test]
fn the_task_structure_reports_draw_paper_000_fig_16_and_paper_001_fig_6_and_render() {
    let dir = tempfile::tempdir().unwrap();
    let subgoals = dir.path().join("subgoals.html");
    eval_report(
        &["graphs/subgoals/peg_in_hole.toml"],
        "data/demo/peg_in_hole",
        &subgoals,
    );
    let html = std::fs::read_to_string(&subgoals).unwrap();
    assert!(html.contains("Subgoals: subgoals") && html.contains("subgoals and command"));
    assert!(html.contains("px[m] command"), "the command over time");
    screenshot(&subgoals, 700, dir.path());
    let classes = dir.path().join("classes.html");
    eval_report(
        &["graphs/bimanual/classes.toml"],
        "data/demo/bimanual_bottle",
        &classes,
    );
    let html = std::fs::read_to_string(&classes).unwrap();
    assert!(html.contains("<h2>Classes</h2>") && html.contains("labelled phases"));
    assert!(
        html.contains("<title>pour</title>"),
        "the phases band names the phases"
    );
    screenshot(&classes, 1400, dir.path());
}
