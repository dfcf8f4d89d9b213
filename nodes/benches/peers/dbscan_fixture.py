#!/usr/bin/env python3
"""Writes tests/fixtures/dbscan_sklearn.json: data sets clustered by scikit-learn's DBSCAN, which
segflow's maths::cluster::dbscan must reproduce label for label (its fixture test).

usage: dbscan_fixture.py [OUT.json]      (default: tests/fixtures/dbscan_sklearn.json)
needs: pip install scikit-learn numpy

Every case holds name, dims, eps, min_samples, points (rows), labels (sklearn's labels_) and
core_indices (core_sample_indices_). DBSCAN runs with its defaults (algorithm="auto", which
sklearn resolves to its k-d tree for these sizes: every case has at least 12 points); the
script checks that algorithm="kd_tree" gives the same labels, and records whether brute force and
the ball tree do too (they compute distances differently, so ties at exactly eps may differ).
Coordinates and eps are rounded to few decimals so that the JSON text holds exactly the doubles
sklearn saw and any JSON reader parses them back exactly.
"""
import json
import pathlib
import sys

import numpy as np
import sklearn
from sklearn.cluster import DBSCAN
from sklearn.datasets import make_blobs, make_circles, make_moons
from sklearn.neighbors import NearestNeighbors

DECIMALS = 3
ROOT = pathlib.Path(__file__).resolve().parents[3]


def fit(x, eps, min_samples, algorithm="auto"):
    model = DBSCAN(eps=eps, min_samples=min_samples, algorithm=algorithm).fit(x)
    return model.labels_, model.core_sample_indices_


def shared_borders(x, eps, labels, core_indices):
    """Non-core points within eps of core points of two or more clusters: their label depends on
    which cluster the scan reaches first."""
    core = np.zeros(len(x), bool)
    core[core_indices] = True
    neighbourhoods = NearestNeighbors(radius=eps).fit(x).radius_neighbors(x, return_distance=False)
    count = 0
    for i, hood in enumerate(neighbourhoods):
        if not core[i] and len({labels[j] for j in hood if core[j]}) >= 2:
            count += 1
    return count


def blobs_with_noise(rng, n, dims, centres, std, noise_share, box):
    n_noise = int(n * noise_share)
    x, _ = make_blobs(n_samples=n - n_noise, n_features=dims, centers=centres,
                      cluster_std=std, random_state=int(rng.integers(1 << 31)))
    noise = rng.uniform(-box, box, size=(n_noise, dims))
    x = np.vstack([x, noise])
    return x[rng.permutation(len(x))]


def lattice(rng, side, dims, keep, step=1.0):
    grid = np.stack(np.meshgrid(*[np.arange(side)] * dims, indexing="ij"), -1).reshape(-1, dims)
    grid = grid[rng.random(len(grid)) < keep] * step
    return grid[rng.permutation(len(grid))].astype(float)


def cases(rng):
    yield "two blobs 2-D", blobs_with_noise(rng, 60, 2, 2, 0.6, 0.1, 6), 0.8, 4
    for dims, n in [(1, 150), (2, 250), (3, 250), (4, 200)]:
        x = blobs_with_noise(rng, n, dims, 4, 0.8, 0.15, 10)
        yield f"blobs and noise {dims}-D", x, [0.3, 0.9, 1.4, 1.9][dims - 1], 5
    # Blobs whose fringes touch, searched until some border point is shared by two clusters.
    found = 0
    for attempt in range(500):
        if found == 4:
            break
        dims = 2 + found % 2
        x = blobs_with_noise(rng, 160, dims, [[0] * dims, [2.6] + [0] * (dims - 1),
                                              [1.3, 2.4] + [0] * (dims - 2)], 0.5, 0.05, 4)
        x = np.round(x, DECIMALS)
        eps, min_samples = 0.45 + 0.05 * (attempt % 4), 6 + attempt % 5
        labels, core = fit(x, eps, min_samples)
        if shared_borders(x, eps, labels, core) >= 2:
            found += 1
            yield f"touching blobs {dims}-D with shared borders #{found}", x, eps, min_samples
    assert found == 4, "no data set with shared border points found"
    yield "all noise: sparse points", rng.uniform(0, 100, (60, 2)), 1.0, 3
    yield "all noise: min_samples above n", rng.normal(0, 1, (40, 3)), 2.0, 41
    yield "one cluster: large eps", rng.normal(0, 1, (50, 2)), 100.0, 5
    yield "min_samples 1: every point core", rng.uniform(0, 10, (40, 2)), 0.7, 1
    dup = np.vstack([np.tile([[1.0, 2.0]], (15, 1)), np.tile([[1.5, 2.0]], (3, 1)),
                     rng.uniform(0, 5, (20, 2))])
    yield "duplicates", dup[rng.permutation(len(dup))], 0.5, 10
    yield "lattice 2-D, eps 1 (ties at eps)", lattice(rng, 14, 2, 0.8), 1.0, 5
    yield "lattice 3-D, eps 1 (ties at eps)", lattice(rng, 7, 3, 0.75), 1.0, 7
    yield "lattice 2-D, eps 5 (3-4-5 ties)", lattice(rng, 16, 2, 0.3), 5.0, 8
    yield "half lattice 1-D, eps 0.5", lattice(rng, 80, 1, 0.7, 0.5), 0.5, 3
    yield "lattice 4-D, eps 1", lattice(rng, 4, 4, 0.7), 1.0, 6
    x, _ = make_moons(n_samples=200, noise=0.08, random_state=int(rng.integers(1 << 31)))
    yield "moons", x, 0.15, 5
    x, _ = make_circles(n_samples=200, noise=0.05, factor=0.5,
                        random_state=int(rng.integers(1 << 31)))
    yield "circles", x, 0.12, 4
    x = blobs_with_noise(rng, 200, 3, 3, 1.0, 0.1, 10) @ np.array([[1, 0.6, 0], [0, 0.4, 0.2],
                                                                    [0, 0, 1.5]])
    yield "anisotropic blobs 3-D", x, 0.9, 6
    yield "many small clusters 2-D", blobs_with_noise(rng, 240, 2, 30, 0.15, 0.1, 12), 0.35, 3
    yield "seven dims (brute force in segflow)", blobs_with_noise(rng, 150, 7, 3, 0.6, 0.1, 5), 2.0, 5
    yield "twelve points", rng.normal(0, 1, (12, 2)), 0.8, 3
    yield "dense 2-D, 700 points", blobs_with_noise(rng, 700, 2, 6, 1.0, 0.1, 15), 0.5, 8
    yield "negative and offset coordinates", blobs_with_noise(rng, 120, 2, 3, 0.5, 0.1, 4) - 1e3, 0.6, 4


def main():
    out = pathlib.Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "tests/fixtures/dbscan_sklearn.json"
    rng = np.random.default_rng(20240611)
    written = []
    for name, x, eps, min_samples in cases(rng):
        x = np.round(np.asarray(x, float), DECIMALS) + 0.0  # + 0.0 turns -0.0 into 0.0
        eps = round(float(eps), 4)
        assert len(x) >= 12, name
        labels, core = fit(x, eps, min_samples)
        kd_labels, kd_core = fit(x, eps, min_samples, "kd_tree")
        assert (labels == kd_labels).all() and (core == kd_core).all(), name
        case = {
            "name": name,
            "dims": int(x.shape[1]),
            "eps": eps,
            "min_samples": int(min_samples),
            "clusters": int(labels.max() + 1),
            "noise": int((labels == -1).sum()),
            "shared_borders": shared_borders(x, eps, labels, core),
            "brute_agrees": bool((fit(x, eps, min_samples, "brute")[0] == labels).all()),
            "ball_tree_agrees": bool((fit(x, eps, min_samples, "ball_tree")[0] == labels).all()),
            "points": x.tolist(),
            "labels": labels.tolist(),
            "core_indices": core.tolist(),
        }
        # The text must give back exactly the doubles sklearn clustered.
        assert np.array_equal(np.array(json.loads(json.dumps(case["points"]))), x), name
        written.append(case)
    body = ",\n".join(json.dumps(c, separators=(",", ":")) for c in written)
    text = (
        '{"generator":"nodes/benches/peers/dbscan_fixture.py",'
        f'"sklearn":"{sklearn.__version__}","numpy":"{np.__version__}","cases":[\n{body}\n]}}\n'
    )
    out.write_text(text)
    print(f"{out}: {len(written)} cases, {len(text)} bytes")
    for c in written:
        print(f"  {c['name']}: n={len(c['labels'])} clusters={c['clusters']} noise={c['noise']} "
              f"shared_borders={c['shared_borders']} brute_agrees={c['brute_agrees']} "
              f"ball_tree_agrees={c['ball_tree_agrees']}")


if __name__ == "__main__":
    main()
