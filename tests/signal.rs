//! The signal, audio, feature, stream and mask nodes, called directly through the registry as
//! the runtime calls them: what they compute, their policy for NaN, gaps and disorder, and an
//! error that names the node for each kind of bad input. Then `segflow stats` and the
//! preprocessing graphs from the CLI.

use crate::support;

use segflow::message::{Body, Gap, Segment};
use segflow::{Channel, Message, MessageKind, Node, Outputs, Samples};

/// A node of `kind` built from TOML `params`, with its wired inputs' kinds.
struct Harness {
    node: Box<dyn Node>,
    out: Outputs,
}

impl Harness {
    fn new(kind: &str, params: &str, inputs: &[MessageKind]) -> Self {
        Self::try_new(kind, params, inputs).unwrap_or_else(|e| panic!("{kind}: {e}"))
    }

    fn try_new(kind: &str, params: &str, inputs: &[MessageKind]) -> Result<Self, String> {
        let (node, out) = support::started_node(kind, params, inputs)?;
        Ok(Harness { node, out })
    }

    fn send(&mut self, input: usize, msg: Message) -> Result<(), String> {
        self.node
            .process(input, msg, &mut self.out)
            .map_err(|e| format!("{e:#}"))
    }

    /// Finishes and returns everything sent on port 0.
    fn finish(mut self) -> Vec<Message> {
        self.node.finish(&mut self.out).unwrap();
        assert!(self.out.take_error().is_none());
        self.out.take(0)
    }

    fn summary(&self) -> String {
        self.node.summary().unwrap_or_default()
    }
}

fn batch(stream: &str, names: &[&str], times_ns: &[i64], values: &[f64]) -> Message {
    let channels: Vec<Channel> = names
        .iter()
        .map(|n| Channel::from_column_header(n))
        .collect();
    Message::new(
        stream,
        Body::Samples(Samples {
            recv_time_ns: 0,
            channels: channels.into(),
            timestamps_ns: times_ns.to_vec(),
            values: values.to_vec(),
        }),
    )
}

/// All samples sent, as (time, row) pairs, and the channels of the last batch.
fn rows(messages: &[Message]) -> (Vec<(i64, Vec<f64>)>, Vec<Channel>) {
    let mut all = Vec::new();
    let mut channels = Vec::new();
    for m in messages {
        if let Body::Samples(s) = &m.body {
            channels = s.channels.to_vec();
            all.extend(s.rows().map(|(t, r)| (t, r.to_vec())));
        }
    }
    (all, channels)
}

const SAMPLES: &[MessageKind] = &[MessageKind::Samples];

fn ms(t: i64) -> i64 {
    t * 1_000_000
}

#[test]
fn derivative_of_a_ramp_on_uneven_times_in_units_per_second() {
    for method in ["backward", "central", "savitzky_golay"] {
        let mut h = Harness::new(
            "signal.derivative",
            &format!("method = \"{method}\""),
            SAMPLES,
        );
        let times: Vec<i64> = [0, 8, 15, 24, 32, 41, 48, 57, 64, 72].map(ms).to_vec();
        let values: Vec<f64> = times.iter().map(|t| 2.0 * *t as f64 * 1e-9 + 1.0).collect();
        h.send(0, batch("ft", &["fx[N]"], &times[..6], &values[..6]))
            .unwrap();
        h.send(0, batch("ft", &["fx[N]"], &times[6..], &values[6..]))
            .unwrap();
        let (out, channels) = rows(&h.finish());
        assert_eq!(channels, [Channel::new("fx", "N/s")], "{method}");
        assert_eq!(
            out.iter().map(|r| r.0).collect::<Vec<_>>(),
            times,
            "{method}: every sample out"
        );
        assert!(
            out.iter().all(|(_, r)| (r[0] - 2.0).abs() < 1e-9),
            "{method}: {out:?}"
        );
    }
}

#[test]
fn derivative_gaps_end_a_run_and_disorder_is_counted() {
    let mut h = Harness::new("signal.derivative", "max_gap_s = 0.05", SAMPLES);
    // 10 ms apart, then 5 ms out of order, then a gap message, then a jump of 1 s.
    let times = [0, 10, 20, 15].map(ms);
    h.send(0, batch("x", &["a"], &times, &[0.0, 1.0, 2.0, 9.0]))
        .unwrap();
    let gap = Message::new(
        "x",
        Body::Gap(Gap {
            from_ns: ms(20),
            to_ns: ms(30),
            reason: "test".into(),
        }),
    );
    h.send(0, gap).unwrap();
    h.send(
        0,
        batch(
            "x",
            &["a"],
            &[ms(30), ms(40), ms(1040), ms(1050)],
            &[5.0, 5.5, 0.0, 1.0],
        ),
    )
    .unwrap();
    let summary = h.summary();
    let messages = h.finish();
    let (out, _) = rows(&messages);
    let slopes: Vec<f64> = out.iter().map(|r| r.1[0]).collect();
    assert_eq!(
        slopes,
        [100.0, 100.0, 100.0, 50.0, 50.0, 100.0, 100.0],
        "{out:?}"
    );
    assert!(
        messages.iter().any(|m| matches!(m.body, Body::Gap(_))),
        "the gap goes on"
    );
    assert!(summary.contains("1 samples dropped"), "{summary}");
}

#[test]
fn normalize_divides_by_given_or_dataset_deviations() {
    let mut h = Harness::new(
        "signal.normalize",
        "std = [2.0, 0.5]\nmean = [1.0, 0.0]",
        SAMPLES,
    );
    h.send(
        0,
        batch("ft", &["fx", "fy"], &[0, 1], &[5.0, 1.0, f64::NAN, -2.0]),
    )
    .unwrap();
    let (out, _) = rows(&h.finish());
    assert_eq!(out[0].1, [2.0, 2.0]);
    assert!(out[1].1[0].is_nan() && out[1].1[1] == -4.0, "NaN stays NaN");

    let dir = tempfile::tempdir().unwrap();
    let stats = dir.path().join("stats.toml");
    std::fs::write(
        &stats,
        "dataset = \"d\"\ntrials = [\"a\"]\n[streams.ft.fx]\nunit = \"N\"\ncount = 4\nmean = 1.0\nstd = 4.0\nnon_finite = 0\n",
    )
    .unwrap();
    let params = format!("stats = {:?}\ncenter = true", stats.display().to_string());
    let mut h = Harness::new("signal.normalize", &params, SAMPLES);
    h.send(0, batch("ft", &["fx[N]"], &[0], &[9.0])).unwrap();
    assert_eq!(rows(&h.finish()).0[0].1, [2.0]);
}

#[test]
fn normalize_names_what_is_wrong() {
    let err = |params: &str| {
        Harness::try_new("signal.normalize", params, SAMPLES)
            .err()
            .unwrap()
    };
    assert!(err("").contains("give `std = [...]`"));
    assert!(err("std = [1.0]\nstats = \"x.toml\"").contains("not both"));
    assert!(
        err("std = [1.0, 0.0]")
            .starts_with("std: every standard deviation must be a positive number, found 0")
    );
    assert!(err("std = [1.0]\nmean = [1.0, 2.0]").starts_with("mean:"));
    let missing = err("stats = \"/nonexistent/stats.toml\"");
    assert!(
        missing.contains("cannot read the statistics file /nonexistent/stats.toml"),
        "{missing}"
    );

    let mut h = Harness::new("signal.normalize", "std = [1.0, 2.0]", SAMPLES);
    let e = h
        .send(0, batch("ft", &["fx", "fy", "fz"], &[0], &[1.0, 2.0, 3.0]))
        .unwrap_err();
    assert!(
        e.contains("node `n`") && e.contains("`std` has 2 values") && e.contains("fx, fy, fz"),
        "{e}"
    );

    let dir = tempfile::tempdir().unwrap();
    let stats = dir.path().join("s.toml");
    std::fs::write(
        &stats,
        "dataset = \"d\"\ntrials = []\n[streams.ft.fx]\nunit = \"\"\ncount = 1\nmean = 0.0\nstd = 0.0\nnon_finite = 0\n",
    )
    .unwrap();
    let params = format!("stats = {:?}", stats.display().to_string());
    let mut h = Harness::new("signal.normalize", &params, SAMPLES);
    let e = h.send(0, batch("ft", &["fy"], &[0], &[1.0])).unwrap_err();
    assert!(
        e.contains("no channel `fy`") && e.contains("it has: fx"),
        "{e}"
    );
    let mut h = Harness::new("signal.normalize", &params, SAMPLES);
    let e = h.send(0, batch("ft", &["fx"], &[0], &[1.0])).unwrap_err();
    assert!(e.contains("standard deviation 0"), "{e}");
    let mut h = Harness::new("signal.normalize", &params, SAMPLES);
    let e = h.send(0, batch("pose", &["fx"], &[0], &[1.0])).unwrap_err();
    assert!(e.contains("no stream `pose`"), "{e}");
}

#[test]
fn audio_normalize_drops_and_reports_artefacts_then_scales_to_rho() {
    let params = "rho = 6.0\nrate_hz = 2000.0\nartefact_threshold = 0.9";
    let mut h = Harness::new("audio.normalize", params, SAMPLES);
    let n = 400;
    let times: Vec<i64> = (0..n).map(|i| i * 250_000).collect();
    let mut values: Vec<f64> = (0..n).map(|i| 0.5 * (i as f64 * 0.05).sin()).collect();
    for i in [100, 101, 102] {
        values[i as usize] = 5.0;
    }
    values[300] = f64::NAN;
    h.send(0, batch("audio", &["mic"], &times, &values))
        .unwrap();
    // Samples from the past are dropped and counted, in a later batch or inside one.
    let (late, back) = (
        times[n as usize - 1] + 250_000,
        times[n as usize - 1] + 100_000,
    );
    h.send(
        0,
        batch(
            "audio",
            &["mic"],
            &[times[10], late, back],
            &[0.1, 0.1, 0.1],
        ),
    )
    .unwrap();
    let summary = h.summary();
    let messages = h.finish();
    let gaps: Vec<&Gap> = messages
        .iter()
        .filter_map(|m| {
            if let Body::Gap(g) = &m.body {
                Some(g)
            } else {
                None
            }
        })
        .collect();
    assert_eq!(gaps.len(), 2, "one gap per run of dropped samples");
    assert_eq!((gaps[0].from_ns, gaps[0].to_ns), (times[100], times[102]));
    assert!(
        summary.contains("3 artefacts dropped, 1 NaN") && summary.contains("2 out of order"),
        "{summary}"
    );
    let (out, _) = rows(&messages);
    let peak = out.iter().map(|r| r.1[0].abs()).fold(0.0, f64::max);
    assert!((peak - 6.0).abs() < 1e-12, "peak {peak}");
    // About half the 396 kept samples, each at its own input time.
    assert!((195..=200).contains(&out.len()), "{}", out.len());
    assert!(out.iter().all(|(t, _)| times.contains(t)));
    // Gaps and samples in time order.
    let mut last = i64::MIN;
    for m in &messages {
        let t = match &m.body {
            Body::Samples(s) => s.timestamps_ns[0],
            Body::Gap(g) => g.from_ns,
            _ => continue,
        };
        assert!(t > last, "out of order at {t}");
        last = t;
    }
}

#[test]
fn audio_normalize_streams_with_a_known_full_scale() {
    let mut h = Harness::new("audio.normalize", "rho = 10.0\nfull_scale = 2.0", SAMPLES);
    h.send(0, batch("audio", &["mic"], &[0, 1, 2], &[1.0, -0.5, 0.25]))
        .unwrap();
    // Sent before the end of the stream.
    let (sent, _) = rows(&h.out.take(0));
    assert_eq!(
        sent.iter().map(|r| r.1[0]).collect::<Vec<_>>(),
        [5.0, -2.5, 1.25]
    );
}

#[test]
fn dft_windows_and_their_channels() {
    let mut h = Harness::new(
        "features.dft",
        "window_s = 0.008\nhop_s = 0.004\ncoefficients = 3\ntaper = \"rectangular\"",
        SAMPLES,
    );
    let times: Vec<i64> = (0..20).map(ms).collect();
    let values: Vec<f64> = (0..20)
        .map(|i| if i == 13 { f64::NAN } else { 1.0 })
        .collect();
    h.send(0, batch("audio", &["mic[Pa]"], &times, &values))
        .unwrap();
    let (out, channels) = rows(&h.finish());
    assert_eq!(
        channels,
        [
            Channel::new("mic_f0", "Pa"),
            Channel::new("mic_f1", "Pa"),
            Channel::new("mic_f2", "Pa")
        ]
    );
    // Windows end at samples 7, 11, 15, 19; each is stamped with its middle sample.
    assert_eq!(
        out.iter().map(|r| r.0).collect::<Vec<_>>(),
        [4, 8, 12, 16].map(ms)
    );
    // A constant: all in DC (8 · 1), nothing above it.
    assert!((out[0].1[0] - 8.0).abs() < 1e-12 && out[0].1[1..].iter().all(|v| v.abs() < 1e-12));
    assert!(
        out[2].1.iter().all(|v| v.is_nan()),
        "a window holding a NaN is NaN"
    );
    // A pause longer than max_gap_s (default 0.1 s) starts the windows afresh.
    let mut h = Harness::new(
        "features.dft",
        "window_s = 0.004\nhop_s = 0.004\ncoefficients = 1",
        SAMPLES,
    );
    let times: Vec<i64> = [0, 1, 2].into_iter().chain(500..520).map(ms).collect();
    h.send(0, batch("a", &["x"], &times, &[1.0; 23])).unwrap();
    h.send(0, batch("a", &["x"], &[ms(400)], &[1.0])).unwrap();
    let summary = h.summary();
    let (out, _) = rows(&h.finish());
    assert_eq!(
        out.iter().map(|r| r.0).collect::<Vec<_>>(),
        [502, 506, 510, 514, 518].map(ms),
        "no window spans the pause"
    );
    assert!(summary.contains("1 samples dropped"), "{summary}");
}

/// The same settings in seconds give windows of the same duration at any sample rate, and a
/// duration too short for the asked-for coefficients is refused with the samples it makes.
#[test]
fn dft_windows_are_seconds_at_any_rate() {
    let params = "window_s = 0.008\nhop_s = 0.004\ncoefficients = 6\ntaper = \"rectangular\"";
    let mut stamps = Vec::new();
    for period_us in [500, 250] {
        let mut h = Harness::new("features.dft", params, SAMPLES);
        let times: Vec<i64> = (0..80).map(|i| i * period_us * 1000).collect();
        h.send(0, batch("a", &["x"], &times, &[1.0; 80])).unwrap();
        let (out, _) = rows(&h.finish());
        let windows = (80 * period_us) as f64 / 4000.0;
        assert!(
            out.len() as f64 >= windows - 2.0,
            "{period_us} µs: {}",
            out.len()
        );
        // A constant's DC magnitude is the samples per window: 16 at 2 kHz, 32 at 4 kHz.
        assert!((out[0].1[0] - 8000.0 / period_us as f64).abs() < 1e-9);
        stamps.push(out.iter().map(|r| r.0).take(3).collect::<Vec<_>>());
    }
    assert_eq!(stamps[0], stamps[1], "windows 4 ms apart at both rates");
    let mut h = Harness::new("features.dft", params, SAMPLES);
    let times: Vec<i64> = (0..40).map(ms).collect();
    let e = h
        .send(0, batch("a", &["x"], &times, &[1.0; 40]))
        .unwrap_err();
    assert!(
        e.contains("node `n`: window_s = 0.008 s is 8 samples")
            && e.contains("give 5 coefficients")
            && e.contains("at least 0.01 s"),
        "{e}"
    );
}

#[test]
fn savitzky_golay_half_width_is_seconds_at_the_input_rate() {
    let params = "method = \"savitzky_golay\"\nhalf_width_s = 0.02\norder = 6";
    // At 1 kHz 0.02 s is 20 samples a side: enough for order 6, and exact on a cubic.
    let mut h = Harness::new("signal.derivative", params, SAMPLES);
    let times: Vec<i64> = (0..100).map(ms).collect();
    let cubic: Vec<f64> = times.iter().map(|t| (*t as f64 * 1e-9).powi(3)).collect();
    h.send(0, batch("x", &["a"], &times, &cubic)).unwrap();
    let (out, _) = rows(&h.finish());
    assert_eq!(out.len(), 100);
    for (t, r) in &out {
        let s = *t as f64 * 1e-9;
        assert!((r[0] - 3.0 * s * s).abs() < 1e-6, "at {s}: {}", r[0]);
    }
    // At 100 Hz it is 2 samples a side: 5 in all, too few for order 6.
    let mut h = Harness::new("signal.derivative", params, SAMPLES);
    let times: Vec<i64> = (0..40).map(|i| ms(10 * i)).collect();
    let e = h
        .send(0, batch("x", &["a"], &times, &[0.0; 40]))
        .unwrap_err();
    assert!(
        e.contains("node `n`: half_width_s = 0.02 s is 2 samples on each side")
            && e.contains("order 6")
            && e.contains("at least 0.03 s"),
        "{e}"
    );
}

#[test]
fn audio_normalize_subsamples_to_a_rate_at_any_input_rate() {
    for (period_ns, kept) in [(125_000, 4), (250_000, 2), (500_000, 1)] {
        let mut h = Harness::new("audio.normalize", "rate_hz = 2000.0", SAMPLES);
        let times: Vec<i64> = (0..400).map(|i| i * period_ns).collect();
        let values: Vec<f64> = (0..400).map(|i| (i as f64 * 0.01).sin()).collect();
        h.send(0, batch("audio", &["mic"], &times, &values))
            .unwrap();
        let summary = h.summary();
        let (out, _) = rows(&h.finish());
        assert_eq!(out.len(), 400 / kept, "{period_ns} ns");
        let step = out[1].0 - out[0].0;
        assert_eq!(step, 500_000, "2 kHz out of {period_ns} ns input");
        assert_eq!(
            summary.contains(&format!("one in {kept} kept")),
            kept > 1,
            "{summary}"
        );
    }
    let mut h = Harness::new("audio.normalize", "rate_hz = 10.0", SAMPLES);
    let times: Vec<i64> = (0..40).map(|i| i * 125_000).collect();
    let e = h
        .send(0, batch("audio", &["mic"], &times, &[0.0; 40]))
        .unwrap_err();
    assert!(
        e.contains("node `n`: rate_hz = 10 keeps one sample in 800")
            && e.contains("at most one in 64"),
        "{e}"
    );
}

#[test]
fn select_picks_renames_and_names_a_missing_channel() {
    let mut h = Harness::new(
        "stream.select",
        "channels = [\"fz\", \"fx\"]\nrename = { fz = \"force_z\" }\nstream = \"f\"",
        SAMPLES,
    );
    h.send(
        0,
        batch("ft", &["fx[N]", "fy[N]", "fz[N]"], &[0], &[1.0, 2.0, 3.0]),
    )
    .unwrap();
    let messages = h.finish();
    let (out, channels) = rows(&messages);
    assert_eq!(
        channels,
        [Channel::new("force_z", "N"), Channel::new("fx", "N")]
    );
    assert_eq!(out[0].1, [3.0, 1.0]);
    assert_eq!(messages[0].stream, "f");
    let mut h = Harness::new("stream.select", "channels = [\"fzz\"]", SAMPLES);
    let e = h
        .send(0, batch("ft", &["fx", "fz"], &[0], &[1.0, 2.0]))
        .unwrap_err();
    assert!(
        e.contains("node `n`")
            && e.contains("no channel `fzz` (did you mean `fz`?)")
            && e.contains("fx, fz"),
        "{e}"
    );
}

#[test]
fn merge_joins_matching_samples_and_refuses_a_shared_name() {
    let two = &[MessageKind::Samples, MessageKind::Samples];
    let mut h = Harness::new("stream.merge", "stream = \"both\"", two);
    h.send(
        0,
        batch("left", &["l"], &[0, 10, 20, 30], &[1.0, 2.0, 3.0, 4.0]),
    )
    .unwrap();
    h.send(
        1,
        batch("right", &["r"], &[10, 20, 40], &[20.0, 30.0, 50.0]),
    )
    .unwrap();
    let summary_before = h.summary();
    let messages = h.finish();
    let (out, channels) = rows(&messages);
    assert_eq!(channels, [Channel::new("l", ""), Channel::new("r", "")]);
    assert_eq!(out, [(10, vec![2.0, 20.0]), (20, vec![3.0, 30.0])]);
    assert!(summary_before.contains("2 samples"), "{summary_before}");
    let mut h = Harness::new("stream.merge", "", two);
    h.send(0, batch("a", &["x"], &[0], &[1.0])).unwrap();
    let e = h.send(1, batch("b", &["x"], &[0], &[1.0])).unwrap_err();
    assert!(
        e.contains("channel `x` comes from more than one input") && e.contains("rename"),
        "{e}"
    );
}

#[test]
fn align_puts_two_rates_on_one_grid() {
    let two = &[MessageKind::Samples, MessageKind::Samples];
    let mut h = Harness::new("stream.align", "rate_hz = 50.0", two);
    let force: Vec<i64> = (0..25).map(|k| k * 8_000_000).collect();
    let glove: Vec<i64> = (0..20).map(|k| 5_000_000 + k * 10_000_000).collect();
    let ramp = |t: &i64| *t as f64 * 1e-6;
    h.send(
        0,
        batch(
            "ft",
            &["fz[N]"],
            &force,
            &force.iter().map(ramp).collect::<Vec<_>>(),
        ),
    )
    .unwrap();
    h.send(
        1,
        batch(
            "glove",
            &["g1"],
            &glove,
            &glove.iter().map(ramp).collect::<Vec<_>>(),
        ),
    )
    .unwrap();
    let (out, channels) = rows(&h.finish());
    assert_eq!(channels, [Channel::new("fz", "N"), Channel::new("g1", "")]);
    // From 5 ms (the later start) every 20 ms to 192 ms (the earlier end).
    assert_eq!(
        out.iter().map(|r| r.0).collect::<Vec<_>>(),
        (0..10)
            .map(|k| 5_000_000 + k * 20_000_000)
            .collect::<Vec<_>>()
    );
    for (t, r) in &out {
        let want = *t as f64 * 1e-6;
        assert!(
            (r[0] - want).abs() < 1e-9 && (r[1] - want).abs() < 1e-9,
            "{t}: {r:?}"
        );
    }
}

#[test]
fn align_estimates_each_streams_clock_from_arrival_times() {
    let two = &[MessageKind::Samples, MessageKind::Samples];
    let mut h = Harness::new("stream.align", "rate_hz = 20.0\nclock = \"estimate\"", two);
    // Both sense the same host-time ramp; the second sensor's clock is 1 s behind. Batches of
    // ten samples arrive 1 to 3 ms after their last sample.
    for (input, behind) in [(0usize, 0i64), (1, 1_000_000_000)] {
        for batch_start in (0..100i64).step_by(10) {
            let host: Vec<i64> = (batch_start..batch_start + 10)
                .map(|k| k * 10_000_000)
                .collect();
            let sensor: Vec<i64> = host.iter().map(|t| t - behind).collect();
            let mut msg = batch(
                "s",
                &[["a", "b"][input]],
                &sensor,
                &host.iter().map(|t| *t as f64 * 1e-9).collect::<Vec<_>>(),
            );
            if let Body::Samples(s) = &mut msg.body {
                s.recv_time_ns = host[9] + 1_000_000 + (batch_start % 3) * 1_000_000;
            }
            h.send(input, msg).unwrap();
        }
    }
    let (out, _) = rows(&h.finish());
    assert!(out.len() > 10, "{}", out.len());
    for (_, r) in &out {
        assert!(
            (r[0] - r[1]).abs() < 1e-9,
            "the streams line up on the host clock: {r:?}"
        );
    }
}

fn segment(label: &str, start: i64, end: i64) -> Message {
    Message::new(
        "touch",
        Body::Segment(Segment {
            start_ns: start,
            end_ns: end,
            start_index: 0,
            end_index: 0,
            label: label.into(),
        }),
    )
}

#[test]
fn mask_sets_an_idle_hands_channels_once_the_segments_are_known() {
    let inputs = &[MessageKind::Samples, MessageKind::Segments];
    let mut h = Harness::new(
        "mask.inactive",
        "hands = [[\"gl\"], [\"gr\"]]\nvalue = -1.0",
        inputs,
    );
    let times: Vec<i64> = (0..6).collect();
    let values: Vec<f64> = (0..12).map(|i| i as f64).collect();
    h.send(0, batch("glove", &["gl", "gr"], &times, &values))
        .unwrap();
    assert!(rows(&h.out.take(0)).0.is_empty(), "waits for the segments");
    h.send(1, segment("lR", 0, 1)).unwrap();
    h.send(1, segment("LR/ar2", 2, 3)).unwrap();
    h.send(1, segment("Lr", 4, 4)).unwrap();
    let (out, _) = rows(&h.finish());
    let got: Vec<Vec<f64>> = out.into_iter().map(|r| r.1).collect();
    assert_eq!(
        got,
        [
            [-1.0, 1.0],
            [-1.0, 3.0],
            [4.0, 5.0],
            [6.0, 7.0],
            [8.0, -1.0],
            [10.0, 11.0]
        ],
        "the last sample lies after every segment: unchanged"
    );
    let mut h = Harness::new("mask.inactive", "hands = [[\"gl\"], [\"gr\"]]", inputs);
    let e = h.send(1, segment("ar2", 0, 1)).unwrap_err();
    assert!(
        e.contains("`ar2` is not a contact pattern of 2 hands"),
        "{e}"
    );
    let mut h = Harness::new("mask.inactive", "hands = [[\"gl\"], [\"gx\"]]", inputs);
    let e = h
        .send(0, batch("glove", &["gl", "gr"], &[0], &[1.0, 2.0]))
        .unwrap_err();
    assert!(e.contains("no channel `gx`"), "{e}");
    // A trailing `*` names every channel with that prefix.
    let mut h = Harness::new("mask.inactive", "hands = [[\"l_*\"], [\"r_*\"]]", inputs);
    h.send(
        0,
        batch("g", &["l_a", "l_b", "r_a"], &[0], &[1.0, 2.0, 3.0]),
    )
    .unwrap();
    h.send(1, segment("lR", 0, 0)).unwrap();
    let (out, _) = rows(&h.finish());
    assert_eq!(out[0].1, vec![0.0, 0.0, 3.0]);
    let mut h = Harness::new("mask.inactive", "hands = [[\"l_*\"], [\"x_*\"]]", inputs);
    let e = h
        .send(0, batch("g", &["l_a", "r_a"], &[0], &[1.0, 2.0]))
        .unwrap_err();
    assert!(
        e.contains("no channel matching `x_*`; it has: l_a, r_a"),
        "{e}"
    );
}

#[test]
fn select_puts_a_prefix_before_every_channel() {
    let mut h = Harness::new(
        "stream.select",
        "prefix = \"left_\"\nrename = { a = \"z\" }",
        SAMPLES,
    );
    h.send(0, batch("g", &["a", "b"], &[0], &[1.0, 2.0]))
        .unwrap();
    let sent = h.out.take(0);
    let Body::Samples(s) = &sent[0].body else {
        panic!("samples expected")
    };
    let names: Vec<&str> = s.channels.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, vec!["left_z", "left_b"]);
}

#[test]
fn every_streaming_node_refuses_a_stream_that_changes_its_channels() {
    for (kind, params) in [
        ("signal.derivative", ""),
        ("signal.normalize", "std = [1.0, 1.0]"),
        ("audio.normalize", ""),
        ("features.dft", "window_s = 0.004\ncoefficients = 2"),
        ("stream.merge", ""),
        ("stream.align", "rate_hz = 10.0"),
    ] {
        let mut h = Harness::new(kind, params, SAMPLES);
        // Enough samples for the nodes that work in seconds to know the sample period.
        let times: Vec<i64> = (0..20).map(ms).collect();
        h.send(0, batch("s", &["a", "b"], &times, &[1.0; 40]))
            .unwrap();
        let e = h
            .send(0, batch("s", &["a", "b", "c"], &[ms(20)], &[1.0, 2.0, 3.0]))
            .unwrap_err();
        assert!(
            e.contains("node `n`") && e.contains("from 2 to 3 channels"),
            "{kind}: {e}"
        );
    }
}

#[test]
fn stats_over_a_dataset_then_the_force_chain_divides_by_them() {
    let dir = tempfile::tempdir().unwrap();
    // Two trials of ramps: fx = 2t and 4t (t in s, 125 Hz for 2 s), fz = −t.
    for (trial, slope) in [("trial01", 2.0), ("trial02", 4.0)] {
        let folder = dir.path().join(trial);
        std::fs::create_dir_all(&folder).unwrap();
        let mut csv = String::from("t,fx[N],fz[N]\n");
        for k in 0..250 {
            let t = k as f64 * 0.008;
            csv += &format!("{t},{},{}\n", slope * t, -t);
        }
        std::fs::write(folder.join("ft.csv"), csv).unwrap();
    }
    let result = support::output(
        crate::segflow()
            .arg("stats")
            .arg(dir.path())
            .args(["--streams", "ft"]),
    );
    let (stdout, stderr) = support::text(&result);
    assert!(result.status.success(), "{stderr}");
    assert!(stdout.contains("2 trials, ft (2 channels)"), "{stdout}");
    let stats_path = dir.path().join("stats.toml");
    let stats = segflow_nodes::dataset::DatasetStats::load(&stats_path).unwrap();
    let fx = &stats.streams["ft"]["fx"];
    // fx over both trials: 2t and 4t, t uniform on [0, 2): mean 3 · 0.996, count 500.
    assert_eq!(fx.count, 500);
    let ts: Vec<f64> = (0..250).map(|k| k as f64 * 0.008).collect();
    let all: Vec<f64> = ts
        .iter()
        .map(|t| 2.0 * t)
        .chain(ts.iter().map(|t| 4.0 * t))
        .collect();
    let mean = all.iter().sum::<f64>() / 500.0;
    let std = (all.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 500.0).sqrt();
    assert!((fx.mean - mean).abs() < 1e-9 && (fx.std - std).abs() < 1e-9);

    let out = dir.path().join("d.csv");
    let result = support::output(
        crate::segflow()
            .args(["run", "graphs/preprocess/force.toml", "--set"])
            .arg(format!(
                "source.path={}",
                dir.path().join("trial02/ft.csv").display()
            ))
            .arg("--set")
            .arg(format!("normalize.stats={}", stats_path.display()))
            .arg("--set")
            .arg(format!("sink.path={}", out.display())),
    );
    assert!(result.status.success(), "{}", support::text(&result).1);
    let text = std::fs::read_to_string(&out).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("t,fx[1/s],fz[1/s]"));
    let last: Vec<f64> = lines
        .last()
        .unwrap()
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    // Long after the 8 Hz low-pass settled: the ramp's slope over the standard deviation.
    assert!((last[1] - 4.0 / fx.std).abs() < 1e-6, "{last:?}");
    let fz = &stats.streams["ft"]["fz"];
    assert!((last[2] + 1.0 / fz.std).abs() < 1e-6, "{last:?}");

    let result = support::output(
        crate::segflow()
            .arg("stats")
            .arg(dir.path())
            .args(["--streams", "ft,pose"]),
    );
    let (_, stderr) = support::text(&result);
    assert!(!result.status.success());
    assert!(stderr.contains("has no pose.csv"), "{stderr}");
}

#[test]
fn the_audio_chain_reports_its_artefacts() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("dft.csv");
    let result = support::output(
        crate::segflow()
            .args(["run", "graphs/preprocess/audio.toml", "--set"])
            .arg(format!("sink.path={}", out.display())),
    );
    let (stdout, stderr) = support::text(&result);
    assert!(result.status.success(), "{stderr}");
    let all = stdout + &stderr;
    assert!(
        all.contains("8000 samples in, 2000 out (one in 4 kept); 2 artefacts dropped"),
        "{all}"
    );
    let text = std::fs::read_to_string(&out).unwrap();
    let header = text.lines().next().unwrap();
    assert_eq!(header.split(',').count(), 11, "{header}");
    assert!(text.lines().count() > 5);
}

/// A trial boundary seen by both inputs of `stream.align`: one gap comes out, after every
/// row before it and before every row after it, however the inputs' messages interleave.
#[test]
fn align_sends_a_hole_both_inputs_have_once_and_in_time_order() {
    let gap = |from_ns: i64, to_ns: i64| {
        Message::new(
            "s",
            Body::Gap(Gap {
                from_ns,
                to_ns,
                reason: "trial boundary".into(),
            }),
        )
    };
    let inputs = &[MessageKind::Samples, MessageKind::Samples];
    let ms = 1_000_000;
    let before: Vec<i64> = (0..10).map(|k| k * 10 * ms).collect();
    let after: Vec<i64> = (0..10).map(|k| 1000 * ms + k * 10 * ms).collect();
    let ones = vec![1.0; 10];
    for order in [[0, 1], [1, 0]] {
        let mut h = Harness::new("stream.align", "rate_hz = 100.0\nmethod = \"hold\"", inputs);
        for &i in &order {
            h.send(
                i,
                batch(
                    if i == 0 { "a" } else { "b" },
                    &[if i == 0 { "x" } else { "y" }],
                    &before,
                    &ones,
                ),
            )
            .unwrap();
        }
        for &i in &order {
            h.send(i, gap(90 * ms, 1000 * ms)).unwrap();
        }
        for &i in &order {
            h.send(
                i,
                batch(
                    if i == 0 { "a" } else { "b" },
                    &[if i == 0 { "x" } else { "y" }],
                    &after,
                    &ones,
                ),
            )
            .unwrap();
        }
        let sent = h.finish();
        let kinds: Vec<&str> = sent
            .iter()
            .filter_map(|m| match &m.body {
                Body::Samples(s) if s.timestamps_ns.last() <= Some(&(90 * ms)) => Some("before"),
                Body::Samples(_) => Some("after"),
                Body::Gap(_) => Some("gap"),
                _ => None,
            })
            .collect();
        // (The rows inside the hole are NaN: `max_gap_s` is 0.1 s.)
        let gap_at = kinds.iter().position(|k| *k == "gap").expect("a gap");
        assert!(gap_at > 0, "rows before the gap come first: {kinds:?}");
        assert_eq!(
            kinds.iter().filter(|k| **k == "gap").count(),
            1,
            "{kinds:?}"
        );
        assert!(kinds[..gap_at].iter().all(|k| *k == "before"), "{kinds:?}");
        assert!(
            kinds[gap_at + 1..].iter().all(|k| *k == "after"),
            "{kinds:?}"
        );
    }
}

/// The ranges a kind's schema declares hold however the node is built (here straight from the
/// registry, as an embedding program or a test builds it), not only after `check`.
#[test]
fn declared_ranges_hold_when_a_node_is_built_without_check() {
    let e = Harness::try_new("signal.lowpass", "cutoff_hz = -1.0", SAMPLES)
        .err()
        .unwrap();
    assert!(
        e.starts_with("cutoff_hz: -1.0 is out of range; expected a value >"),
        "{e}"
    );
    let e = Harness::try_new("features.dft", "window_s = 0.01\ncoefficients = 0", SAMPLES)
        .err()
        .unwrap();
    assert!(e.starts_with("coefficients: 0 is out of range"), "{e}");
    let e = Harness::try_new("audio.normalize", "rate_hz = nan", SAMPLES)
        .err()
        .unwrap();
    assert!(
        e.starts_with("rate_hz: holds NaN, which is not a number a node can use"),
        "{e}"
    );
}
