"""Executing a batch of runs into a results table: one row per run, equal scenarios simulated
once, reuse of finished rows (--resume), the output folder claimed and locked.

Used by ``hevtwin study``, ``hevtwin sensitivity`` and ``hevtwin optimize`` (each expands its
own runs, then calls :func:`execute_runs`)."""
from __future__ import annotations

import json
import sys
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from twin import outdir
from twin.errors import ScenarioError
from twin.scenario import Scenario

from .lock import FolderLock
from .progress import Progress
from .table import DRAW_KEY, RESULT_COLUMNS, TABLE, TableWriter, columns, damage_note, result_cells, scan_table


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
    draw: int | None = None   # the posterior draw's index (hevtwin study --posterior), None: nominal

    def key_cells(self, draws: bool = False) -> dict[str, str]:
        """The key columns; ``draws``: with the draw column (table.DRAW_COLUMNS)."""
        cells = {"run": str(self.index), "study": self.study, "factor": self.factor,
                 "value": json.dumps(self.value, ensure_ascii=False), "point": self.point or "",
                 "overrides": json.dumps(self.overrides, ensure_ascii=False)}
        if draws:
            cells[DRAW_KEY] = "" if self.draw is None else str(self.draw)
        return cells


def make_run(index: int, study: str, factor: str, value: Any, point: str | None, base: Scenario,
             varied: dict[str, Any], fixed: dict[str, Any] | None = None, draw: int | None = None) -> Run:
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
    return Run(index, study, factor, value, point, {**(fixed or {}), **varied}, tree, h, err, draw)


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
    Runs of posterior draws (``Run.draw``) are rows like any other; the table then has the draw
    column (table.DRAW_COLUMNS).
    """
    from . import executors
    done = {} if done is None else done
    log = sys.stderr if progress is None else progress
    draws = any(r.draw is not None for r in runs)
    previous: list[dict[str, str]] = []
    if resume and table.is_file():
        previous, damaged = scan_table(table, columns(draws))
        if damaged:                             # keep the original before the table is rewritten
            outdir.copy_aside(table, table.with_name(table.name + ".damaged"))
            print(damage_note(table, damaged), file=log)
    from_table = finished_cells(previous)
    known = {**from_table, **done}

    by_hash: dict[str, list[Run]] = {}
    rows: dict[int, dict[str, str]] = {}
    for run in runs:
        if not run.hash:
            rows[run.index] = {**run.key_cells(draws), **{c: "" for c in RESULT_COLUMNS},
                               "status": "error", "error": run.error}
        elif run.hash in known:
            rows[run.index] = {**run.key_cells(draws), **known[run.hash]}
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

    writer = TableWriter(table, list(rows.values()), columns(draws))
    bar = Progress(len(by_hash), progress) if bar is None else bar
    executed = 0

    def on_done(h: str, outcome: dict) -> None:
        nonlocal executed
        executed += 1
        cells = {**result_cells(outcome), "scenario_hash": h}       # failed runs keep their scenario's hash
        done[h] = cells
        for run in by_hash[h]:
            rows[run.index] = {**run.key_cells(draws), **cells}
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
BATCH_FILES = (TABLE, "report.md", "report.html", "versions.json")


def claim_out(out: str | Path, force: bool = False, names=BATCH_FILES) -> Path:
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
