"""Which calibration targets sit on a knife edge: each target's value at the crank's rest angle of
the scenario and its range over ±10° around it.

    python -m twin.workflows.calibrate.knife_edge [--step 5] [--workers N]

The damper's end-stop contact makes j_max jump with small changes of the crank's rest angle (the
angle decides which compression the first cranking swing meets). A target whose value moves a lot
over ±10° is one the fit must not hinge on; the table goes into docs/calibration.md beside the fit.
"""
from __future__ import annotations

import argparse
import math
from concurrent.futures import ProcessPoolExecutor

from twin import api

from .calibration import BASE_SCENARIO, _evaluate, spec

KEY = "engine.initial_crank_angle_deg"


def sweep(step_deg: float = 5.0, workers: int | None = None) -> tuple[float, list[float], dict]:
    """(rest angle, angles, {target: {metric: [value at each angle]}}) over rest ± 10°."""
    sp = spec()
    base = float(api.load_scenario(BASE_SCENARIO)[KEY])
    n = int(round(10.0 / step_deg))
    angles = [base + k * step_deg for k in range(-n, n + 1)]
    jobs = [(f"{name}@{a}", {**t.get("overrides", {}), KEY: a})
            for name, t in sp["targets"].items() if {"j_max", "t_start"} & set(t) for a in angles]
    with ProcessPoolExecutor(workers) as ex:
        res = dict(ex.map(_evaluate, jobs))
    out = {}
    for name, t in sp["targets"].items():
        for metric in ("j_max", "t_start"):
            if metric in t:
                out.setdefault(name, {})[metric] = [res[f"{name}@{a}"].get(metric) for a in angles]
    return base, angles, out


def markdown(base: float, angles: list[float], table: dict) -> str:
    sp = spec()
    i0 = angles.index(base)
    lines = [f"| target | study | at {base:g}° | min … max over {angles[0]:g}–{angles[-1]:g}° | "
             "spread (of the study's value) |", "|---|---|---|---|---|"]
    for name, metrics in table.items():
        for metric, vals in metrics.items():
            study = sp["targets"][name][metric]
            known = [v for v in vals if v is not None]
            at = vals[i0]
            fmt = (lambda v: f"{v:.1f}") if metric == "j_max" else (lambda v: f"{v:.3f}")
            if len(known) < len(vals):
                spread = f"no start at {sum(v is None for v in vals)} of {len(vals)} angles"
            else:
                spread = f"{100 * (max(known) - min(known)) / study:.0f} %"
            rng = f"{fmt(min(known))} … {fmt(max(known))}" if known else "—"
            lines.append(f"| {name} {metric} | {study:g} | {'—' if at is None else fmt(at)} | {rng} | {spread} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m twin.workflows.calibrate.knife_edge")
    ap.add_argument("--step", type=float, default=5.0, help="angle step [deg] (default 5)")
    ap.add_argument("--workers", type=int, default=None)
    a = ap.parse_args(argv)
    if not (0.0 < a.step <= 10.0) or math.isnan(a.step):
        ap.error("--step must be in (0, 10] degrees")
    print(markdown(*sweep(a.step, a.workers)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
