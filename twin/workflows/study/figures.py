"""A study's figures: one per factor, j_max and t_start against it side by side (numeric axis
for numbers, log-scaled when the values span more than 20×; categories for strings and
true/false, as bars when there are at most three; a value "none" among numbers is a dashed
level; condition points labelled with their speed and ring torque). Variant studies get
grouped bars per condition point. With posterior draws (hevtwin study --posterior), the 5-95 %
band of the draws is shaded behind each line (error bars on bars), and a value where some draws
did not start is marked at the top edge with their count; the validity map (validity.py) adds
the predictive band and the study's released numbers."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from twin import figure_check, outdir  # noqa: E402
from twin.plotting import variant_colours  # noqa: E402
from twin.workflows.runs.doc import factor_label  # noqa: E402

from .cells import J_LABEL, T_LABEL, _fmt, _fmt_value, _is_number, _num, _value  # noqa: E402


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


def point_conditions(base, points) -> dict[str, tuple[float, float]]:
    """``{"A": (20.0, 290.0)}``: each start condition point's vehicle speed [km/h] and ring demand
    torque [N·m] on the base scenario (twin.operating_point.condition_point)."""
    from twin.operating_point import condition_point
    out = {}
    for p in points:
        try:
            v, d = condition_point(base.with_overrides({POINT_KEY: p}))
        except Exception:          # an unknown point is the table's error, not the figure's
            continue
        out[p] = (3.6 * v, d)
    return out


def _tick_point(point, conds: dict) -> str:
    """``A\\n20\\n290`` under a tick (POINT_AXIS names the units)."""
    return f"{point}\n{conds[point][0]:.0f}\n{conds[point][1]:.0f}" if point in conds else str(point)


def _legend_point(point: str, conds: dict) -> str:
    """``point A (20 km/h, 290 N·m)`` for a legend."""
    return f"point {point}" + (f" ({conds[point][0]:.0f} km/h, {conds[point][1]:.0f} N·m)" if point in conds else "")


NO_START = "no start"
DRAWS_NO_START = "draws with no start"
BAND = "5–95 % of the draws"
PREDICTIVE = "predictive 5–95 %"
RELEASED = "study's number"


def _no_start(a, x, first: bool, text: str = NO_START, draws: bool = False) -> None:
    """A run that did not start: a marker at the top edge above its x (never its censored value),
    named once in the legend; ``text`` is written beside it where there is room. ``draws``: the
    nominal run started but some of its draws did not (a grey marker; ``text`` their count)."""
    label = (DRAWS_NO_START if draws else NO_START) if first else None
    line, = a.plot([x], [0.95], "v", ms=7, color="k", mfc="0.6" if draws else "white", mew=1.3,
                   transform=a.get_xaxis_transform(), ls="none", label=label, zorder=4)
    line.set_gid(text)


def _once(a, label: str) -> str | None:
    """``label`` if the axes has no legend entry of that name yet."""
    return None if label in a.get_legend_handles_labels()[1] else label


def _key(row: dict) -> tuple[str, str]:
    return row["value"], row["point"]


def _q(b: dict | None, metric: str, q: str) -> float:
    x = (b or {}).get(metric)
    return x[q] if x else math.nan


def _edge_marks(a, x, row: dict, b: dict | None) -> None:
    """The top-edge marker of a value whose nominal run or some of whose draws did not start."""
    k = (b or {}).get("not_started", 0)
    count = f"{k}/{b['draws']} draws" if k else ""
    if row["status"] == "not_started":
        _no_start(a, x, _once(a, NO_START) is not None, NO_START + (f" ({count})" if k else ""))
    elif k:
        _no_start(a, x, _once(a, DRAWS_NO_START) is not None, f"{count} no start", draws=True)


def _fill(a, xs: list, bs: list, metric: str, color, alpha: float, label: str) -> float:
    """The band q05-q95 of ``bs`` (a band per x, None: none) shaded behind the line (a value whose
    neighbours have none gets an error bar); the largest q95 (0 if none)."""
    lo = [_q(b, metric, "q05") for b in bs]
    hi = [_q(b, metric, "q95") for b in bs]
    if not any(math.isfinite(h) for h in hi):
        return 0.0
    a.fill_between(xs, lo, hi, color=color, alpha=alpha, lw=0, label=_once(a, label), zorder=1)
    for i, h in enumerate(hi):
        alone = all(not math.isfinite(hi[j]) for j in (i - 1, i + 1) if 0 <= j < len(hi))
        if math.isfinite(h) and alone:
            a.errorbar([xs[i]], [0.5 * (lo[i] + h)], yerr=[[0.5 * (h - lo[i])]], fmt="none", ecolor=color,
                       alpha=min(1.0, 2 * alpha), elinewidth=4, zorder=1)
    return max(h for h in hi if math.isfinite(h))


def _errorbar(a, x, b: dict | None, metric: str, predictive: bool = False) -> float:
    """The draws' median and 5-95 % band as an error bar at ``x`` (bars; ``predictive``: the
    predictive band, a wide pale bar behind); its q95 (0 if none)."""
    m = (b or {}).get(metric)
    if not m:
        return 0.0
    style = (dict(ecolor="0.55", alpha=0.45, elinewidth=6, capsize=0, label=_once(a, PREDICTIVE), zorder=2)
             if predictive else dict(ecolor="0.15", elinewidth=1.0, capsize=3, label=_once(a, BAND), zorder=3))
    a.errorbar([x], [m["median"]], yerr=[[m["median"] - m["q05"]], [m["q95"] - m["median"]]], fmt="none", **style)
    return m["q95"]


def _released(a, x, y: float | None) -> float:
    """The study's released number at ``x`` as a diamond; its value (0 if none)."""
    if y is None:
        return 0.0
    a.plot([x], [y], "D", ms=6, color="crimson", mec="k", mew=0.6, ls="none", label=_once(a, RELEASED), zorder=5)
    return y


def _label_no_starts(fig, ax) -> None:
    """"no start" (or how many draws did not start) beside each no-start marker where there is room,
    clear of the axes' other texts (the legend names the markers); the layout is fixed first (the
    labels are placed in display units)."""
    fig.canvas.draw()
    fig.set_layout_engine("none")
    r = fig.canvas.get_renderer()
    for a in ax:
        y = a.get_ylim()[0] + 0.95 * (a.get_ylim()[1] - a.get_ylim()[0])
        marks = [(x, h.get_gid() or NO_START) for h in a.lines if h.get_marker() == "v" for x in h.get_xdata()]
        figure_check.place_labels(a, [(x, y) for x, _ in marks], [t for _, t in marks], fontsize=7, marker_pt=8,
                                  radii_pt=(3, 6), crowded="skip", color="0.2",
                                  avoid=[figure_check._text_box(t, r) for t in a.texts])


def _headroom(a, top: float | None, frac: float = 0.14) -> None:
    """From 0 to above the largest value drawn (room for the no-start markers at the top edge)."""
    a.set_ylim(0.0, (top if top and top > 0 else 1.0) * (1.0 + frac))


def _point_colour(point: str):
    """One colour per condition point, the same in every figure (A–H: Dark2, I: black)."""
    if len(point) == 1 and "A" <= point <= "H":
        return matplotlib.colormaps["Dark2"](ord(point) - ord("A"))
    return "k" if point == "I" else "C0"


def _legend_entries(ax) -> tuple[list, list]:
    """Both panels' legend entries once each, the no-start markers and "base" last."""
    handles, labels = [], []
    for a in ax:
        for h, lab in zip(*a.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    order = sorted(range(len(labels)), key=lambda i: (labels[i] in (NO_START, DRAWS_NO_START, "base"),
                                                      labels[i] == "base"))
    return [handles[i] for i in order], [labels[i] for i in order]


def _bars(ax, groups: dict, cats: list, conds: dict, tops: list, bands: dict | None = None,
          predictive: dict | None = None, released: dict | None = None) -> None:
    """Grouped bars of a categorical factor with few levels (on/off): one bar per value (the
    draws' bands as error bars, the released numbers as diamonds: see sweep_figure)."""
    n = max(len(groups), 1)
    width = 0.7 / n
    for gi, (point, grp) in enumerate(groups.items()):
        for k, a in enumerate(ax):
            col = ("j_max", "t_start")[k]
            for r in grp:
                x = cats.index(_value(r)) + (gi - (n - 1) / 2) * width
                y = _num(r[col])
                b = (bands or {}).get(_key(r))
                _edge_marks(a, x, r, b)
                if r["status"] == "not_started" or y is None:
                    continue
                a.bar(x, y, width=0.95 * width, color=_point_colour(point) if point else "C0",
                      label=(_legend_point(point, conds) if point else None)
                      if k == 0 and r is grp[0] else None)
                top = max(y, _errorbar(a, x, b, col), _errorbar(a, x, (predictive or {}).get(_key(r)), col, True),
                          _released(a, x, (released or {}).get(_key(r), {}).get(col)))
                a.annotate(_fmt(y, ".1f" if k == 0 else ".3f"), (x, top), xytext=(0, 5 if top > y else 2),
                           textcoords="offset points", ha="center", fontsize=7)
                tops[k] = max(tops[k], top)


def sweep_figure(title: str, factor: str, rows: list[dict], reference: Any, path: Path,
                 conds: dict[str, tuple[float, float]] | None = None, bands: dict | None = None,
                 predictive: dict | None = None, released: dict | None = None) -> None:
    """j_max and t_start against one swept factor (one line per condition point if crossed; bars
    for a categorical factor of up to three values, e.g. on/off). A run that did not start is a
    marker at the top edge, out of the line. ``conds``: speed and ring torque of the condition
    points, for ticks and legends (point_conditions). ``bands``: {(value cell, point): the draws'
    bands (cells.draw_bands)}, shaded behind the line; ``predictive``: the same for the predictive
    band (lighter, behind it); ``released``: {(value cell, point): {index: number}}, the study's
    numbers as diamonds."""
    conds = conds or {}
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
    tops = [0.0, 0.0]
    if bars:
        _bars(ax, groups, cats, conds, tops, bands, predictive, released)
    for point, grp in (groups.items() if not bars else ()):
        color = _point_colour(point) if point else "C0"
        label = _legend_point(point, conds) if point else None
        pts = [(_value(r), _num(r["j_max"]), _num(r["t_start"]), r["status"], r) for r in grp]
        if numeric:
            line = sorted((p for p in pts if _is_number(p[0])), key=lambda p: p[0])
            xs = [p[0] for p in line]
        else:
            line = pts
            xs = [cats.index(p[0]) for p in line]
        for k, a in enumerate(ax):
            metric = ("j_max", "t_start")[k]
            for src, alpha, name in ((predictive, 0.12, PREDICTIVE), (bands, 0.3, BAND)):
                if src:
                    tops[k] = max(tops[k], _fill(a, xs, [src.get(_key(p[4])) for p in line], metric, color, alpha,
                                                 name))
            xy = [(x, p[1 + k]) for x, p in zip(xs, line) if p[3] != "not_started" and p[1 + k] is not None]
            if xy:
                a.plot(*zip(*xy), marker="o", ms=5, lw=1.2, color=color, label=label if k == 0 else None)
                tops[k] = max(tops[k], max(y for _, y in xy))
            for x, p in zip(xs, line):
                _edge_marks(a, x, p[4], (bands or {}).get(_key(p[4])))
                tops[k] = max(tops[k], _released(a, x, (released or {}).get(_key(p[4]), {}).get(metric)))
            if numeric:
                for p in pts:
                    if not _is_number(p[0]) and p[1 + k] is not None and p[3] != "not_started":
                        a.axhline(p[1 + k], color=color, ls="--", lw=1.0,
                                  label=(f"{p[0]}" + (f", point {point}" if point else "")) if k == 0 else None)
                        tops[k] = max(tops[k], p[1 + k])
                        for src, alpha in ((predictive, 0.12), (bands, 0.3)):
                            b = (src or {}).get(_key(p[4]))
                            if b and b.get(metric):
                                a.axhspan(b[metric]["q05"], b[metric]["q95"], color=color, alpha=alpha, lw=0)
                                tops[k] = max(tops[k], b[metric]["q95"])
    for k, a in enumerate(ax):
        if numeric:
            if min(numbers) > 0 and max(numbers) / min(numbers) >= 20:
                a.set_xscale("log")
            if _is_number(reference):
                a.axvline(reference, color="0.5", ls=":", lw=1.2, label="base" if a is ax[0] else None)
            lo, hi = min(numbers), max(numbers)
            if a.get_xscale() == "log":
                a.set_xlim(lo / (hi / lo) ** 0.06, hi * (hi / lo) ** 0.06)
            else:
                pad = 0.06 * (hi - lo or abs(hi) or 1.0)
                a.set_xlim(lo - pad, hi + pad)
        else:
            # the base value named under its tick (a line would run through the bars' labels)
            ticks = [(_tick_point(c, conds) if factor == POINT_KEY else _fmt_value(c))
                     + (" (base)" if c == reference and factor != POINT_KEY else "") for c in cats]
            a.set_xticks(range(len(cats)), ticks, fontsize=8 if factor == POINT_KEY else None)
            a.set_xlim(-0.5, len(cats) - 0.5)
            if reference in cats and factor == POINT_KEY:
                a.axvline(cats.index(reference), color="0.5", ls=":", lw=1.2, label="base" if a is ax[0] else None)
        a.set_xlabel(POINT_AXIS if factor == POINT_KEY else factor_label(factor))
        _headroom(a, tops[k])             # honest scale: both indexes are > 0
    handles, labels = _legend_entries(ax)
    bottom = 0.27 if factor == POINT_KEY else 0.15
    if handles:
        ncol = min(len(handles), 3 if any(len(x) > 30 for x in labels) else 5)
        rows_ = -(-len(handles) // ncol)
        fig.legend(handles, labels, loc="lower center", ncol=ncol, fontsize=8, frameon=False,
                   bbox_to_anchor=(0.5, 0.0))
        bottom += 0.055 * rows_ + 0.02
    fig.subplots_adjust(bottom=bottom)
    _label_no_starts(fig, ax)
    outdir.savefig(fig, path, dpi=110)
    plt.close(fig)


def variant_figure(title: str, rows: list[dict], path: Path,
                   conds: dict[str, tuple[float, float]] | None = None, bands: dict | None = None,
                   colours: dict | None = None) -> None:
    """Grouped bars: j_max and t_start per condition point (or per variant), one colour per variant
    (``colours``: {variant: colour}, shared by a report's figures; default twin.plotting's palette).
    A run that did not start is a marker at the top edge, not a bar. ``conds``: speed and ring
    torque of the condition points, for the ticks (point_conditions). ``bands``: the draws' bands
    (as sweep_figure's), error bars on the bars."""
    conds = conds or {}
    variants = list(dict.fromkeys(_value(r) for r in rows))
    colours = colours or variant_colours(str(v) for v in variants)
    points = list(dict.fromkeys(r["point"] for r in rows))
    crossed = points != [""]
    fig, ax = _axes(title)
    width = 0.8 / len(variants) if crossed else 0.6
    tops = [0.0, 0.0]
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
                b = (bands or {}).get(_key(sel[p]))
                _edge_marks(a, x, sel[p], b)
                if sel[p]["status"] != "not_started" and y is not None:
                    xs.append(x)
                    ys.append(y)
                    tops[k] = max(tops[k], _errorbar(a, x, b, col))
            a.bar(xs, ys, width=width * 0.95, color=colours.get(str(var), "0.5"), label=str(var) if k == 0 else None)
            tops[k] = max([tops[k], *ys])
    for k, a in enumerate(ax):
        if crossed:
            a.set_xticks(range(len(points)), [_tick_point(p, conds) for p in points], fontsize=7 if conds else None)
            a.set_xlabel(POINT_AXIS if conds else "start condition point")
        else:
            a.set_xticks(range(len(variants)), [str(v) for v in variants], rotation=15)
        _headroom(a, tops[k])
    handles, labels = _legend_entries(ax)
    fig.legend(handles, labels, loc="outside lower center", ncols=min(len(handles), 5), fontsize=8)
    _label_no_starts(fig, ax)
    outdir.savefig(fig, path, dpi=110)
    plt.close(fig)


def _draw(job: tuple) -> None:
    fn, args, *kw = job
    fn(*args, **(kw[0] if kw else {}))


def draw_figures(jobs: list[tuple], workers: int = 1) -> None:
    """Draw the figure jobs (function, arguments): in this process, or spread over ``workers``
    forked processes (matplotlib's drawing is the report's cost: ~0.15 s a figure)."""
    import multiprocessing as mp
    # one colour per variant across all the report's figures
    palette = variant_colours(str(_value(r)) for fn, args, *_ in jobs if fn is variant_figure for r in args[1])
    jobs = [(fn, args, {"colours": palette}) if fn is variant_figure else (fn, args) for fn, args, *_ in jobs]
    outdir.adopt(*(a for _, args, *_ in jobs for a in args if isinstance(a, Path)))    # one manifest write for all
    n = min(workers, len(jobs))
    if n > 1 and "fork" in mp.get_all_start_methods():
        with mp.get_context("fork").Pool(n) as pool:
            pool.map(_draw, jobs, chunksize=1)
    else:
        for job in jobs:
            _draw(job)
