"""The start settings by search: worst case over condition points, constrained or as a Pareto front (Optuna).

A spec file (TOML)::

    title = "Start settings, worst case over A–I"
    base = "../baseline.toml"                  # relative to the spec
    points = ["A", "B", "C", "D", "E", "F", "G", "H", "I"]
    mode = "pareto"                            # or "constrained"
    objective = "j_max"                        # what is minimised (worst case): j_max, or a comfort index
                                               # (a_w_rms, vdv, mtvv, ...: twin/comfort.py)
    t_start_max = 1.0                          # s: bound on the worst-case t_start: a constraint of the
                                               # search (constrained), or which front point is the optimum (pareto)
    trials = 192                               # trials in the search (all workers together)
    batch = 16                                 # trials proposed and run together (NSGA-II population)
    sampler = "tpe"                            # "tpe" (default: docs/optimize/samplers.md), "nsga2", "random"
    seed = 1
    per_point_trials = 48                      # --per-point: trials of each point's search (per_point.py)
    [fixed]                                    # every run (optional)
    [variables]                                # the decision variables (factors, study/factors.py)
    "control.scurve_a" = { range = [5, 300], log = true }
    "control.compensation" = { values = [false, true] }
    [uncertain]                                # optional: robust mode (worst case also over the draws)
    "engine.initial_crank_angle_deg" = { offset = [-15, 15] }   # scatter around the setting
    "battery.temperature_C" = [0, 45]                            # an absolute value
    [robust]
    draws = 3                                  # Latin-hypercube draws, the same for every trial
    seed = 1
    statistic = "worst"                        # over the draws: "worst" or "p90" (the 90th percentile)
    posterior = 3                              # optional: draw k also a posterior draw of the twin (robustness.py)
    [robustness]                               # optional, report only: the optimum and [compare] re-run
    draws = 16                                 # over what the ECU cannot know (robustness.py)
    posterior = 16                             # optional: each draw also a plausible twin
    "battery.temperature_C" = [-10, 55]
    [compare]                                  # settings marked on the Pareto plot and in the per-point table
    BC = {}
    "IVCT + ICA" = { "engine.ivc_deg" = 150, "engine.initial_crank_angle_deg" = 160 }

The search starts from the [compare] settings (BC, "IVCT + ICA", the synthesis: each that lies in
the variables' ranges is enqueued as one of the first trials), so it begins where the known
settings are. A trial is one setting of the variables, run at every point (× every draw) through the study
executor (study.execute_runs: pool or Dask, streamed results.csv, failed runs recorded);
the trial's values are the worst objective (j_max unless ``objective`` names another index)
and the worst t_start over those runs. A not-started
run counts with t_start = end_time_s − t0 (censored: it breaks any bound below the end
time; the trial records its points in "no_start", and the reports show "no start"). A trial
with a failed run is a failed trial (Optuna state FAIL, its error in the
trial table): the search goes on without it.

Optuna keeps the search in an SQLite file (``DIR/optuna.db``, or ``--storage URL``):
``--resume`` continues it (interrupted trials are proposed again and their finished runs
reused from results.csv); several processes given the same ``--storage`` share one search
(each its own ``--out``), and every one stops when the search holds ``trials`` trials.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from twin import outdir
from twin.errors import HevtwinError
from twin.workflows.runs.batch import Run, execute_runs, finished_cells, folder_locked, make_run
from twin.workflows.runs.factors import (Factor, base_scenario, fail, option_int, parse_factors, positive_int,
                                         read_spec, section, string_list)
from twin.workflows.runs.progress import Progress
from twin.workflows.runs.table import POINT_KEY, TABLE, read_table

from . import robustness
from .per_point import FOLDER as per_point_folder
from .per_point import OUT_NAMES as per_point_names
from .per_point import run_per_point
from .search import (_distribution, _finished, _requeue_interrupted, make_study, place_in_generation, seed,  # noqa: F401
                     seed_params, tell)                                            # (seed_params: public)
from .trials import BEST_SCENARIO, COMPARE_TABLE, OPTIMUM, STORAGE, TRIALS_TABLE, choose_optimum, completed

SPEC_KEYS = ("name", "title", "description", "base", "fixed", "points", "mode", "objective", "t_start_max", "trials",
             "batch", "sampler", "seed", "variables", "uncertain", "robust", "compare", "per_point_trials",
             "robustness")
MODES = ("constrained", "pareto")
SAMPLERS = ("nsga2", "tpe", "random")
STATISTICS = ("worst", "p90")            # over a robust search's draws: the worst case or the 90th percentile
ALL_POINTS = ["A", "B", "C", "D", "E", "F", "G", "H", "I"]


@dataclass
class OptimizeSpec:
    name: str
    title: str
    description: str
    path: Path
    base: Any                               # Scenario with [fixed] and --set applied
    fixed: dict[str, Any]
    points: list[str]
    mode: str
    t_start_max: float | None
    trials: int
    batch: int
    sampler: str
    seed: int
    variables: list[Factor]
    uncertain: list[Factor] = field(default_factory=list)
    draws: int = 0
    robust_seed: int = 1
    compare: dict[str, dict[str, Any]] = field(default_factory=dict)
    objective: str = "j_max"
    per_point_trials: int = 48
    robustness: Any = None                  # robustness.RobustnessSpec: the report's re-evaluation, or None
    statistic: str = "worst"                # over the [uncertain] draws: "worst" or "p90"
    twin_draws: list[dict[str, Any]] = field(default_factory=list)   # [robust] posterior: draw k's twin
    posterior_file: Path | None = None

    @property
    def robust(self) -> bool:
        """Whether every trial runs over draws (of the [uncertain] factors, the posterior or both)."""
        return bool(self.uncertain or self.twin_draws)

    def draw_values(self) -> list[dict[str, Any]]:
        """The uncertain factors' draws (Latin hypercube, fixed seed): offsets, scales or values; one
        {} per posterior draw without factors; [{}] without either."""
        if not self.uncertain:
            return [{} for _ in self.twin_draws] or [{}]
        from scipy.stats import qmc
        u = qmc.LatinHypercube(d=len(self.uncertain), seed=self.robust_seed).random(self.draws)
        return [{f.key: f.value(x) for f, x in zip(self.uncertain, row)} for row in u]

    def twins(self) -> list[dict[str, Any]]:
        """Per draw the twin's calibrated parameters (posterior draw k, paired with draw k), or {}."""
        return self.twin_draws or [{} for _ in self.draw_values()]

    @property
    def runs_per_trial(self) -> int:
        return len(self.points) * max(1, len(self.draw_values()))


def load_spec(path: str | Path, overrides: dict[str, Any] | None = None, trials: int | None = None,
              batch: int | None = None, with_robustness: bool = True) -> OptimizeSpec:
    """Read and check an optimize spec (one-line ScenarioError naming the field); nothing runs.
    ``with_robustness=False``: the report-only [robustness] table is left out (the samplers' searches)."""
    path, tree = read_spec(path, SPEC_KEYS, "optimize spec")
    base, fixed = base_scenario(path, tree, overrides)
    points = string_list(path, tree, "points", ALL_POINTS)
    from twin.scenario import ScenarioError, validate_key
    for p in points:
        try:
            validate_key(POINT_KEY, p)
        except ScenarioError as exc:
            fail(path, f"points: {exc}")
    mode = tree.get("mode", "pareto")
    if mode not in MODES:
        fail(path, f"mode: expected one of {', '.join(MODES)}, got {mode!r}")
    objective = tree.get("objective", "j_max")
    from twin.workflows.runs.table import OUTPUTS
    if objective not in OUTPUTS or objective == "t_start":
        fail(path, f"objective: expected one of {', '.join(o for o in OUTPUTS if o != 't_start')}, got {objective!r}")
    bound = tree.get("t_start_max")
    if bound is not None and not (isinstance(bound, (int, float)) and not isinstance(bound, bool) and bound > 0):
        fail(path, f"t_start_max: expected a positive number of seconds, got {bound!r}")
    if mode == "constrained" and bound is None:
        fail(path, "t_start_max: the constrained mode needs the bound on the worst-case t_start")
    sampler = tree.get("sampler", "tpe")      # docs/optimize/samplers.md: the best front
    if sampler not in SAMPLERS:
        fail(path, f"sampler: expected one of {', '.join(SAMPLERS)}, got {sampler!r}")
    variables = parse_factors(path, tree, "variables")
    uncertain = parse_factors(path, tree, "uncertain", required=False, allow_offset=True)
    var_keys = {f.key for f in variables}
    for f in uncertain:
        if f.offset and f.key not in var_keys and f.key not in base.values:
            fail(path, f"uncertain.{f.key}: an offset needs the key among the variables or in the base")
        if not (f.offset or f.scale) and f.key in var_keys:
            fail(path, f"uncertain.{f.key}: a decision variable can only be scattered by an offset or a scale")
    rb = section(path, tree, "robust", ("draws", "seed", "statistic", *robustness.POSTERIOR_KEYS))
    statistic = rb.get("statistic", "worst")
    if statistic not in STATISTICS:
        fail(path, f"robust.statistic: expected one of {', '.join(STATISTICS)}, got {statistic!r}")
    twins, post_file = robustness.parse_posterior(path, rb, "robust", base, fixed,
                                                  var_keys | {f.key for f in uncertain})
    draws = robustness.paired_draws(path, rb, "robust", twins, 3 if uncertain else 1)
    robust_seed = positive_int(path, rb, "robust", "seed", 1, 0)
    cmp = tree.get("compare", {})
    if not isinstance(cmp, dict) or not all(isinstance(v, dict) for v in cmp.values()):
        fail(path, "[compare] must be a table of named settings, e.g. BC = {}")
    if OPTIMUM in cmp:
        fail(path, f"compare.{OPTIMUM}: that name is the search's result")
    from twin.workflows.runs.factors import _check
    for name, ov in cmp.items():
        for k, v in ov.items():
            _check(path, f"compare.{name}", k, v)
    trials = option_int("--trials", trials) or positive_int(path, tree, "top level", "trials", 192)
    batch = option_int("--batch", batch) or positive_int(path, tree, "top level", "batch", 16)
    name = str(tree.get("name", path.stem))
    return OptimizeSpec(name, str(tree.get("title", name)), str(tree.get("description", "")), path, base, fixed,
                        points, mode, None if bound is None else float(bound), trials, batch, sampler,
                        positive_int(path, tree, "top level", "seed", 1, 0), variables, uncertain, draws,
                        robust_seed, {k: dict(v) for k, v in cmp.items()}, objective,
                        positive_int(path, tree, "top level", "per_point_trials", 48),
                        robustness.parse(path, tree, base, fixed, var_keys) if with_robustness else None, statistic,
                        twins, post_file)


# --- evaluating settings ------------------------------------------------------------------
@dataclass
class Evaluation:
    """One setting at every point (and draw): per-point worst values and the overall worst case."""
    settings: dict[str, Any]
    runs: list[Run]
    rows: list[dict[str, str]] = field(default_factory=list)
    objective: str = "j_max"
    statistic: str = "worst"

    def per_point(self, end_time_s: float) -> dict[str, tuple[float, float]]:
        """Point -> (objective, t_start) over its draws, the worst or the 90th percentile
        (``statistic``); nan where a run failed."""
        out: dict[str, list[tuple[float, float]]] = {}
        for run, row in zip(self.runs, self.rows):
            out.setdefault(run.point, []).append(run_values(row, end_time_s, self.objective))
        if self.statistic == "p90":
            import numpy as np
            return {p: (float(np.percentile([v[0] for v in vs], 90)), float(np.percentile([v[1] for v in vs], 90)))
                    for p, vs in out.items()}
        return {p: (max(v[0] for v in vs), max(v[1] for v in vs)) for p, vs in out.items()}

    def worst(self, end_time_s: float) -> tuple[float, float]:
        pp = self.per_point(end_time_s).values()
        return max(v[0] for v in pp), max(v[1] for v in pp)

    def error(self) -> str:
        bad = [f"{run.point}: {row['error']}" for run, row in zip(self.runs, self.rows) if row["status"] == "error"]
        return "; ".join(bad[:3]) + (f" (+{len(bad) - 3} more)" if len(bad) > 3 else "")

    def worst_point(self, end_time_s: float) -> str:
        pp = self.per_point(end_time_s)
        return max(pp, key=lambda p: pp[p][0])

    def no_start(self) -> dict[str, int]:
        """Point -> how many of its runs (draws) did not start, for the points where one did not."""
        out: dict[str, int] = {}
        for run, row in zip(self.runs, self.rows):
            if row["status"] == "not_started":
                out[run.point] = out.get(run.point, 0) + 1
        return out

    def draws_per_point(self) -> int:
        return max(1, len(self.runs) // max(1, len({r.point for r in self.runs})))


def run_values(row: dict[str, str], end_time_s: float, objective: str = "j_max") -> tuple[float, float]:
    """(objective, t_start) of a results row; t_start censored at end_time_s − t0 when not started."""
    from twin.workflows.runs.table import output_value
    return output_value(row, objective, end_time_s)[0], output_value(row, "t_start", end_time_s)[0]


def settings_runs(spec: OptimizeSpec, label: str, value: Any, settings: dict[str, Any], start: int) -> list[Run]:
    runs = []
    draws = spec.draw_values()
    # what an offset or a scale acts on: the setting's own value, else the base's (a data value resolved once)
    nominal = {f.key: settings[f.key] if f.key in settings else spec.base.nominal(f.key)
               for f in spec.uncertain if f.offset or f.scale}
    for point in spec.points:
        for draw, twin in zip(draws, spec.twins()):
            varied = {**twin, **settings}          # a twin's parameters are never settings (load_spec)
            for f in spec.uncertain:
                varied[f.key] = f.applied(draw[f.key], nominal.get(f.key))
            varied[POINT_KEY] = point
            runs.append(make_run(start + len(runs), label, "settings", value, point, spec.base, varied, spec.fixed))
    return runs


class Evaluator:
    """Runs settings through the study executor, keeping one results table and a cache by scenario hash."""

    def __init__(self, spec: OptimizeSpec, out: Path, workers, scheduler, resume: bool, evaluator: str | None,
                 progress: TextIO | None, bar: Progress):
        self.spec, self.table, self.workers, self.scheduler = spec, out / TABLE, workers, scheduler
        self.evaluator, self.progress, self.bar = evaluator, progress, bar
        self.runs: list[Run] = []
        # --resume: every finished row of the table, whichever trial or comparison it belongs to
        self.done = finished_cells(read_table(self.table)) if resume and self.table.is_file() else {}
        if resume:
            print(f"resume: {len(self.done)} finished runs in {self.table}", file=progress or sys.stderr)
        self.executed = 0

    def evaluate(self, items: list[tuple[str, Any, dict[str, Any]]]) -> list[Evaluation]:
        """(study label, value, settings) each -> its Evaluation, all run together."""
        evals = []
        for label, value, settings in items:
            runs = settings_runs(self.spec, label, value, settings, len(self.runs))
            self.runs += runs
            evals.append(Evaluation(settings, runs, objective=self.spec.objective, statistic=self.spec.statistic))
        rows, executed, _ = execute_runs(self.runs, self.table, workers=self.workers, scheduler=self.scheduler,
                                         progress=self.progress, evaluator=self.evaluator, done=self.done,
                                         bar=self.bar)
        self.executed += executed
        # the bar counts these runs: the executor advanced it per scenario simulated; a run whose
        # scenario had already run (a seed, the optimum, a repeated setting) counts here
        for _ in range(sum(len(e.runs) for e in evals) - executed):
            self.bar.update()
        for e in evals:
            e.rows = [rows[r.index] for r in e.runs]
        return evals


# --- the search ---------------------------------------------------------------------------
# --- the command ----------------------------------------------------------------------------
@dataclass
class OptimizeSummary:
    out: Path
    trials: int
    new_trials: int
    executed: int
    best: dict[str, Any] | None
    best_values: tuple[float, float] | None
    wall_s: float
    report: Path
    objective: str = "j_max"
    per_point_report: Path | None = None
    robustness_executed: int = 0           # the [robustness] table's runs
    per_point_executed: int = 0            # --per-point: the points' searches, the map's validation
    unreached: list[str] = field(default_factory=list)     # seeded settings the budget did not reach
    spreads: dict | None = None            # robustness.SettingSpread per setting, or None
    no_start: list[str] = field(default_factory=list)      # points where the optimum did not start

    @property
    def runs(self) -> int:
        """Every run this command simulated."""
        return self.executed + self.robustness_executed + self.per_point_executed

    def text(self) -> str:
        if self.best is None:
            best = "no feasible trial"
        else:
            t = f"no start at {', '.join(self.no_start)}" if self.no_start else f"{self.best_values[1]:.3f} s"
            best = f"optimum: worst {self.objective} {self.best_values[0]:.4g}, worst t_start {t}"
        parts = [f"{self.executed} search and comparison"]
        if self.robustness_executed:
            parts.append(f"{self.robustness_executed} robustness")
        if self.per_point_executed:
            parts.append(f"{self.per_point_executed} per point")
        seeds = (f"; seeded {', '.join(self.unreached)} not reached: --trials {self.trials} is fewer than the seeds"
                 if self.unreached else "")
        return (f"{self.trials} trials ({self.new_trials} now{seeds}), {self.runs} runs simulated"
                + (f" ({', '.join(parts)})" if len(parts) > 1 else "")
                + f", {self.wall_s:.1f} s wall; {best}\nfolder  {self.out}\nreport  {self.report}"
                + (f"\nmap     {self.per_point_report}" if self.per_point_report else ""))


def default_out(spec_path: str | Path, overrides: dict | None = None) -> Path:
    """results/optimize/<file name>, with a short hash of the --set overrides when there are any."""
    from twin.outdir import results_name
    return Path("results") / "optimize" / results_name(Path(spec_path).stem, overrides)


def search_files() -> tuple[str, ...]:
    """What one search writes into its folder (the single search's, and each point's under per_point/)."""
    from .report import FIG           # (the report module imports matplotlib: only when needed)
    return TABLE, STORAGE, TRIALS_TABLE, COMPARE_TABLE, BEST_SCENARIO, "report.md", "report.html", FIG


def planned_files(spec: OptimizeSpec, per_point: bool) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Every file the command writes (subfolders included) and the subfolders it claims as results
    folders of their own, known before any run: a user's file or folder in their way is refused
    up front (twin/outdir.claim), not after the search."""
    names, subfolders = list(search_files()), []
    if spec.robustness is not None:
        names.append(f"{robustness.FOLDER}/{TABLE}")
        subfolders.append(robustness.FOLDER)
    if per_point:
        names += [*per_point_names, f"{per_point_folder}/{TABLE}"]
        subfolders.append(per_point_folder)
        if spec.robustness is not None:       # the map over the robustness draws
            names.append(f"{per_point_folder}/{robustness.FOLDER}/{TABLE}")
            subfolders.append(f"{per_point_folder}/{robustness.FOLDER}")
        for p in spec.points:
            names += [f"{per_point_folder}/{p}/{f}" for f in search_files()]
            subfolders.append(f"{per_point_folder}/{p}")
    return tuple(names), tuple(subfolders)


def run_optimize(path: str | Path, out: str | Path | None = None, workers: int | None = None,
                 scheduler: str | None = None, resume: bool = False, overrides: dict[str, Any] | None = None,
                 trials: int | None = None, batch: int | None = None, storage: str | None = None,
                 evaluator: str | None = None, progress: TextIO | None = None,
                 force: bool = False, per_point: bool = False) -> OptimizeSummary:
    """Search, compare with the [compare] settings, and write the folder; with ``per_point`` then
    also the ECU map by condition point (per_point.py)."""
    t_wall = time.perf_counter()
    if workers is not None and workers < 1:
        raise HevtwinError(f"--workers must be at least 1, got {workers}")
    if per_point and storage is not None:
        raise HevtwinError("optimize --per-point runs its searches in its own folder: it does not take --storage")
    spec = load_spec(path, overrides, trials, batch)
    names, subfolders = planned_files(spec, per_point)
    out = outdir.claim(out if out is not None else default_out(path, overrides), force=force, names=names,
                       subfolders=subfolders)
    with folder_locked(out, progress):        # one search per output folder (--storage: one folder per worker)
        summary = _search(spec, out, workers, scheduler, resume, storage, evaluator, progress, t_wall)
        if per_point:
            summary.per_point_report = run_per_point(spec, out, summary, spec.per_point_trials, workers, scheduler,
                                                     resume, evaluator, progress, _search, Evaluator)
            summary.wall_s = time.perf_counter() - t_wall
        return summary


def _search(spec: OptimizeSpec, out: Path, workers, scheduler, resume: bool, storage: str | None,
            evaluator: str | None, progress: TextIO | None, t_wall: float) -> OptimizeSummary:
    from .report import write_outputs
    shared = storage is not None
    if not shared:
        outdir.adopt(out / STORAGE)           # the search's own database (replaced unless --resume)
    storage = storage or f"sqlite:///{(out / STORAGE).resolve()}"
    study = make_study(spec, storage, fresh=not (resume or shared))
    seed(study, spec)
    if resume:
        n = _requeue_interrupted(study)
        if n:
            print(f"resume: {n} interrupted trials proposed again", file=progress or sys.stderr)
    todo = max(spec.trials - _finished(study), 0)
    kept = completed(study) if resume else []
    where = f" at {spec.points[0]}" if len(spec.points) == 1 else ""      # a --per-point search
    bar = Progress((len(kept) + todo) * spec.runs_per_trial, progress, label=f"trials' runs{where}")
    ev = Evaluator(spec, out, workers, scheduler, resume, evaluator, progress, bar)
    if kept:                   # the finished trials' rows stay in the table the evaluator rewrites
        ev.evaluate([("trial", t.number, dict(t.params)) for t in kept])
    new = 0
    while (left := spec.trials - _finished(study)) > 0:
        batch_trials = [study.ask({f.key: _distribution(f) for f in spec.variables})
                        for _ in range(min(spec.batch, left))]
        place_in_generation(study, batch_trials)
        evals = ev.evaluate([("trial", t.number, dict(t.params)) for t in batch_trials])
        for t, e in zip(batch_trials, evals):
            tell(study, t, e, spec)
        new += len(batch_trials)
    best = choose_optimum(study, spec)
    items = [(name, name, settings) for name, settings in spec.compare.items()]
    if best is not None:
        items.append((OPTIMUM, OPTIMUM, dict(best.params)))
    ev.bar = Progress(len(items) * spec.runs_per_trial, progress, label=f"compared settings' runs{where}")
    refs = dict(zip([i[0] for i in items], ev.evaluate(items)))
    end = float(spec.base["simulation.end_time_s"])
    spreads, rob_runs = None, 0
    if spec.robustness is not None:
        rs = spec.robustness
        rbar = Progress(len(items) * len(spec.points) * rs.draws, progress, label="robustness runs")
        spreads, rob_runs = robustness.evaluate(spec, rs, out, items, Evaluator, workers=workers,
                                                scheduler=scheduler, resume=resume, evaluator=evaluator,
                                                progress=progress, bar=rbar)
    report = write_outputs(out, spec, study, best, refs, spreads)
    seeded = study.user_attrs.get("seeded", [])
    waiting = {t.number for t in study.trials if t.state.name == "WAITING"}
    return OptimizeSummary(out, _finished(study), new, ev.executed, None if best is None else dict(best.params),
                           None if best is None else refs[OPTIMUM].worst(end), time.perf_counter() - t_wall,
                           report, spec.objective, robustness_executed=rob_runs,
                           unreached=[n for i, n in enumerate(seeded) if i in waiting], spreads=spreads,
                           no_start=sorted(refs[OPTIMUM].no_start()) if best is not None else [])
