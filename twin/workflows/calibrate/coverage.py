"""Is the posterior's uncertainty honest? Coverage on a synthetic truth.

    python -m twin.workflows.calibrate.coverage [--trials 40] [--seed 0]

Each trial hides a truth (parameter values drawn inside the prior box), makes "published"
numbers from a stand-in model at the truth with multiplicative noise (the discrepancy the
calibration must estimate), and runs the same pipeline as ``hevtwin calibrate --posterior``
(sequential design, Gaussian-process emulator, emcee, discrepancy variances per family) twice:

- on all numbers: does each parameter's 90 % interval hold its hidden value?
- with one case (its j_max and t_start) left out: does the 90 % predictive interval of each
  left-out number (parameter uncertainty, emulator uncertainty and discrepancy) hold it?

Over many trials both shares should be near 90 %. The stand-in is smooth and cheap (a log-linear
model with one interaction, two families of four numbers, three parameters) so that the test
measures the statistics of the pipeline, not the twin's run time.
"""
from __future__ import annotations

import argparse
import math

import numpy as np

from .posterior import FAMILIES, Problem, sequential_posterior

D, CASES = 3, 4


def stand_in(seed: int):
    """(spec, f): a calibration spec of D parameters on [0, 1] and CASES cases, and the model
    f(u) -> {case: {j_max, t_start, status}} (log-linear in u, one interaction)."""
    rng = np.random.default_rng(1000 + seed)
    a = rng.normal(4.0, 0.3, (CASES, 2))
    B = rng.normal(0.0, 0.6, (CASES, 2, D))
    c = rng.normal(0.0, 0.3, (CASES, 2))
    names = [f"p{i}" for i in range(D)]
    cases = [f"case{k}" for k in range(CASES)]

    def f(u):
        u = np.asarray(u, dtype=float)
        out = {}
        for k, case in enumerate(cases):
            logs = a[k] + B[k] @ u + c[k] * u[0] * u[1]
            out[case] = {"j_max": math.exp(logs[0]), "t_start": math.exp(logs[1] - 4.0), "status": "ok"}
        return out
    sp = {"parameters": {n: {"lo": 0.0, "hi": 1.0} for n in names},
          "targets": {case: {} for case in cases}, "constraints": {}}
    return sp, f


def trial(seed: int, noise: float = 0.05, design_n: int = 30, round_n: int = 20, walkers: int = 32,
          steps: int = 900) -> dict:
    """One trial: the parameter intervals' hits and the left-out numbers' hits (see the docstring)."""
    rng = np.random.default_rng(seed)
    sp, f = stand_in(seed)
    truth = rng.uniform(0.15, 0.85, D)
    published = {case: {m: v * math.exp(noise * rng.standard_normal()) for m, v in got.items() if m in FAMILIES}
                 for case, got in f(truth).items()}

    def run(targets):
        prob = Problem({**sp, "targets": targets})
        res = sequential_posterior(prob, lambda us: [f(u) for u in us], np.full(D, 0.5), design_n, round_n, 1,
                                   walkers, steps, seed, log=lambda s: None)
        return prob, res

    prob, res = run(published)
    lo, hi = np.quantile(res["flat"][:, :D], [0.05, 0.95], axis=0)
    param_hits = [bool(lo[i] <= truth[i] <= hi[i]) for i in range(D)]
    left = f"case{int(rng.integers(CASES))}"
    prob2, res2 = run({case: ({} if case == left else t) for case, t in published.items()})
    flat = res2["flat"][np.linspace(0, len(res2["flat"]) - 1, 600).astype(int)]
    from threadpoolctl import threadpool_limits
    with threadpool_limits(1):
        mu, sd = res2["emulator"].predict(flat[:, :D])
    pred_hits = []
    for k, (case, m) in enumerate(prob2.outputs):
        if case != left:
            continue
        sig = np.exp(flat[:, D + FAMILIES.index(m)])
        draws = mu[:, k] + np.sqrt(sig ** 2 + sd[:, k] ** 2) * rng.standard_normal(len(flat))
        q05, q95 = np.quantile(draws, [0.05, 0.95])
        pred_hits.append(bool(q05 <= math.log(published[case][m]) <= q95))
    return {"param_hits": param_hits, "prediction_hits": pred_hits}


def coverage(trials: int, seed: int = 0, **kw) -> dict:
    hits = [trial(seed + t, **kw) for t in range(trials)]
    p = [h for r in hits for h in r["param_hits"]]
    q = [h for r in hits for h in r["prediction_hits"]]
    return {"trials": trials, "parameter_intervals": len(p), "parameter_coverage": float(np.mean(p)),
            "predictions": len(q), "prediction_coverage": float(np.mean(q))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m twin.workflows.calibrate.coverage", description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    c = coverage(args.trials, args.seed)
    print(f"{c['trials']} trials: 90 % parameter intervals hold the hidden value in "
          f"{100 * c['parameter_coverage']:.0f} % of {c['parameter_intervals']}; 90 % predictive intervals hold "
          f"the left-out number in {100 * c['prediction_coverage']:.0f} % of {c['predictions']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
