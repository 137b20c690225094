"""Analytic stand-ins for the twin, to plug into the study executor (``--evaluator MODULE:FUNCTION``).

Each takes a resolved scenario tree and returns the metrics a run would (``status`` and the
outputs) in microseconds, so the sensitivity and optimize machinery can be checked against
known answers (tests/workflows/).
"""
from __future__ import annotations

import math

ISHIGAMI_KEYS = ("engine.coolant_temp_C", "battery.temperature_C", "vehicle.grade_deg")   # x1, x2, x3 in [-π, π]
ISHIGAMI_A, ISHIGAMI_B = 7.0, 0.1


def value(tree: dict, key: str, default: float = 0.0):
    node = tree
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return default
        node = node[part]
    return node


def ishigami_indices(a: float = ISHIGAMI_A, b: float = ISHIGAMI_B) -> dict[str, tuple[float, float]]:
    """The exact (S1, S_T) of the Ishigami function, per key."""
    v1 = 0.5 * (1 + b * math.pi ** 4 / 5) ** 2
    v2 = a * a / 8
    v13 = b * b * math.pi ** 8 * (1 / 18 - 1 / 50)
    v = v1 + v2 + v13
    return {ISHIGAMI_KEYS[0]: (v1 / v, (v1 + v13) / v), ISHIGAMI_KEYS[1]: (v2 / v, v2 / v),
            ISHIGAMI_KEYS[2]: (0.0, v13 / v)}


def ishigami(tree: dict) -> dict:
    """j_max = Ishigami(x1, x2, x3) of the three keys above; every other key is dead.
    t_start = x1 + 2 x2 (additive, no interaction)."""
    x1, x2, x3 = (float(value(tree, k)) for k in ISHIGAMI_KEYS)
    y = math.sin(x1) + ISHIGAMI_A * math.sin(x2) ** 2 + ISHIGAMI_B * x3 ** 4 * math.sin(x1)
    return {"status": "ok", "j_max": y, "t_start": x1 + 2 * x2}


#: the bowl's minimum: S-curve a = 120, IVC 90°; point A is the worst case (+10)
BOWL_MIN = {"control.scurve_a": 120.0, "engine.ivc_deg": 90.0}


def bowl(tree: dict) -> dict:
    """j_max = ((a − 120)/10)² + ((ivc − 90)/10)² + 10 at point A (+0 elsewhere); t_start = 0.3 + a/1000;
    compensation on adds 1 to j_max."""
    a = float(value(tree, "control.scurve_a", 100.0))
    ivc = float(value(tree, "engine.ivc_deg", 50.0))
    point = value(tree, "operating_point.name", "C")
    j = ((a - 120) / 10) ** 2 + ((ivc - 90) / 10) ** 2 + (10.0 if point == "A" else 0.0)
    j += 1.0 if value(tree, "control.compensation", False) else 0.0
    return {"status": "ok", "j_max": j, "t_start": 0.3 + a / 1000, "t0": 0.17}


#: the point-dependent bowl's minimum of S-curve a at each point (IVC's is 90° at every point)
BOWL_A_BY_POINT = {"A": 60.0, "C": 180.0}


def bowl_by_point(tree: dict) -> dict:
    """:func:`bowl` with the best S-curve a depending on the point (BOWL_A_BY_POINT): no single a is
    best at both, so a map by point beats any one setting. t_start = 0.3 + a/1000."""
    a = float(value(tree, "control.scurve_a", 100.0))
    ivc = float(value(tree, "engine.ivc_deg", 50.0))
    point = value(tree, "operating_point.name", "C")
    j = ((a - BOWL_A_BY_POINT.get(point, 120.0)) / 10) ** 2 + ((ivc - 90) / 10) ** 2 + (10.0 if point == "A" else 0.0)
    return {"status": "ok", "j_max": j, "t_start": 0.3 + a / 1000, "t0": 0.17}
