"""Report figure: motored ripple torque T_ERT of the cylinder model against crank angle.

Constant crank speed, periodic steady state (two warm-up cycles), baseline
settings (the study's Table 2, docs/model.md §9: 25 °C coolant, 101 kPa, IVC 50°, ICA 95°, ERT 1).
Usage: ``python -m twin.workflows.figures.engine_ripple_plot out.png``.
"""
from __future__ import annotations

import math
import sys

import numpy as np

from bodies import datafile
from bodies.engine_cylinder import RPM, CylinderEngine

BASELINE = dict(coolant_temp_C=25.0, manifold_pressure_kPa=101.0, ivc_deg=50.0,
                initial_crank_angle_deg=95.0, ert_ratio=1.0)


def motored_cycle(rpm: float, step_deg: float = 0.5, **settings):
    """One 720° cycle at constant speed after two warm-up cycles.

    Returns (cylinder-1 cycle angle in deg, 0 = its gas-exchange TDC, sorted; recorded arrays in
    that order; mean T_ERT).
    """
    s = {**BASELINE, **settings}
    eng = CylinderEngine(datafile.load("engine"), **s)
    step = step_deg * math.pi / 180.0
    eng.run_constant_speed(rpm * RPM, 2, step)
    mean, rec = eng.run_constant_speed(rpm * RPM, 1, step, record=True)
    phi1 = (180.0 + s["initial_crank_angle_deg"] + np.degrees(rec["theta"])) % 720.0
    order = np.argsort(phi1)
    return phi1[order], {k: v[order] for k, v in rec.items()}, mean


def plot_ripple(path_png: str, speeds_rpm=(200.0, 800.0)) -> str:
    """Plot T_ERT and its parts (gas, inertia, friction) over one cycle at each speed; save to path_png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(speeds_rpm), 1, figsize=(8, 3.2 * len(speeds_rpm)), sharex=True)
    for ax, rpm in zip(np.atleast_1d(axes), speeds_rpm):
        ang, rec, mean = motored_cycle(rpm)
        ax.plot(ang, rec["T_ERT"], "k", lw=1.5, label="T_ERT")
        ax.plot(ang, rec["T_P"], "C0", lw=0.9, label="gas T_P")
        ax.plot(ang, rec["T_I"], "C1", lw=0.9, label="inertia T_I")
        ax.plot(ang, rec["T_F"], "C2", lw=0.9, label="friction T_F")
        ax.axhline(mean, color="k", ls=":", lw=0.8, label=f"cycle mean {mean:.1f} N·m")
        ax.set_title(f"motored at {rpm:.0f} rpm (25 °C, 101 kPa, IVC 50°)")
        ax.set_ylabel("torque [N·m]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=3)
    np.atleast_1d(axes)[-1].set_xlabel("cycle angle of cylinder 1 [deg] (0 = gas-exchange TDC, 360 = firing TDC)")
    np.atleast_1d(axes)[-1].set_xticks(np.arange(0, 721, 90))
    fig.tight_layout()
    from twin.outdir import save_figure_file
    save_figure_file(fig, path_png, dpi=120)
    plt.close(fig)
    return path_png


def main(argv: list[str]) -> int:
    print(plot_ripple(argv[0] if argv else "ripple.png"))
    return 0


if __name__ == "__main__":  # pragma: no cover
    from twin.workflows.figures import run_script
    sys.exit(run_script("engine_ripple_plot", lambda: main(sys.argv[1:])))
