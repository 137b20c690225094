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
