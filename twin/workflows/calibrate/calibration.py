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

from .record import write_file

BASE_SCENARIO = Path(__file__).resolve().parents[3] / "scenarios" / "baseline.toml"


# --- objective ------------------------------------------------------------------------------------
def _evaluate(args):
    """One target run (in a worker process). Returns (target name, metrics subset or error)."""
    name, overrides = args
    from twin import api
    try:
        res = api.run(api.load_scenario(BASE_SCENARIO, overrides))
        m = res.metrics
        return name, {"j_max": m["j_max"], "t_start": m["t_start"], "status": m["status"],
                      "engine_accel_at_ignition_rad_s2": m["engine_accel_at_ignition_rad_s2"],
                      "models": {"ring_demand_Nm": m["models"]["ring_demand_Nm"]},
                      "charge_limit_used_kW": -float(res.ecu_log["P_charge_limit_W"][0]) / 1e3}
    except Exception as exc:  # a failed run is a bad point, not a crash
        return name, {"error": f"{type(exc).__name__}: {exc}"}


def residuals(achieved: dict, targets: dict, constraints: dict | None = None) -> list[float]:
    """Relative errors (achieved - target)/target of every target metric; a run that failed
    or never started counts as an error of 1 (100 %) on each of its metrics. Constraints add
    one-sided penalties: ``min_engine_accel_at_ignition_rad_s2`` keeps the calibrated start
    from being marginal (an engine creeping up to its ignition speed makes t_start hinge on
    round-off), on the targets named in ``constraint_targets`` (default: all). Each published
    ordering adds ``ordering_weight`` (default 1) times its violation with ``ordering_margin``
    (default 0; e.g. 0.01 asks the extreme to lead the best other run by 1 %, so the fit does not
    settle on a tie that round-off or the next data change flips)."""
    r = []
    constraints = constraints or {}
    a_min = constraints.get("min_engine_accel_at_ignition_rad_s2")
    if a_min:
        for name in constraints.get("constraint_targets", list(targets)):
            a = achieved.get(name, {}).get("engine_accel_at_ignition_rad_s2")
            r.append(1.0 if a is None else max(0.0, (a_min - a) / a_min))
    weight = constraints.get("ordering_weight", 1.0)
    margin = constraints.get("ordering_margin", 0.0)
    for o in constraints.get("orderings", ()):
        r.append(weight * ordering_violation(achieved, o, margin))
    for name, tgt in targets.items():
        got = achieved.get(name, {})
        for metric in ("j_max", "t_start"):
            if metric not in tgt:
                continue
            v = got.get(metric)
            r.append(1.0 if v is None or not math.isfinite(v) else (v - tgt[metric]) / tgt[metric])
    return r


def ordering_violation(achieved: dict, o: dict, margin: float = 0.0) -> float:
    """One-sided relative violation of an ordering the study publishes ("A has the largest jerk
    of A-I"): ``o = {run, among, metric, extreme = "max" | "min"}``. 0 when ``run`` holds the
    extreme of ``metric`` over ``among`` by at least the relative ``margin`` (0: a tie is enough);
    else how far the best other run, moved by the margin, lies beyond it, relative to the run's
    own value (1 when a value is missing)."""
    v = achieved.get(o["run"], {}).get(o["metric"])
    others = [achieved.get(n, {}).get(o["metric"]) for n in o["among"] if n != o["run"]]
    if v is None or not v or any(x is None for x in others):
        return 1.0
    if o["extreme"] == "max":
        return max(0.0, (max(others) * (1.0 + margin) - v) / abs(v))
    return max(0.0, (v - min(others) * (1.0 - margin)) / abs(v))


CONSTRAINT_KEYS = ("min_engine_accel_at_ignition_rad_s2", "constraint_targets", "orderings",
                   "ordering_margin", "ordering_weight")


def check_constraints(constraints: dict) -> None:
    """A one-line ScenarioError naming the first unknown or out-of-range key of [constraints]."""
    for k in constraints:
        if k not in CONSTRAINT_KEYS:
            raise ScenarioError(f"calibration: [constraints] unknown key {k!r} (known: {', '.join(CONSTRAINT_KEYS)})")
    m = constraints.get("ordering_margin", 0.0)
    if not (isinstance(m, (int, float)) and 0.0 <= m < 0.5):
        raise ScenarioError(f"calibration: [constraints] ordering_margin = {m!r}: need a fraction in [0, 0.5)")
    w = constraints.get("ordering_weight", 1.0)
    if not (isinstance(w, (int, float)) and math.isfinite(w) and w > 0.0):
        raise ScenarioError(f"calibration: [constraints] ordering_weight = {w!r}: need a number > 0")


LOSSES = ("linear", "soft_l1", "huber", "cauchy")


def robust_cost(r, loss: str = "linear", f_scale: float = 1.0) -> float:
    """The fit's cost of a residual vector: sum of r² for ``linear``; for the robust losses of
    scipy's least_squares, f²·Σ rho((r/f)²) with the same rho, so one target the model cannot
    reach (its residual far beyond ``f_scale``) weighs like an absolute, not a squared, error and
    does not drag the parameters that the other targets pin."""
    z = np.square(np.asarray(r, dtype=float) / f_scale)
    if loss == "linear":
        rho = z
    elif loss == "soft_l1":
        rho = 2.0 * (np.sqrt(1.0 + z) - 1.0)
    elif loss == "huber":
        rho = np.where(z <= 1.0, z, 2.0 * np.sqrt(z) - 1.0)
    elif loss == "cauchy":
        rho = np.log1p(z)
    else:
        raise ScenarioError(f"calibration: [fit] loss {loss!r} is not one of {', '.join(LOSSES)}")
    return float(f_scale ** 2 * np.sum(rho))


def target_errors(achieved: dict, targets: dict) -> dict[str, float]:
    """{"<target>.<metric>": relative error} of the target metrics (None where the run gave none)."""
    out = {}
    for name, tgt in targets.items():
        for metric in ("j_max", "t_start"):
            if metric in tgt:
                v = achieved.get(name, {}).get(metric)
                out[f"{name}.{metric}"] = None if v is None else (v - tgt[metric]) / tgt[metric]
    return out


class Objective:
    def __init__(self, names, lo, hi, targets, pool, log, constraints=None, history_path: Path | None = None,
                 loss: str = "linear", f_scale: float = 1.0):
        self.loss, self.f_scale = loss, f_scale
        self.names, self.lo, self.hi, self.targets = names, np.asarray(lo), np.asarray(hi), targets
        self.constraints = constraints or {}
        self.history_path = history_path
        self.pool, self.log = pool, log
        self.history: list[dict] = []

    def values(self, u: np.ndarray) -> dict[str, float]:
        x = self.lo + np.clip(u, 0.0, 1.0) * (self.hi - self.lo)
        return dict(zip(self.names, map(float, x)))

    def run_many(self, us: list[np.ndarray]) -> list[float]:
        return [robust_cost(r, self.loss, self.f_scale) for r in self.residual_many(us)]

    def residual_many(self, us: list[np.ndarray]) -> list[np.ndarray]:
        """Residual vectors of many parameter points, all their target runs in one parallel batch."""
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
            r = np.asarray(residuals(ach, self.targets, self.constraints))
            f = robust_cost(r, self.loss, self.f_scale)
            self.history.append({"values": self.values(u), "achieved": ach, "objective": f})
            if self.history_path is not None:          # one JSON line per evaluation, as it finishes
                with self.history_path.open("a") as fh:
                    fh.write(json.dumps(self.history[-1], default=str) + "\n")
            self.log(f"  eval {len(self.history):3d}: objective {f:.4g}  max |rel err| {max(map(abs, r)):.3f}")
            out.append(r)
        return out

    def jacobian(self, u: np.ndarray, r0: np.ndarray, step: float) -> np.ndarray:
        """Forward-difference Jacobian d(residual)/d(u) in the unit cube, the n perturbed points
        in one parallel batch (stepping backwards at the upper bound)."""
        pts, steps = [], []
        for i in range(len(u)):
            h = step if u[i] + step <= 1.0 else -step
            e = u.copy()
            e[i] += h
            pts.append(e)
            steps.append(h)
        rs = self.residual_many(pts)
        return np.column_stack([(r - r0) / h for r, h in zip(rs, steps)])

    def __call__(self, u: np.ndarray) -> float:
        return self.run_many([u])[0]


def calibrate(path: Path = CALIBRATION_FILE, workers: int | None = None, n_start: int = 40,
              maxfev: int = 25, write: bool = True, log=print, fd_step: float = 0.03,
              history: Path | None = None,
              finish_from: Path | None = None) -> dict:
    """Fit the declared parameters: a Latin-hypercube global start (``n_start`` points plus the
    current values), then a bounded trust-region least-squares refinement (scipy's
    ``least_squares``, forward-difference Jacobians whose points run in parallel) from the best
    start point. Every evaluation is appended to ``history`` (JSON lines, a file in a folder the
    caller claimed; None: no log) as it finishes, so an interrupted calibration loses nothing it
    computed. The record holds, per target, the value
    achieved and its error, and the identifiability table: the Jacobian of every target's
    relative error with respect to every parameter over its full range, at the fit, with its
    singular values and condition number.

    ``finish_from``: a history file of an earlier (interrupted) calibration: no search, the
    best evaluation logged there is taken as the fit, its identifiability Jacobian computed and
    the record written."""
    from concurrent.futures import ProcessPoolExecutor
    import multiprocessing as mp
    from scipy.optimize import least_squares
    from scipy.stats import qmc

    sp = spec(path)
    params, targets = sp.get("parameters", {}), sp.get("targets", {})
    if not params or not targets:
        raise ScenarioError(f"{path}: no [parameters] or [targets] to calibrate")
    if len(params) > 14:
        raise ScenarioError(f"{path}: {len(params)} parameters declared; calibrate at most 14")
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
    workers = workers or mp.cpu_count()
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
        if history is not None:
            log(f"evaluations logged to {history}")
        fit = sp.get("fit", {})
        loss, f_scale = str(fit.get("loss", "linear")), float(fit.get("f_scale", 1.0))
        robust_cost([0.0], loss, f_scale)                # names a bad loss before any run
        check_constraints(sp.get("constraints", {}))     # and a bad constraint
        obj = Objective(names, lo, hi, targets, pool, log, sp.get("constraints"), history, loss, f_scale)
        if finish_from is not None:
            return _finish_record(path, sp, obj, _read_history(finish_from, names), fd_step, t0, write, log,
                                  f"best of {finish_from} (interrupted search)")
        start = [np.array([min(1.0, max(0.0, (params[n].get("value", 0.5 * (a + b)) - a) / (b - a)))
                           for n, a, b in zip(names, lo, hi)])]
        start += list(qmc.LatinHypercube(d=len(names), seed=7).random(n_start))
        log(f"calibrating {len(names)} parameters on {sum(len([m for m in t if m in ('j_max', 't_start')]) for t in targets.values())} "
            f"target numbers ({len(targets)} runs per evaluation): {n_start + 1} start points")
        r_start = obj.residual_many(start)
        f_start = [robust_cost(r, loss, f_scale) for r in r_start]
        k0 = int(np.argmin(f_start))
        memo = {"u": start[k0], "r": r_start[k0]}

        def fun(u):
            if not np.array_equal(u, memo["u"]):
                memo["u"], memo["r"] = u.copy(), obj.residual_many([u])[0]
            return memo["r"]

        def jac(u):
            return obj.jacobian(u, fun(u), fd_step)

        log("trust-region least squares from the best start point")
        res = least_squares(fun, start[k0], jac=jac, bounds=(0.0, 1.0), method="trf", loss=loss,
                            f_scale=f_scale, max_nfev=maxfev, x_scale=1.0, xtol=1e-4, ftol=1e-5)
        return _finish_record(path, sp, obj, obj.history, fd_step, t0, write, log,
                              f"Latin hypercube ({n_start}) + trust-region least squares (scipy, {res.nfev} steps)",
                              scipy_message=str(res.message))


def _read_history(path: Path, names: list[str]) -> list[dict]:
    """Evaluations of a history file (JSON lines) whose parameters are the declared ones."""
    out = []
    for line in Path(path).read_text().splitlines():
        try:
            h = json.loads(line)
        except json.JSONDecodeError:          # a line cut by the interruption
            continue
        if set(h.get("values", {})) == set(names):
            out.append(h)
    if not out:
        raise ScenarioError(f"{path}: no complete evaluation of the declared parameters")
    return out


def _finish_record(path, sp, obj, history, fd_step, t0, write, log, optimizer, scipy_message=""):
    """Best evaluation of ``history`` -> identifiability Jacobian there -> record (-> file)."""
    names, lo, hi = obj.names, obj.lo, obj.hi
    targets = sp["targets"]
    best = min(history, key=lambda h: h["objective"])
    before = history[0]["achieved"]
    u_best = np.array([(best["values"][n] - a) / (b - a) for n, a, b in zip(names, lo, hi)])
    log("identifiability: Jacobian at the fit")
    r_best = np.asarray(residuals(best["achieved"], targets, sp.get("constraints")))
    J = obj.jacobian(u_best, r_best, fd_step)
    n_con = len(r_best) - len(target_errors(best["achieved"], targets))
    J_t = J[n_con:]                                     # the target rows (constraints first)
    sv = np.linalg.svd(J_t, compute_uv=False)
    rows = list(target_errors(best["achieved"], targets))
    record = {
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "objective": best["objective"], "evaluations": len(obj.history) + (len(history) if history is not obj.history else 0),
        "wall_s": time.perf_counter() - t0,
        "optimizer": optimizer,
        "targets": {k: {m: v for m, v in t.items() if m != "overrides"} for k, t in targets.items()},
        "constraints": dict(sp.get("constraints", {})),
        "achieved": best["achieved"],
        "before": before,
        "relative_error": {k: v for k, v in target_errors(best["achieved"], targets).items() if v is not None},
        "identifiability": {row: {n: float(J_t[i, j]) for j, n in enumerate(names)} for i, row in enumerate(rows)},
        "singular_values": [float(x) for x in sv],
        "condition_number": float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf,
    }
    if write:
        write_file(path, sp, best["values"], record)
    return {"values": best["values"], "record": record, "scipy": scipy_message}
