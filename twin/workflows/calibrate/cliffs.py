"""How far each calibration target lies from a no-start edge.

A fit can meet a number by sitting next to a cliff: a slightly lower charge limit, a colder pack,
a heavier ring demand or another rest position of the crank and that start does not happen. For
each target case this finds the nearest such edge along four directions, by stepping outward from
the case's own value and bisecting between the last start and the first no-start:

    battery.charge_limit_kW          down (the case's effective limit: its own, or the map's)
    battery.temperature_C            down
    operating_point.ring_torque_Nm   up (the condition point's ring demand)
    engine.initial_crank_angle_deg   either way

The distance is relative to the case's value for the two power-like keys, and relative to a
fixed span for the other two (temperature: 90 K, the schema's usable range; rest angle: 180 deg,
one compression interval), so one 5 % flag means the same everywhere. An edge not found within
the search range is reported as beyond it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

FLAG = 0.05
#: key -> (direction(s), relative distance?, span for an absolute key, trial steps)
DIRECTIONS = {
    "battery.charge_limit_kW": ((-1,), True, None, (0.02, 0.05, 0.1, 0.2, 0.4, 0.7)),
    "battery.temperature_C": ((-1,), False, 90.0, (2.0, 5.0, 10.0, 20.0, 40.0)),
    "operating_point.ring_torque_Nm": ((1,), True, None, (0.02, 0.05, 0.1, 0.2, 0.4, 0.8)),
    "engine.initial_crank_angle_deg": ((-1, 1), False, 180.0, (5.0, 10.0, 20.0, 45.0, 90.0)),
}
BISECTIONS = 4


@dataclass
class Edge:
    case: str
    key: str
    value: float                 # the case's own value of the key
    edge: float | None           # the nearest value found where the start fails (None: beyond the search)
    distance: float | None       # relative (see the module docstring)

    @property
    def flagged(self) -> bool:
        return self.distance is not None and self.distance < FLAG


def nominal(key: str, overrides: dict, metrics: dict) -> float:
    """The case's own value of ``key`` (an absent limit or ring demand: what the run used)."""
    if key in overrides:
        return float(overrides[key])
    if key == "battery.charge_limit_kW":
        return float(metrics["charge_limit_used_kW"])
    if key == "operating_point.ring_torque_Nm":
        return float(metrics["models"]["ring_demand_Nm"])
    from twin import api
    from .calibration import BASE_SCENARIO
    return float(api.load_scenario(BASE_SCENARIO, overrides)[key])


def _trial(key: str, v0: float, sign: int, step: float, relative: bool) -> float:
    return v0 * (1 + sign * step) if relative else v0 + sign * step


def edge_along(case: str, key: str, v0: float, starts, pool) -> Edge:
    """Step outward, then bisect: ``starts(list of values) -> list of bools`` runs them in parallel."""
    signs, relative, span, steps = DIRECTIONS[key]
    from twin.scenario import SCHEMA
    lo, hi = SCHEMA[key].lo, SCHEMA[key].hi
    best: float | None = None
    for sign in signs:
        trials = [min(hi, max(lo, _trial(key, v0, sign, s, relative))) for s in steps]
        ok = starts(trials)
        if all(ok):
            continue
        k = ok.index(False)
        good, bad = (v0 if k == 0 else trials[k - 1]), trials[k]
        for _ in range(BISECTIONS):
            mid = 0.5 * (good + bad)
            if starts([mid])[0]:
                good = mid
            else:
                bad = mid
        d = abs(bad - v0) / (abs(v0) if relative else span)
        if best is None or d < best[1]:
            best = (bad, d)
    return Edge(case, key, v0, None if best is None else best[0], None if best is None else best[1])


def target_cliffs(targets: dict, achieved: dict, pool) -> list[Edge]:
    """The nearest no-start edge of every target case along every direction."""
    from .calibration import _evaluate
    out = []
    for case, tgt in targets.items():
        if not any(m in tgt for m in ("j_max", "t_start")):
            continue
        ov = tgt.get("overrides", {})
        for key in DIRECTIONS:
            v0 = nominal(key, ov, achieved[case])

            def starts(values, key=key, ov=ov):
                jobs = [(f"{case}:{key}:{v!r}", {**ov, key: v}) for v in values]
                return [r.get("status") == "ok" for _, r in pool.map(_evaluate, jobs)]
            out.append(edge_along(case, key, v0, starts, pool))
    return out


def markdown(edges: list[Edge]) -> str:
    """The table: per case and direction, its value, the edge and the distance; flags first."""
    def dist(e: Edge) -> str:
        return "beyond the search" if e.distance is None else f"{100 * e.distance:.1f} %"
    lines = [f"Distance of each target to the nearest no-start edge (flag: under {100 * FLAG:g} %; relative "
             "to the value for the charge limit and ring torque, to 90 K and 180° for the temperature "
             "and rest angle).", "",
             "| case | key | value | no start at | distance | flag |", "|---|---|---|---|---|---|"]
    for e in sorted(edges, key=lambda e: (not e.flagged, e.distance if e.distance is not None else math.inf)):
        lines.append(f"| {e.case} | `{e.key}` | {e.value:.4g} | {'—' if e.edge is None else f'{e.edge:.4g}'} | "
                     f"{dist(e)} | {'**within 5 %**' if e.flagged else ''} |")
    return "\n".join(lines) + "\n"
