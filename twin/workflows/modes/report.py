"""The `hevtwin modes` report: modes.md (+ .html), modes.csv and campbell.png."""
from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from twin import outdir
from twin.workflows.runs.doc import Doc

from . import modes as M

FILES = ("modes.md", "modes.html", "modes.csv", "campbell.png", "mode_shapes.png")
ROTORS_SHOWN = 3


def _shares(mode: M.Mode) -> str:
    top = sorted(mode.share.items(), key=lambda kv: -kv[1])[:ROTORS_SHOWN]
    return ", ".join(f"{name} {100 * s:.0f} %" for name, s in top)


def campbell(a: dict, path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from twin import figure_check
    from twin.plotting import chars_across
    n_fire = a["n_fire_rpm"]
    started = a["window"][1] < a["t"][-1]           # else the window runs to the end: no ignition
    n_max = max(1.15 * n_fire, 100.0)
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(11.5, 9), gridspec_kw={"height_ratios": [3, 2]})
    f_top = 1.25 * max([c["f_Hz"] for c in a["crossings"]] or [30.0])
    for k in M.ORDERS:                           # each order up to where it leaves the frame
        n = np.linspace(0.0, min(n_max, 60.0 * f_top / k), 200)
        ax.plot(n, k * n / 60.0, color="k", lw=1.0, ls="--" if k == 4 else "-", label=f"order {k}")
    styles = {M.CRANKING[0][0]: ("C0", "stage 1"), M.CRANKING[1][0]: ("C1", "stage 2")}
    for name, _, ms in a["states"]:
        if name in styles:
            col, lab = styles[name]
            for i, m in enumerate(ms):
                if m.f_Hz < f_top:
                    ax.axhline(m.f_Hz, color=col, lw=1.2, alpha=0.8,
                               label=f"cranking modes, damper {lab}" if i == 0 else None)
    for c in a["crossings"]:
        ax.plot(c["n_rpm"], c["f_Hz"], "o", mfc="none", color=styles[c["state"]][0], ms=7)
    if n_fire > 0.0:
        ax.axvline(n_fire, color="C3", lw=1.0, label=f"firing {n_fire:.0f} rpm" if started
                   else f"highest crank speed {n_fire:.0f} rpm (no start)")
    ax.set_xlim(0.0, n_max)
    ax.set_ylim(0.0, f_top)
    ax.set_xlabel("crank speed [rpm]")
    ax.set_ylabel("frequency [Hz]")
    import textwrap
    ax.set_title("\n".join(textwrap.wrap(f"{title}: Campbell diagram of the crank (crossings: when the run passes "
                                         f"them, time within ±{100 * M.DWELL_BAND:.0f} %)",
                                         chars_across(fig, 10.0, 0.8))), fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    t, w = a["t"], a["w"]
    lo, hi = a["window"]
    ax2.plot(t, w * M.RPM, color="C0", lw=0.7, alpha=0.6, label="crank speed")
    ax2.plot(t, a["w_mean"] * M.RPM, color="k", lw=1.2, label=f"mean ({M.MEAN_SPEED_HZ:g} Hz low-pass)")
    for c in a["crossings"]:
        ax2.axhline(c["n_rpm"], color=styles[c["state"]][0], lw=0.6, alpha=0.6)
        if c["t_s"] is not None:
            ax2.plot(c["t_s"], c["n_rpm"], "o", mfc="none", color=styles[c["state"]][0], ms=6)
    ax2.axvspan(lo, hi, color="C0", alpha=0.06, label="cranking")
    ax2.set_xlabel("time [s]")
    ax2.set_ylabel("crank speed [rpm]")
    speeds = np.concatenate([w * M.RPM, a["w_mean"] * M.RPM])
    ax2.set_ylim(min(0.0, 1.06 * float(np.min(speeds))), max(n_max, 1.06 * float(np.max(speeds))))
    ax2.set_xlim(float(t[0]), float(t[-1]))
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.tight_layout()
    fig.canvas.draw()
    xy = [(c["n_rpm"], c["f_Hz"]) for c in a["crossings"]]
    texts = ["not reached" if c["t_s"] is None else f"{c['t_s']:.3f} s, {1e3 * c['dwell_s']:.0f} ms"
             for c in a["crossings"]]
    figure_check.place_labels(ax, xy, texts, fontsize=8, marker_pt=10)
    outdir.savefig(fig, path, dpi=100)
    plt.close(fig)


def mode_shapes(a: dict, path: Path, title: str) -> None:
    """One panel per state: each mode's kinetic-energy share per rotor (the rotors that take part)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    states = a["states"]
    fig, axes = plt.subplots(len(states), 1, figsize=(10, 2.6 * len(states)), sharex=True)
    x = np.arange(len(M.DOFS))
    for ax, (name, _, ms) in zip(np.atleast_1d(axes), states):
        width = 0.8 / max(1, len(ms))
        for i, m in enumerate(ms):
            ax.bar(x + (i - (len(ms) - 1) / 2) * width, [m.share[r] for r in M.DOFS], width,
                   label=f"{m.f_Hz:.1f} Hz (ζ {m.zeta:.2f})")
        ax.set_ylabel("energy share")
        ax.set_ylim(0.0, 1.0)
        ax.set_title(name, fontsize=9, loc="left")
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xticks(x, M.DOFS, rotation=30)
    fig.suptitle(f"{title}: mode shapes (each rotor's share of the mode's kinetic energy)", fontsize=10)
    fig.tight_layout()
    outdir.savefig(fig, path, dpi=100)
    plt.close(fig)


def write(out: Path, a: dict, check: list, title: str, j_max_at: float | None) -> Path:
    doc = Doc()
    doc.h(1, f"Driveline modes along the start: {title}")
    doc.p("Linearised at frozen states with the numpy model of twin/linear.py (rotor inertias; meshes, "
          "shafts, TI shaft, damper and B1 as linear springs). Damped modes below "
          f"{M.F_MAX_HZ:g} Hz (the rigid drive mode and the kHz mesh modes left out); the mode shape as "
          f"each rotor's share of the mode's kinetic energy (the {ROTORS_SHOWN} largest). The model has "
          "no operating-point dependence: the condition points A–I share these modes.")
    for name, kw, ms in a["states"]:
        doc.h(2, name)
        doc.table(["f [Hz]", "damping ratio", "rotors (kinetic-energy share)"],
                  [[f"{m.f_Hz:.2f}", f"{m.zeta:.3f}", _shares(m)] for m in ms])
    doc.img("mode_shapes.png", "mode shapes")
    doc.h(2, "Check against Exudyn")
    doc.p("Undamped frequencies of the assembled Exudyn plant at rest (its own ODE2 eigenvalues) against the "
          "numpy model, washers stuck; and a free ring-down of the Exudyn model solved in time (the damper "
          "twisted 2° and let go, washer friction and engine drag removed) against the numpy model's damped "
          "frequency of that mode:")
    doc.table(["state", "Exudyn [Hz]", "numpy [Hz]", "largest relative difference"], check)
    if "crossings" in a:
        doc.h(2, "Campbell diagram")
        doc.p(f"The cranking modes against the crank speed, up to the firing speed ({a['n_fire_rpm']:.0f} rpm), "
              f"with the four-cylinder engine's orders {', '.join(map(str, M.ORDERS))}. For each crossing: "
              f"when this run's crank, at its mean speed (low-passed at {M.MEAN_SPEED_HZ:g} Hz), first reaches it "
              f"and how long it stays within ±{100 * M.DWELL_BAND:.0f} % of it while cranking."
              + (f" The run's j_max comes at {j_max_at:.3f} s." if j_max_at is not None else ""))
        doc.table(["damper", "order", "mode [Hz]", "crossing [rpm]", "reached at [s]", "dwell [ms]"],
                  [[c["state"].split(", ")[-1], str(c["order"]), f"{c['f_Hz']:.2f}", f"{c['n_rpm']:.0f}",
                    "—" if c["t_s"] is None else f"{c['t_s']:.3f}", f"{1e3 * c['dwell_s']:.0f}"]
                   for c in a["crossings"]])
        doc.img("campbell.png", "Campbell diagram")
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["state", "f_Hz", "zeta", *M.DOFS])
    for name, _, ms in a["states"]:
        for m in ms:
            w.writerow([name, f"{m.f_Hz:.6g}", f"{m.zeta:.6g}", *(f"{m.share[r]:.4g}" for r in M.DOFS)])
    outdir.write_text(out / "modes.csv", buf.getvalue())
    outdir.write_text(out / "modes.md", doc.markdown())
    outdir.write_text(out / "modes.html", doc.html(f"modes: {title}"))
    return out / "modes.md"
