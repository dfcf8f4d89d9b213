"""ruptures on labelled trial folders, scored by paper 000's protocol as `segflow eval` scores it.

    python3 ruptures_trials.py DATASET STREAM[,STREAM...]

For every trial with a labels.toml: the named streams' CSVs (t, then channels; streams of one
trial share the clock, the first one's times are used and the others are interpolated onto them),
each channel z-scored over the trial (constant channels dropped), then PELT and binary
segmentation with the `l2` and `normal` costs of ruptures 1.1.10, penalty log(n) * (d + 1) (the
BIC-like penalty of ruptures' examples; n samples, d channels), min_size 0.2 s, jump 5. Prints one
JSON object: {"<algo> <cost>": {"f_score", "precision", "recall", "false_positives_per_point",
"seconds"}}.
"""
import glob
import json
import os
import sys
import time
import tomllib
import warnings

import numpy as np
import ruptures as rpt

warnings.filterwarnings("ignore")


def points(trial):
    with open(os.path.join(trial, "labels.toml"), "rb") as f:
        labels = tomllib.load(f)
    return [(p["t"], p.get("before", 0.0), p.get("after", 0.0)) for p in labels.get("point", [])]


def score_points(pts, found):
    """A change point detects the first undetected labelled point whose window holds it (points
    in order of their window's start); every other change point is a false positive."""
    detected = [False] * len(pts)
    order = sorted(range(len(pts)), key=lambda k: pts[k][0] - pts[k][1])
    false_positives = 0
    for t in sorted(found):
        hit = next((k for k in order if not detected[k] and pts[k][0] - pts[k][1] <= t <= pts[k][0] + pts[k][2]), None)
        if hit is None:
            false_positives += 1
        else:
            detected[hit] = True
    return detected, false_positives


def summarise(scores):
    labelled = sum(len(d) for d, _ in scores)
    hits = sum(sum(d) for d, _ in scores)
    fps = sum(f for _, f in scores)
    precision = hits / (hits + fps) if hits + fps else 0.0
    recall = hits / labelled if labelled else 0.0
    f = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return {"f_score": f, "precision": precision, "recall": recall,
            "false_positives_per_point": fps / labelled if labelled else 0.0}


def signal(trial, streams):
    first = np.loadtxt(os.path.join(trial, streams[0] + ".csv"), delimiter=",", skiprows=1, ndmin=2)
    t, columns = first[:, 0], [first[:, 1:]]
    for s in streams[1:]:
        other = np.loadtxt(os.path.join(trial, s + ".csv"), delimiter=",", skiprows=1, ndmin=2)
        columns.append(np.column_stack([np.interp(t, other[:, 0], other[:, c]) for c in range(1, other.shape[1])]))
    x = np.column_stack(columns)
    sd = x.std(0)
    keep = sd > 1e-12
    return t, (x[:, keep] - x[:, keep].mean(0)) / sd[keep]


def main():
    dataset, streams = sys.argv[1], sys.argv[2].split(",")
    trials = sorted(d for d in glob.glob(os.path.join(dataset, "*")) if os.path.isfile(os.path.join(d, "labels.toml")))
    loaded = [(trial, *signal(trial, streams)) for trial in trials]
    results = {}
    for name, algo in (("pelt", rpt.Pelt), ("binseg", rpt.Binseg)):
        for cost in ("l2", "normal"):
            started = time.perf_counter()
            scores = []
            for trial, t, x in loaded:
                n, d = x.shape
                rate = (len(t) - 1) / (t[-1] - t[0])
                found = algo(model=cost, min_size=max(2, round(0.2 * rate)), jump=5).fit(x).predict(pen=np.log(n) * (d + 1))
                scores.append(score_points(points(trial), [float(t[b]) for b in found if b < n]))
            results[f"{name} {cost}"] = dict(summarise(scores), seconds=time.perf_counter() - started)
    print(json.dumps(results))


if __name__ == "__main__":
    main()
