"""Error measures of a candidate run against the reference run: trace errors on a common grid,
j_max and t_start errors, ECU sample slips."""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np


@dataclass
class TraceError:
    abs_max: float          # max |candidate − reference| on the common grid
    rel_max: float          # abs_max / max |reference| on that grid
    t_at_s: float           # where the largest error occurs
    growing: bool           # error still growing at the end of the grid (see growing())


def common_grid(t_ref: np.ndarray, t: np.ndarray, t_from: float | None = None) -> np.ndarray:
    """Boolean mask of the reference's times that the candidate also covers (from t_from on)."""
    lo = max(float(t_ref[0]), float(t[0]), -math.inf if t_from is None else t_from)
    hi = min(float(t_ref[-1]), float(t[-1]))
    return (t_ref >= lo - 1e-12) & (t_ref <= hi + 1e-12)


def growing(e: np.ndarray, segments: int = 10) -> bool:
    """An error still growing at the end of the window, as an instability does: the error's
    envelope (max per tenth of the window) is at least half its peak in the last tenth, rose over
    the last three tenths, and is ≥ 10× what it was at mid-window. A stable but inaccurate run's
    error peaks at transients, and one shifted in time (a later ignition) stays about level."""
    a = np.abs(np.asarray(e, dtype=float))
    if a.size and not np.all(np.isfinite(a)):
        return True
    if a.size < 2 * segments:
        return False
    env = np.array([seg.max() for seg in np.array_split(a, segments)])
    peak = float(env.max())
    if peak <= 0.0:
        return False
    last = env[-1]
    return bool(last >= 0.5 * peak and env[-1] >= env[-2] >= env[-3] and last >= 10.0 * env[segments // 2])


def trace_error(t_ref, y_ref, t, y, t_from: float | None = None) -> TraceError:
    """Max error of y(t) against y_ref(t_ref) on the reference's grid (see module doc)."""
    t_ref, y_ref, t, y = (np.asarray(v, dtype=float) for v in (t_ref, y_ref, t, y))
    m = common_grid(t_ref, t, t_from)
    if not m.any():
        return TraceError(math.inf, math.inf, math.nan, False)
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(t))):
        return TraceError(math.inf, math.inf, math.nan, True)
    grid = t_ref[m]
    e = np.interp(grid, t, y) - y_ref[m]
    k = int(np.argmax(np.abs(e)))
    abs_max = float(abs(e[k]))
    scale = float(np.max(np.abs(y_ref[m])))
    rel = abs_max / scale if scale > 0 else (0.0 if abs_max == 0 else math.inf)
    return TraceError(abs_max, rel, float(grid[k]), growing(e))


def rel_diff(x: float | None, ref: float | None) -> float:
    if x is None or ref is None:
        return 0.0 if x is None and ref is None else math.inf
    if not (math.isfinite(x) and math.isfinite(ref)):
        return math.inf
    if ref == 0:
        return 0.0 if x == 0 else math.inf
    return abs(x - ref) / abs(ref)


def abs_diff(x: float | None, ref: float | None) -> float:
    if x is None or ref is None:
        return 0.0 if x is None and ref is None else math.inf
    return abs(x - ref) if math.isfinite(x) and math.isfinite(ref) else math.inf


def ecu_slips(t_log, ts: float, h: float) -> int:
    """ECU samples that came a solver step (or more) off their nominal time k·ts (k ≥ 1;
    the first sample is taken at the first step)."""
    t = np.asarray(t_log, dtype=float)[1:]
    if t.size == 0:
        return 0
    k = np.round(t / ts)
    return int(np.sum(np.abs(t - k * ts) > 0.5 * h))


TRACES = {"jerk": "jerk_m_s3", "accel": "a_vehicle_m_s2", "speed": "w_engine_rad_s"}


def compare(ref: dict, run: dict) -> tuple[dict, dict]:
    """Errors of one run against the reference. Both dicts: ``metrics`` (j_max, t_start,
    t_release) and ``series`` (t_s and the TRACES columns). Returns (errors, trace details):
    errors = j_max (relative), t_start (absolute, s), jerk / accel / speed (relative traces)."""
    t_from = ref["metrics"].get("t_release")
    errs = {"j_max": rel_diff(run["metrics"]["j_max"], ref["metrics"]["j_max"]),
            "t_start": abs_diff(run["metrics"]["t_start"], ref["metrics"]["t_start"])}
    detail = {}
    for name, col in TRACES.items():
        te = trace_error(ref["series"]["t_s"], ref["series"][col], run["series"]["t_s"], run["series"][col], t_from)
        errs[name] = te.rel_max
        detail[name] = te
    return errs, detail


ERROR_DEFINITION = ("errors against the reference on a common grid (the reference's output times from its B1 "
                    "release to the end of the shorter run; the candidate linearly interpolated): trace errors "
                    "(jerk, vehicle acceleration a_v, engine speed w_e) are max |candidate - reference| relative "
                    "to the reference's max |value| on that grid; j_max error relative; t_start error absolute")


def _fmt_err(c: str, v: float | None) -> str:
    if v is None:
        return "-"
    if not math.isfinite(v):
        return "inf"
    if c == "t_start":
        return f"{v * 1e3:.2f}ms"
    return f"{100 * v:.3g}%"
