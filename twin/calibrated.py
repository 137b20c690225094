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
