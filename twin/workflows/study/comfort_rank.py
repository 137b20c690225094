"""Do the ISO 2631-1 comfort indexes rank a factor's levels as j_max does? One row per swept
factor of a study: Spearman's rank correlation of j_max with the W_d r.m.s. and with the VDV
over the factor's values (started runs only), and the value each index finds the smoothest."""
from __future__ import annotations

import math

import numpy as np

from twin.workflows.runs.stats import spearman

INDEXES = (("a_w_rms", "W_d r.m.s."), ("vdv", "VDV"))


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
