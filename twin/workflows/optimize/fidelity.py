"""Can the mean-value engine screen start settings for the crank-angle engine? A check before any
multi-fidelity search: the same sample of settings run with both engines, and how alike they rank.

    python -m twin.workflows.optimize.fidelity [SPEC] [--settings 24] [--points A,C,E] [--workers N]

For each setting (a Latin-hypercube sample of the spec's variables), the worst j_max and the
worst t_start over the points, with each engine; then Spearman's rank correlation between the
engines for each, and how many of the crank-angle engine's best quarter the mean engine also puts
in its best half. A screen is worth its runs only if it ranks like the full model.
"""
from __future__ import annotations

import argparse
import math
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from twin.workflows.runs.stats import spearman

from .optimize import load_spec

DEFAULT_SPEC = Path(__file__).resolve().parents[3] / "scenarios" / "optimize" / "default.toml"
ENGINES = ("mean", "cylinder")


def sample_settings(spec, n: int, seed: int = 3) -> list[dict]:
    """n settings of the spec's variables, a Latin hypercube."""
    from scipy.stats import qmc
    u = qmc.LatinHypercube(d=len(spec.variables), seed=seed).random(n)
    return [{f.key: f.value(x) for f, x in zip(spec.variables, row)} for row in u]


def _one(tree):
    """(j_max, t_start censored at the end time) of one run from its resolved scenario tree."""
    from twin import api
    from twin.scenario import Scenario
    try:
        sc = Scenario.from_dict(tree)
        m = api.run(sc).metrics
        t = m["t_start"]
        return m["j_max"], (t if t is not None else float(sc["simulation.end_time_s"]) - (m["t0"] or 0.0))
    except Exception:  # a failed run ranks last
        return math.inf, math.inf


def compare(spec, settings: list[dict], points: list[str], workers: int | None = None) -> dict:
    """{engine: array (settings × 2) of worst j_max and worst t_start over the points}."""
    jobs = [spec.base.with_overrides({**s, "operating_point.name": p, "engine.model": e}).to_tree()
            for e in ENGINES for s in settings for p in points]
    with ProcessPoolExecutor(workers) as ex:
        res = list(ex.map(_one, jobs))
    out, k = {}, 0
    for e in ENGINES:
        rows = []
        for _ in settings:
            vals = res[k:k + len(points)]
            k += len(points)
            rows.append((max(v[0] for v in vals), max(v[1] for v in vals)))
        out[e] = np.array(rows)
    return out


def summary(got: dict) -> dict:
    mean, cyl = got["mean"], got["cylinder"]
    n = len(cyl)
    best_q = set(np.argsort(cyl[:, 0])[:max(1, n // 4)])
    half = set(np.argsort(mean[:, 0])[:max(1, n // 2)])
    return {"rho_j_max": spearman(mean[:, 0], cyl[:, 0]), "rho_t_start": spearman(mean[:, 1], cyl[:, 1]),
            "best_quarter_kept": len(best_q & half) / len(best_q), "n": n}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m twin.workflows.optimize.fidelity")
    ap.add_argument("spec", nargs="?", default=str(DEFAULT_SPEC))
    ap.add_argument("--settings", type=int, default=24)
    ap.add_argument("--points", default="A,C,E")
    ap.add_argument("--workers", type=int, default=None)
    a = ap.parse_args(argv)
    if a.settings < 4:
        ap.error("--settings must be at least 4")
    spec = load_spec(a.spec, with_robustness=False)     # (its report-only table is not run here)
    points = [p.strip() for p in a.points.split(",") if p.strip()]
    got = compare(spec, sample_settings(spec, a.settings), points, a.workers)
    s = summary(got)
    print(f"{s['n']} settings × points {', '.join(points)}, both engines")
    print(f"Spearman rho, worst j_max   mean vs crank-angle: {s['rho_j_max']:+.2f}")
    print(f"Spearman rho, worst t_start mean vs crank-angle: {s['rho_t_start']:+.2f}")
    print(f"crank-angle engine's best quarter in the mean engine's best half: {100 * s['best_quarter_kept']:.0f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
