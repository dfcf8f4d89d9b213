//! ROS 2 in and out without ROS: a Python peer serialises messages to CDR with `rosbags` and
//! puts them on the Zenoh keys of rmw_zenoh and of zenoh-bridge-ros2dds; segflow's graph must
//! give back the values sent. The other way, a Python listener decodes what `ros2.publish`
//! puts, on the exact rmw_zenoh key (type hash from `rosbags`).

use crate::support;

use std::io::BufRead as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use support::{ChildGuard, output, text};

/// `python3` of a virtual environment with eclipse-zenoh and rosbags.
fn python() -> PathBuf {
    let requirements = support::workspace().join("tests/fixtures/ros2/requirements.txt");
    support::python_venv_with("rosbags", &requirements).join("python3")
}

/// The Python peer, started, and what it prints after saying it is ready.
fn peer(
    args: &[&str],
) -> (
    ChildGuard,
    std::io::Lines<std::io::BufReader<std::process::ChildStdout>>,
) {
    let script = support::workspace().join("tests/fixtures/ros2/ros2_peer.py");
    let mut child = ChildGuard::spawn(Command::new(python()).arg(script).args(args));
    let stdout = child.take_stdout().expect("piped stdout");
    let mut lines = std::io::BufReader::new(stdout).lines();
    let first = lines.next().and_then(Result::ok).unwrap_or_default();
    assert_eq!(first.trim(), "ready", "{:?}", text(&child.wait_or_kill()));
    (child, lines)
}

/// What a listening peer decoded, one JSON object per message; it must have exited cleanly.
fn messages_heard(
    listener: ChildGuard,
    lines: std::io::Lines<std::io::BufReader<std::process::ChildStdout>>,
) -> Vec<serde_json::Value> {
    let got = lines
        .map(|l| serde_json::from_str(&l.unwrap()).unwrap())
        .collect();
    let done = listener.wait();
    assert!(done.status.success(), "{:?}", text(&done));
    got
}

/// The rows of a CSV sink, as numbers, after its header.
fn rows(path: &Path) -> (String, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap_or_default().to_owned();
    let rows = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    (header, rows)
}

/// Every type through `layout`: three messages each into a CSV sink, checked against the values
/// the peer put in message i (stamped i + 1 s, numbers i + k/10).
fn subscribe_case(layout: &str) {
    let dir = tempfile::tempdir().unwrap();
    let port = support::free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut graph =
        format!("[graph]\nname = \"from-ros\"\n[zenoh.default]\nlisten = [\"{endpoint}\"]\n");
    let types = [
        (
            "ft",
            "geometry_msgs/msg/WrenchStamped",
            "t,fx[N],fy[N],fz[N],mx[Nm],my[Nm],mz[Nm]",
            6,
        ),
        (
            "pose",
            "geometry_msgs/msg/PoseStamped",
            "t,px[m],py[m],pz[m],qx[1],qy[1],qz[1],qw[1]",
            7,
        ),
        (
            "twist",
            "geometry_msgs/msg/TwistStamped",
            "t,vx[m/s],vy[m/s],vz[m/s],wx[rad/s],wy[rad/s],wz[rad/s]",
            6,
        ),
        (
            "joints",
            "sensor_msgs/msg/JointState",
            "t,j1.position,j2.position,j1.effort,j2.effort",
            4,
        ),
        (
            "array",
            "std_msgs/msg/Float64MultiArray",
            "t,data0,data1,data2",
            3,
        ),
    ];
    for (topic, ty, _, _) in types {
        graph += &format!(
            "[nodes.{topic}]\nkind = \"ros2.subscribe\"\ntopic = \"/{topic}\"\ntype = \"{ty}\"\n\
             layout = \"{layout}\"\nnamespace = \"/bot1\"\nmessages = 3\n\
             [nodes.{topic}_sink]\nkind = \"sink.csv\"\npath = \"{}\"\ninput = \"{topic}.out\"\n",
            dir.path().join(format!("{topic}.csv")).display()
        );
    }
    if layout == "rmw_zenoh" {
        graph = graph.replace("namespace = \"/bot1\"\n", "");
    }
    let g = dir.path().join("graph.toml");
    std::fs::write(&g, graph).unwrap();
    let run = ChildGuard::spawn(crate::segflow().arg("run").arg(&g));
    let (publisher, _) = peer(&["publish", &endpoint, layout]);
    let done = run.wait();
    drop(publisher);
    let (stdout, stderr) = text(&done);
    assert!(done.status.success(), "{stdout}{stderr}");
    for (topic, _, header, width) in types {
        let (head, rows) = rows(&dir.path().join(format!("{topic}.csv")));
        assert_eq!(head, header, "{topic}");
        assert_eq!(rows.len(), 3, "{topic}: {rows:?}");
        for row in rows {
            // Message i is stamped i + 1 s; an array has no header, so it is stamped on
            // arrival and its first number tells i.
            let i = match topic {
                "array" => row[1],
                _ => row[0] - 1.0,
            };
            assert_eq!(i.fract(), 0.0, "{topic}: {row:?}");
            let sent: Vec<f64> = match topic {
                // Positions of j1, j2, then their efforts: numbers 0, 1, then 2, 3.
                "joints" => (0..4).map(|k| i + k as f64 / 10.0).collect(),
                _ => (0..width).map(|k| i + k as f64 / 10.0).collect(),
            };
            assert_eq!(&row[1..], sent.as_slice(), "{topic}: bit for bit");
        }
    }
    assert!(
        stderr.contains("3 messages of geometry_msgs/msg/WrenchStamped from"),
        "{stderr}"
    );
}

#[test]
fn every_type_arrives_from_rmw_zenoh() {
    subscribe_case("rmw_zenoh");
}

#[test]
fn every_type_arrives_from_the_dds_bridge() {
    subscribe_case("bridge");
}

#[test]
fn samples_reach_a_ros_listener_on_the_exact_rmw_zenoh_key() {
    let dir = tempfile::tempdir().unwrap();
    let mut csv = String::from("t,fx[N],fy[N],fz[N],mx[Nm],my[Nm],mz[Nm]\n");
    for i in 0..10 {
        let x = i as f64;
        csv += &format!(
            "{},{},{},{},{},{},{}\n",
            0.5 + x * 0.01,
            x,
            x + 0.5,
            -x,
            x * 2.0,
            0.25,
            1e-3 * x
        );
    }
    std::fs::write(dir.path().join("ft.csv"), csv).unwrap();
    let port = support::free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let key = "0/robot1/ft/geometry_msgs::msg::dds_::WrenchStamped_/RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77";
    // The listener's key comes from rosbags' own type hash.
    let (listener, heard) = peer(&[
        "listen",
        &endpoint,
        "0/robot1/ft/**",
        "geometry_msgs/msg/WrenchStamped",
        "10",
    ]);
    let g = dir.path().join("graph.toml");
    std::fs::write(
        &g,
        format!(
            r#"[graph]
name = "to-ros"
[zenoh.default]
connect = ["{endpoint}"]
[nodes.src]
kind = "replay.csv"
path = "{}"
[nodes.ros]
kind = "ros2.publish"
topic = "/robot1/ft"
type = "geometry_msgs/msg/WrenchStamped"
frame_id = "sensor"
wait_for_subscriber_s = 10
input = "src.out"
"#,
            dir.path().join("ft.csv").display()
        ),
    )
    .unwrap();
    let run = output(crate::segflow().arg("run").arg(&g));
    let (_, stderr) = text(&run);
    assert!(run.status.success(), "{stderr}");
    assert!(
        stderr.contains(&format!(
            "published 10 geometry_msgs/msg/WrenchStamped messages on {key}"
        )),
        "{stderr}"
    );
    let got = messages_heard(listener, heard);
    assert_eq!(got.len(), 10, "{got:?}");
    for (i, m) in got.iter().enumerate() {
        assert_eq!(
            m["key"], key,
            "rmw_zenoh matches the type and its hash exactly"
        );
        let x = i as f64;
        let w = &m["msg"]["wrench"];
        assert_eq!(
            [
                &w["force"]["x"],
                &w["force"]["y"],
                &w["force"]["z"],
                &w["torque"]["x"],
                &w["torque"]["y"],
                &w["torque"]["z"]
            ]
            .map(|v| v.as_f64().unwrap()),
            [x, x + 0.5, -x, x * 2.0, 0.25, 1e-3 * x]
        );
        let stamp = &m["msg"]["header"]["stamp"];
        let t = stamp["sec"].as_f64().unwrap() + stamp["nanosec"].as_f64().unwrap() * 1e-9;
        assert!((t - (0.5 + x * 0.01)).abs() < 1e-9, "{m}");
        assert_eq!(m["msg"]["header"]["frame_id"], "sensor");
        // rmw_zenoh's attachment: sequence number from 1, time, the 16-byte id after its length.
        let a = hex(m["attachment"].as_str().expect("an attachment"));
        assert_eq!(a.len(), 33);
        assert_eq!(i64::from_le_bytes(a[..8].try_into().unwrap()), i as i64 + 1);
        assert_eq!(a[16], 16);
    }
}

fn hex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

#[test]
fn mistakes_are_refused_with_what_would_work() {
    let dir = tempfile::tempdir().unwrap();
    let g = dir.path().join("graph.toml");
    let check = |node: &str| {
        std::fs::write(&g, format!("[nodes.src]\nkind = \"replay.csv\"\npath = \"data/demo/peg_in_hole/trial01/ft.csv\"\n{node}")).unwrap();
        let out = output(crate::segflow().arg("check").arg(&g));
        assert_eq!(out.status.code(), Some(2));
        text(&out).1
    };
    let e = check(
        "[nodes.p]\nkind = \"ros2.publish\"\ntopic = \"/ft\"\ntype = \"std_msgs/msg/String\"\ninput = \"src.out\"\n",
    );
    assert!(
        e.contains("std_msgs/msg/String carries events; the input carries samples"),
        "{e}"
    );
    let e = check(
        "[nodes.p]\nkind = \"ros2.publish\"\ntopic = \"/9ft\"\ntype = \"geometry_msgs/msg/WrenchStamped\"\ninput = \"src.out\"\n",
    );
    assert!(e.contains("`/9ft` is not a ROS topic name"), "{e}");
    let e = check(
        "[nodes.p]\nkind = \"ros2.subscribe\"\ntopic = \"/ft\"\ntype = \"geometry_msgs/msg/Wrench\"\n",
    );
    assert!(
        e.contains("geometry_msgs/msg/WrenchStamped"),
        "the types are listed: {e}"
    );
    let e = check(
        "[nodes.p]\nkind = \"ros2.subscribe\"\ntopic = \"/ft\"\ntype = \"geometry_msgs/msg/WrenchStamped\"\nlayout = \"dds\"\n",
    );
    assert!(e.contains("rmw_zenoh") && e.contains("bridge"), "{e}");
}

#[test]
fn change_points_reach_ros_as_the_json_sink_jsonl_writes() {
    let dir = tempfile::tempdir().unwrap();
    // A step from 0 to 5 at 2 s, at 125 Hz, with a ripple.
    let mut csv = String::from("t,x[1]\n");
    for i in 0..500 {
        let t = i as f64 / 125.0;
        let level = if t < 2.0 { 0.0 } else { 5.0 };
        csv += &format!("{t},{}\n", level + 0.1 * (i as f64 * 0.7).sin());
    }
    std::fs::write(dir.path().join("x.csv"), csv).unwrap();
    let endpoint = format!("tcp/127.0.0.1:{}", support::free_port());
    let (listener, heard) = peer(&["listen", &endpoint, "0/cp/**", "std_msgs/msg/String", "1"]);
    let jsonl = dir.path().join("cp.jsonl");
    let g = dir.path().join("graph.toml");
    std::fs::write(
        &g,
        format!(
            r#"[graph]
name = "cp-to-ros"
[zenoh.default]
connect = ["{endpoint}"]
[nodes.src]
kind = "replay.csv"
path = "{}"
[nodes.detector]
kind = "changepoint.bocpd"
input = "src.out"
model = "normal_gamma"
standardize = true
segment_s = 0.8
[nodes.ros]
kind = "ros2.publish"
topic = "/cp"
type = "std_msgs/msg/String"
wait_for_subscriber_s = 10
input = "detector.out"
[nodes.file]
kind = "sink.jsonl"
path = "{}"
inputs = ["detector.out"]
"#,
            dir.path().join("x.csv").display(),
            jsonl.display()
        ),
    )
    .unwrap();
    let run = output(crate::segflow().arg("run").arg(&g));
    assert!(run.status.success(), "{:?}", text(&run));
    let got = messages_heard(listener, heard);
    assert_eq!(got.len(), 1, "{got:?}");
    let written = std::fs::read_to_string(&jsonl).unwrap();
    let first = written.lines().next().expect("a change point");
    let sent: serde_json::Value =
        serde_json::from_str(got[0]["msg"]["data"].as_str().unwrap()).unwrap();
    assert_eq!(
        sent,
        serde_json::from_str::<serde_json::Value>(first).unwrap()
    );
    assert_eq!(sent["type"], "change_point");
    assert!((sent["t"].as_f64().unwrap() - 2.0).abs() < 0.1, "{sent}");
    assert_eq!(
        got[0]["key"],
        "0/cp/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    );
}
