#!/usr/bin/env python3
"""Action-class baselines for nodes/benches/classes.rs, on the segments k-OMMs clustered.

    class_baselines.py --features F.csv --labels L.csv --trials T.csv --dataset DIR --k K [--seed S]

Reads what one `segflow run` of a classes graph wrote: the feature stream the `cluster.omm`
node was fed (a CSV sink of samples, `t,<channel>[unit],...`), the OMM's segment labels
(`start,end,cluster,label`: the segments it kept, on the dataset clock) and the trials' spans
(`start,end,start_index,end_index,label`, label = the trial folder). Each segment's frames
are the feature rows with t in [start, end] (non-finite rows dropped), standardised as the
OMM node does (per-channel mean and population standard deviation over every segment's rows,
or with `--standardize-over trial` over the rows of each trial's segments; a constant channel
is left unscaled). Two baselines cluster the same segments:

- kmeans: sklearn KMeans (k clusters, n_init=10, seeded) on each segment's mean frame;
- hmm: hmmlearn GaussianHMM (k states, diagonal covariances, seeded) fitted on every
  segment's frame sequence at once; each segment takes its most frequent Viterbi state.

All three (omm from L) are scored on `segflow eval`'s grid: every 10 ms of trial time inside a
segment and a labelled `[[phase]]`, pooled over the trials, with sklearn's ARI and NMI
(arithmetic) and purity. Prints one JSON object; its `ceiling` is what these segments allow at
best (each segment labelled with the phase most of its grid samples lie in).
"""

import argparse
import bisect
import collections
import csv
import json
import logging
import math
import sys
import time
import tomllib
import warnings
from pathlib import Path

import numpy as np

GRID_S = 0.01


def ns(text):
    """A time the CSV sink wrote (an exact decimal of whole ns) as integer ns."""
    text = text.strip()
    sign = -1 if text.startswith("-") else 1
    body = text.lstrip("+-")
    whole, _, frac = body.partition(".")
    if len(frac) > 9 or not (whole + frac).isdigit():
        return round(float(text) * 1e9)
    return sign * (int(whole or "0") * 1_000_000_000 + int(frac.ljust(9, "0") or "0"))


def read_rows(path):
    with open(path, newline="") as f:
        rows = [[c.strip() for c in r] for r in csv.reader(f) if any(c.strip() for c in r)]
    if not rows:
        sys.exit(f"{path}: empty")
    return rows[0], rows[1:]


def read_features(path, channels):
    header, rows = read_rows(path)
    if header[0] not in ("t", "t[s]"):
        sys.exit(f"{path}: expected a CSV of samples (first column `t`), found `{header[0]}`")
    names = [channel_name(h) for h in header[1:]]
    columns = pick_channels(names, channels) if channels else list(range(len(names)))
    times = np.array([ns(r[0]) for r in rows], dtype=np.int64)
    values = np.array([[float(v) for v in r[1:]] for r in rows], dtype=np.float64)
    values = values.reshape(len(rows), len(names))
    finite = np.isfinite(values).all(axis=1)  # the OMM node drops a row with any non-finite
    return times[finite], values[finite][:, columns], [names[c] for c in columns]


def channel_name(header):
    """As `Channel::from_column_header`: `name[unit]` or `name`."""
    header = header.strip()
    if header.endswith("]") and "[" in header:
        return header[:-1].split("[", 1)[0].strip()
    return header


def pick_channels(names, patterns):
    """As `pick_channels` of nodes/src/batch.rs: in pattern order, an exact name or `prefix*`
    for every name that starts with `prefix`."""
    columns = []
    for pattern in patterns:
        if pattern.endswith("*"):
            matching = [i for i, n in enumerate(names) if n.startswith(pattern[:-1])]
        else:
            matching = [names.index(pattern)] if pattern in names else []
        if not matching:
            sys.exit(f"no channel matching `{pattern}`; the features have {names}")
        columns.extend(matching)
    return columns


def read_labels(path):
    header, rows = read_rows(path)
    if ",".join(header) != "start,end,cluster,label":
        sys.exit(f"{path}: expected cluster labels `start,end,cluster,label`, found {header}")
    return [
        {"start": float(r[0]), "end": float(r[1]), "start_ns": ns(r[0]), "end_ns": ns(r[1]),
         "cluster": int(r[2])}
        for r in rows
    ]


def read_trials(path):
    header, rows = read_rows(path)
    if ",".join(header) != "start,end,start_index,end_index,label":
        sys.exit(f"{path}: expected segments `start,end,start_index,end_index,label`, found {header}")
    return [{"start": float(r[0]), "end": float(r[1]), "label": r[4] if len(r) > 4 else ""}
            for r in rows]


def trial_of(trials, t):
    """The index of the trial whose span holds dataset time t (s)."""
    for i, trial in enumerate(trials):
        if trial["start"] <= t <= trial["end"]:
            return i
    sys.exit(f"a segment starts at {t} s, in no trial of the trials file")


def read_phases(trial_dir):
    path = Path(trial_dir) / "labels.toml"
    if not path.is_file():
        return []
    with open(path, "rb") as f:
        labels = tomllib.load(f)
    return [(float(p["start"]), float(p["end"]), str(p["name"])) for p in labels.get("phase", [])]


def phase_at(phases, starts, t):
    """As `Labels::phase_at`: the last phase starting at or before t, if t is before its end."""
    i = bisect.bisect_right(starts, t) - 1
    if i < 0:
        return None
    start, end, name = phases[i]
    return name if t < end else None


def grid(per_trial, dataset):
    """As `grid_pairs` of nodes/src/eval/dataset.rs, pooled over the trials. `per_trial`:
    (trial folder name, duration, [(start, end, id)] in trial time, in time order). Gives the
    id of the segment and the phase name of every 10 ms of trial time in a segment and a
    phase."""
    ids, truth = [], []
    for name, duration, segments in per_trial:
        phases = read_phases(Path(dataset) / name)
        phase_starts = [p[0] for p in phases]
        seg_start = [s[0] for s in segments]
        if any(b < a for a, b in zip(seg_start, seg_start[1:])):
            sys.exit(f"trial {name}: segments out of time order")
        steps = max(math.floor(duration / GRID_S), 0)
        for k in range(steps + 1):
            t = k * GRID_S
            after = bisect.bisect_right(seg_start, t + 1e-9)
            if after == 0:
                continue
            start, end, seg_id = segments[after - 1]
            if t > end + 1e-9:
                continue
            phase = phase_at(phases, phase_starts, t)
            if phase is not None:
                ids.append(seg_id)
                truth.append(phase)
    return np.array(ids, dtype=np.int64), truth


def by_trial(labels, trials):
    """The segment labels split by trial as `segflow eval` splits them (by where each starts),
    in trial time; ids index `labels`."""
    out = []
    for span in trials:
        mine = [(l["start"] - span["start"], l["end"] - span["start"], i)
                for i, l in enumerate(labels)
                if span["start"] - 1e-9 <= l["start"] <= span["end"] + 1e-9]
        out.append((span["label"], span["end"] - span["start"], mine))
    return out


def eval_segments(path, trials):
    """The segments of a `segflow eval --json` report, per trial (trial time, as it scored
    them); ids are the clusters. The trials' durations come from `trials`."""
    with open(path) as f:
        report = json.load(f)
    spans = {t["label"]: t for t in trials}
    out = []
    for trial in report["trials"]:
        span = spans.get(trial["trial"])
        if span is None or abs(span["start"] - trial["offset"]) > 1e-9:
            sys.exit(f"{path}: trial {trial['trial']} is not in the trials' spans as given")
        segments = [(s["start"], s["end"], int(s["cluster"])) for s in trial["segments"]]
        out.append((trial["trial"], span["end"] - span["start"], segments))
    return out


def scores(predicted, truth):
    from sklearn.metrics import adjusted_rand_score, normalized_mutual_info_score

    table = collections.Counter(zip(predicted, truth))
    best = collections.defaultdict(int)
    for (cluster, _), n in table.items():
        best[cluster] = max(best[cluster], n)
    return {
        "ari": float(adjusted_rand_score(truth, predicted)),
        "nmi": float(normalized_mutual_info_score(truth, predicted)),
        "purity": sum(best.values()) / len(predicted),
        "clusters": len(set(np.asarray(predicted).tolist())),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--features", required=True)
    ap.add_argument("--labels", required=True)
    ap.add_argument("--trials", required=True)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--k", type=int, required=True)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--channels", default="", help="comma-separated; default every channel")
    ap.add_argument("--hmm-iterations", type=int, default=100)
    ap.add_argument("--hmm-restarts", type=int, default=10,
                    help="fits from seeds seed, seed + 1, ...; the most likely kept")
    ap.add_argument("--standardize-over", choices=["dataset", "trial"], default="dataset",
                    help="as cluster.omm's standardize_over: statistics over every segment, or "
                    "over each trial's segments (a segment's trial: the one its start lies in)")
    ap.add_argument("--eval-json", help="also score the segments of this `segflow eval --json` "
                    "report (its own run) the same way: `omm_eval`")
    args = ap.parse_args()

    channels = [c for c in args.channels.split(",") if c]
    times, values, names = read_features(args.features, channels)
    labels = read_labels(args.labels)
    trials = read_trials(args.trials)
    if len(labels) < args.k:
        sys.exit(f"{len(labels)} segments, fewer than k = {args.k}")

    ranges = [(np.searchsorted(times, l["start_ns"], "left"),
               np.searchsorted(times, l["end_ns"], "right")) for l in labels]
    empty = [i for i, (a, b) in enumerate(ranges) if b <= a]
    if empty:
        sys.exit(f"{len(empty)} segments hold no feature row (first: {labels[empty[0]]})")
    rows = np.concatenate([np.arange(a, b) for a, b in ranges])
    if args.standardize_over == "trial":
        group = [trial_of(trials, l["start"]) for l in labels]
    else:
        group = [0] * len(labels)
    scaling = {}
    for g in set(group):
        pooled = values[np.concatenate([np.arange(a, b) for (a, b), h in zip(ranges, group)
                                        if h == g])]
        mean = pooled.mean(axis=0)
        var = ((pooled - mean) ** 2).mean(axis=0)
        scaling[g] = (mean, np.where(var > 1e-24, np.sqrt(var), 1.0))
    frames = [(values[a:b] - scaling[g][0]) / scaling[g][1] for (a, b), g in zip(ranges, group)]

    seg_ids, truth = grid(by_trial(labels, trials), args.dataset)
    if len(seg_ids) == 0:
        sys.exit("no grid sample lies in both a segment and a labelled phase")

    out = {"segments": len(labels), "samples": int(len(seg_ids)), "k": args.k,
           "channels": len(names), "frames": int(len(rows))}
    omm = np.array([l["cluster"] for l in labels])
    out["omm"] = scores(omm[seg_ids], truth)
    if args.eval_json:
        clusters, eval_truth = grid(eval_segments(args.eval_json, trials), args.dataset)
        out["omm_eval"] = scores(clusters, eval_truth)
        out["omm_eval"]["samples"] = int(len(clusters))
    # The ceiling the segmentation allows: each segment labelled with its majority phase.
    votes = collections.defaultdict(collections.Counter)
    for i, name in zip(seg_ids, truth):
        votes[int(i)][name] += 1
    majority = {i: c.most_common(1)[0][0] for i, c in votes.items()}
    out["ceiling"] = scores([majority[int(i)] for i in seg_ids], truth)

    from sklearn.cluster import KMeans

    started = time.perf_counter()
    means = np.stack([f.mean(axis=0) for f in frames])
    km = KMeans(n_clusters=args.k, n_init=10, random_state=args.seed).fit(means)
    out["kmeans"] = scores(km.labels_[seg_ids], truth)
    out["kmeans"]["seconds"] = time.perf_counter() - started

    from hmmlearn.hmm import GaussianHMM

    started = time.perf_counter()
    sequence = np.concatenate(frames)
    lengths = [len(f) for f in frames]
    logging.getLogger("hmmlearn").setLevel(logging.ERROR)  # "not converging" near the optimum
    best = None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for seed in range(args.seed, args.seed + max(args.hmm_restarts, 1)):
            hmm = GaussianHMM(n_components=args.k, covariance_type="diag",
                              n_iter=args.hmm_iterations, random_state=seed)
            hmm.fit(sequence, lengths)
            loglik = hmm.score(sequence, lengths)
            if best is None or loglik > best[0]:
                best = (loglik, seed, hmm)
        loglik, best_seed, hmm = best
        states = hmm.predict(sequence, lengths)
    per_segment, at = [], 0
    for n in lengths:
        per_segment.append(int(np.bincount(states[at:at + n], minlength=args.k).argmax()))
        at += n
    out["hmm"] = scores(np.array(per_segment)[seg_ids], truth)
    out["hmm"]["seconds"] = time.perf_counter() - started
    out["hmm"]["restarts"] = max(args.hmm_restarts, 1)
    out["hmm"]["best_seed"] = best_seed
    out["hmm"]["iterations"] = int(hmm.monitor_.iter)
    out["hmm"]["converged"] = bool(hmm.monitor_.converged)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
