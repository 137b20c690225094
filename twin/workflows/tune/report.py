"""Presentation of a tune: the text table and the error-vs-cost plot.

``rep`` is a session.TuneReport (not imported: session imports this module).
"""
from __future__ import annotations

import math
from pathlib import Path

from .ladder import INTEGRATOR_ORDER
from .measures import ERROR_DEFINITION, _fmt_err
from .recommend import CRITERIA, CRITERION_TEXT, margin


def one_line(exc: BaseException | str, limit: int = 200) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _fmt(v, spec) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, spec)


def format_table(rep: TuneReport) -> str:
    ref = rep.reference
    tol = rep.tolerances
    head = [f"hevtwin tune  {rep.scenario}  (engine.model = {rep.engine_model})",
            f"reference     {ref.setting.label()}: wall {ref.wall_s:.3f} s, j_max {_fmt(ref.j_max, '.3f')} m/s3, "
            f"t_start {_fmt(ref.t_start, '.4f')} s, status {ref.status}",
            "errors        " + ERROR_DEFINITION,
            "tolerances    " + ", ".join(
                f"{CRITERION_TEXT[c]} <= {_fmt_err(c, getattr(tol, c))}" if getattr(tol, c) is not None
                else f"{CRITERION_TEXT[c]} not checked" for c in CRITERIA),
            "wall          solver wall time, min over the repeats; RTF = simulated time / wall"]
    cols = ["#", "integrator", "h [s]", "rho", "ECU [s]", "out [s]", "wall [s]", "RTF", "j_max", "t_start",
            "e_jmax", "e_jerk", "e_a_v", "e_w_e", "e_tstart", "flags"]
    lines = []
    for i, r in enumerate([ref, *rep.rows]):
        s = r.setting
        e = r.errors
        lines.append(["ref" if r.is_reference else str(i), s.integrator, f"{s.step_s:g}",
                      f"{s.spectral_radius:g}" if s.integrator == "generalized_alpha" else "-",
                      f"{s.control_sample_s:g}", f"{s.output_sample_s:g}", _fmt(r.wall_s, ".3f"),
                      _fmt(r.rtf, ".1f"), _fmt(r.j_max, ".3f"), _fmt(r.t_start, ".4f"),
                      *(_fmt_err(c, e.get(c)) if r.ran else "-" for c in ("j_max", "jerk", "accel", "speed",
                                                                         "t_start")),
                      r.flags()])
    widths = [max(len(cols[k]), *(len(l[k]) for l in lines)) for k in range(len(cols) - 1)]
    fmt_row = lambda vals: "  ".join(v.rjust(w) if k not in (1,) else v.ljust(w)
                                     for k, (v, w) in enumerate(zip(vals, widths))) + "  " + vals[-1]
    body = [fmt_row(cols), *(fmt_row(l) for l in lines)]
    tail = []
    for r in rep.rows:
        if r.status in ("diverged", "unstable", "invalid") and r.message:
            tail.append(f"  {r.status:9s} {r.setting.label()}: {r.message}")
    rec = rep.recommendation
    if rec.row is not None:
        s = rec.row.setting
        tail.append(f"recommended   {s.label()}  (wall {rec.row.wall_s:.3f} s, RTF {rec.row.rtf:.1f}; "
                    f"reference wall {ref.wall_s:.3f} s) - {rec.reason}")
        for r in rec.near:
            tail.append(f"  about as cheap: {r.setting.label()} (wall {r.wall_s:.3f} s, "
                        f"worst error/tolerance {margin(r, tol):.2f})")
    else:
        tail.append(f"recommended   none - {rec.reason}")
    for n in rep.notes:
        tail.append(f"note          {n}")
    tail.append(f"tune wall     {rep.total_wall_s:.1f} s for {len(rep.rows) + 1} settings")
    return "\n".join(head + [""] + body + [""] + tail)


def _step_label(s) -> str:
    return f"{s.step_s:g}"


def plot_error_vs_cost(rep: TuneReport, path: str | Path) -> Path:
    """Each setting's error against its wall time, one panel per criterion; every step size named
    beside its points (the settings varied about it sit there together), the failed settings at the
    top, the axes wide enough for all of them."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter, NullFormatter

    from twin import figure_check
    from twin.plotting import chars_across, put_title
    panels = [("j_max", "j_max error (relative)"), ("jerk", "jerk trace error (rel. to max |j_ref|)"),
              ("speed", "engine speed error (rel. to max |w_ref|)"), ("accel", "vehicle accel. error (rel. to max |a_ref|)")]
    markers = {"generalized_alpha": "o", "trapezoidal": "s", "rk44": "^"}
    colors = {"generalized_alpha": "tab:blue", "trapezoidal": "tab:green", "rk44": "tab:red"}
    fig, axes = plt.subplots(2, 2, figsize=(12, 9))
    ran = [r for r in rep.rows if r.ran and r.wall_s]
    bad = [r for r in rep.rows if r.status in ("diverged", "unstable")]
    walls = [r.wall_s for r in ran] + [rep.reference.wall_s]
    floor = 1e-6
    labels = []                                   # (axes, [(x, y)], [text], [colour])
    for ax, (c, title) in zip(axes.flat, panels):
        ymax = 1.0
        ys_all = []
        for integ in INTEGRATOR_ORDER:
            pts = [r for r in ran if r.setting.integrator == integ]
            if not pts:
                continue
            for filled in (True, False):
                sel = [r for r in pts if r.qualifies == filled]
                if not sel:
                    continue
                y = [max(min(r.errors.get(c, math.inf), 1e3), floor) for r in sel]
                ymax = max(ymax, *y)
                ys_all += y
                ax.scatter([r.wall_s for r in sel], y, marker=markers.get(integ, "o"),
                           facecolors=colors.get(integ, "k") if filled else "none",
                           edgecolors=colors.get(integ, "k"), s=40,
                           label=f"{integ} ({'qualifies' if filled else 'over tolerance'})")
        rec = rep.recommendation.row
        if rec is not None:
            ax.scatter([rec.wall_s], [max(rec.errors.get(c, floor), floor)], marker="*", s=260, facecolors="none",
                       edgecolors="k", linewidths=1.5, label="recommended", zorder=5)
        lim = getattr(rep.tolerances, c)
        if lim is not None:
            ax.axhline(lim, color="k", ls="--", lw=0.8, label="tolerance")
        for r in bad:
            x = r.wall_s if r.wall_s else min(walls) * 0.7
            ax.scatter([x], [ymax * 2], marker="x", color=colors.get(r.setting.integrator, "k"), s=50,
                       label="diverged or unstable (at the top)")
        ax.axvline(rep.reference.wall_s, color="0.5", lw=0.8, ls=":")
        ax.text(rep.reference.wall_s, 0.02, " reference", transform=ax.get_xaxis_transform(), fontsize=7,
                rotation=90, color="0.4", va="bottom", ha="right")
        ax.set_xscale("log")
        ax.set_yscale("log")
        xs = walls + [min(walls) * 0.7] * bool(bad)
        ax.set_xlim(min(xs) / 1.6, max(xs) * 1.6)
        ax.set_ylim(min(ys_all + [floor]) / 4.0, ymax * 12.0)
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("solver wall time [s]  (min over repeats)")
        ax.set_title(title, fontsize=10)
        ax.grid(True, which="both", lw=0.3)
        # one label per step size and integrator, beside the cheapest of its points
        groups: dict = {}
        for r in ran:
            groups.setdefault((r.setting.integrator, r.setting.step_s), []).append(r)
        anchors = [min(g, key=lambda r: r.wall_s) for g in groups.values()]
        labels.append((ax, [(r.wall_s, max(min(r.errors.get(c, math.inf), 1e3), floor)) for r in anchors],
                       [_step_label(r.setting) for r in anchors], [colors.get(r.setting.integrator, "k") for r in anchors],
                       [(r.wall_s if r.wall_s else min(walls) * 0.7, ymax * 2) for r in bad],
                       [f"{r.status} {r.setting.integrator} h={r.setting.step_s:g}" for r in bad]))
    uniq = {}
    for ax in axes.flat:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            uniq.setdefault(lab, h)
    from matplotlib.lines import Line2D
    uniq["h [s]: step size, beside its cheapest point"] = Line2D([], [], ls="none")
    fig.legend(uniq.values(), uniq.keys(), loc="lower center", ncol=4, fontsize=8, frameon=False)
    import textwrap
    top = put_title(fig, textwrap.wrap(f"hevtwin tune: error vs cost - {Path(rep.scenario).name} "
                                       f"(reference {rep.reference.setting.label()})", chars_across(fig, 10.0)),
                    size=10.0)
    fig.tight_layout(rect=(0, 0.08, 1, 1.0 - top))
    fig.canvas.draw()
    for ax, xy, texts, cols, bad_xy, bad_texts in labels:
        figure_check.place_labels(ax, bad_xy, bad_texts, fontsize=7, marker_pt=9)
        placed = figure_check.place_labels(ax, xy, texts, fontsize=7, marker_pt=9, avoid=_marker_boxes(ax),
                                           crowded="skip")
        for a, col in zip(placed, cols):
            if a is not None:
                a.set_color(col)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def _marker_boxes(ax) -> list:
    """Display boxes of the axes' scatter points and of its texts (the labels placed so far)."""
    import numpy as np
    from matplotlib.text import Text
    from matplotlib.transforms import Bbox
    r = ax.figure.canvas.get_renderer()
    out = []
    for col in ax.collections:
        offs = np.asarray(col.get_offsets(), dtype=float).reshape(-1, 2)
        if not len(offs):
            continue
        h = 0.5 * float(np.sqrt(np.max(col.get_sizes()))) * ax.figure.dpi / 72.0
        for x, y in col.get_offset_transform().transform(offs):
            out.append(Bbox([[x - h, y - h], [x + h, y + h]]))
    out += [Text.get_window_extent(t, r) for t in ax.texts]
    return out
