"""Figures of a run: the engine start at a glance."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import numpy as np  # noqa: E402

from controllers.sequencer import STAGE_NAMES  # noqa: E402

RPM = 60.0 / (2.0 * 3.141592653589793)


def plot_start(result, path: str | Path | None = None):
    s, m = result.series, result.metrics
    t = s["t_s"]
    fig, ax = plt.subplots(4, 1, figsize=(9, 10), sharex=True, constrained_layout=True)
    for name, label in (("engine", "engine"), ("mg1", "MG1"), ("mg2", "MG2"), ("ring", "ring")):
        ax[0].plot(t, s[f"w_{name}_rad_s"] * RPM, label=label)
    ax[0].set_ylabel("speed [rpm]")
    for col, label in (("T_mg1_Nm", "MG1"), ("T_mg2_Nm", "MG2"), ("T_engine_Nm", "engine"),
                       ("T_brake_b1_Nm", "B1 brake")):
        ax[1].plot(t, s[col], label=label)
    ax[1].set_ylabel("torque [N·m]")
    ax[2].plot(t, s["a_vehicle_m_s2"], color="k", lw=0.8)
    ax[2].set_ylabel("vehicle accel. [m/s²]")
    ax[3].plot(t, s["jerk_m_s3"], color="C3", lw=0.8)
    ax[3].set_ylabel(f"jerk [m/s³]\n({m['jerk_filter_Hz']:.3g} Hz low-pass)")
    ax[3].set_xlabel("time [s]")
    lo, hi = m["jerk_window_s"]
    ax[3].axvspan(lo, hi, color="C3", alpha=0.07, label="j_max window")
    for a in ax:
        for stage, t_stage in sorted(result.info.get("stage_start_s", {}).items()):
            if stage > 1:
                a.axvline(t_stage, color="0.4", ls="--", lw=0.8)
        a.grid(alpha=0.3)
    for stage, t_stage in sorted(result.info.get("stage_start_s", {}).items()):
        ax[0].annotate(STAGE_NAMES[stage], (t_stage, 1.0), xycoords=("data", "axes fraction"),
                       xytext=(3, -12), textcoords="offset points", fontsize=8)
    ax[0].legend(loc="upper left", fontsize=8, ncol=4)
    ax[1].legend(loc="upper left", fontsize=8, ncol=4)
    ts = m["t_start"]
    title = (f"{Path(result.scenario.source).name}: j_max = {m['j_max']:.1f} m/s³, "
             + (f"t_start = {ts:.3f} s" if ts is not None else f"not started ({m['status']})"))
    fig.suptitle(title)
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def plot_electrical(result, path: str | Path | None = None):
    """Battery power against its limits, SOC/voltage, and each motor's operating points
    on its torque envelope (at the run's highest and lowest bus voltage)."""
    s, envelopes = result.series, result.envelopes()
    t = s["t_s"]
    fig = plt.figure(figsize=(11, 7.5), constrained_layout=True)
    gs = fig.add_gridspec(2, 2)
    ax = fig.add_subplot(gs[0, 0])
    ax.plot(t, s["P_bus_W"] / 1e3, color="k", label="bus (MG1 + MG2)")
    ax.plot(t, s["P_mg1_W"] / 1e3, lw=0.8, label="MG1")
    ax.plot(t, s["P_mg2_W"] / 1e3, lw=0.8, label="MG2")
    ax.plot(t, s["P_discharge_limit_W"] / 1e3, "r--", label="discharge limit")
    ax.plot(t, s["P_charge_limit_W"] / 1e3, "b--", label="charge limit")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("electrical power [kW] (> 0 discharging)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax2 = fig.add_subplot(gs[0, 1])
    ax2.plot(t, s["soc_pct"], color="C2")
    ax2.set_ylabel("SOC [%]", color="C2")
    ax2.set_xlabel("time [s]")
    ax3 = ax2.twinx()
    ax3.plot(t, s["u_dc_V"], color="C4")
    ax3.set_ylabel("bus voltage [V]", color="C4")
    ax2.grid(alpha=0.3)
    for k, (name, col) in enumerate((("mg1", "T_mg1_Nm"), ("mg2", "T_mg2_Nm"))):
        a = fig.add_subplot(gs[1, k])
        env = envelopes.get(name)
        if env:
            for label, (w, tmax) in env.items():
                w = np.asarray(w)
                a.plot(w * RPM, tmax, "k-" if "max" in label else "k:", lw=1, label=f"envelope, {label}")
                a.plot(w * RPM, -np.asarray(tmax), "k-" if "max" in label else "k:", lw=1)
        sc = a.scatter(s[f"w_{name}_rad_s"] * RPM, s[col], c=t, s=4, cmap="viridis")
        a.set_xlabel(f"{name.upper()} speed [rpm]")
        a.set_ylabel("torque [N·m]")
        a.grid(alpha=0.3)
        a.legend(fontsize=7, loc="lower left")
        fig.colorbar(sc, ax=a, label="time [s]")
    fig.suptitle("Battery and motors")
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig
