"""The optimum re-evaluated over what the ECU cannot know: the spec's optional ``[robustness]`` table.

    [robustness]                                   # report only: the search itself is not changed
    draws = 16                                     # Latin-hypercube draws, the same for every setting
    seed = 1
    "battery.temperature_C" = [-10, 55]            # an absolute value over a range
    "engine.coolant_temp_C" = { values = [25, 85] }
    "engine.initial_crank_angle_deg" = { offset = [-10, 10] }   # a scatter about each setting's own value
    "data.driveline.tds.stop_angle_deg" = { scale = [0.9, 1.1] } # +-10 % of the value the runs use

After the search, the optimum and every [compare] setting are run at every point and draw (into
``DIR/robustness/``), and the report gets a table: each setting's nominal worst case against its
worst case, 90th percentile and spread over the draws, and in how many draws every start stays
within the t_start bound. A robust *search* (the worst case or the 90th percentile over draws as
the objective) is the spec's [uncertain] + [robust] tables (optimize.py).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from twin import outdir
from twin.workflows.runs.factors import Factor, fail, parse_factors, positive_int
from twin.workflows.runs.table import output_value

from .trials import OPTIMUM

SECTION, KNOWN, FOLDER = "robustness", ("draws", "seed"), "robustness"


@dataclass
class RobustnessSpec:
    factors: list[Factor]
    draws: int
    seed: int


def parse(path: Path, tree: dict, base_values: dict) -> RobustnessSpec | None:
    sec = tree.get(SECTION)
    if sec is None:
        return None
    if not isinstance(sec, dict):
        fail(path, f"[{SECTION}] must be a table")
    factors = parse_factors(path, {SECTION: {k: v for k, v in sec.items() if k not in KNOWN}}, SECTION,
                            allow_offset=True)
    for f in factors:
        if f.offset and f.key not in base_values:
            fail(path, f"{SECTION}.{f.key}: an offset needs a scenario key (a data value takes a range)")
    return RobustnessSpec(factors, positive_int(path, sec, SECTION, "draws", 16),
                          positive_int(path, sec, SECTION, "seed", 1, 0))


@dataclass
class SettingSpread:
    """One setting over the draws: per draw the worst case over the points."""
    draw_j: list[float]
    draw_t: list[float]
    worst_j_point: str
    worst_t_point: str
    conditions: list[dict] = dataclasses.field(default_factory=list)   # per draw: the drawn values

    def within(self, bound: float | None) -> int:
        return sum(1 for t in self.draw_t if bound is None or t <= bound)


def evaluate(spec, rs: RobustnessSpec, out: Path, items, evaluator_cls, **kw) -> dict[str, SettingSpread]:
    """Run ``items`` [(name, name, settings)] at every point and draw; each setting's spread."""
    rspec = dataclasses.replace(spec, uncertain=rs.factors, draws=rs.draws, robust_seed=rs.seed)
    folder = outdir.claim(out / FOLDER, force=True)     # checked before any run (optimize.planned_files)
    ev = evaluator_cls(rspec, folder, **kw)
    end = float(spec.base["simulation.end_time_s"])
    result = {}
    draws = rspec.draw_values()
    n = max(1, len(draws))
    for (name, _, _), e in zip(items, ev.evaluate(items)):
        vals = [(output_value(row, spec.objective, end)[0], output_value(row, "t_start", end)[0])
                for row in e.rows]                                            # point-major, then draw
        pts = [r.point for r in e.runs]
        dj = [max(vals[p * n + d][0] for p in range(len(spec.points))) for d in range(n)]
        dt = [max(vals[p * n + d][1] for p in range(len(spec.points))) for d in range(n)]
        result[name] = SettingSpread(dj, dt, pts[int(np.nanargmax([v[0] for v in vals]))],
                                     pts[int(np.nanargmax([v[1] for v in vals]))], draws)
    return result


def add_section(doc, spec, rs: RobustnessSpec, spreads: dict[str, SettingSpread], nominal: dict, fmt) -> None:
    """The report's robustness section (``nominal``: name -> the setting's worst case at the base)."""
    doc.h(2, "Robustness: what the ECU cannot know")
    doc.p(f"Each setting re-run at every point over {rs.draws} Latin-hypercube draws of "
          + ", ".join(f"`{f.key}` ({f.describe()})" for f in rs.factors)
          + f"; per draw the worst case over the points. Runs in `{FOLDER}/results.csv`.")
    bound = spec.t_start_max
    rows = []
    for name, s in spreads.items():
        j = np.asarray(s.draw_j, dtype=float)
        t = np.asarray(s.draw_t, dtype=float)
        nj, nt = nominal[name]
        rows.append([f"**{name}**", f"{fmt(nj)} / {nt:.3f}",
                     f"{fmt(float(np.nanmax(j)))} ({s.worst_j_point})", fmt(float(np.nanpercentile(j, 90))),
                     f"{fmt(float(np.nanmin(j)))} … {fmt(float(np.nanmax(j)))}",
                     f"{float(np.nanmax(t)):.3f} ({s.worst_t_point})",
                     f"{s.within(bound)} of {len(t)}"])
    doc.table(["setting", "nominal worst j / t_start", "worst j over draws (point)", "90th percentile j",
               "range of the per-draw worst j", "worst t_start (point)",
               "draws with every start ≤ " + (f"{bound:g} s" if bound else "end")], rows)
    if OPTIMUM in spreads:
        o = spreads[OPTIMUM]
        smoother = [n for n, s in spreads.items() if n != OPTIMUM and np.nanmax(s.draw_j) < np.nanmax(o.draw_j)]
        doc.p(f"Over the draws the optimum's worst j_max is {fmt(float(np.nanmax(o.draw_j)))}, at point "
              f"{o.worst_j_point}; its slowest start {float(np.nanmax(o.draw_t)):.3f} s at point {o.worst_t_point}"
              + (f", and every start stays within {bound:g} s in {o.within(bound)} of {len(o.draw_t)} draws"
                 if bound else "") + ". "
              + (("Smoother than it in the worst case over the draws: " + ", ".join(f"**{n}**" for n in smoother) + ".")
                 if smoother else "No compared setting is smoother in the worst case over the draws."))
        late = [(t, c) for t, c in zip(o.draw_t, o.conditions) if bound is not None and t > bound]
        if late:
            kind = {f.key: f for f in rs.factors}
            said = [f"{t:.3f} s at " + ", ".join(_drawn(kind.get(k), k, v) for k, v in c.items()) for t, c in late]
            doc.p("The draws in which one of the optimum's starts breaks the bound (its slowest start; the "
                  "drawn conditions): " + "; ".join(said) + ".")


def _drawn(f, key: str, v) -> str:
    """A drawn condition as the report says it: `key` = value, × factor (a scale) or ± offset."""
    if f is not None and f.scale:
        return f"`{key}` × {_v(v)}"
    if f is not None and f.offset:
        return f"`{key}` {float(v):+.3g}"
    return f"`{key}` = {_v(v)}"


def _v(v) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)

