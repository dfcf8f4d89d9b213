#!/usr/bin/env python3
"""Times one peer change-point implementation on a CSV written by nodes/benches/changepoint.rs
(header row, then one sample per row, every column a channel). Prints one JSON object:
{"seconds": wall time of the detection call, "changes": [...], "note": "..."}.

usage: peers.py TASK DATA.csv LAMBDA
  bayescd-online   bayescd 0.4 BOCPD, one run with a product over channels of its StudentT
                   (alpha=0.1, beta=0.01, kappa=1, mu=0), constant hazard 1/LAMBDA; half-drop rule
  bayescd-offline  bayescd 0.4 Fearnhead recursion (first channel), StudentT, truncate=-40
  ruptures-pelt    ruptures 1.1.10 PELT, cost "normal", min_size=10, jump=5, BIC-like penalty
  ruptures-ar      ruptures 1.1.10 PELT, cost "ar" order 2 (first channel), min_size=10, jump=5
  bcp-online       bayesian-changepoint 1.2.1 (PyTorch, CPU) BOCPD, one univariate StudentT
                   (alpha=0.1, beta=0.01, kappa=1, mu=0) run per channel, constant hazard 1/LAMBDA
  bcp-offline      bayesian-changepoint 1.2.1 exact Fearnhead recursion (first channel), its
                   StudentT (Normal-Gamma marginal), geometric prior p = 1/LAMBDA
The two bcp tasks run in their own environment (requirements-torch.txt): the package's import
name is the same as bayescd's.
"""
import contextlib
import json
import sys
import time
from functools import partial

import numpy as np


def half_drop(maxes):
    return [t for t in range(1, len(maxes)) if maxes[t] < 0.5 * maxes[t - 1]]


def bayescd_online(x, lam):
    import bayesian_changepoint_detection.online_likelihoods as ll
    from bayesian_changepoint_detection.bayesian_models import online_changepoint_detection
    from bayesian_changepoint_detection.hazard_functions import constant_hazard

    class Product(ll.BaseLikelihood):
        def __init__(self, d):
            self.parts = [ll.StudentT(alpha=0.1, beta=0.01, kappa=1, mu=0) for _ in range(d)]

        def pdf(self, v):
            p = self.parts[0].pdf(v[0])
            for j in range(1, len(self.parts)):
                p = p * self.parts[j].pdf(v[j])
            return p

        def update_theta(self, v, **kw):
            for j, m in enumerate(self.parts):
                m.update_theta(v[j], **kw)

    t0 = time.perf_counter()
    _, maxes = online_changepoint_detection(x, partial(constant_hazard, lam), Product(x.shape[1]))
    return time.perf_counter() - t0, half_drop(list(maxes[: len(x)])), "dense (T+1)^2 run-length matrix"


def bayescd_offline(x, lam):
    import bayesian_changepoint_detection.offline_likelihoods as ll
    from bayesian_changepoint_detection.bayesian_models import offline_changepoint_detection
    from bayesian_changepoint_detection.priors import geom_prior

    t0 = time.perf_counter()
    _, _, pcp = offline_changepoint_detection(x[:, 0], partial(geom_prior, p=1 / lam), ll.StudentT(), truncate=-40)
    seconds = time.perf_counter() - t0
    probs = np.exp(pcp).sum(0)
    return seconds, sorted(int(i) + 1 for i in np.where(probs > 0.5)[0]), "truncate=-40 (approximate); its StudentT is a plug-in score"


def ruptures_pelt(x, lam):
    import ruptures as rpt

    d = x.shape[1]
    pen = (d + d * (d + 1) / 2) * np.log(len(x))
    t0 = time.perf_counter()
    bk = rpt.Pelt(model="normal", min_size=10, jump=5).fit(x).predict(pen=pen)
    return time.perf_counter() - t0, bk[:-1], "penalised likelihood, not Bayesian"


def ruptures_ar(x, lam):
    import ruptures as rpt

    t0 = time.perf_counter()
    bk = rpt.Pelt(model="ar", params={"order": 2}, min_size=10, jump=5).fit(x[:, :1]).predict(pen=3 * np.log(len(x)))
    return time.perf_counter() - t0, bk[:-1], "penalised AR(2) cost, not Bayesian"


def bcp_online(x, lam):
    import torch
    import bayesian_changepoint_detection as bcd
    from bayesian_changepoint_detection import online_likelihoods as ll

    data = torch.tensor(x, dtype=torch.float32)
    t0 = time.perf_counter()
    for j in range(x.shape[1]):
        bcd.online_changepoint_detection(data[:, j], partial(bcd.constant_hazard, lam),
                                         ll.StudentT(alpha=0.1, beta=0.01, kappa=1, mu=0))
    return time.perf_counter() - t0, [], f"{x.shape[1]} univariate runs, torch {torch.__version__}, {torch.get_num_threads()} threads"


def bcp_offline(x, lam):
    import torch
    import bayesian_changepoint_detection as bcd
    from bayesian_changepoint_detection import offline_likelihoods as ll

    data = torch.tensor(x[:, 0], dtype=torch.float64)
    t0 = time.perf_counter()
    _, _, pcp = bcd.offline_changepoint_detection(data, partial(bcd.geometric_prior, p=1.0 / lam), ll.StudentT())
    seconds = time.perf_counter() - t0
    probs = torch.exp(pcp).sum(0)
    return seconds, sorted(int(i) + 1 for i in torch.nonzero(probs > 0.5).flatten().tolist()), \
        f"exact, with change-point posteriors; torch {torch.__version__}, {torch.get_num_threads()} threads"


TASKS = {"bcp-online": bcp_online, "bcp-offline": bcp_offline,"bayescd-online": bayescd_online, "bayescd-offline": bayescd_offline,
         "ruptures-pelt": ruptures_pelt, "ruptures-ar": ruptures_ar}

if __name__ == "__main__":
    task, path, lam = sys.argv[1], sys.argv[2], float(sys.argv[3])
    x = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    # The libraries print progress notes; only the JSON line goes to stdout.
    with contextlib.redirect_stdout(sys.stderr):
        seconds, changes, note = TASKS[task](x, lam)
    print(json.dumps({"seconds": seconds, "changes": [int(c) for c in changes], "note": note}))
