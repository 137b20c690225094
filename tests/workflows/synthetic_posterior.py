"""A posterior file for tests: n draws scattered about the fit in use (not a test module)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from twin.calibrated import spec

SIGMA_J, SIGMA_T = 0.1, 0.05


def write(path: Path, n: int = 8, spread: float = 0.05, seed: int = 0) -> Path:
    """n draws of the declared parameters, each its fitted value times (1 + spread x a normal
    deviate) clipped to its range, with the discrepancies SIGMA_J and SIGMA_T."""
    params = spec()["parameters"]
    rng = np.random.default_rng(seed)
    lines = ["# Posterior draws (a test's)", ",".join([*params, "sigma_j_max", "sigma_t_start"])]
    for _ in range(n):
        vals = [min(p["hi"], max(p["lo"], p["value"] * (1 + spread * rng.standard_normal()))) for p in params.values()]
        lines.append(",".join(repr(float(v)) for v in [*vals, SIGMA_J, SIGMA_T]))
    path.write_text("\n".join(lines) + "\n")
    return path
