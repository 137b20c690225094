"""Studies: many runs of one base scenario, a results table, figures and a report.

A study file (TOML) names a base scenario and either one-at-a-time sweeps
or a list of named variants, optionally crossed with start condition points::

    name = "coolant"                      # default: the file name
    title = "Coolant temperature"         # heading in the report
    base = "../baseline.toml"             # relative to this study file
    [fixed]                               # applied to every run (optional)
    "simulation.end_time_s" = 2.0
    [sweep]                               # one factor at a time around the base
    "engine.coolant_temp_C" = [25, 85]

    # or, instead of [sweep]:
    points = ["A", "B", "C"]              # crossed with every variant (or sweep value)
    [[variant]]
    name = "BC"                           # overrides = {} : the base itself
    [[variant]]
    name = "IVCT + ICA"
    overrides = { "engine.ivc_deg" = 150, "engine.initial_crank_angle_deg" = 160 }

A file with ``include = ["a.toml", ...]`` (paths relative to it) runs those
studies into one table and report; its ``[fixed]`` applies to all of them.
Every run is base + overrides, in this order (later wins): the base file,
the study's ``[fixed]``, the including files' ``[fixed]`` and ``--set``, the
factor value or variant, the condition point.

Everything structural is checked before the first run (unknown study or
scenario key, empty value list, missing base scenario: one-line
``ScenarioError``). A value the scenario rejects, a diverged run or any
other failure becomes a row with ``status = "error"`` and its one-line
error; a start that never ignites is a row with ``status = "not_started"``.
Runs with the same resolved scenario (same hash) are simulated once.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from twin.errors import HevtwinError, ScenarioError
from twin.scenario import SCHEMA, Scenario, _flatten, read_toml, validate_key
from twin.workflows.runs.batch import BATCH_FILES, Run, claim_out, execute_runs, folder_locked, make_run
from twin.workflows.runs.executors import default_workers
from twin.workflows.runs.factors import check_top_keys, fail as _fail
from twin.workflows.runs.table import POINT_KEY, TABLE


STUDY_KEYS = ("name", "title", "description", "base", "fixed", "sweep", "variant", "points", "include")
VARIANT_KEYS = ("name", "overrides", "description")


# --- study files ---------------------------------------------------------------
@dataclass
class StudySpec:
    """One study file, validated: what varies, around which base."""
    name: str
    title: str
    description: str
    path: Path
    base_path: Path
    base: Scenario                         # the base file with the study's fixed overrides applied
    fixed: dict[str, Any]                  # every fixed override (study's, then the including files')
    sweep: dict[str, list] = field(default_factory=dict)
    variants: list[tuple[str, dict[str, Any]]] = field(default_factory=list)
    points: list[str] | None = None

    def reference(self, key: str) -> Any:
        """The base value of a swept key (None where the key is absent)."""
        return self.base[key] if key in self.base.values else None


@dataclass
class Study:
    """A study file with its includes resolved: the title and the studies to run."""
    name: str
    title: str
    description: str
    path: Path
    specs: list[StudySpec]


def _names(tree: dict, path: Path) -> tuple[str, str, str]:
    """(name, title, description) of a study file; name defaults to the file name, title to the name."""
    name = str(tree.get("name", path.stem))
    return name, str(tree.get("title", name)), str(tree.get("description", ""))


def _check_key(path: Path, where: str, key: str, value: Any) -> None:
    """The key must be a scenario key; its value is checked per run (a bad one is that run's error)."""
    if key in SCHEMA:
        return
    try:
        validate_key(key, value)          # unknown key, or a data.<component> key that does not exist
    except ScenarioError as exc:
        _fail(path, f"{where}: {exc}")


def _table(path: Path, tree: dict, name: str) -> dict[str, Any]:
    v = tree.get(name, {})
    if not isinstance(v, dict):
        _fail(path, f"'{name}' must be a table of scenario keys")
    return _flatten(v)


def _is_scalar(v: Any) -> bool:
    return isinstance(v, (bool, int, float, str))


def load_study(path: str | Path, overrides: dict[str, Any] | None = None) -> Study:
    """Read and validate a study file (and its includes); nothing runs."""
    path = Path(path)
    tree = read_toml(path, "study")
    specs = _load(path, tree, dict(overrides or {}), stack=())
    names = [s.name for s in specs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        _fail(path, f"study name used twice: {', '.join(dup)} (give each study file its own 'name')")
    return Study(*_names(tree, path), path=path, specs=specs)


def _load(path: Path, tree: dict, outer: dict[str, Any], stack: tuple) -> list[StudySpec]:
    resolved = path.resolve()
    if resolved in stack:
        _fail(path, "includes itself (include cycle)")
    check_top_keys(path, tree, STUDY_KEYS)
    fixed = _table(path, tree, "fixed")
    for key, value in fixed.items():
        _check_key(path, "fixed", key, value)
    merged = {**fixed, **outer}

    if "include" in tree:
        extra = [k for k in ("base", "sweep", "variant", "points") if k in tree]
        if extra:
            _fail(path, f"a file with 'include' only collects studies; '{extra[0]}' belongs in a study file")
        inc = tree["include"]
        if not isinstance(inc, list) or not inc or not all(isinstance(p, str) for p in inc):
            _fail(path, "'include' must be a non-empty list of study file paths")
        specs = []
        for rel in inc:
            sub = path.parent / rel
            if not sub.is_file():
                _fail(path, f"included study file not found: {sub}")
            specs += _load(sub, read_toml(sub, "study"), merged, stack + (resolved,))
        return specs

    # a study file proper
    if "base" not in tree:
        _fail(path, "missing 'base' (the base scenario file, relative to the study file)")
    base_path = Path(os.path.normpath(path.parent / tree["base"]))
    if not base_path.is_file():
        _fail(path, f"base scenario not found: {base_path}")
    try:
        base = Scenario.from_file(base_path).with_overrides(merged)
    except ScenarioError as exc:
        _fail(path, str(exc))
    has_sweep, has_variants = "sweep" in tree, "variant" in tree
    if has_sweep == has_variants:
        _fail(path, "give either [sweep] (one factor at a time) or [[variant]] tables, not "
                    + ("both" if has_sweep else "neither"))
    spec = StudySpec(*_names(tree, path), path=path, base_path=base_path, base=base, fixed=merged)
    if has_sweep:
        spec.sweep = _table(path, tree, "sweep")
        if not spec.sweep:
            _fail(path, "[sweep] is empty")
        for key, values in spec.sweep.items():
            if not isinstance(values, list):
                _fail(path, f"sweep.{key}: expected a list of values, got {values!r}")
            if not values:
                _fail(path, f"sweep.{key}: empty value list")
            if not all(_is_scalar(v) for v in values):
                _fail(path, f"sweep.{key}: values must be numbers, strings or true/false")
            _check_key(path, "sweep", key, values[0])
    else:
        variants = tree["variant"]
        if not isinstance(variants, list) or not variants:
            _fail(path, "[[variant]] must be a non-empty list of tables")
        seen = set()
        for i, v in enumerate(variants):
            if not isinstance(v, dict):
                _fail(path, f"variant {i + 1}: expected a table")
            bad = [k for k in v if k not in VARIANT_KEYS]
            if bad:
                _fail(path, f"variant {i + 1}: unknown key '{bad[0]}' (known: {', '.join(VARIANT_KEYS)})")
            name = v.get("name")
            if not isinstance(name, str) or not name:
                _fail(path, f"variant {i + 1}: missing 'name'")
            if name in seen:
                _fail(path, f"variant name used twice: {name!r}")
            seen.add(name)
            ov = v.get("overrides", {})
            if not isinstance(ov, dict):
                _fail(path, f"variant {name!r}: 'overrides' must be a table of scenario keys")
            ov = _flatten(ov)
            for key, value in ov.items():
                _check_key(path, f"variant {name!r}", key, value)
            spec.variants.append((name, ov))
    if "points" in tree:
        pts = tree["points"]
        if not isinstance(pts, list) or not pts:
            _fail(path, "'points' must be a non-empty list of condition point names")
        for p in pts:
            try:
                validate_key(POINT_KEY, p)
            except ScenarioError as exc:
                _fail(path, f"points: {exc}")
        spec.points = list(pts)
    return [spec]


def expand(study: Study, draws: list[dict[str, float]] | None = None) -> list[Run]:
    """Every run of the study, in a fixed order (study, factor, value, point); with ``draws``
    (posterior draws, twin.calibrated.posterior_draws) the same runs again at each draw, after all
    the nominal ones, with the draw's index in ``Run.draw``. A draw's values go on top of the base
    file and under everything else: the study's [fixed], --set, the swept value and the point win
    (a user's --set of a calibrated key beats the draw)."""
    runs: list[Run] = []
    files: dict[Path, Scenario] = {}
    for draw, values in [(None, None), *enumerate(draws or [])]:
        for spec in study.specs:
            base, fixed = spec.base, spec.fixed
            if values is not None:
                fixed = {**values, **spec.fixed}
                if spec.base_path not in files:
                    files[spec.base_path] = Scenario.from_file(spec.base_path)
                try:
                    base = files[spec.base_path].with_overrides(fixed)
                except ScenarioError as exc:
                    _fail(spec.path, f"posterior draw {draw}: {exc}")
            items = ([(key, v, {key: v}) for key, values_ in spec.sweep.items() for v in values_]
                     + [("variant", name, ov) for name, ov in spec.variants])
            for factor, value, ov in items:
                for point in spec.points or [None]:
                    varied = {**ov, **({POINT_KEY: point} if point else {})}
                    runs.append(make_run(len(runs), spec.name, factor, value, point, base, varied, fixed, draw))
    return runs


# --- running a study ------------------------------------------------------------------
@dataclass
class StudySummary:
    out: Path
    runs: int                 # rows in the table
    executed: int             # simulations run now
    reused: int               # rows taken from the previous table (--resume)
    ok: int
    not_started: int
    errors: int
    wall_s: float
    table: Path
    report: Path | None
    draws: int = 0            # posterior draws per row (--posterior)
    bands: Path | None = None
    validity: Path | None = None

    def text(self) -> str:
        per = f" (each row also at {self.draws} posterior draws)" if self.draws else ""
        return (f"{self.runs} runs{per}: {self.ok} ok, {self.not_started} not started, {self.errors} failed; "
                f"{self.executed} simulated, {self.reused} reused from the previous table; "
                f"{self.wall_s:.1f} s wall\n"
                f"table   {self.table}\n" + (f"bands   {self.bands}\n" if self.bands else "")
                + f"report  {self.report}" + (f"\nvalidity {self.validity}" if self.validity else ""))


def default_out(study_path: str | Path, overrides: dict | None = None) -> Path:
    """results/studies/<file name>, with a short hash of the --set overrides when there are any."""
    from twin.outdir import results_name
    return Path("results") / "studies" / results_name(Path(study_path).stem, overrides)


def run_study(path: str | Path, out: str | Path | None = None, workers: int | None = None,
              scheduler: str | None = None, resume: bool = False, overrides: dict[str, Any] | None = None,
              report: bool = True, progress: TextIO | None = None, force: bool = False,
              posterior: int | None = None, posterior_file: str | Path | None = None,
              validity: bool = False, targets: dict | None = None) -> StudySummary:
    """Validate, expand and execute a study; write the table (as runs finish) and the report.

    The output folder is claimed first (twin/outdir.py: a folder holding files hevtwin did not
    write is refused unless ``force``) and locked for the duration (``.study.lock``, lock.py).
    ``posterior``: also run every row at that many posterior draws (``posterior_file``, default
    scenarios/data/posterior.csv) and write their bands (bands.csv, the report, the figures).
    ``validity``: the validity map (validity.py) against ``targets`` (default: the calibration's)."""
    t_start = time.perf_counter()
    if workers is not None and workers < 1:
        raise HevtwinError(f"--workers must be at least 1, got {workers}")
    if posterior is None and (posterior_file is not None or validity):
        raise HevtwinError(("--posterior-file" if posterior_file is not None else "--validity") + " needs --posterior N")
    draws, sigmas = None, None
    if posterior is not None:                     # checked before any work, like the folder
        from twin.calibrated import POSTERIOR_FILE, posterior_draws
        pfile = Path(posterior_file) if posterior_file is not None else POSTERIOR_FILE
        draws = posterior_draws(posterior, pfile)
    study = load_study(path, overrides)
    if validity:
        from . import validity as vmap
        targets = vmap.calibration_targets() if targets is None else targets
        added = vmap.add_released_values(study, targets)
        sigmas = vmap.draw_sigmas(draws, pfile)
    runs = expand(study, draws)
    from .report import BANDS_TABLE, planned_files
    names = BATCH_FILES + (planned_files(runs) if report else ()) + ((BANDS_TABLE,) if draws else ())
    if validity:
        names += vmap.planned_files(study)
    out = claim_out(out if out is not None else default_out(path, overrides), force, names)
    with folder_locked(out, progress):        # a second study on this folder stops here, one line
        table = out / TABLE
        final, executed, reused = execute_runs(runs, table, workers=workers, scheduler=scheduler, resume=resume,
                                               progress=progress)
        summary = _summarise(study, out, table, final, executed, reused, report, t_start,
                             workers=1 if scheduler else (workers or default_workers()), draws=len(draws or ()))
        if validity:
            summary.validity = vmap.write_validity(out, study, final, targets, sigmas, added,
                                                   workers=1 if scheduler else (workers or default_workers()))
            summary.wall_s = time.perf_counter() - t_start
        return summary


def _summarise(study: Study, out: Path, table: Path, final: list[dict[str, str]], executed: int, reused: int,
               report: bool, t_start: float, workers: int = 1, draws: int = 0) -> StudySummary:
    report_path = bands_path = None
    if draws:
        from .report import write_bands_table
        bands_path = write_bands_table(out, final)
    if report:
        from .report import write_report
        report_path = write_report(out, study, final, workers=workers)
    status = [r["status"] for r in final]
    return StudySummary(out=out, runs=len(final), executed=executed, reused=reused, ok=status.count("ok"),
                        not_started=status.count("not_started"), errors=status.count("error"),
                        wall_s=time.perf_counter() - t_start, table=table, report=report_path, draws=draws,
                        bands=bands_path)
