"""Reading a study's results-table cells for its report and figures."""
from __future__ import annotations

import json
import math
import re
from typing import Any

J_LABEL, T_LABEL = "j_max [m/s³]", "t_start [s]"


def _num(s: str) -> float | None:
    try:
        v = float(s)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _value(row: dict) -> Any:
    return json.loads(row["value"])


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _fmt_value(v: Any) -> str:
    if isinstance(v, bool):
        return "on" if v else "off"
    if _is_number(v):
        return f"{v:g}"
    return str(v)


def _fmt(v: float | None, spec: str) -> str:
    return "—" if v is None else format(v, spec)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", text).strip("_")


def _ignored(rows: list[dict]) -> set[str]:
    """Keys that every finished run of these rows reports as unused by its models."""
    sets = []
    for r in rows:
        if r["metrics_other"]:
            sets.append(set(json.loads(r["metrics_other"]).get("ignored_keys") or []))
    return set.intersection(*sets) if sets else set()


def _engine_model(rows: list[dict]) -> str:
    for r in rows:
        if r["metrics_other"]:
            return str(json.loads(r["metrics_other"]).get("models", {}).get("engine", "?"))
    return "?"


# --- posterior draws (hevtwin study --posterior) ---------------------------------------------
def row_key(row: dict) -> tuple[str, str, str, str]:
    """What a draw row shares with its nominal row: (study, factor, value, point)."""
    return row["study"], row["factor"], row["value"], row["point"]


def split_draws(rows: list[dict]) -> tuple[list[dict], dict[tuple, list[dict]]]:
    """(nominal rows, {row_key: its draw rows}) of a results table; a table without the draw
    column (runs/table.DRAW_KEY) has only nominal rows."""
    nominal: list[dict] = []
    draws: dict[tuple, list[dict]] = {}
    for r in rows:
        if r.get("draw", ""):
            draws.setdefault(row_key(r), []).append(r)
        else:
            nominal.append(r)
    return nominal, draws


def draw_bands(draw_rows: list[dict]) -> dict:
    """The bands of twin.bands over one row's draw rows (a failed draw enters none, a draw that did
    not start no t_start band), with the draws that did not start and that failed, by index."""
    from twin.bands import BAND_METRICS, bands
    metrics = [None if r["status"] == "error" else {"status": r["status"], **{k: _num(r.get(k, "")) for k in BAND_METRICS}}
               for r in draw_rows]
    return {**bands(metrics), "not_started_draws": [int(r["draw"]) for r in draw_rows if r["status"] == "not_started"],
            "failed_draws": [int(r["draw"]) for r in draw_rows if r["status"] == "error"]}


def section_bands(draws: dict[tuple, list[dict]], rows: list[dict]) -> dict[tuple[str, str], dict]:
    """{(value cell, point): bands} of a section's nominal rows that have draws (for the figures)."""
    return {(r["value"], r["point"]): draw_bands(draws[row_key(r)]) for r in rows if row_key(r) in draws}
