"""A study's figures and report, made from its results table.

One figure per factor: j_max and t_start against the factor, side by side
(numeric axis for numbers, log-scaled when the values span more than 20×;
categories for strings and true/false; a value "none" among numbers is drawn
as a dashed level). Variant studies get grouped bars per condition point.
The report (``report.md``, and the same content as ``report.html``) holds an
overview of what moves j_max and t_start, each factor's figure and table,
and the failed runs.
"""
from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from twin import outdir  # noqa: E402
from twin.workflows.runs.doc import Doc, factor_label  # noqa: E402

FIG_DIR = "figures"
J_LABEL, T_LABEL = "j_max [m/s³]", "t_start [s]"


# --- reading the table's cells ---------------------------------------------------------
def _num(s: str) -> float | None:
    try:
        v = float(s)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _value(row: dict) -> Any:
    return json.loads(row["value"])


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _fmt_value(v: Any) -> str:
    if isinstance(v, bool):
        return "on" if v else "off"
    if _is_number(v):
        return f"{v:g}"
    return str(v)


def _fmt(v: float | None, spec: str) -> str:
    return "—" if v is None else format(v, spec)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", text).strip("_")


def _ignored(rows: list[dict]) -> set[str]:
    """Keys that every finished run of these rows reports as unused by its models."""
    sets = []
    for r in rows:
        if r["metrics_other"]:
            sets.append(set(json.loads(r["metrics_other"]).get("ignored_keys") or []))
    return set.intersection(*sets) if sets else set()


def _engine_model(rows: list[dict]) -> str:
    for r in rows:
        if r["metrics_other"]:
            return str(json.loads(r["metrics_other"]).get("models", {}).get("engine", "?"))
    return "?"


# --- figures -------------------------------------------------------------------------------
def _axes(title: str, constrained: bool = True):
    """Two panels side by side. ``constrained=False``: fixed margins (sweep figures, whose
    labels are alike), about half the drawing time of matplotlib's constrained layout, which
    a study set's 17 sweep figures would otherwise spend seconds on."""
    fig, ax = plt.subplots(1, 2, figsize=(9.5, 3.6), constrained_layout=constrained)
    if not constrained:
        fig.subplots_adjust(left=0.075, right=0.985, bottom=0.15, top=0.87, wspace=0.22)
    fig.suptitle(title, fontsize=11)
    for a, lab in zip(ax, (J_LABEL, T_LABEL)):
        a.set_ylabel(lab)
        a.grid(alpha=0.3)
    return fig, ax


POINT_KEY = "operating_point.name"
POINT_AXIS = "condition point (speed km/h, ring torque N·m)"


def point_labels(base, points) -> dict[str, str]:
    """``{"A": "A\\n20\\n290"}``: each start condition point with its vehicle speed [km/h] and ring
    demand torque [N·m] on the base scenario (twin.scenario.condition_point; POINT_AXIS names the units)."""
    from twin.operating_point import condition_point
    out = {}
    for p in points:
        try:
            v, d = condition_point(base.with_overrides({POINT_KEY: p}))
        except Exception:          # an unknown point is the table's error, not the figure's
            continue
        out[p] = f"{p}\n{3.6 * v:.0f}\n{d:.0f}"
    return out


def _legend_point(point: str, labels: dict[str, str]) -> str:
    """``point A (20 km/h, 290 N·m)`` for a legend."""
    parts = labels.get(point, point).split("\n")
    return f"point {point}" + (f" ({parts[1]} km/h, {parts[2]} N·m)" if len(parts) == 3 else "")


def _bars(ax, groups: dict, cats: list, labels: dict) -> None:
    """Grouped bars of a categorical factor with few levels (on/off): one bar per value."""
    n = max(len(groups), 1)
    width = 0.7 / n
    for gi, (point, grp) in enumerate(groups.items()):
        for k, a in enumerate(ax):
            col = ("j_max", "t_start")[k]
            for r in grp:
                x = cats.index(_value(r)) + (gi - (n - 1) / 2) * width
                y = _num(r[col])
                if y is None:
                    a.plot([x], [0.0], "x", ms=8, color="k", clip_on=False)
                    continue
                a.bar(x, y, width=0.95 * width, color=f"C{gi % 10}",
                      label=(_legend_point(point, labels) if point else None)
                      if k == 0 and r is grp[0] else None)
                a.annotate(_fmt(y, ".1f" if k == 0 else ".3f"), (x, y), xytext=(0, 2), textcoords="offset points",
                           ha="center", fontsize=7)


def sweep_figure(title: str, factor: str, rows: list[dict], reference: Any, path: Path,
                 labels: dict[str, str] | None = None) -> None:
    """j_max and t_start against one swept factor (one line per condition point if crossed; bars
    for a categorical factor of up to three values, e.g. on/off). ``labels``: tick or legend text
    of the condition points (point_labels)."""
    labels = labels or {}
    values = [_value(r) for r in rows]
    numbers = [v for v in values if _is_number(v)]
    levels = [v for v in values if not _is_number(v)]
    numeric = bool(numbers) and all(isinstance(v, str) and v.lower() == "none" for v in levels)
    cats: list = []
    for v in values:
        if v not in cats:
            cats.append(v)
    fig, ax = _axes(title, constrained=False)
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(r["point"], []).append(r)
    bars = not numeric and len(cats) <= 3
    if bars:
        _bars(ax, groups, cats, labels)
    not_started_labelled = False
    for gi, (point, grp) in enumerate(groups.items() if not bars else ()):
        color = f"C{gi % 10}"
        label = _legend_point(point, labels) if point else None
        pts = [(_value(r), _num(r["j_max"]), _num(r["t_start"]), r["status"]) for r in grp]
        if numeric:
            line = sorted((p for p in pts if _is_number(p[0])), key=lambda p: p[0])
            xs = [p[0] for p in line]
        else:
            line = pts
            xs = [cats.index(p[0]) for p in line]
        for k, a in enumerate(ax):
            ys = [p[1 + k] for p in line]
            xy = [(x, y) for x, y in zip(xs, ys) if y is not None]
            if xy:
                a.plot(*zip(*xy), marker="o", ms=5, lw=1.2, color=color, label=label if k == 0 else None)
            for x, p in zip(xs, line):
                if p[3] == "not_started":
                    lab = None if not_started_labelled else "not started"
                    if k == 0:
                        a.plot([x], [p[1]] if p[1] is not None else [0], "o", ms=8, mfc="none", color="k",
                               label=lab)
                        not_started_labelled = True
                    else:
                        a.plot([x], [1.0], "x", ms=8, color="k", transform=a.get_xaxis_transform(),
                               clip_on=False)
            if numeric:
                for p in pts:
                    if not _is_number(p[0]) and p[1 + k] is not None:
                        a.axhline(p[1 + k], color=color, ls="--", lw=1.0,
                                  label=(f"{p[0]}" + (f", point {point}" if point else "")) if k == 0 else None)
    for a in ax:
        if numeric:
            if min(numbers) > 0 and max(numbers) / min(numbers) >= 20:
                a.set_xscale("log")
            if _is_number(reference):
                a.axvline(reference, color="0.5", ls=":", lw=1.2, label="base" if a is ax[0] else None)
        else:
            a.set_xticks(range(len(cats)), [labels.get(c, _fmt_value(c)) if factor == POINT_KEY else _fmt_value(c)
                                            for c in cats], fontsize=8 if factor == POINT_KEY else None)
            a.set_xlim(-0.5, len(cats) - 0.5)
            if reference in cats:
                a.axvline(cats.index(reference), color="0.5", ls=":", lw=1.2,
                          label="base" if a is ax[0] else None)
        a.set_xlabel(POINT_AXIS if factor == POINT_KEY else factor_label(factor))
        a.set_ylim(bottom=0.0)            # honest scale: both indexes are > 0
        if bars:
            a.set_ylim(top=a.get_ylim()[1] * 1.08)    # room for the value labels
    if factor == POINT_KEY:
        fig.subplots_adjust(bottom=0.27)
    if ax[0].get_legend_handles_labels()[0]:
        ax[0].legend(fontsize=8)
    outdir.savefig(fig, path, dpi=110)
    plt.close(fig)


def variant_figure(title: str, rows: list[dict], path: Path, labels: dict[str, str] | None = None) -> None:
    """Grouped bars: j_max and t_start per condition point (or per variant), one colour per variant.
    ``labels``: tick text of the condition points (point_labels)."""
    labels = labels or {}
    variants = list(dict.fromkeys(_value(r) for r in rows))
    points = list(dict.fromkeys(r["point"] for r in rows))
    crossed = points != [""]
    fig, ax = _axes(title)
    width = 0.8 / len(variants) if crossed else 0.6
    for vi, var in enumerate(variants):
        sel = {r["point"]: r for r in rows if _value(r) == var}
        for k, a in enumerate(ax):
            col = ("j_max", "t_start")[k]
            xs, ys = [], []
            for pi, p in enumerate(points):
                if p not in sel:
                    continue
                x = pi + (vi - (len(variants) - 1) / 2) * width if crossed else vi
                y = _num(sel[p][col])
                if y is None:
                    a.plot([x], [0.0], "x", ms=7, color="k")
                else:
                    xs.append(x)
                    ys.append(y)
            a.bar(xs, ys, width=width * 0.95, color=f"C{vi % 10}", label=str(var) if k == 0 else None)
    for a in ax:
        if crossed:
            a.set_xticks(range(len(points)), [labels.get(p, p) for p in points], fontsize=7 if labels else None)
            a.set_xlabel(POINT_AXIS if labels else "start condition point")
        else:
            a.set_xticks(range(len(variants)), [str(v) for v in variants], rotation=15)
        a.set_ylim(bottom=0.0)
    if crossed:
        fig.legend(loc="outside lower center", ncols=len(variants), fontsize=8)
    outdir.savefig(fig, path, dpi=110)
    plt.close(fig)


def _range(vals: list[float], spec: str) -> tuple[str, str]:
    if not vals:
        return "—", "—"
    return f"{min(vals):{spec}} – {max(vals):{spec}}", f"{max(vals) - min(vals):{spec}}"


def _overrides_text(ov: dict) -> str:
    return ", ".join(f"`{k} = {json.dumps(v)}`" for k, v in ov.items()) or "none"


def write_report(out: Path, study, rows: list[dict], workers: int = 1) -> Path:
    """Figures under ``out/figures`` and ``out/report.md`` (+ ``report.html``); returns the .md path.
    ``workers`` > 1 draws the figures in that many forked processes (where fork exists)."""
    from twin.result import versions
    fig_dir = out / FIG_DIR
    outdir.retire(out, under=FIG_DIR)          # the figures of an earlier report (only files hevtwin wrote)
    fig_dir.mkdir(parents=True, exist_ok=True)
    v = versions()
    outdir.write_text(out / "versions.json", json.dumps(v, indent=2) + "\n")

    doc = Doc()
    doc.h(1, study.title)
    if study.description:
        doc.p(study.description)
    status = [r["status"] for r in rows]
    walls = {r["scenario_hash"] or f"row{r['run']}": _num(r["wall_s"]) for r in rows}   # duplicates ran once
    wall = sum(w for w in walls.values() if w is not None)
    doc.p(f"{len(rows)} runs: {status.count('ok')} ok, {status.count('not_started')} not started, "
          f"{status.count('error')} failed. Engine model: `{_engine_model(rows)}`. "
          f"Table: `results.csv` (one row per run). hevtwin {v.get('hevtwin')}"
          + (f", commit `{v['git_commit'][:10]}`{' (dirty)' if v.get('git_dirty') else ''}"
             if v.get("git_commit") else "") + f"; wall time of the simulations, summed: {wall:.1f} s.")
    cutoffs = sorted({c for c in (_num(r.get("jerk_filter_Hz", "")) for r in rows) if c is not None})
    cut = " / ".join(f"{c:.3g}" for c in cutoffs) or "?"
    doc.p("j_max is the largest |jerk| of the vehicle from the B1 release to the end of the jerk window "
          f"after ignition ({cut} Hz zero-phase low-pass, central differences); t_start = tf − t0, "
          "cranking start to ignition. "
          "Open circles: the engine never reached its ignition speed (× on the t_start axis).")

    figures: list[tuple] = []                          # (figure function, its arguments), drawn at the end
    sections = []                                       # (spec, factor, rows)
    for spec in study.specs:
        srows = [r for r in rows if r["study"] == spec.name]
        for factor in dict.fromkeys(r["factor"] for r in srows):
            sections.append((spec, factor, [r for r in srows if r["factor"] == factor]))

    if len(sections) > 1:
        doc.h(2, "Overview")
        doc.p("Spread of each index over each factor's values (max − min): the larger, the more the factor "
              "matters around the base.")
        table = []
        for spec, factor, frows in sections:
            vals = [_fmt_value(_value(r)) for r in frows]
            j_rng, j_d = _range([x for x in (_num(r["j_max"]) for r in frows) if x is not None], ".1f")
            t_rng, t_d = _range([x for x in (_num(r["t_start"]) for r in frows) if x is not None], ".3f")
            uniq = list(dict.fromkeys(vals))
            span = ", ".join(uniq) if len(uniq) <= 4 else f"{uniq[0]} … {uniq[-1]} ({len(uniq)})"
            bad = sum(r["status"] != "ok" for r in frows)
            table.append([spec.title, f"`{factor}`", span, j_rng, j_d, t_rng, t_d, str(bad) if bad else ""])
        doc.table(["study", "factor", "values", J_LABEL, "Δ j_max", T_LABEL, "Δ t_start", "not ok"], table)
        doc.p("\"not ok\": runs that did not ignite or failed (their t_start is missing from the spread).")

    for spec in study.specs:
        doc.h(2, spec.title)
        if spec.description:
            doc.p(spec.description)
        doc.p(f"Base scenario `{spec.base_path.as_posix()}`; fixed overrides: {_overrides_text(spec.fixed)}"
              + (f"; crossed with condition points {', '.join(spec.points)}" if spec.points else "") + ".")
        for sp, factor, frows in sections:
            if sp is not spec:
                continue
            name = f"{_slug(spec.name)}__{_slug(factor)}.png"
            if factor == "variant":
                _variant_section(doc, spec, frows, fig_dir / name, figures)
            else:
                _sweep_section(doc, spec, factor, frows, fig_dir / name, figures)
            doc.img(f"{FIG_DIR}/{name}", f"{spec.title}: {factor}")

    failed = [r for r in rows if r["status"] == "error"]
    if failed:
        doc.h(2, "Failed runs")
        doc.table(["run", "study", "factor", "value", "point", "error"],
                  [[r["run"], r["study"], f"`{r['factor']}`", _fmt_value(_value(r)), r["point"], r["error"]]
                   for r in failed])
    draw_figures(figures, workers)
    md = out / "report.md"
    outdir.write_text(md, doc.markdown())
    outdir.write_text(out / "report.html", doc.html(study.title))
    return md


def _draw(job: tuple) -> None:
    fn, args = job
    fn(*args)


def draw_figures(jobs: list[tuple], workers: int = 1) -> None:
    """Draw the figure jobs (function, arguments): in this process, or spread over ``workers``
    forked processes (matplotlib's drawing is the report's cost: ~0.15 s a figure)."""
    import multiprocessing as mp
    outdir.adopt(*(a for _, args in jobs for a in args if isinstance(a, Path)))    # one manifest write for all
    n = min(workers, len(jobs))
    if n > 1 and "fork" in mp.get_all_start_methods():
        with mp.get_context("fork").Pool(n) as pool:
            pool.map(_draw, jobs, chunksize=1)
    else:
        for job in jobs:
            _draw(job)


def _sweep_section(doc: Doc, spec, factor: str, rows: list[dict], fig: Path, figures: list) -> None:
    ref = spec.reference(factor)
    doc.h(3, factor_label(factor))
    if factor in _ignored(rows):
        doc.p(f"Note: engine model `{_engine_model(rows)}` does not use `{factor}`; "
              "the indexes cannot change along this factor.")
    points = [v for v in spec.sweep.get(POINT_KEY, [])] + list(spec.points or [])
    figures.append((sweep_figure, (f"{spec.title}: {factor}", factor, rows, ref, fig,
                                   point_labels(spec.base, points))))
    crossed = any(r["point"] for r in rows)
    table = []
    for r in rows:
        v = _value(r)
        base = " (base)" if (_is_number(v) and _is_number(ref) and float(v) == float(ref)) or v == ref else ""
        table.append([_fmt_value(v) + base] + ([r["point"]] if crossed else [])
                     + [_fmt(_num(r["j_max"]), ".1f"), _fmt(_num(r["t_start"]), ".3f"),
                        r["status"] + (f" ({r['error']})" if r["error"] else "")])
    doc.table([factor] + (["point"] if crossed else []) + [J_LABEL, T_LABEL, "status"], table)


def _variant_section(doc: Doc, spec, rows: list[dict], fig: Path, figures: list) -> None:
    doc.h(3, "Variants")
    doc.table(["variant", "overrides (on top of the base)"],
              [[name, _overrides_text(ov)] for name, ov in spec.variants])
    ignored = _ignored(rows) & {k for _, ov in spec.variants for k in ov}
    if ignored:
        doc.p(f"Note: engine model `{_engine_model(rows)}` does not use "
              + ", ".join(f"`{k}`" for k in sorted(ignored)) + ".")
    figures.append((variant_figure, (spec.title, rows, fig, point_labels(spec.base, spec.points or []))))
    names = [n for n, _ in spec.variants]
    if spec.points:
        for col, label, f in (("j_max", J_LABEL, ".1f"), ("t_start", T_LABEL, ".3f")):
            cell = {(_value(r), r["point"]): r for r in rows}
            table = [[p] + [_fmt(_num(cell[(n, p)][col]), f) if (n, p) in cell and cell[(n, p)]["status"] != "error"
                            else "error" for n in names] for p in spec.points]
            doc.p(f"**{label}** per condition point:")
            doc.table(["point"] + names, table)
    else:
        doc.table(["variant", J_LABEL, T_LABEL, "status"],
                  [[_fmt_value(_value(r)), _fmt(_num(r["j_max"]), ".1f"), _fmt(_num(r["t_start"]), ".3f"),
                    r["status"] + (f" ({r['error']})" if r["error"] else "")] for r in rows])
