"""The results table of a batch of runs: its columns, one row's cells, reading it back with a
damage scan (a half-written last line, a garbled row), and the writer that appends a row per
finished run (twin/outdir.py: a file hevtwin wrote, replaced atomically)."""
from __future__ import annotations

import csv
import json
import math
import os
import time
from pathlib import Path
from typing import Any

from twin import outdir
from twin.errors import HevtwinError

POINT_KEY = "operating_point.name"

# --- the results table -------------------------------------------------------
KEY_COLUMNS = ["run", "study", "factor", "value", "point", "overrides"]
METRIC_COLUMNS = ["j_max", "t_start", "t0", "tf", "t_release", "j_rms", "a_v_initial", "a_v_min_window",
                  "jerk_filter_Hz", "sim_time_s", "a_w_rms", "mtvv", "vdv", "crest_factor", "a_pp"]
#: the largest |jerk| of each phase of the start (twin/jerk_events.py; the causes are in metrics_other)
PHASE_COLUMNS = {"j_release": "release", "j_breakaway": "break-away and first compression",
                 "j_runup": "run-up to ignition", "j_ignition": "ignition and after"}
METRIC_COLUMNS += [*PHASE_COLUMNS, "j_max_phase", "j_max_at_s"]
TIMING_COLUMNS = ["wall_s", "sim_wall_s", "real_time_factor"]     # differ between reruns
#: the numbers a run reports beside its columns (in metrics_other): what an output may also name
OTHER_METRICS = ["tds_twist_peak_deg", "tds_stop_margin_deg", "ti_torque_ptp_Nm", "engine_accel_at_ignition_rad_s2"]
OUTPUTS = [m for m in METRIC_COLUMNS if m not in ("jerk_filter_Hz", "sim_time_s", "j_max_phase")] + OTHER_METRICS
RESULT_COLUMNS = ["status", "message", "error", *METRIC_COLUMNS, "metrics_other", "scenario_hash",
                  *TIMING_COLUMNS]
COLUMNS = KEY_COLUMNS + RESULT_COLUMNS
TABLE = "results.csv"
#: a batch run at posterior draws (hevtwin study --posterior) has a ``draw`` column after ``point``:
#: the draw's index, "" on the nominal rows; a batch without draws keeps COLUMNS
DRAW_KEY = "draw"
DRAW_COLUMNS = KEY_COLUMNS[:5] + [DRAW_KEY] + KEY_COLUMNS[5:] + RESULT_COLUMNS


def columns(draws: bool) -> list[str]:
    """The table's columns, with or without the draw column."""
    return DRAW_COLUMNS if draws else COLUMNS
_NAMED_METRICS = set(METRIC_COLUMNS) | {"status", "message", "scenario_hash", "wall_s", "real_time_factor"}


def cell(v: Any) -> str:
    """A value as a table cell (floats in their shortest round-trip form)."""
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
    cells["wall_s"] = cell(outcome.get("wall_s"))
    if m is None:
        cells["status"] = "error"
        cells["error"] = outcome.get("error") or "unknown error"
        return cells
    cells["status"] = str(m.get("status", ""))
    cells["message"] = " ".join(str(m.get("message") or "").split())
    phases = {p["phase"]: p for p in m.get("jerk_phases") or ()}
    flat = {c: phases[name]["j_max"] for c, name in PHASE_COLUMNS.items() if name in phases}
    if m.get("j_max_phase") in phases:
        flat["j_max_at_s"] = phases[m["j_max_phase"]]["t_s"]
    for c in METRIC_COLUMNS:
        cells[c] = cell(flat[c] if c in flat else m.get(c))
    cells["metrics_other"] = cell({k: v for k, v in m.items() if k not in _NAMED_METRICS})
    cells["scenario_hash"] = cell(m.get("scenario_hash"))
    cells["sim_wall_s"] = cell(m.get("wall_s"))
    cells["real_time_factor"] = cell(m.get("real_time_factor"))
    return cells


_STATUSES = ("ok", "not_started", "error")
_HASH_CHARS = set("0123456789abcdef")


def _row_problem(fields: list[str], cols: list[str] = COLUMNS) -> str | None:
    """Why one parsed line is not a complete row of this table (None: it is)."""
    if len(fields) != len(cols):
        return f"{len(fields)} of {len(cols)} fields"
    r = dict(zip(cols, fields))
    if not r["run"].isdigit():
        return f"run {r['run'][:20]!r}"
    if r.get(DRAW_KEY) and not r[DRAW_KEY].isdigit():
        return f"draw {r[DRAW_KEY][:20]!r}"
    if r["status"] not in _STATUSES:
        return f"status {r['status'][:20]!r}"
    h = r["scenario_hash"]
    if (h or r["status"] != "error") and not (len(h) == 16 and set(h) <= _HASH_CHARS):
        return f"scenario_hash {h[:20]!r}"
    try:
        for c in ("value", "overrides") + (("metrics_other",) if r["metrics_other"] else ()):
            json.loads(r[c])
        for c in METRIC_COLUMNS + TIMING_COLUMNS:
            if r[c] and c != "j_max_phase":         # the one text metric: a phase's name
                float(r[c])
    except ValueError:
        return f"column {c} unreadable"
    return None


def scan_table(path: Path, cols: list[str] = COLUMNS) -> tuple[list[dict[str, str]], list[str]]:
    """(complete rows, damaged lines) of a results table.

    A row is complete when its line ends with a newline, has every column and
    its cells read back (run index, status, hash, numbers, JSON); anything
    else (a run cut off by a crash mid-write, a truncated or garbled file) is
    a damaged line, described as ``"line N: why"``. A header of another
    version is an error (the rows cannot be reused); a table with or without the draw column
    reads as its header says (a damaged header: as ``cols``).
    """
    text = path.read_bytes().decode("utf-8", errors="replace")
    lines = text.split("\n")                 # the last item: what follows the last newline
    tail = lines.pop()
    header = next(csv.reader([lines[0]]), []) if lines else cols
    damaged = []
    if header in (COLUMNS, DRAW_COLUMNS):
        cols = header
    else:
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
        why = _row_problem(fields, cols)
        if why:
            damaged.append(f"line {n}: {why}")
        else:
            rows.append(dict(zip(cols, fields)))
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

    def __init__(self, path: Path, rows: list[dict[str, str]], cols: list[str] = COLUMNS):
        self.path = path
        self.cols = cols
        self._write_all(rows)
        self._fh = path.open("a", newline="", encoding="utf-8")
        self._w = csv.DictWriter(self._fh, cols, lineterminator="\n")
        self._synced = time.monotonic()

    def _write_all(self, rows):
        with outdir.replacing(self.path) as tmp, tmp.open("w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, self.cols, lineterminator="\n")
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


def output_value(row: dict[str, str], output: str, end_time_s: float) -> tuple[float, bool]:
    """(value, censored) of one output of a results row; nan where the run gives none."""
    if row["status"] not in ("ok", "not_started"):
        return math.nan, False
    if output == "t_start" and row["status"] == "not_started":
        t0 = _float(row.get("t0"))
        return (end_time_s - t0 if math.isfinite(t0) else math.nan), True
    if output in METRIC_COLUMNS:
        return _float(row.get(output)), False
    other = json.loads(row["metrics_other"]) if row.get("metrics_other") else {}
    return _float(other.get(output)), False


def _float(v: Any) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return math.nan
    return x
