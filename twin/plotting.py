"""Figures of a run: the engine start at a glance."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

import numpy as np  # noqa: E402

from controllers.sequencer import STAGE_NAMES  # noqa: E402

from .comfort import weighted  # noqa: E402

RPM = 60.0 / (2.0 * 3.141592653589793)

#: one colour per machine on every panel and figure (speed, torque, power, envelopes)
COLOURS = {"engine": "C0", "mg1": "C1", "mg2": "C2", "ring": "C4", "brake": "C7", "bus": "k"}
STAGE_COLOURS = {1: "0.6", 2: "C8", 3: "C3", 4: "C9"}       # EV, B1 release, cranking, ECVT (sequencer ids)
LABELS = {"engine": "engine", "mg1": "MG1", "mg2": "MG2", "ring": "ring", "brake": "B1 brake"}


def title_of(result) -> str:
    """What ran: the scenario and its overrides."""
    return result.scenario.label()


def _stage_marks(axes, stage_start_s: dict) -> None:
    """Dashed lines at each stage change on every panel, and the stage names in a strip above the
    top panel (outside the data: never under a legend), staggered in two rows when close."""
    marks = sorted(stage_start_s.items())
    for a in axes:
        for stage, t_stage in marks:
            if stage > 1:
                a.axvline(t_stage, color="0.4", ls="--", lw=0.8)
    top = axes[0]
    x0, x1 = top.get_xlim()
    last, row = None, 0
    for stage, t_stage in marks:
        close = last is not None and (t_stage - last) < 0.09 * (x1 - x0)
        row = 1 - row if close else 0
        top.annotate(STAGE_NAMES[stage], (t_stage, 1.0), xycoords=("data", "axes fraction"),
                     xytext=(2, 3 + 11 * row), textcoords="offset points", fontsize=8, color="0.25",
                     annotation_clip=False)
        last = t_stage


def _legend_right(a) -> None:
    a.legend(loc="center left", bbox_to_anchor=(1.005, 0.5), fontsize=8, frameon=False)


def plot_start(result, path: str | Path | None = None):
    s, m = result.series, result.metrics
    t = s["t_s"]
    fig, ax = plt.subplots(5, 1, figsize=(10, 12), sharex=True)
    fig.subplots_adjust(left=0.09, right=0.83, top=0.92, bottom=0.06, hspace=0.12)
    for name in ("engine", "mg1", "mg2", "ring"):
        ax[0].plot(t, s[f"w_{name}_rad_s"] * RPM, color=COLOURS[name], label=LABELS[name])
    ax[0].set_ylabel("speed [rpm]")
    for name, col in (("engine", "T_engine_Nm"), ("mg1", "T_mg1_Nm"), ("mg2", "T_mg2_Nm"),
                      ("brake", "T_brake_b1_Nm")):
        ax[1].plot(t, s[col], color=COLOURS[name], label=LABELS[name], lw=1.0 if name == "engine" else 1.4)
    ax[1].set_ylabel("torque [N·m]")
    ax[2].plot(t, s["a_vehicle_m_s2"], color="k", lw=0.8, label="vehicle")
    ax[2].set_ylabel("vehicle accel. [m/s²]")
    a_w = weighted(s["a_vehicle_m_s2"], float(np.median(np.diff(t))))
    comfort = (f"\nr.m.s. {m['a_w_rms']:.3f} m/s²\nVDV {m['vdv']:.3f} m/s^1.75"
               if m.get("a_w_rms") is not None else "")
    ax[3].plot(t, a_w, color="C0", lw=0.8, label=f"W_d-weighted\n(ISO 2631-1){comfort}")
    ax[3].set_ylabel("weighted accel. [m/s²]")
    ax[4].plot(t, s["jerk_m_s3"], color="C3", lw=0.8, label=f"jerk\n({m['jerk_filter_Hz']:.3g} Hz low-pass)")
    ax[4].set_ylabel("jerk [m/s³]")
    ax[4].set_xlabel("time [s]")
    lo, hi = m["jerk_window_s"]
    ax[3].axvspan(lo, hi, color="C0", alpha=0.07, label="window")
    ax[4].axvspan(lo, hi, color="C3", alpha=0.07, label="j_max window")
    w = (t >= lo) & (t <= hi)
    if w.any() and m.get("j_max") is not None:
        k = np.flatnonzero(w)[np.argmax(np.abs(s["jerk_m_s3"][w]))]
        ax[4].plot(t[k], s["jerk_m_s3"][k], "o", color="C3", ms=6, mfc="none", mew=1.5,
                   label=f"j_max {m['j_max']:.1f} m/s³\nat {t[k]:.3f} s")
        for a in ax[:4]:
            a.axvline(t[k], color="C3", lw=0.6, alpha=0.5)
    for a in ax:
        a.grid(alpha=0.3)
        _legend_right(a)
    ax[0].set_xlim(t[0], t[-1])
    _stage_marks(ax, result.info.get("stage_start_s", {}))
    ts = m["t_start"]
    fig.suptitle(f"{title_of(result)}\nj_max = {m['j_max']:.1f} m/s³, "
                 + (f"t_start = {ts:.3f} s" if ts is not None else f"not started ({m['status']})"), fontsize=11)
    if path is not None:
        fig.savefig(path, dpi=100)
        plt.close(fig)
    return fig


def plot_electrical(result, path: str | Path | None = None, envelopes: dict | None = None):
    """Battery power against its limits, SOC/voltage, and each motor's operating points
    on its torque envelope (at the run's highest and lowest bus voltage), coloured by stage.
    ``envelopes``: Result.envelopes(), when computed already (a figure process has no motors)."""
    s = result.series
    envelopes = result.envelopes() if envelopes is None else envelopes
    t = s["t_s"]
    fig = plt.figure(figsize=(11, 8))
    gs = fig.add_gridspec(2, 2, left=0.07, right=0.93, top=0.9, bottom=0.07, hspace=0.3, wspace=0.3)
    ax = fig.add_subplot(gs[0, 0])
    ax.plot(t, s["P_bus_W"] / 1e3, color=COLOURS["bus"], label="bus (MG1 + MG2)")
    ax.plot(t, s["P_mg1_W"] / 1e3, lw=0.9, color=COLOURS["mg1"], label="MG1")
    ax.plot(t, s["P_mg2_W"] / 1e3, lw=0.9, color=COLOURS["mg2"], label="MG2")
    ax.plot(t, s["P_discharge_limit_W"] / 1e3, "r--", label="discharge limit")
    ax.plot(t, s["P_charge_limit_W"] / 1e3, "b--", label="charge limit")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("electrical power [kW] (> 0 discharging)")
    y0, y1 = ax.get_ylim()
    ax.set_ylim(y0, y1 + 0.35 * (y1 - y0))          # room above the discharge limit for the legend
    ax.legend(fontsize=7, ncol=3, loc="upper center")
    ax.grid(alpha=0.3)
    ax.set_title("battery power and its limits", fontsize=9)
    ax2 = fig.add_subplot(gs[0, 1])
    ax2.plot(t, s["soc_pct"], color="C9")
    ax2.set_ylabel("SOC [%]", color="C9")
    ax2.set_xlabel("time [s]")
    ax2.yaxis.set_major_locator(MaxNLocator(5))
    ax2.yaxis.get_major_formatter().set_useOffset(False)
    ax3 = ax2.twinx()
    ax3.plot(t, s["u_dc_V"], color="C5")
    ax3.set_ylabel("bus voltage [V]", color="C5")
    ax3.yaxis.set_major_locator(MaxNLocator(5))
    ax2.grid(alpha=0.3)
    ax2.set_title("state of charge and bus voltage", fontsize=9)
    for k, (name, col) in enumerate((("mg1", "T_mg1_Nm"), ("mg2", "T_mg2_Nm"))):
        a = fig.add_subplot(gs[1, k])
        env = envelopes.get(name)
        if env:
            for label, (w, tmax) in env.items():
                w = np.asarray(w)
                a.plot(w * RPM, tmax, "k-" if "max" in label else "k:", lw=1, label=f"envelope, {label}")
                a.plot(w * RPM, -np.asarray(tmax), "k-" if "max" in label else "k:", lw=1)
        stage = np.asarray(s["stage"])
        for st, st_name in STAGE_NAMES.items():
            on = stage == st
            if on.any():
                a.plot(s[f"w_{name}_rad_s"][on] * RPM, s[col][on], ".", ms=2.5, color=STAGE_COLOURS[st],
                       label=st_name)
        a.set_xlabel(f"{LABELS[name]} speed [rpm]")
        a.set_ylabel("torque [N·m]")
        a.set_title(f"{LABELS[name]} operating points on its torque envelope", fontsize=9, color=COLOURS[name])
        a.xaxis.set_major_locator(MaxNLocator(6))
        a.grid(alpha=0.3)
        a.legend(fontsize=7, loc="lower left", ncol=2, markerscale=3)
    fig.suptitle(f"Battery and motors: {title_of(result)}", fontsize=11)
    if path is not None:
        fig.savefig(path, dpi=100)
        plt.close(fig)
    return fig
