//! Times the `changepoint` crate 0.15 on a CSV (header, then one sample per row): one
//! univariate detector per channel (the crate has no product-over-channels prior), NormalGamma
//! (0, 1, 1, 1), constant hazard 1/λ. Prints JSON like peers.py.
//!
//! usage: changepoint-peer exact|truncated DATA.csv LAMBDA

use changepoint::{BocpdLike, BocpdTruncated, Bocpd};
use rv::prelude::NormalGamma;
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (variant, path, lambda) = (&args[1], &args[2], args[3].parse::<f64>().unwrap());
    let text = std::fs::read_to_string(path).unwrap();
    let rows: Vec<Vec<f64>> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    let channels = rows[0].len();
    let prior = NormalGamma::new_unchecked(0.0, 1.0, 1.0, 1.0);
    let started = Instant::now();
    let mut longest = 0;
    for c in 0..channels {
        let column = rows.iter().map(|r| r[c]);
        if variant == "exact" {
            let mut cpd = Bocpd::new(lambda, prior.clone());
            for v in column {
                longest = longest.max(cpd.step(&v).len());
            }
        } else {
            let mut cpd = BocpdTruncated::new(lambda, prior.clone());
            for v in column {
                longest = longest.max(cpd.step(&v).len());
            }
        }
    }
    let seconds = started.elapsed().as_secs_f64();
    println!(
        "{{\"seconds\": {seconds}, \"changes\": [], \"note\": \"{channels} univariate detectors, longest run-length vector {longest}\"}}"
    );
}
