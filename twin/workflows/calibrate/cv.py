"""Cross-validation of the calibration: which structure and which fitted parameters predict the
study's numbers they were not fitted to.

    hevtwin calibrate --cv K [--variant NAME]... [--out DIR]

A *variant* (scenarios/calibration/variants.toml) is a structure of the twin: scenario or data settings
applied to every run (a damper option, the battery's limit rule, a fixed jerk filter) and the
calibration parameters it holds fixed instead of fitting. For each variant:

1. the full fit: the declared parameters (less the variant's fixed ones) fitted to all 24 numbers,
   from the fit in use and a few Latin-hypercube points, by the trust-region least squares of
   ``hevtwin calibrate``; its errors are the *training* errors;
2. K folds of the 13 cases (each case's j_max and t_start stay together; cases dealt round-robin
   in the file's order): each fold's cases are left out, the parameters refitted on the rest
   (from the full fit), and the left-out numbers predicted; their errors are the *cross-validated*
   errors. A published ordering ("A has the largest jerk of A-I") counts as part of its run's
   case: it is left out with it, and a left-out run is dropped from every ordering.

The variant with the lowest cross-validated error is the structure to keep; a parameter stays
fitted only if leaving it fixed raises the cross-validated error. A run that does not start
counts as a 100 % error on its numbers (as in the fit).
"""
from __future__ import annotations

import json
import math
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from twin.errors import ScenarioError

from .calibration import Objective, robust_cost, spec, target_errors

VARIANTS_FILE = Path(__file__).resolve().parents[3] / "scenarios" / "calibration" / "variants.toml"
METRICS = ("j_max", "t_start")


@dataclass
class Variant:
    name: str
    why: str
    overrides: dict = field(default_factory=dict)     # applied to every run
    fixed: dict = field(default_factory=dict)         # calibration parameters held at these values


def load_variants(path: Path = VARIANTS_FILE) -> dict[str, Variant]:
    """The declared variants, each checked (its keys and values, its fixed parameters declared)."""
    from twin.scenario import validate_key
    with open(path, "rb") as fh:
        tree = tomllib.load(fh)
    params = spec().get("parameters", {})
    out = {}
    for name, v in tree.get("variant", {}).items():
        unknown = set(v) - {"why", "overrides", "fixed"}
        if unknown:
            raise ScenarioError(f"{path}: variant {name}: unknown key(s) {', '.join(sorted(unknown))}")
        for k, x in {**v.get("overrides", {}), **v.get("fixed", {})}.items():
            validate_key(k, x)
        for k in v.get("fixed", {}):
            if k not in params:
                raise ScenarioError(f"{path}: variant {name}: fixed {k} is not a declared calibration parameter")
        out[name] = Variant(name, v.get("why", ""), dict(v.get("overrides", {})), dict(v.get("fixed", {})))
    return out


def cases(targets: dict) -> list[str]:
    """The targets that carry published numbers (the rest only feed orderings)."""
    return [n for n, t in targets.items() if any(m in t for m in METRICS)]


def folds(targets: dict, k: int) -> list[list[str]]:
    """K folds of the cases, dealt round-robin in the file's order (deterministic)."""
    cs = cases(targets)
    if not 2 <= k <= len(cs):
        raise ScenarioError(f"--cv {k}: need 2 to {len(cs)} folds ({len(cs)} cases)")
    return [cs[i::k] for i in range(k)]


def training_problem(targets: dict, constraints: dict, held_out: list[str]) -> tuple[dict, dict]:
    """(targets, constraints) without the held-out cases: their numbers, their orderings, their
    runs inside other orderings, and the well-posedness constraint on them."""
    out = {n: t for n, t in targets.items() if n not in held_out}
    c = dict(constraints)
    c["orderings"] = [{**o, "among": [a for a in o["among"] if a not in held_out]}
                      for o in constraints.get("orderings", ()) if o["run"] not in held_out]
    if "constraint_targets" in c:
        c["constraint_targets"] = [n for n in c["constraint_targets"] if n not in held_out]
    needed = set(cases(out)) | {a for o in c["orderings"] for a in o["among"]}
    return {n: t for n, t in out.items() if n in needed}, c


def _with_variant(targets: dict, v: Variant) -> dict:
    return {n: {**t, "overrides": {**v.overrides, **v.fixed, **t.get("overrides", {})}} for n, t in targets.items()}


def _fit(obj: Objective, u0: np.ndarray, n_start: int, maxfev: int, seed: int, fd_step: float) -> dict:
    """Best point of Latin-hypercube starts plus ``u0``, refined by trust-region least squares."""
    from scipy.optimize import least_squares
    from scipy.stats import qmc
    starts = [u0] + (list(qmc.LatinHypercube(d=len(u0), seed=seed).random(n_start)) if n_start else [])
    r_start = obj.residual_many(starts)
    k0 = int(np.argmin([robust_cost(r, obj.loss, obj.f_scale) for r in r_start]))
    memo = {"u": starts[k0], "r": r_start[k0]}

    def fun(u):
        if not np.array_equal(u, memo["u"]):
            memo["u"], memo["r"] = u.copy(), obj.residual_many([u])[0]
        return memo["r"]

    if maxfev > 0:
        least_squares(fun, starts[k0], jac=lambda u: obj.jacobian(u, fun(u), fd_step), bounds=(0.0, 1.0),
                      method="trf", loss=obj.loss, f_scale=obj.f_scale, max_nfev=maxfev, x_scale=1.0,
                      xtol=1e-4, ftol=1e-5)
    return min(obj.history, key=lambda h: h["objective"])


def _errors(achieved: dict, targets: dict, names: list[str]) -> dict[str, float | None]:
    """Relative errors of the named cases' numbers (None: the run did not start or failed)."""
    e = target_errors(achieved, {n: targets[n] for n in names})
    return {k: (None if v is None or not math.isfinite(v) else v) for k, v in e.items()}


def summary(errors: dict[str, float | None]) -> dict:
    """RMS and median |error| and the count within 10 % (a missing number counts as 100 %)."""
    e = np.array([1.0 if v is None else abs(v) for v in errors.values()])
    return {"rms": float(np.sqrt(np.mean(e ** 2))), "median_abs": float(np.median(e)),
            "within_10pct": int(np.sum(e <= 0.10)), "numbers": int(e.size)}


def cross_validate(variant: Variant, k: int, pool, log, n_start: int = 2, maxfev: int = 8,
                   fold_maxfev: int = 4, fd_step: float = 0.03) -> dict:
    """The full fit and the K-fold predictions of one variant (see the module docstring)."""
    sp = spec()
    params = {n: p for n, p in sp["parameters"].items() if n not in variant.fixed}
    names = list(params)
    lo = [params[n]["lo"] for n in names]
    hi = [params[n]["hi"] for n in names]
    targets = _with_variant(sp["targets"], variant)
    constraints = sp.get("constraints", {})
    fit_cfg = sp.get("fit", {})
    loss, f_scale = str(fit_cfg.get("loss", "linear")), float(fit_cfg.get("f_scale", 1.0))
    u_in_use = np.array([min(1.0, max(0.0, (params[n].get("value", 0.5 * (a + b)) - a) / (b - a)))
                         for n, a, b in zip(names, lo, hi)])
    t0 = time.perf_counter()
    log(f"[{variant.name}] full fit of {len(names)} parameters")
    obj = Objective(names, lo, hi, targets, pool, log, constraints, None, loss, f_scale)
    best = _fit(obj, u_in_use, n_start, maxfev, seed=11, fd_step=fd_step)
    evaluations = len(obj.history)
    u_full = np.array([(best["values"][n] - a) / (b - a) for n, a, b in zip(names, lo, hi)])
    all_cases = cases(targets)
    train = _errors(best["achieved"], targets, all_cases)
    predicted: dict[str, float | None] = {}
    fold_values = []
    for i, held in enumerate(folds(targets, k)):
        log(f"[{variant.name}] fold {i + 1}/{k}: {', '.join(held)} left out")
        t_train, c_train = training_problem(targets, constraints, held)
        fobj = Objective(names, lo, hi, t_train, pool, log, c_train, None, loss, f_scale)
        fbest = _fit(fobj, u_full, 0, fold_maxfev, seed=0, fd_step=fd_step)
        evaluations += len(fobj.history)
        u_fold = np.array([(fbest["values"][n] - a) / (b - a) for n, a, b in zip(names, lo, hi)])
        pobj = Objective(names, lo, hi, {n: targets[n] for n in held}, pool, log, {}, None, loss, f_scale)
        pobj.residual_many([u_fold])
        evaluations += 1
        predicted.update(_errors(pobj.history[-1]["achieved"], targets, held))
        fold_values.append({"held_out": held, "values": fbest["values"]})
    return {"variant": variant.name, "why": variant.why, "overrides": variant.overrides, "fixed": variant.fixed,
            "parameters": names, "full_fit": best["values"], "full_objective": best["objective"],
            "training": train, "cv": {key: predicted.get(key) for key in train}, "folds": fold_values,
            "training_summary": summary(train), "cv_summary": summary({key: predicted.get(key) for key in train}),
            "evaluations": evaluations, "wall_s": time.perf_counter() - t0,
            "k": k}


def _pct(v) -> str:
    return "no start" if v is None else f"{100 * v:+.1f} %"


def markdown(results: list[dict]) -> str:
    """The cross-validation tables: variant x training and CV error, then per number."""
    lines = ["| variant | fitted | training RMS | training within 10 % | CV RMS | CV within 10 % | why |",
             "|---|---|---|---|---|---|---|"]
    for r in sorted(results, key=lambda r: r["cv_summary"]["rms"]):
        ts, cs = r["training_summary"], r["cv_summary"]
        lines.append(f"| {r['variant']} | {len(r['parameters'])} | {100 * ts['rms']:.1f} % | "
                     f"{ts['within_10pct']} of {ts['numbers']} | {100 * cs['rms']:.1f} % | "
                     f"{cs['within_10pct']} of {cs['numbers']} | {r['why']} |")
    keys = list(results[0]["training"]) if results else []
    lines += ["", "Per number, training / cross-validated error:", "",
              "| number | " + " | ".join(r["variant"] for r in results) + " |",
              "|---|" + "---|" * len(results)]
    for key in keys:
        lines.append(f"| {key} | " + " | ".join(f"{_pct(r['training'][key])} / {_pct(r['cv'][key])}"
                                                for r in results) + " |")
    return "\n".join(lines) + "\n"


def run_cv(k: int, names: list[str] | None, out: Path, workers: int | None, log, **kw) -> list[dict]:
    """Cross-validate the named variants (all declared: None) into ``out`` (cv.json, cv.md),
    each variant's result written as soon as it is done."""
    from concurrent.futures import ProcessPoolExecutor
    import multiprocessing as mp
    from twin import outdir
    variants = load_variants()
    chosen = list(variants) if not names else names
    for n in chosen:
        if n not in variants:
            raise ScenarioError(f"--variant {n}: not declared in {VARIANTS_FILE.name} "
                                f"(declared: {', '.join(variants)})")
    folds(spec()["targets"], k)                       # a bad K: refused before any run
    done = json.loads((out / "cv.json").read_text()) if (out / "cv.json").is_file() else {}
    results = []
    with ProcessPoolExecutor(workers or mp.cpu_count(), mp_context=mp.get_context("spawn")) as pool:
        for n in chosen:
            prev = done.get(n)
            if prev and prev.get("k") == k and prev.get("fixed") == variants[n].fixed \
                    and prev.get("overrides") == variants[n].overrides:
                log(f"[{n}] kept from {out / 'cv.json'}")
                results.append(prev)
                continue
            results.append(cross_validate(variants[n], k, pool, log, **kw))
            done[n] = results[-1]
            outdir.write_text(out / "cv.json", json.dumps(done, indent=1, default=str) + "\n")
            outdir.write_text(out / "cv.md", markdown([done[v] for v in done]))
    return results


def record_section(results: list[dict]) -> str:
    """docs/calibration.md's cross-validation section: the method in two sentences and the tables."""
    k = results[0]["k"] if results else 0
    evals = sum(r["evaluations"] for r in results)
    wall = sum(r["wall_s"] for r in results)
    return ("## Cross-validation of the structural variants\n\n"
            f"`hevtwin calibrate --cv {k}`: each variant (scenarios/calibration/variants.toml) fitted to all 24 "
            f"numbers (training error), and each of {k} folds of the 13 cases left out, refitted on the rest and "
            f"predicted (cross-validated error); {evals} evaluations, {wall / 60:.0f} min wall. Sorted by "
            "cross-validated RMS error; a missing number (no start) counts as 100 %.\n\n" + markdown(results))
