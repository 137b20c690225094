"""Do the ISO 2631-1 comfort indexes rank a factor's levels as j_max does? One row per swept
factor of a study: Spearman's rank correlation of j_max with the W_d r.m.s. and with the VDV
over the factor's values (started runs only), and the value each index finds the smoothest."""
from __future__ import annotations

import math

import numpy as np

INDEXES = (("a_w_rms", "W_d r.m.s."), ("vdv", "VDV"))


def _ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 1..n, ties given their average rank."""
    order = np.argsort(x, kind="mergesort")
    r = np.empty(len(x))
    r[order] = np.arange(1, len(x) + 1)
    for v in np.unique(x):
        tie = x == v
        r[tie] = r[tie].mean()
    return r


def spearman(x, y) -> float:
    """Spearman's rank correlation (NaN when either side is constant or fewer than 3 pairs)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if len(x) < 3 or np.ptp(x) == 0.0 or np.ptp(y) == 0.0:
        return math.nan
    rx, ry = _ranks(x), _ranks(y)
    return float(np.corrcoef(rx, ry)[0, 1])


def agreement(values: list, metrics: list[dict]) -> dict | None:
    """For one factor: ``values`` its levels, ``metrics`` each level's row (j_max, a_w_rms, vdv as
    numbers or None). None when fewer than 3 levels started."""
    ok = [(v, m) for v, m in zip(values, metrics)
          if all(m.get(k) is not None and math.isfinite(m[k]) for k in ("j_max", "a_w_rms", "vdv"))]
    if len(ok) < 3:
        return None
    j = np.array([m["j_max"] for _, m in ok])
    out = {"n": len(ok), "smoothest_j_max": ok[int(np.argmin(j))][0],
           "j_max_spread": float(np.ptp(j) / np.min(j)) if np.min(j) > 0.0 else math.nan}
    for key, _ in INDEXES:
        y = np.array([m[key] for _, m in ok])
        out[f"rho_{key}"] = spearman(j, y)
        out[f"smoothest_{key}"] = ok[int(np.argmin(y))][0]
    return out
