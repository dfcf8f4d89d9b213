//! "Did you mean" for misspelt kinds, parameters, nodes and ports.

/// The candidate closest to `name`, if it is close enough to be a plausible typo.
/// Short names are judged by edit distance (a swap counts once), long ones by similarity.
pub fn closest<'a>(name: &str, candidates: impl IntoIterator<Item = &'a str>) -> Option<&'a str> {
    let max_edits = (name.chars().count() / 3).max(1);
    candidates
        .into_iter()
        .filter(|c| *c != name)
        .map(|c| {
            (
                strsim::osa_distance(name, c),
                strsim::jaro_winkler(name, c),
                c,
            )
        })
        .filter(|(edits, similarity, _)| *edits <= max_edits || *similarity >= 0.85)
        .min_by(|a, b| a.0.cmp(&b.0).then(b.1.total_cmp(&a.1)))
        .map(|(_, _, c)| c)
}

#[cfg(test)]
mod tests {
    use super::closest;

    #[test]
    fn finds_typos_but_not_strangers() {
        let kinds = ["signal.lowpass", "replay.csv", "sink.csv"];
        assert_eq!(closest("signal.lowpas", kinds), Some("signal.lowpass"));
        assert_eq!(closest("sink.cvs", kinds), Some("sink.csv"));
        assert_eq!(closest("bocpd", kinds), None);
        assert_eq!(closest("fft", ["ft", "lpf"]), Some("ft"));
        assert_eq!(closest("lfp", ["ft", "lpf", "sink"]), Some("lpf"));
        assert_eq!(closest("x", ["ft", "lpf"]), None);
    }
}
