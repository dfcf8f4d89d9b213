//! The TCPD benchmark series (`data/tcpd/`, van den Burg & Williams 2020) and the way
//! TCPDBench runs BOCPD on them, so that segflow's detectors can be scored like its peers.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Context;

use segflow_nodes::maths::changepoint::bocpd::{Bocpd, Rule};
use segflow_nodes::maths::changepoint::fearnhead::{Fearnhead, Pelt};
use segflow_nodes::maths::changepoint::normal_gamma::NormalGamma;
use segflow_nodes::maths::changepoint::standardize;
use segflow_nodes::maths::tcpd_metrics::{covering, f_measure};

/// One series: row-major values, `channels` wide.
#[derive(Debug, Clone)]
pub struct Series {
    /// Dataset name.
    pub name: String,
    /// Samples × channels, row-major, all finite.
    pub values: Vec<f64>,
    pub channels: usize,
    /// Every annotator's change points.
    pub annotators: Vec<Vec<usize>>,
}

impl Series {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.values.len() / self.channels.max(1)
    }

    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }
}

/// Reads `<dir>/<name>/<name>.json` and the annotations in `<dir>/annotations.json`.
pub fn load(dir: &Path, name: &str) -> anyhow::Result<Series> {
    let path = dir.join(name).join(format!("{name}.json"));
    let text =
        segflow::files::read_text(&path).with_context(|| format!("reading {}", path.display()))?;
    let json: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let series = json["series"]
        .as_array()
        .with_context(|| format!("{}: no `series` list", path.display()))?;
    let columns: Vec<Vec<f64>> = series
        .iter()
        .map(|s| {
            s["raw"]
                .as_array()
                .map(|raw| raw.iter().map(|v| v.as_f64().unwrap_or(f64::NAN)).collect())
                .with_context(|| format!("{}: a series without `raw` values", path.display()))
        })
        .collect::<anyhow::Result<_>>()?;
    let n = columns.first().map_or(0, Vec::len);
    if columns.iter().any(|c| c.len() != n) {
        anyhow::bail!("{}: the series have different lengths", path.display());
    }
    let values: Vec<f64> = (0..n)
        .flat_map(|i| columns.iter().map(move |c| c[i]))
        .collect();
    let missing = values.iter().filter(|v| v.is_nan()).count();
    if missing > 0 {
        anyhow::bail!(
            "{}: {missing} missing values (`null`); scoring series with gaps is not supported",
            path.display()
        );
    }
    let annotations_path = dir.join("annotations.json");
    let all: BTreeMap<String, BTreeMap<String, Vec<usize>>> = serde_json::from_str(
        &segflow::files::read_text(&annotations_path)
            .with_context(|| format!("reading {}", annotations_path.display()))?,
    )
    .with_context(|| format!("parsing {}", annotations_path.display()))?;
    let annotators = all
        .get(name)
        .with_context(|| {
            format!(
                "{}: no annotations for `{name}`",
                annotations_path.display()
            )
        })?
        .values()
        .cloned()
        .collect();
    Ok(Series {
        name: name.to_owned(),
        values,
        channels: columns.len(),
        annotators,
    })
}

/// TCPDBench's default BOCPD setting: standardised data, Normal-Gamma(μ0 = 0, κ0 = 1, a = 1,
/// b = 1) per channel, hazard 1/100.
pub const DEFAULT_LAMBDA: f64 = 100.0;

fn standardized(series: &Series) -> Vec<f64> {
    let mut data = series.values.clone();
    standardize(&mut data, series.channels);
    data
}

/// Change points of BOCPD with the paper-000 half-drop rule, default setting.
pub fn bocpd_half_drop(series: &Series) -> Vec<usize> {
    let data = standardized(series);
    let model = NormalGamma::new(0.0, 1.0, 1.0, 1.0, series.channels);
    let mut b = Bocpd::new(model, series.channels, DEFAULT_LAMBDA, Rule::HalfDrop, None);
    data.chunks_exact(series.channels)
        .filter_map(|row| b.step(row).change)
        .map(|c| c as usize)
        .collect()
}

/// The MAP segmentation of the same model and hazard (what TCPDBench's `ocp` reports as
/// `maxCPs`, computed exactly here by Fearnhead's Viterbi recursion).
pub fn map_segmentation(series: &Series) -> Vec<usize> {
    let data = standardized(series);
    let mut model = [NormalGamma::new(0.0, 1.0, 1.0, 1.0, series.channels)];
    Fearnhead {
        p: 1.0 / DEFAULT_LAMBDA,
        prune_nats: None,
    }
    .segment(&mut model, &[], &data, series.channels)
    .changes
}

/// PELT with the same model and the BIC penalty, as `changepoint.pelt` runs by default (k =
/// 2 parameters per channel: k/2 · ln n nats per change, the same margin).
pub fn pelt_bic(series: &Series) -> Vec<usize> {
    let data = standardized(series);
    let mut model = [NormalGamma::new(0.0, 1.0, 1.0, 1.0, series.channels)];
    let bic = series.channels as f64 * (series.len() as f64).ln();
    Pelt {
        penalty: bic,
        margin: bic,
    }
    .segment(&mut model, &[], &data, series.channels)
    .changes
}

/// (F1 with a margin of 5, covering) of `predictions` on `series`.
pub fn score(series: &Series, predictions: &[usize]) -> (f64, f64) {
    (
        f_measure(&series.annotators, predictions, 5),
        covering(&series.annotators, predictions, series.len()),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/tcpd")
    }

    #[test]
    fn nile_has_its_one_change_found_like_tcpdbench() {
        let nile = load(&data(), "nile").unwrap();
        assert_eq!(
            (nile.len(), nile.channels, nile.annotators.len()),
            (100, 1, 5)
        );
        // TCPDBench's default bocpd scores F1 = 1.0 on nile (default_f1_scores.json).
        for predicted in [bocpd_half_drop(&nile), map_segmentation(&nile)] {
            let (f1, _) = score(&nile, &predicted);
            assert_eq!(f1, 1.0, "{predicted:?}");
        }
    }

    #[test]
    fn a_missing_series_is_named() {
        let e = load(&data(), "no_such_series").unwrap_err();
        assert!(format!("{e:#}").contains("no_such_series.json"), "{e:#}");
    }
}
