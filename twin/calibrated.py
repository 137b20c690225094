"""The calibrated parameter values: the reader of ``scenarios/data/calibration.toml``.

The file declares the uncertain synthesised parameters (dotted data paths,
bounds, why each is uncertain), the targets they are fitted to, and, once
``hevtwin calibrate`` has run, their fitted values and a record of the fit
(docs/model.md §13). This module only reads it: every run applies
:func:`calibrated_values` to the component data (twin.scenario); the fit
itself is the calibrate workflow (twin.workflows.calibrate).
"""
from __future__ import annotations

import tomllib
from functools import lru_cache
from pathlib import Path

CALIBRATION_FILE = Path(__file__).resolve().parents[1] / "scenarios" / "data" / "calibration.toml"


@lru_cache(maxsize=None)
def _spec(path: str) -> dict:
    with open(path, "rb") as fh:
        return tomllib.load(fh)


def spec(path: Path = CALIBRATION_FILE) -> dict:
    return _spec(str(path)) if Path(path).is_file() else {"parameters": {}, "targets": {}}


def calibrated_values(path: Path = CALIBRATION_FILE) -> dict[str, float]:
    """{dotted data path: fitted value} of the parameters that have a value."""
    return {k: v["value"] for k, v in spec(path).get("parameters", {}).items() if "value" in v}


#: posterior draws of the calibration parameters (hevtwin calibrate --posterior), beside the file
POSTERIOR_FILE = CALIBRATION_FILE.with_name("posterior.csv")
POSTERIOR_HEAD = "# Posterior draws"
SIGMA_COLUMNS = ("sigma_j_max", "sigma_t_start")


def is_posterior_file(path: Path) -> bool:
    """Whether ``path`` is a posterior file hevtwin wrote (its first line says so)."""
    try:
        with open(path, encoding="utf-8") as fh:
            return fh.readline().startswith(POSTERIOR_HEAD)
    except (OSError, UnicodeDecodeError):
        return False


def posterior_draws(n: int, path: Path = POSTERIOR_FILE) -> list[dict[str, float]]:
    """``n`` draws of the posterior file, evenly spaced through it (the same draws every time), as
    {dotted key: value} of the calibration parameters (the discrepancy sigmas left out). A one-line
    ScenarioError when there is no posterior file or it holds fewer draws."""
    from .errors import ScenarioError
    import csv
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"--posterior: no posterior file {path} (hevtwin calibrate --posterior makes it)")
    with open(path, encoding="utf-8") as fh:
        rows = list(csv.DictReader(line for line in fh if not line.startswith("#")))
    if n < 1 or n > len(rows):
        raise ScenarioError(f"--posterior {n}: need 1 to {len(rows)} draws ({path} holds {len(rows)})")
    step = len(rows) / n
    picks = [rows[int(step * (k + 0.5))] for k in range(n)]
    return [{k: float(v) for k, v in r.items() if k not in SIGMA_COLUMNS} for r in picks]
