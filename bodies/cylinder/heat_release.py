"""Heat release of the cylinder engine: the normalised Wiebe burned fraction.

The compiled step (kernel.py) evaluates the same law inline; the heat of each combustion is
sized from the torque demand with the heat-sizing map (maps.py, ``_cycle_heat_J``).
"""
from __future__ import annotations

import math

import numpy as np


def wiebe_fraction(y, a: float, m: float):
    """Normalised Wiebe burned fraction (1 - exp(-a y^(m+1)))/(1 - exp(-a)), y = (phi - start)/duration in [0, 1]."""
    y = np.clip(np.asarray(y, dtype=float), 0.0, 1.0)
    return (1.0 - np.exp(-a * y ** (m + 1.0))) / (1.0 - math.exp(-a))
