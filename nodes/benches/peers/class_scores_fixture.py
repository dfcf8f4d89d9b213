"""scikit-learn's cluster scores of random labelings, the oracle for segflow's
nodes/src/maths/cluster/score.rs.

usage: class_scores_fixture.py [OUT.json]   (default: tests/fixtures/class_scores_sklearn.json)
Needs scikit-learn and numpy (pip install scikit-learn numpy). Seeded, so a rerun with the same
scikit-learn writes the same file. Purity is not in scikit-learn: it is taken from
sklearn.metrics.cluster.contingency_matrix as the sum of each cluster's largest class count over
the number of samples."""
import json
import pathlib
import sys

import numpy as np
import sklearn
from sklearn.metrics import adjusted_rand_score, normalized_mutual_info_score
from sklearn.metrics.cluster import contingency_matrix

OUT = pathlib.Path(__file__).resolve().parents[3] / "tests/fixtures/class_scores_sklearn.json"
CLASS_NAMES = ["reach", "grasp", "lift", "move", "place", "release", "retract"]

rng = np.random.default_rng(20240613)


def random_case(samples, clusters, classes, agreement):
    """Truth drawn at random; predictions copy a relabelled truth with probability
    `agreement`, else are random, so scores span chance level to near-perfect."""
    truth = rng.integers(0, classes, samples)
    relabel = rng.permutation(max(clusters, classes))
    copied = relabel[truth] % clusters
    noise = rng.integers(0, clusters, samples)
    predicted = np.where(rng.random(samples) < agreement, copied, noise)
    # Cluster ids as a segmenter gives them: arbitrary, some negative.
    predicted = predicted * 7 - 3
    return predicted.tolist(), [CLASS_NAMES[c] for c in truth]


cases = [
    random_case(samples, clusters, classes, agreement)
    for samples, clusters, classes, agreement in [
        (12, 3, 3, 0.9),
        (20, 2, 4, 0.5),
        (35, 5, 3, 0.7),
        (50, 4, 4, 0.0),
        (64, 7, 5, 0.8),
        (80, 3, 7, 0.95),
        (100, 6, 6, 0.3),
        (150, 2, 2, 0.6),
        (200, 7, 7, 1.0),
        (250, 5, 2, 0.4),
        (300, 4, 6, 0.85),
        (40, 20, 4, 0.5),
    ]
]
# Edge cases: one cluster against several classes, and its mirror.
cases.append(([5] * 10, [CLASS_NAMES[i % 3] for i in range(10)]))
cases.append((list(range(10)), ["reach"] * 10))


def purity(predicted, truth):
    table = contingency_matrix(truth, predicted)  # classes x clusters
    return float(table.max(axis=0).sum() / table.sum())


fixture = {
    "about": "scores by scikit-learn " + sklearn.__version__ + " (numpy " + np.__version__
    + "), written by nodes/benches/peers/class_scores_fixture.py",
    "cases": [
        {
            "predicted": predicted,
            "truth": truth,
            "adjusted_rand": adjusted_rand_score(truth, predicted),
            "normalized_mutual_info": normalized_mutual_info_score(truth, predicted),
            "purity": purity(predicted, truth),
        }
        for predicted, truth in cases
    ],
}
out = pathlib.Path(sys.argv[1]) if len(sys.argv) > 1 else OUT
out.write_text(json.dumps(fixture, separators=(",", ":")) + "\n")
print(f"wrote {len(cases)} cases to {out}")
