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

import csv
import json
import os
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from twin import outdir
from twin.errors import HevtwinError, ScenarioError
from twin.scenario import SCHEMA, Scenario, _flatten, read_toml, validate_key

from .lock import FolderLock

STUDY_KEYS = ("name", "title", "description", "base", "fixed", "sweep", "variant", "points", "include")
VARIANT_KEYS = ("name", "overrides", "description")
POINT_KEY = "operating_point.name"

# --- the results table -------------------------------------------------------
KEY_COLUMNS = ["run", "study", "factor", "value", "point", "overrides"]
METRIC_COLUMNS = ["j_max", "t_start", "t0", "tf", "t_release", "j_rms", "a_v_initial", "a_v_min_window",
                  "jerk_filter_Hz", "sim_time_s"]
TIMING_COLUMNS = ["wall_s", "sim_wall_s", "real_time_factor"]     # differ between reruns
RESULT_COLUMNS = ["status", "message", "error", *METRIC_COLUMNS, "metrics_other", "scenario_hash",
                  *TIMING_COLUMNS]
COLUMNS = KEY_COLUMNS + RESULT_COLUMNS
TABLE = "results.csv"
_NAMED_METRICS = set(METRIC_COLUMNS) | {"status", "message", "scenario_hash", "wall_s", "real_time_factor"}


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


def _fail(path: Path, msg: str):
    raise ScenarioError(f"{path}: {msg}")


def check_top_keys(path: Path, tree: dict, known: tuple[str, ...], what: str = "study") -> None:
    """No unknown top-level key; name, title, description and base are strings."""
    unknown = [k for k in tree if k not in known]
    if unknown:
        _fail(path, f"unknown {what} key '{unknown[0]}' (known: {', '.join(known)})")
    for k in ("name", "title", "description", "base"):
        if k in tree and not isinstance(tree[k], str):
            _fail(path, f"'{k}' must be a string")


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


# --- runs ------------------------------------------------------------------------
@dataclass
class Run:
    index: int
    study: str
    factor: str               # the swept key, or "variant"
    value: Any                # the swept value, or the variant name
    point: str | None
    overrides: dict[str, Any]  # everything applied on top of the base file
    tree: dict | None         # the resolved scenario (None if a value was rejected)
    hash: str                 # resolved scenario hash ("" if rejected)
    error: str = ""           # why the scenario was rejected

    def key_cells(self) -> dict[str, str]:
        return {"run": str(self.index), "study": self.study, "factor": self.factor,
                "value": json.dumps(self.value, ensure_ascii=False), "point": self.point or "",
                "overrides": json.dumps(self.overrides, ensure_ascii=False)}


def make_run(index: int, study: str, factor: str, value: Any, point: str | None, base: Scenario,
             varied: dict[str, Any], fixed: dict[str, Any] | None = None) -> Run:
    """One run: ``base`` with ``varied`` applied (a value the scenario rejects is the run's error).

    ``fixed`` is what the base already carries on top of its file; the row's ``overrides`` column
    shows ``fixed`` then ``varied``.
    """
    from .executors import one_line
    try:
        sc = base.with_overrides(varied)
        tree, h, err = sc.to_tree(), sc.hash(), ""
    except ScenarioError as exc:
        tree, h, err = None, "", one_line(exc)
    return Run(index, study, factor, value, point, {**(fixed or {}), **varied}, tree, h, err)


def expand(study: Study) -> list[Run]:
    """Every run of the study, in a fixed order (study, factor, value, point)."""
    runs: list[Run] = []
    for spec in study.specs:
        items = ([(key, v, {key: v}) for key, values in spec.sweep.items() for v in values]
                 + [("variant", name, ov) for name, ov in spec.variants])
        for factor, value, ov in items:
            for point in spec.points or [None]:
                varied = {**ov, **({POINT_KEY: point} if point else {})}
                runs.append(make_run(len(runs), spec.name, factor, value, point, spec.base, varied, spec.fixed))
    return runs


# --- table I/O ---------------------------------------------------------------------
def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)            # shortest round-trip form: bit-identical on reading back
    if isinstance(v, (dict, list)):
        return json.dumps(v, sort_keys=True, ensure_ascii=False)
    return str(v)


def result_cells(outcome: dict) -> dict[str, str]:
    """The result columns of a row from a worker outcome (see executors.run_tree)."""
    m = outcome.get("metrics")
    cells = {c: "" for c in RESULT_COLUMNS}
    cells["wall_s"] = _cell(outcome.get("wall_s"))
    if m is None:
        cells["status"] = "error"
        cells["error"] = outcome.get("error") or "unknown error"
        return cells
    cells["status"] = str(m.get("status", ""))
    cells["message"] = " ".join(str(m.get("message") or "").split())
    for c in METRIC_COLUMNS:
        cells[c] = _cell(m.get(c))
    cells["metrics_other"] = _cell({k: v for k, v in m.items() if k not in _NAMED_METRICS})
    cells["scenario_hash"] = _cell(m.get("scenario_hash"))
    cells["sim_wall_s"] = _cell(m.get("wall_s"))
    cells["real_time_factor"] = _cell(m.get("real_time_factor"))
    return cells


_STATUSES = ("ok", "not_started", "error")
_HASH_CHARS = set("0123456789abcdef")


def _row_problem(fields: list[str]) -> str | None:
    """Why one parsed line is not a complete row of this table (None: it is)."""
    if len(fields) != len(COLUMNS):
        return f"{len(fields)} of {len(COLUMNS)} fields"
    r = dict(zip(COLUMNS, fields))
    if not r["run"].isdigit():
        return f"run {r['run'][:20]!r}"
    if r["status"] not in _STATUSES:
        return f"status {r['status'][:20]!r}"
    h = r["scenario_hash"]
    if (h or r["status"] != "error") and not (len(h) == 16 and set(h) <= _HASH_CHARS):
        return f"scenario_hash {h[:20]!r}"
    try:
        for c in ("value", "overrides") + (("metrics_other",) if r["metrics_other"] else ()):
            json.loads(r[c])
        for c in METRIC_COLUMNS + TIMING_COLUMNS:
            if r[c]:
                float(r[c])
    except ValueError:
        return f"column {c} unreadable"
    return None


def scan_table(path: Path) -> tuple[list[dict[str, str]], list[str]]:
    """(complete rows, damaged lines) of a results table.

    A row is complete when its line ends with a newline, has every column and
    its cells read back (run index, status, hash, numbers, JSON); anything
    else (a run cut off by a crash mid-write, a truncated or garbled file) is
    a damaged line, described as ``"line N: why"``. A header of another
    version is an error (the rows cannot be reused).
    """
    text = path.read_bytes().decode("utf-8", errors="replace")
    lines = text.split("\n")                 # the last item: what follows the last newline
    tail = lines.pop()
    header = next(csv.reader([lines[0]]), []) if lines else COLUMNS
    damaged = []
    if header != COLUMNS:
        if header and all(h.isidentifier() and h.islower() for h in header):
            raise HevtwinError(f"{path}: its columns are not this version's; run the study again without --resume")
        damaged.append("line 1: header damaged")          # the rows are still read by position
    rows = []
    for n, line in enumerate(lines[1:], start=2):
        if not line:
            continue
        try:
            fields = next(csv.reader([line]))
        except csv.Error:
            fields = []
        why = _row_problem(fields)
        if why:
            damaged.append(f"line {n}: {why}")
        else:
            rows.append(dict(zip(COLUMNS, fields)))
    if tail:
        damaged.append(f"line {len(lines) + 1}: cut off (no end of line)")
    if not lines and not tail:
        damaged.append("empty file")
    return rows, damaged


def read_table(path: Path) -> list[dict[str, str]]:
    """The complete rows of a results table (damaged lines, e.g. a half-written last one, are skipped;
    :func:`scan_table` says which)."""
    return scan_table(path)[0]


def damage_note(path: Path, damaged: list[str]) -> str:
    """One line on the damaged part of a table kept aside in ``<table>.damaged``."""
    shown = "; ".join(damaged[:3]) + (f"; ... {len(damaged) - 3} more" if len(damaged) > 3 else "")
    return (f"resume: {path} has {len(damaged)} damaged line{'s' if len(damaged) != 1 else ''} ({shown}); "
            f"the original is kept as {path.name}.damaged and their runs are run again")


FSYNC_EVERY_S = 1.0


class TableWriter:
    """Appends rows as they come (flushed per row, fsync'd at most every FSYNC_EVERY_S); rewrites
    the file sorted at the end."""

    def __init__(self, path: Path, rows: list[dict[str, str]]):
        self.path = path
        self._write_all(rows)
        self._fh = path.open("a", newline="", encoding="utf-8")
        self._w = csv.DictWriter(self._fh, COLUMNS, lineterminator="\n")
        self._synced = time.monotonic()

    def _write_all(self, rows):
        with outdir.replacing(self.path) as tmp, tmp.open("w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, COLUMNS, lineterminator="\n")
            w.writeheader()
            w.writerows(sorted(rows, key=lambda r: int(r["run"])))

    def append(self, row: dict[str, str]) -> None:
        self._w.writerow(row)
        self._fh.flush()                   # a crash of this process loses no finished row
        now = time.monotonic()
        if now - self._synced >= FSYNC_EVERY_S:   # on disk (power loss) at most a second later
            os.fsync(self._fh.fileno())
            self._synced = now

    def close(self, rows: list[dict[str, str]] | None = None) -> None:
        self._fh.close()
        if rows is not None:
            self._write_all(rows)


# --- progress -----------------------------------------------------------------------
def _hms(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


class Progress:
    """`[#####.....] 12/40 30% 0:05 elapsed, ETA 0:12` on stderr.

    Redrawn in place when the stream is a terminal; otherwise one line per
    10 % of the runs (logs stay short).
    """

    def __init__(self, total: int, stream: TextIO | None = None, label: str = "runs"):
        self.total, self.done, self.errors, self.label = total, 0, 0, label
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self._decile = 0

    def line(self) -> str:
        el = time.perf_counter() - self.t0
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(24 * frac)
        eta = _hms(el / self.done * (self.total - self.done)) if self.done else "?"
        err = f", {self.errors} failed" if self.errors else ""
        return (f"[{bar:<24}] {self.done}/{self.total} {self.label} {100 * frac:3.0f}%  "
                f"{_hms(el)} elapsed, ETA {eta}{err}")

    def update(self, failed: bool = False) -> None:
        self.done += 1
        self.errors += bool(failed)
        if self.tty:
            self.stream.write("\r" + self.line() + "\x1b[K")
            if self.done == self.total:
                self.stream.write("\n")
        else:
            decile = int(10 * self.done / self.total) if self.total else 10
            if decile > self._decile or self.done == self.total:
                self._decile = decile
                self.stream.write(self.line() + "\n")
        self.stream.flush()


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

    def text(self) -> str:
        return (f"{self.runs} runs: {self.ok} ok, {self.not_started} not started, {self.errors} failed; "
                f"{self.executed} simulated, {self.reused} reused from the previous table; "
                f"{self.wall_s:.1f} s wall\n"
                f"table   {self.table}\nreport  {self.report}")


def finished_cells(rows: list[dict[str, str]]) -> dict[str, dict[str, str]]:
    """Result cells of the rows that need no rerun (status ok or not_started), by scenario hash."""
    return {r["scenario_hash"]: {c: r[c] for c in RESULT_COLUMNS}
            for r in rows if r["scenario_hash"] and r["status"] in ("ok", "not_started")}


def execute_runs(runs: list[Run], table: Path, workers: int | None = None, scheduler: str | None = None,
                 resume: bool = False, progress: TextIO | None = None, evaluator: str | None = None,
                 done: dict[str, dict[str, str]] | None = None, bar: Progress | None = None,
                 ) -> tuple[list[dict[str, str]], int, int]:
    """Execute runs into the results table ``table``; ``(rows in run order, simulated, reused)``.

    The table is rewritten with the rows known at the start, then appended (and flushed) per
    finished run, and rewritten sorted at the end; an interruption leaves every finished row.
    ``resume``: the table's ok / not_started rows whose hash belongs to a run are reused, the
    rest (failed rows included) run again. ``done`` (scenario hash -> result cells) is a cache
    the caller keeps across calls: read, and updated with every outcome (failed ones too).
    ``evaluator``: "module:function" run instead of the twin on each resolved scenario (see
    executors.run_tree). ``bar``: a progress bar to advance (default: a new one over these runs).
    """
    from . import executors
    done = {} if done is None else done
    log = sys.stderr if progress is None else progress
    previous: list[dict[str, str]] = []
    if resume and table.is_file():
        previous, damaged = scan_table(table)
        if damaged:                             # keep the original before the table is rewritten
            outdir.copy_aside(table, table.with_name(table.name + ".damaged"))
            print(damage_note(table, damaged), file=log)
    from_table = finished_cells(previous)
    known = {**from_table, **done}

    by_hash: dict[str, list[Run]] = {}
    rows: dict[int, dict[str, str]] = {}
    for run in runs:
        if not run.hash:
            rows[run.index] = {**run.key_cells(), **{c: "" for c in RESULT_COLUMNS},
                               "status": "error", "error": run.error}
        elif run.hash in known:
            rows[run.index] = {**run.key_cells(), **known[run.hash]}
        else:
            by_hash.setdefault(run.hash, []).append(run)
    reused = sum(1 for r in runs if r.hash in from_table and r.hash not in done)
    wanted = {r.hash for r in runs}
    if resume:
        stale = sum(1 for r in previous if r["scenario_hash"] not in wanted)
        print(f"resume: {reused} of {len(runs)} runs already in {table}"
              + (f"; {stale} old rows match no run of this study and are dropped" if stale else ""),
              file=log)
    done.update({h: cells for h, cells in from_table.items() if h in wanted})

    writer = TableWriter(table, list(rows.values()))
    bar = Progress(len(by_hash), progress) if bar is None else bar
    executed = 0

    def on_done(h: str, outcome: dict) -> None:
        nonlocal executed
        executed += 1
        cells = {**result_cells(outcome), "scenario_hash": h}       # failed runs keep their scenario's hash
        done[h] = cells
        for run in by_hash[h]:
            rows[run.index] = {**run.key_cells(), **cells}
            writer.append(rows[run.index])
        bar.update(failed=cells["status"] == "error")

    tasks = [(h, rs[0].tree) for h, rs in by_hash.items()]      # in run order (dicts keep insertion order)
    try:
        executors.execute(tasks, on_done, workers=workers, scheduler=scheduler, evaluator=evaluator)
    except BaseException:
        writer.close()            # what finished stays in the table; --resume picks up from there
        raise
    final = [rows[i] for i in sorted(rows)]
    writer.close(final)
    return final, executed, reused


#: what a study's folder holds (checked against files hevtwin did not write before any run)
STUDY_FILES = (TABLE, "report.md", "report.html", "versions.json")


def claim_out(out: str | Path, force: bool = False, names=STUDY_FILES) -> Path:
    """The output folder of a batch command, claimed before any run (twin/outdir.claim)."""
    return outdir.claim(out, force=force, names=names)


@contextmanager
def folder_locked(out: Path, progress: TextIO | None = None):
    """Hold the output folder's lock (``.study.lock``, lock.py) for the block: a second study,
    sensitivity run or search on the same folder stops with one line; a stale lock is taken over."""
    lock = FolderLock(out).acquire()
    try:
        if lock.taken_over is not None:
            print(f"study: took over the stale lock of PID {lock.taken_over} (that study is gone)",
                  file=sys.stderr if progress is None else progress)
        yield lock
    finally:
        lock.release()


def default_out(study_path: str | Path) -> Path:
    return Path("results") / "studies" / Path(study_path).stem


def run_study(path: str | Path, out: str | Path | None = None, workers: int | None = None,
              scheduler: str | None = None, resume: bool = False, overrides: dict[str, Any] | None = None,
              report: bool = True, progress: TextIO | None = None, force: bool = False) -> StudySummary:
    """Validate, expand and execute a study; write the table (as runs finish) and the report.

    The output folder is claimed first (twin/outdir.py: a folder holding files hevtwin did not
    write is refused unless ``force``) and locked for the duration (``.study.lock``, lock.py)."""
    t_start = time.perf_counter()
    if workers is not None and workers < 1:
        raise HevtwinError(f"--workers must be at least 1, got {workers}")
    study = load_study(path, overrides)
    runs = expand(study)
    out = claim_out(out if out is not None else default_out(path), force)
    with folder_locked(out, progress):        # a second study on this folder stops here, one line
        table = out / TABLE
        final, executed, reused = execute_runs(runs, table, workers=workers, scheduler=scheduler, resume=resume,
                                               progress=progress)
        return _summarise(study, out, table, final, executed, reused, report, t_start,
                          workers=1 if scheduler else (workers or _default_workers()))


def _default_workers() -> int:
    from .executors import default_workers
    return default_workers()


def _summarise(study: Study, out: Path, table: Path, final: list[dict[str, str]], executed: int, reused: int,
               report: bool, t_start: float, workers: int = 1) -> StudySummary:
    report_path = None
    if report:
        from .report import write_report
        report_path = write_report(out, study, final, workers=workers)
    status = [r["status"] for r in final]
    return StudySummary(out=out, runs=len(final), executed=executed, reused=reused, ok=status.count("ok"),
                        not_started=status.count("not_started"), errors=status.count("error"),
                        wall_s=time.perf_counter() - t_start, table=table, report=report_path)
