"""Calibration of the uncertain synthesised parameters to the study's baseline numbers.

``scenarios/data/calibration.toml`` declares the parameters (dotted data paths,
bounds, why each is uncertain) and the targets (metric values of the baseline
and of variants of it). ``calibrate()`` fits the parameters with a Latin-
hypercube start followed by a bounded Nelder–Mead search on the relative
errors, and writes the fitted values and a record (targets, achieved values,
date, evaluations) back into the file. Reading the file (``calibrated_values()``,
what every run applies to the component data) is the core's: twin/calibrated.py.
"""
from __future__ import annotations

import datetime as _dt
import json
import math
import time
from pathlib import Path

import numpy as np

from twin.calibrated import CALIBRATION_FILE, _spec, calibrated_values, spec  # noqa: F401 (re-exported)
from twin.errors import ScenarioError

BASE_SCENARIO = Path(__file__).resolve().parents[3] / "scenarios" / "baseline.toml"


# --- objective ------------------------------------------------------------------------------------
def _evaluate(args):
    """One target run (in a worker process). Returns (target name, metrics subset or error)."""
    name, overrides = args
    from twin import api
    try:
        m = api.run(api.load_scenario(BASE_SCENARIO, overrides)).metrics
        return name, {"j_max": m["j_max"], "t_start": m["t_start"], "status": m["status"],
                      "engine_accel_at_ignition_rad_s2": m["engine_accel_at_ignition_rad_s2"]}
    except Exception as exc:  # a failed run is a bad point, not a crash
        return name, {"error": f"{type(exc).__name__}: {exc}"}


def residuals(achieved: dict, targets: dict, constraints: dict | None = None) -> list[float]:
    """Relative errors (achieved - target)/target of every target metric; a run that failed
    or never started counts as an error of 1 (100 %) on each of its metrics. Constraints add
    one-sided penalties: ``min_engine_accel_at_ignition_rad_s2`` keeps the calibrated start
    from being marginal (an engine creeping up to its ignition speed makes t_start hinge on
    round-off)."""
    r = []
    a_min = (constraints or {}).get("min_engine_accel_at_ignition_rad_s2")
    if a_min:
        for name in targets:
            a = achieved.get(name, {}).get("engine_accel_at_ignition_rad_s2")
            r.append(1.0 if a is None else max(0.0, (a_min - a) / a_min))
    for name, tgt in targets.items():
        got = achieved.get(name, {})
        for metric in ("j_max", "t_start"):
            if metric not in tgt:
                continue
            v = got.get(metric)
            r.append(1.0 if v is None or not math.isfinite(v) else (v - tgt[metric]) / tgt[metric])
    return r


class Objective:
    def __init__(self, names, lo, hi, targets, pool, log, constraints=None, history_path: Path | None = None):
        self.names, self.lo, self.hi, self.targets = names, np.asarray(lo), np.asarray(hi), targets
        self.constraints = constraints or {}
        self.history_path = history_path
        self.pool, self.log = pool, log
        self.history: list[dict] = []

    def values(self, u: np.ndarray) -> dict[str, float]:
        x = self.lo + np.clip(u, 0.0, 1.0) * (self.hi - self.lo)
        return dict(zip(self.names, map(float, x)))

    def run_many(self, us: list[np.ndarray]) -> list[float]:
        jobs = []
        for u in us:
            vals = self.values(u)
            for tname, tgt in self.targets.items():
                jobs.append((len(jobs), tname, {**tgt.get("overrides", {}), **vals}))
        results = list(self.pool.map(_evaluate, [(f"{i}:{t}", ov) for i, t, ov in jobs]))
        per_point = [{} for _ in us]
        k = 0
        for p in range(len(us)):
            for tname in self.targets:
                per_point[p][tname] = results[k][1]
                k += 1
        out = []
        for u, ach in zip(us, per_point):
            r = residuals(ach, self.targets, self.constraints)
            f = float(np.sum(np.square(r)))
            self.history.append({"values": self.values(u), "achieved": ach, "objective": f})
            if self.history_path is not None:          # one JSON line per evaluation, as it finishes
                with self.history_path.open("a") as fh:
                    fh.write(json.dumps(self.history[-1], default=str) + "\n")
            self.log(f"  eval {len(self.history):3d}: objective {f:.4g}  max |rel err| {max(map(abs, r)):.3f}")
            out.append(f)
        return out

    def __call__(self, u: np.ndarray) -> float:
        return self.run_many([u])[0]


def calibrate(path: Path = CALIBRATION_FILE, workers: int | None = None, n_start: int = 12,
              maxfev: int = 60, write: bool = True, log=print,
              history: Path | None = Path("results") / "calibration" / "history.jsonl") -> dict:
    """Fit the declared parameters; every evaluation is appended to ``history`` (JSON lines)
    as it finishes, so an interrupted calibration loses nothing it computed."""
    from concurrent.futures import ProcessPoolExecutor
    import multiprocessing as mp
    from scipy.optimize import minimize
    from scipy.stats import qmc

    sp = spec(path)
    params, targets = sp.get("parameters", {}), sp.get("targets", {})
    if not params or not targets:
        raise ScenarioError(f"{path}: no [parameters] or [targets] to calibrate")
    if len(params) > 6:
        raise ScenarioError(f"{path}: {len(params)} parameters declared; calibrate at most 6")
    names = list(params)
    from twin.scenario import validate_key
    for n in names:
        validate_key(n, 0.5 * (params[n]["lo"] + params[n]["hi"]))
    lo = [params[n]["lo"] for n in names]
    hi = [params[n]["hi"] for n in names]
    for n, a, b in zip(names, lo, hi):
        if not a < b:
            raise ScenarioError(f"{path}: parameter {n}: need lo < hi")
    t0 = time.perf_counter()
    workers = workers or min(mp.cpu_count(), 2 * len(targets))
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
        if history is not None:
            history.parent.mkdir(parents=True, exist_ok=True)
            log(f"evaluations logged to {history}")
        obj = Objective(names, lo, hi, targets, pool, log, sp.get("constraints"), history)
        start = [np.array([(params[n].get("value", 0.5 * (a + b)) - a) / (b - a)
                           for n, a, b in zip(names, lo, hi)])]
        start += list(qmc.LatinHypercube(d=len(names), seed=7).random(n_start))
        log(f"calibrating {len(names)} parameters on {len(targets)} targets: {n_start + 1} start points")
        f_start = obj.run_many(start)
        u0 = start[int(np.argmin(f_start))]
        log("Nelder-Mead from the best start point")
        res = minimize(obj, u0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * len(names),
                       options={"maxfev": maxfev, "xatol": 1e-3, "fatol": 1e-5, "initial_simplex": None})
    best = min(obj.history, key=lambda h: h["objective"])
    record = {
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "objective": best["objective"], "evaluations": len(obj.history),
        "wall_s": time.perf_counter() - t0, "optimizer": f"Latin hypercube ({n_start}) + Nelder-Mead",
        "targets": {k: {m: v for m, v in t.items() if m != "overrides"} for k, t in targets.items()},
        "constraints": dict(sp.get("constraints", {})),
        "achieved": best["achieved"],
        "relative_error": {f"{k}.{m}": (best["achieved"][k].get(m, math.nan) - t[m]) / t[m]
                           for k, t in targets.items() for m in ("j_max", "t_start") if m in t
                           and best["achieved"][k].get(m) is not None},
    }
    if write:
        write_file(path, sp, best["values"], record)
    return {"values": best["values"], "record": record, "scipy": str(res.message)}


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(v)


def write_file(path: Path, sp: dict, values: dict, record: dict) -> None:
    """Rewrite the calibration file: header comment, parameters with fitted values, targets, record."""
    text = Path(path).read_text()
    header = text[: text.index("[parameters.")] if "[parameters." in text else ""
    out = [header.rstrip() + "\n"]
    for name, p in sp["parameters"].items():
        out.append(f"\n[parameters.{json.dumps(name)}]\n")
        out.append(f"lo = {_toml_value(float(p['lo']))}\nhi = {_toml_value(float(p['hi']))}\n")
        out.append(f"why = {json.dumps(p['why'])}\n")
        out.append(f"value = {_toml_value(float(values[name]))}   # fitted {record['date']}\n")
    if sp.get("constraints"):
        out.append("\n[constraints]\n")
        for k, v in sp["constraints"].items():
            out.append(f"{k} = {_toml_value(v)}\n")
    for name, t in sp["targets"].items():
        out.append(f"\n[targets.{name}]\n")
        for k, v in t.items():
            out.append(f"{k} = {_toml_value(v)}\n")
    out.append("\n[result]\n# record of the last calibration (achieved values are this twin's, at the fitted values)\n")
    for k in ("date", "optimizer", "objective", "evaluations", "wall_s"):
        out.append(f"{k} = {_toml_value(record[k])}\n")
    for k in ("targets", "constraints", "achieved", "relative_error"):
        if not record.get(k):
            continue
        out.append(f"\n[result.{k}]\n")
        for name, v in record[k].items():
            if isinstance(v, dict):
                v = {m: x for m, x in v.items() if x is not None}
            out.append(f"{json.dumps(name)} = {_toml_value(v)}\n")
    Path(path).write_text("".join(out))
    _spec.cache_clear()
