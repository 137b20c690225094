"""Bands on answers: one index over the runs of posterior draws, as median and 5-95 % band.

A draw whose engine never started has no t_start: it is counted and named ("2 of 16 draws did not
start"), never replaced by its censored end time; the t_start band is over the draws that
started. A draw that failed (an error) counts in ``failed`` and enters no band.
"""
from __future__ import annotations

import math

import numpy as np

#: the indexes a band is given for (metrics keys)
BAND_METRICS = ("j_max", "t_start", "a_w_rms", "vdv", "mtvv")
QUANTILES = (0.05, 0.5, 0.95)


def band(values) -> dict | None:
    """{median, q05, q95, n} of the finite values (None when there are none)."""
    v = np.array([x for x in values if x is not None and isinstance(x, (int, float)) and math.isfinite(x)],
                 dtype=float)
    if v.size == 0:
        return None
    q05, q50, q95 = np.quantile(v, QUANTILES)
    return {"median": float(q50), "q05": float(q05), "q95": float(q95), "n": int(v.size)}


def bands(draw_metrics: list[dict | None]) -> dict:
    """The bands of BAND_METRICS over the draws' metrics (None: a draw that failed), with the
    counts: ``draws``, ``started``, ``not_started``, ``failed``."""
    ok = [m for m in draw_metrics if m is not None]
    out = {"draws": len(draw_metrics), "failed": len(draw_metrics) - len(ok),
           "not_started": sum(m.get("status") == "not_started" for m in ok)}
    out["started"] = sum(m.get("status") == "ok" for m in ok)
    for k in BAND_METRICS:
        out[k] = band(m.get(k) for m in ok if k != "t_start" or m.get("status") == "ok")
    return out


def band_text(b: dict, key: str, spec: str, unit: str) -> str:
    """'108.0 [96.1, 118.4] m/s³' (median [5 %, 95 %]) or '—'."""
    x = b.get(key)
    if x is None:
        return "—"
    return f"{format(x['median'], spec)} [{format(x['q05'], spec)}, {format(x['q95'], spec)}] {unit}".rstrip()


def summary_line(b: dict) -> str:
    """One line for a run's summary: j_max and t_start bands, and what did not start or failed."""
    text = (f"j_max {band_text(b, 'j_max', '.1f', 'm/s³')}, t_start {band_text(b, 't_start', '.3f', 's')}, "
            f"W_d r.m.s. {band_text(b, 'a_w_rms', '.3f', 'm/s²')} (median [5 %, 95 %] of {b['draws']} draws")
    miss = []
    if b["not_started"]:
        miss.append(f"{b['not_started']} did not start")
    if b["failed"]:
        miss.append(f"{b['failed']} failed")
    return text + ("; " + ", ".join(miss) if miss else "") + ")"
