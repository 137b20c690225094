"""Global sensitivity of the start indexes: Morris screening and Sobol' indices (SALib).

A spec file (TOML) names a base scenario, the factors with ranges or value lists, the outputs
and the methods with their sample sizes::

    title = "The study's factors"
    base = "../baseline.toml"           # relative to the spec
    outputs = ["j_max", "t_start"]      # metrics of the run (results.csv columns or metrics_other keys)
    methods = ["morris", "sobol"]
    [fixed]                             # applied to every run (optional)
    "simulation.end_time_s" = 3.0
    [morris]
    trajectories = 20                   # r: r (D + 1) runs
    levels = 4
    seed = 1
    [sobol]
    n = 64                              # N (a power of 2): N (D + 2) runs (no second-order indices)
    bootstrap = 200                     # resamples for the confidence intervals
    conf_level = 0.95
    seed = 1
    [factors]
    "engine.ivc_deg" = [50, 150]
    "control.scurve_a" = { range = [5, 300], log = true }
    "control.compensation" = { values = [false, true] }

The samples are drawn in the unit cube by SALib (Morris trajectories; Saltelli/Sobol'
sequence) and mapped to the factors (study/factors.py); each sample row is one run through the
study executor (study.execute_runs: process pool or Dask, streamed results.csv, --resume,
progress bar, failed runs recorded).

Failed and not-started runs in the indices:

* ``not_started`` (never reached the ignition speed before ``simulation.end_time_s``):
  t_start enters as the censored value end_time_s - t0 (a lower bound of the true start time),
  the other outputs as measured; the count is reported.
* ``error`` (diverged, rejected value, any failure) or an output missing: the run's whole group
  is dropped for that output (its Morris trajectory, or its Sobol' block of D + 2 rows, so the
  estimators stay valid with fewer trajectories / base samples); the count is reported.

Ranking stability: the first half of the trajectories (Morris) or of the base samples (Sobol';
the Sobol' sequence of N/2 points is the first half of the one of N) are themselves a design
of half the size; they are analysed again and their ranking (μ*, or S_T) compared with the
full one (Spearman ρ, and whether the top three agree). No extra runs.
"""
from __future__ import annotations

import csv
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from twin import outdir
from twin.errors import HevtwinError, ScenarioError
from twin.workflows.runs.batch import Run, claim_out, execute_runs, folder_locked, make_run
from twin.workflows.runs.factors import (Factor, base_scenario, fail, option_int, parse_factors, positive_int,
                                         read_spec, section, string_list)
from twin.workflows.runs.table import OUTPUTS, POINT_KEY, TABLE, cell, output_value

SPEC_KEYS = ("name", "title", "description", "base", "fixed", "outputs", "methods", "morris", "sobol", "factors")
METHODS = ("morris", "sobol")
MORRIS_KEYS = ("trajectories", "levels", "seed", "bootstrap")
SOBOL_KEYS = ("n", "bootstrap", "conf_level", "seed")
SAMPLE_TABLE, INDICES_TABLE, REPORT = "sample.csv", "indices.csv", "report.md"
MIN_TRAJECTORIES = 2                 # Morris: the fewest trajectories its indices are computed from


@dataclass
class SensitivitySpec:
    name: str
    title: str
    description: str
    path: Path
    base: Any                       # Scenario: the base file with [fixed] (and --set) applied
    fixed: dict[str, Any]
    factors: list[Factor]
    outputs: list[str]
    methods: list[str]
    morris: dict[str, int]          # trajectories, levels, seed, bootstrap
    sobol: dict[str, Any]           # n, bootstrap, conf_level, seed

    @property
    def problem(self) -> dict:
        return {"num_vars": len(self.factors), "names": [f.key for f in self.factors],
                "bounds": [[0.0, 1.0]] * len(self.factors)}

    def group_size(self, method: str) -> int:
        return len(self.factors) + (1 if method == "morris" else 2)

    def runs_per_method(self) -> dict[str, int]:
        n = {"morris": self.morris["trajectories"], "sobol": self.sobol["n"]}
        return {m: n[m] * self.group_size(m) for m in self.methods}


def load_spec(path: str | Path, overrides: dict[str, Any] | None = None, methods: list[str] | None = None,
              trajectories: int | None = None, sobol_n: int | None = None) -> SensitivitySpec:
    """Read and check a sensitivity spec (one-line ScenarioError naming the field); nothing runs."""
    path, tree = read_spec(path, SPEC_KEYS, "sensitivity spec")
    base, fixed = base_scenario(path, tree, overrides)
    factors = parse_factors(path, tree, "factors")
    if len(factors) < 2:
        fail(path, "[factors]: give at least two factors")
    outputs = string_list(path, tree, "outputs", ["j_max", "t_start"])
    unknown = [o for o in outputs if o not in OUTPUTS]
    if unknown:
        fail(path, f"outputs: unknown output '{unknown[0]}' (known: {', '.join(OUTPUTS)})")
    methods = methods or string_list(path, tree, "methods", list(METHODS), METHODS)
    bad = [m for m in methods if m not in METHODS]
    if bad:
        fail(path, f"methods: unknown method '{bad[0]}' (known: {', '.join(METHODS)})")
    ms = section(path, tree, "morris", MORRIS_KEYS)
    morris = {"trajectories": positive_int(path, ms, "morris", "trajectories", 20, 1),
              "levels": positive_int(path, ms, "morris", "levels", 4, 2),
              "seed": positive_int(path, ms, "morris", "seed", 1, 0),
              "bootstrap": positive_int(path, ms, "morris", "bootstrap", 500, 10)}
    if morris["levels"] % 2:
        fail(path, f"morris.levels: expected an even number, got {morris['levels']}")
    ss = section(path, tree, "sobol", SOBOL_KEYS)
    sobol = {"n": positive_int(path, ss, "sobol", "n", 64, 2),
             "bootstrap": positive_int(path, ss, "sobol", "bootstrap", 200, 10),
             "seed": positive_int(path, ss, "sobol", "seed", 1, 0),
             "conf_level": ss.get("conf_level", 0.95)}
    if not (isinstance(sobol["conf_level"], float) and 0 < sobol["conf_level"] < 1):
        fail(path, f"sobol.conf_level: expected a number between 0 and 1, got {sobol['conf_level']!r}")
    if option_int("--trajectories", trajectories) is not None:
        morris["trajectories"] = trajectories
    if option_int("--sobol-n", sobol_n, 2) is not None:
        sobol["n"] = sobol_n
    # the indices need two groups that finished: Morris's μ* is a mean over trajectories (its CI a
    # bootstrap over them), Sobol' N >= 2 base samples (the spec's minimum and --sobol-n's)
    if "morris" in methods and morris["trajectories"] < MIN_TRAJECTORIES:
        where = "--trajectories" if trajectories is not None else f"{path}: morris.trajectories ="
        raise ScenarioError(f"{where} {morris['trajectories']}: Morris needs at least {MIN_TRAJECTORIES} trajectories "
                            "(its indices are a mean over them)")
    if sobol["n"] & (sobol["n"] - 1):
        fail(path, f"sobol.n: expected a power of 2 (Sobol' sequence), got {sobol['n']}")
    name = str(tree.get("name", path.stem))
    return SensitivitySpec(name, str(tree.get("title", name)), str(tree.get("description", "")), path, base,
                           fixed, factors, outputs, list(methods), morris, sobol)


# --- samples and runs ---------------------------------------------------------------
def unit_sample(spec: SensitivitySpec, method: str) -> np.ndarray:
    """The method's design in the unit cube (one row per run, in groups of group_size rows)."""
    import warnings
    if method == "morris":
        from SALib.sample import morris
        return morris.sample(spec.problem, spec.morris["trajectories"], num_levels=spec.morris["levels"],
                             seed=spec.morris["seed"])
    from SALib.sample import sobol
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")          # SALib's note on sample sizes; n is checked above
        return sobol.sample(spec.problem, spec.sobol["n"], calc_second_order=False, seed=spec.sobol["seed"])


def values_of(spec: SensitivitySpec, u: np.ndarray) -> dict[str, Any]:
    return {f.key: f.value(x) for f, x in zip(spec.factors, u)}


def expand(spec: SensitivitySpec) -> tuple[dict[str, np.ndarray], list[Run]]:
    """The unit designs per method and every run (method order, then sample order)."""
    designs, runs = {}, []
    for method in spec.methods:
        designs[method] = unit_sample(spec, method)
        for i, u in enumerate(designs[method]):
            varied = values_of(spec, u)
            point = varied.get(POINT_KEY) or (spec.base[POINT_KEY] if POINT_KEY in spec.base.values else None)
            runs.append(make_run(len(runs), method, "sample", i, point, spec.base, varied, spec.fixed))
    return designs, runs


def write_sample(path: Path, spec: SensitivitySpec, designs: dict[str, np.ndarray]) -> None:
    keys = [f.key for f in spec.factors]
    with outdir.replacing(path) as tmp, tmp.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["method", "sample", *keys, *(f"u:{k}" for k in keys)])
        for method, design in designs.items():
            for i, u in enumerate(design):
                w.writerow([method, i, *(cell(v) for v in values_of(spec, u).values()), *(repr(float(x)) for x in u)])


# --- the outputs of the runs -------------------------------------------------------------
@dataclass
class Outcome:
    """One output of one method: the indices per factor, and what entered them."""
    method: str
    output: str
    indices: dict[str, dict[str, float]]      # factor -> {mu_star, mu_star_conf, sigma, mu} or {S1, S1_conf, ST, ST_conf}
    half: dict[str, dict[str, float]] | None  # the same at half the sample size
    groups_used: int
    groups_total: int
    censored: int
    failed_runs: int
    spearman: float | None = None

    @property
    def measure(self) -> str:
        return "mu_star" if self.method == "morris" else "ST"

    def ranking(self, half: bool = False) -> list[str]:
        src = self.half if half else self.indices
        if not src:
            return []
        return sorted(src, key=lambda k: -np.nan_to_num(src[k][self.measure], nan=-np.inf))


def _analyse(spec: SensitivitySpec, method: str, u: np.ndarray, y: np.ndarray) -> dict[str, dict[str, float]]:
    import warnings
    names = [f.key for f in spec.factors]
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        if method == "morris":
            from SALib.analyze import morris
            r = morris.analyze(spec.problem, u, y, num_levels=spec.morris["levels"],
                               num_resamples=spec.morris["bootstrap"], seed=spec.morris["seed"])
            cols = ("mu_star", "mu_star_conf", "sigma", "mu")
        else:
            from SALib.analyze import sobol
            r = sobol.analyze(spec.problem, y, calc_second_order=False, num_resamples=spec.sobol["bootstrap"],
                              conf_level=spec.sobol["conf_level"], seed=spec.sobol["seed"])
            cols = ("S1", "S1_conf", "ST", "ST_conf")
    return {k: {c: float(np.asarray(r[c])[i]) for c in cols} for i, k in enumerate(names)}


def analyse(spec: SensitivitySpec, method: str, design: np.ndarray, rows: list[dict[str, str]]) -> list[Outcome]:
    """Indices of every output for one method's rows (in sample order)."""
    from scipy.stats import spearmanr
    g = spec.group_size(method)
    n_groups = len(design) // g
    out = []
    for output in spec.outputs:
        vals = [output_value(r, output, float(_end_time(spec, r))) for r in rows]
        y = np.array([v for v, _ in vals])
        ok_group = np.isfinite(y.reshape(n_groups, g)).all(axis=1)
        keep = np.repeat(ok_group, g)
        half_keep = keep & (np.arange(len(y)) < (n_groups // 2) * g)
        indices = _analyse(spec, method, design[keep], y[keep]) if ok_group.sum() >= 2 else {}
        half = _analyse(spec, method, design[half_keep], y[half_keep]) if ok_group[: n_groups // 2].sum() >= 2 else None
        o = Outcome(method, output, indices, half, int(ok_group.sum()), n_groups,
                    censored=sum(1 for (v, c), k in zip(vals, keep) if c and k),
                    failed_runs=int((~np.isfinite(y)).sum()))
        if indices and half:
            a = [indices[k][o.measure] for k in indices]
            b = [half[k][o.measure] for k in indices]
            if np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.ptp(a) > 0 and np.ptp(b) > 0:
                o.spearman = float(spearmanr(a, b).statistic)
        out.append(o)
    return out


def _end_time(spec: SensitivitySpec, row: dict[str, str]) -> float:
    ov = json.loads(row["overrides"])
    return float(ov.get("simulation.end_time_s", spec.base["simulation.end_time_s"]))


INDEX_COLUMNS = ["method", "output", "factor", "range", "rank", "rank_half", "mu_star", "mu_star_conf", "sigma",
                 "mu", "S1", "S1_conf", "ST", "ST_conf", "ST_minus_S1", "half_mu_star", "half_ST", "groups_used",
                 "groups_total", "censored", "failed_runs"]


def write_indices(path: Path, spec: SensitivitySpec, outcomes: list[Outcome]) -> None:
    ranges = {f.key: f.describe() for f in spec.factors}
    with outdir.replacing(path) as tmp, tmp.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, INDEX_COLUMNS, lineterminator="\n")
        w.writeheader()
        for o in outcomes:
            rank, rank_half = o.ranking(), o.ranking(half=True)
            for k, ix in o.indices.items():
                row = {"method": o.method, "output": o.output, "factor": k, "range": ranges[k],
                       "rank": rank.index(k) + 1, "rank_half": rank_half.index(k) + 1 if rank_half else "",
                       "groups_used": o.groups_used, "groups_total": o.groups_total, "censored": o.censored,
                       "failed_runs": o.failed_runs, **{c: repr(v) for c, v in ix.items()}}
                if o.method == "sobol":
                    row["ST_minus_S1"] = repr(ix["ST"] - ix["S1"])
                if o.half:
                    row["half_" + o.measure] = repr(o.half[k][o.measure])
                w.writerow(row)


# --- the command -----------------------------------------------------------------------
@dataclass
class SensitivitySummary:
    out: Path
    runs: int
    executed: int
    reused: int
    errors: int
    not_started: int
    wall_s: float
    report: Path

    def text(self) -> str:
        return (f"{self.runs} runs: {self.errors} failed, {self.not_started} not started; {self.executed} simulated, "
                f"{self.reused} reused from the previous table; {self.wall_s:.1f} s wall\n"
                f"folder  {self.out}\nreport  {self.report}")


def default_out(spec_path: str | Path, overrides: dict | None = None) -> Path:
    """results/sensitivity/<file name>, with a short hash of the --set overrides when there are any."""
    from twin.outdir import results_name
    return Path("results") / "sensitivity" / results_name(Path(spec_path).stem, overrides)


def run_sensitivity(path: str | Path, out: str | Path | None = None, workers: int | None = None,
                    scheduler: str | None = None, resume: bool = False, overrides: dict[str, Any] | None = None,
                    methods: list[str] | None = None, trajectories: int | None = None, sobol_n: int | None = None,
                    evaluator: str | None = None, progress: TextIO | None = None,
                    force: bool = False) -> SensitivitySummary:
    """Sample, run (through the study executor), analyse, and write the folder."""
    from .report import write_report
    t = time.perf_counter()
    if workers is not None and workers < 1:
        raise HevtwinError(f"--workers must be at least 1, got {workers}")
    spec = load_spec(path, overrides, methods, trajectories, sobol_n)
    designs, runs = expand(spec)
    from .report import planned_files
    out = claim_out(out if out is not None else default_out(path, overrides), force,
                    (TABLE, SAMPLE_TABLE, INDICES_TABLE) + planned_files(spec, designs))
    with folder_locked(out, progress):        # one run per output folder
        write_sample(out / SAMPLE_TABLE, spec, designs)
        rows, executed, reused = execute_runs(runs, out / TABLE, workers=workers, scheduler=scheduler,
                                              resume=resume, progress=progress, evaluator=evaluator)
    outcomes = []
    for method, design in designs.items():
        outcomes += analyse(spec, method, design, [r for r in rows if r["study"] == method])
    write_indices(out / INDICES_TABLE, spec, outcomes)
    report = write_report(out, spec, outcomes, rows)
    status = [r["status"] for r in rows]
    return SensitivitySummary(out, len(rows), executed, reused, status.count("error"), status.count("not_started"),
                              time.perf_counter() - t, report)
