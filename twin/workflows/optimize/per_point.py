"""``hevtwin optimize SPEC --per-point``: the ECU's start-calibration map, one set of control settings
per condition point.

An ECU is calibrated by tables over the operating point, not by one setting for every start. The
command runs the spec's search as usual (one setting for all points, the worst case deciding), then,
with the engine's hardware settings (every variable that is not ``control.*``: IVC timing and stop
position are one choice for the car) held at that search's optimum, one search per point over the
``control.*`` variables alone. Each point's search is seeded with the single setting's control
values and the spec's [compare] settings, so it starts where the single setting is. Its optimum
(least j_max, or the spec's objective, with t_start within the spec's bound) becomes the point's
row of ``DIR/ecu_map.toml`` (twin/ecu_map.py); a point whose search finds nothing within the bound
keeps the single setting. The map is then validated the way a user would use it: A–I are run
again with ``control.map`` pointing at the file, beside BC, the spec's [compare] settings and the
single setting, into ``DIR/per_point.md`` (and ``per_point.csv``). With a [robustness] table the
map is also run over its draws (conditions, and posterior twins with ``posterior``), into
``DIR/per_point/robustness/``, and the report gives for the map, the single setting and each
compared setting (their draws are the single search's) the probability that every start happens
within the bound and the 90th percentile of the worst-case jerk over the draws.

Folder: the single search's files, ``per_point/<P>/`` (each point's search, a complete optimize
folder with its own report), ``per_point/results.csv`` (the validation runs), ``ecu_map.toml``,
``per_point.md``, ``per_point.csv`` (and ``per_point/robustness/`` with a [robustness] table).
"""
from __future__ import annotations

import csv
import dataclasses
import os
import time
from pathlib import Path
from typing import Any, TextIO

from twin import ecu_map, outdir
from twin.errors import HevtwinError

MAP_FILE, REPORT, TABLE_FILE, FOLDER = "ecu_map.toml", "per_point.md", "per_point.csv", "per_point"
SINGLE = "single setting"
MAP = "ECU map"
OUT_NAMES = (MAP_FILE, REPORT, TABLE_FILE)


def point_spec(spec, point: str, hardware: dict[str, Any], single: dict[str, Any], trials: int):
    """The search at one point: the control variables alone, the hardware held at the single
    setting's values, the single setting and the spec's [compare] settings as seeds (no robustness
    table: that is the single search's)."""
    control = [f for f in spec.variables if f.key.startswith("control.")]
    if not control:
        raise HevtwinError("optimize --per-point: the spec has no control.* variable to map by point")
    # a compared setting that leaves the hardware to the base runs here on the single optimum's hardware
    compare = {SINGLE: dict(single)}
    for name, settings in spec.compare.items():
        compare[name if all(k in settings for k in hardware) else f"{name} control"] = settings
    return dataclasses.replace(spec, name=f"{spec.name}-{point}",
                               title=f"Point {point}: the control settings, hardware as the single optimum",
                               points=[point], variables=control, base=spec.base.with_overrides(hardware),
                               trials=trials, batch=min(spec.batch, trials), compare=compare, robustness=None)


def run_per_point(spec, out: Path, summary, trials: int, workers, scheduler, resume: bool,
                  evaluator: str | None, progress: TextIO | None, search, evaluator_cls) -> Path:
    """After the single search (``summary``): the per-point searches, the map, its validation and
    the report; returns the report's path. ``search`` is optimize._search, ``evaluator_cls``
    optimize.Evaluator."""
    from twin.workflows.runs.progress import Progress
    if summary.best is None:
        raise HevtwinError("optimize --per-point: the single search found no setting within the t_start bound, "
                           "so there are no hardware settings to hold while the map is searched")
    best = summary.best
    hardware = {k: v for k, v in best.items() if not k.startswith("control.")}
    single = {k: v for k, v in best.items() if k.startswith("control.")}
    rows: dict[str, dict[str, Any]] = {}
    found: dict[str, bool] = {}
    executed = 0
    for p in spec.points:
        sub = point_spec(spec, p, hardware, single, trials)
        # every file and subfolder here was checked before any run, with the command's --force
        # (optimize.planned_files); force=True only lets the claim add the subfolder's manifest
        folder = outdir.claim(out / FOLDER / p, force=True)
        s = search(sub, folder, workers, scheduler, resume, None, evaluator, progress, time.perf_counter())
        executed += s.runs
        found[p] = s.best is not None
        rows[p] = {**single, **(s.best or {})}
    keys = [f.key for f in spec.variables if f.key.startswith("control.")]
    map_path = outdir.write_text(out / MAP_FILE, ecu_map.dumps(
        keys, rows, f"ECU start map of {spec.title} (hevtwin optimize --per-point)", _shown(spec.path)))
    # validation: A–I again, the map read by the ECU, beside the single setting and the references
    vfolder = outdir.claim(out / FOLDER, force=True)           # checked up front, as above
    items = [(name, name, settings) for name, settings in spec.compare.items()]
    items += [(SINGLE, SINGLE, dict(best)), (MAP, MAP, {**hardware, ecu_map.MAP_KEY: str(map_path.resolve())})]
    bar = Progress(len(items) * spec.runs_per_trial, progress, label="map validation runs")
    ev = evaluator_cls(spec, vfolder, workers, scheduler, resume, evaluator, progress, bar)
    evals = dict(zip([i[0] for i in items], ev.evaluate(items)))
    executed += ev.executed
    end = float(spec.base["simulation.end_time_s"])
    spreads = None
    if spec.robustness is not None and summary.spreads is not None:
        from . import robustness
        from .trials import OPTIMUM
        rs = spec.robustness
        mine = [items[-1]]                      # the map; the others' draws ran in the single search
        rbar = Progress(len(spec.points) * rs.draws, progress, label="map robustness runs")
        got, n = robustness.evaluate(spec, rs, vfolder, mine, evaluator_cls, workers=workers, scheduler=scheduler,
                                     resume=resume, evaluator=evaluator, progress=progress, bar=rbar)
        executed += n
        spreads = {name: summary.spreads[name] for name in spec.compare if name in summary.spreads}
        if OPTIMUM in summary.spreads:
            spreads[SINGLE] = summary.spreads[OPTIMUM]
        spreads[MAP] = got[MAP]
    summary.per_point_executed = executed
    return _write_report(out, spec, keys, rows, found, evals, end, hardware, spreads)


def _write_report(out: Path, spec, keys, rows, found, evals, end: float, hardware: dict,
                  spreads: dict | None = None) -> Path:
    from .report import UNITS, _f, _val, t_cell, worst_t   # (the report module draws with matplotlib)
    names = list(evals)
    per = {n: e.per_point(end) for n, e in evals.items()}
    ns = {n: e.no_start() for n, e in evals.items()}
    obj, bound = spec.objective, spec.t_start_max
    with outdir.replacing(out / TABLE_FILE) as tmp, tmp.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["point", *(f"{n} {c}" for n in names for c in (obj, "t_start"))])
        for p in spec.points:
            w.writerow([p, *(x for n in names for x in per[n][p])])
    m, s = per[MAP], per[SINGLE]
    smoother = [p for p in spec.points if m[p][0] < s[p][0]]
    dominates = [p for p in spec.points if p not in ns[MAP] and m[p][0] <= s[p][0] and m[p][1] <= s[p][1]]
    within = [p for p in spec.points if p not in ns[MAP] and (bound is None or m[p][1] <= bound)]
    lines = [f"# {spec.title}: the ECU map by condition point", ""]
    worst_m = max(v[0] for v in m.values()), max(v[1] for v in m.values())
    worst_s = max(v[0] for v in s.values()), max(v[1] for v in s.values())
    lines += [f"One set of control settings per point ({', '.join(f'`{k}`' for k in keys)}), the engine's "
              "hardware settings held at the single search's optimum. The map is smoother than the single "
              f"setting at {len(smoother)} of {len(spec.points)} points and dominates it (smoother or as smooth, "
              f"and no slower) at {len(dominates)}; its worst case is {worst_m[0]:.1f} m/s³ / "
              f"{worst_t(evals[MAP], worst_m[1])} against the single setting's {worst_s[0]:.1f} / "
              f"{worst_t(evals[SINGLE], worst_s[1])}"
              + (f"; {len(within)} of {len(spec.points)} of its starts are within the bound of {bound:g} s"
                 if bound is not None else "")
              + (f"; it does not start at {', '.join(ns[MAP])}" if ns[MAP] else "") + "."
              + (" " + _risk(spreads, spec, bound, UNITS.get(obj, "")) if spreads else ""), ""]
    slower = [p for p in spec.points if m[p][1] > s[p][1] and p not in ns[MAP] and p not in ns[SINGLE]]
    if slower:
        dt = max(m[p][1] - s[p][1] for p in slower)
        lines.append(f"What it costs: the map starts later than the single setting at {len(slower)} of "
                     f"{len(spec.points)} points ({', '.join(slower)}), by up to {dt:.3f} s: each point's search "
                     f"takes the smoothest start within the bound, not the quickest.")
        lines.append("")
    for name in spec.compare:
        c = per[name]
        better = [p for p in spec.points if m[p][0] <= c[p][0]]
        lines.append(f"Against **{name}**: the map is no harsher at {len(better)} of {len(spec.points)} points"
                     + (f" (not at {', '.join(p for p in spec.points if p not in better)})"
                        if len(better) < len(spec.points) else "") + ".")
    lines += ["", f"## {obj} [m/s³] / t_start [s] at each point, re-run with the map", "",
              "| point | " + " | ".join(names) + " | map vs single |", "|---|" + "---|" * (len(names) + 1)]
    for p in spec.points:
        d = 100.0 * (m[p][0] - s[p][0]) / s[p][0] if s[p][0] else float("nan")
        lines.append(f"| {p} | " + " | ".join(f"{_f(per[n][p][0], '.1f')} / {t_cell(evals[n], p, per[n][p][1])}"
                                              for n in names) + f" | {d:+.0f} % |")
    lines += ["", "## The map (`ecu_map.toml`)", "", "| point | " + " | ".join(f"`{k}`" for k in keys) + " |",
              "|---|" + "---|" * len(keys)]
    for p in spec.points:
        note = "" if found[p] else " (nothing within the bound: the single setting)"
        lines.append(f"| {p}{note} | " + " | ".join(_val(rows[p][k]) for k in keys) + " |")
    if spreads:
        from . import robustness
        from .report import _objective
        from twin.workflows.runs.doc import Doc
        doc = Doc()
        robustness.add_section(doc, spec, spec.robustness, spreads, {}, _objective(spec)[2],
                               {n: "—" if n not in evals else f"{max(v[0] for v in per[n].values()):.1f} / "
                                f"{worst_t(evals[n], max(v[1] for v in per[n].values()))}" for n in spreads},
                               f"`{FOLDER}/{robustness.FOLDER}/results.csv` (the map) and `{robustness.FOLDER}/results.csv` "
                               "(the others)", UNITS.get(obj, ""))
        lines += ["", *doc.markdown().rstrip("\n").splitlines()]
    hw = "".join(f" --set {k}={v!r}" for k, v in hardware.items())       # exact: the run reproduces the table
    lines += ["", f"Each point's own search: `{FOLDER}/<point>/report.md`. Use the map with the hardware it was "
              f"searched for: `hevtwin run SCENARIO --set {ecu_map.MAP_KEY}={_shown(out / MAP_FILE)}{hw}`."]
    return outdir.write_text(out / REPORT, "\n".join(lines) + "\n")


def _risk(spreads: dict, spec, bound, unit: str) -> str:
    """The map's risks over the robustness draws, and every setting's probability, in words."""
    from . import robustness
    from .report import _objective
    text = robustness.risk_sentence("the map", spreads[MAP], bound, _objective(spec)[2], spec.objective, unit)
    others = [n for n in spreads if n != MAP]
    return text + (" Draws with every start " + (f"within {bound:g} s" if bound else "happening") + ": "
                   + ", ".join(f"{n} {robustness.start_text(spreads[n], bound)}" for n in others) + "."
                   if others else "")


def _shown(path: Path) -> str:
    """A path as a report shows it: from the working directory when it lies below it."""
    rel = os.path.relpath(Path(path).resolve(), Path.cwd())
    return str(path) if rel.startswith("..") else rel
