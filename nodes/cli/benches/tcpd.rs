//! BOCPD on the TCPD series in `data/tcpd/`, scored as TCPDBench scores it (F1 with a margin of
//! 5, covering), next to TCPDBench's published default-setting bocpd scores.
//!
//! `cargo bench -p segflow-cli --bench tcpd`

use std::path::Path;

use segflow_cli::tcpd::{bocpd_half_drop, load, map_segmentation, pelt_bic, score};

/// TCPDBench `analysis/output/scores/default_f1_scores.json` (commit 6662025) and
/// `default_cover_scores.json` (commit 97993b2), method `bocpd`: (series, F1, covering).
const PUBLISHED: [(&str, f64, f64); 8] = [
    ("bank", 0.046511627906976744, 0.04819277108433735),
    ("businv", 0.27027027027027023, 0.4631013127482154),
    ("centralia", 0.9090909090909091, 0.6119047619047618),
    ("nile", 1.0, 0.8879999999999999),
    ("quality_control_1", 0.8, 0.8869053958111467),
    ("run_log", 1.0, 0.8153563279337671),
    ("seatbelts", 0.5833333333333334, 0.7565173618892873),
    ("well_log", 0.7964879993865501, 0.776),
];

fn main() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/tcpd");
    println!(
        "| series | samples × channels | segflow half-drop F1 / cover | segflow MAP segmentation F1 / cover | segflow PELT, BIC F1 / cover | TCPDBench bocpd (default) F1 / cover |"
    );
    println!("|---|---|---|---|---|---|");
    let mut sums = [0.0; 8];
    for (name, f1, cover) in PUBLISHED {
        let series = load(&dir, name).unwrap_or_else(|e| panic!("{e:#}"));
        let (hf, hc) = score(&series, &bocpd_half_drop(&series));
        let (mf, mc) = score(&series, &map_segmentation(&series));
        let (pf, pc) = score(&series, &pelt_bic(&series));
        for (s, v) in sums.iter_mut().zip([hf, hc, mf, mc, pf, pc, f1, cover]) {
            *s += v;
        }
        println!(
            "| {name} | {} × {} | {hf:.3} / {hc:.3} | {mf:.3} / {mc:.3} | {pf:.3} / {pc:.3} | {f1:.3} / {cover:.3} |",
            series.len(),
            series.channels
        );
    }
    let n = PUBLISHED.len() as f64;
    println!(
        "| mean of these {} | | {:.3} / {:.3} | {:.3} / {:.3} | {:.3} / {:.3} | {:.3} / {:.3} |",
        PUBLISHED.len(),
        sums[0] / n,
        sums[1] / n,
        sums[2] / n,
        sums[3] / n,
        sums[4] / n,
        sums[5] / n,
        sums[6] / n,
        sums[7] / n
    );
}
