#!/usr/bin/env python3
"""Times scikit-learn's DBSCAN on a points file, for a Rust bench that runs segflow's
maths::cluster::dbscan on the same points.

usage: dbscan_time.py POINTS.f64 DIMS EPS MIN_SAMPLES [REPEATS] [LABELS_OUT.i64]
  POINTS.f64      raw little-endian f64, row-major, DIMS values per point
  REPEATS         timed runs (default 3); the median is reported
  LABELS_OUT.i64  if given, sklearn's labels_ are written there as little-endian i64

Each run times DBSCAN(eps=EPS, min_samples=MIN_SAMPLES).fit(X) (defaults otherwise: k-d tree,
one thread), tree building included, reading the file excluded. Prints one JSON object:
  {"seconds": median, "runs": [...], "points": n, "clusters": k, "noise": m, "core": c,
   "checksum": sum over i of (i + 1) * (labels_[i] + 1) mod 2^64, "sklearn": version}
The checksum is cheap to recompute in Rust:
  labels.iter().enumerate().fold(0u64, |h, (i, &l)| h.wrapping_add((i as u64 + 1).wrapping_mul((l + 1) as u64)))
"""
import json
import sys
import time

import numpy as np
import sklearn
from sklearn.cluster import DBSCAN


def main():
    if len(sys.argv) not in (5, 6, 7):
        sys.exit(__doc__)
    dims = int(sys.argv[2])
    eps = float(sys.argv[3])
    min_samples = int(sys.argv[4])
    repeats = int(sys.argv[5]) if len(sys.argv) > 5 else 3
    raw = np.fromfile(sys.argv[1], dtype="<f8")
    if dims < 1 or raw.size % dims:
        sys.exit(f"{sys.argv[1]}: {raw.size} values do not make points of {dims} dims")
    x = raw.reshape(-1, dims)
    runs = []
    for _ in range(max(1, repeats)):
        started = time.perf_counter()
        model = DBSCAN(eps=eps, min_samples=min_samples).fit(x)
        runs.append(time.perf_counter() - started)
    labels = model.labels_.astype(np.int64)
    weights = np.arange(1, len(labels) + 1, dtype=np.uint64)
    checksum = int((weights * (labels + 1).astype(np.uint64)).sum(dtype=np.uint64))
    if len(sys.argv) > 6:
        labels.astype("<i8").tofile(sys.argv[6])
    print(json.dumps({
        "seconds": sorted(runs)[len(runs) // 2],
        "runs": runs,
        "points": len(labels),
        "clusters": int(labels.max() + 1) if len(labels) else 0,
        "noise": int((labels == -1).sum()),
        "core": len(model.core_sample_indices_),
        "checksum": checksum,
        "sklearn": sklearn.__version__,
    }))


if __name__ == "__main__":
    main()
