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


def plot_error_vs_cost(rep: TuneReport, path: str | Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter, NullFormatter
    panels = [("j_max", "j_max error (relative)"), ("jerk", "jerk trace error (rel. to max |j_ref|)"),
              ("speed", "engine speed error (rel. to max |w_ref|)"), ("accel", "vehicle accel. error (rel. to max |a_ref|)")]
    markers = {"generalized_alpha": "o", "trapezoidal": "s", "rk44": "^"}
    colors = {"generalized_alpha": "tab:blue", "trapezoidal": "tab:green", "rk44": "tab:red"}
    fig, axes = plt.subplots(2, 2, figsize=(12, 8.5))
    ran = [r for r in rep.rows if r.ran and r.wall_s]
    walls = [r.wall_s for r in ran] + [rep.reference.wall_s]
    floor = 1e-6
    for ax, (c, title) in zip(axes.flat, panels):
        ymax = 1.0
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
        bad = [r for r in rep.rows if r.status in ("diverged", "unstable")]
        for r in bad:
            x = r.wall_s if r.wall_s else min(walls) * 0.7
            ax.scatter([x], [ymax * 2], marker="x", color=colors.get(r.setting.integrator, "k"), s=50)
            ax.annotate(f"{r.status} {r.setting.integrator} h={r.setting.step_s:g}", (x, ymax * 2), fontsize=7,
                        xytext=(4, -10), textcoords="offset points")
        ax.axvline(rep.reference.wall_s, color="0.5", lw=0.8, ls=":")
        ax.text(rep.reference.wall_s, 0.02, " reference", transform=ax.get_xaxis_transform(), fontsize=7,
                rotation=90, color="0.4", va="bottom", ha="right")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("solver wall time [s]  (min over repeats)")
        ax.set_title(title, fontsize=10)
        ax.grid(True, which="both", lw=0.3)
    h, l = axes.flat[0].get_legend_handles_labels()
    uniq = dict(zip(l, h))
    fig.legend(uniq.values(), uniq.keys(), loc="lower center", ncol=4, fontsize=8)
    fig.suptitle(f"hevtwin tune: error vs cost - {Path(rep.scenario).name} (reference {rep.reference.setting.label()})",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0.07, 1, 0.96))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)
