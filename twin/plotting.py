"""Figures of a run: the engine start at a glance (start.png) and its battery and motors
(electrical.png); the colours and title lines the workflows' figures share."""
from __future__ import annotations

import math
import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

import numpy as np  # noqa: E402

from controllers.sequencer import STAGE_NAMES  # noqa: E402

from . import figure_check  # noqa: E402
from .butterworth import butter2, filtfilt  # noqa: E402
from .comfort import weighted  # noqa: E402

RPM = 60.0 / (2.0 * 3.141592653589793)

#: one colour per machine on every panel and figure (speed, torque, power, envelopes)
COLOURS = {"engine": "C0", "mg1": "C1", "mg2": "C2", "ring": "C4", "brake": "C5", "bus": "k"}
#: one colour per stage (sequencer ids: EV, B1 release, cranking, ECVT), used for nothing else
STAGE_COLOURS = {1: "0.5", 2: "C8", 3: "C6", 4: "C9"}
LABELS = {"engine": "engine", "mg1": "MG1", "mg2": "MG2", "ring": "ring", "brake": "B1 brake"}
J_MAX_COLOUR = "C3"
LIMIT_COLOUR = "C3"
SOC_COLOUR = "darkgoldenrod"
WEIGHTED_COLOUR = "navy"
MEAN_SPEED_HZ = 2.0          # the crank's mean speed: below its compression pulses (as `hevtwin modes`)
ORDERS = (2, 4)              # the four-cylinder engine's firing orders (as `hevtwin modes`)

#: one colour per variant in every figure of every report (a study's variants, the optimiser's
#: compared settings); other names get the spare colours in the order they first appear
VARIANT_COLOURS = {"BC": "tab:blue", "compensation": "tab:orange", "IVCT + ICA": "tab:purple",
                   "synthesis": "tab:red", "optimum": "tab:green"}
_SPARE = ("tab:cyan", "tab:olive", "tab:brown", "tab:pink", "tab:gray", "navy", "darkgoldenrod", "teal",
          "maroon", "yellowgreen", "slateblue", "sandybrown")


def variant_colours(names) -> dict[str, str]:
    """{name: colour} for variants: the fixed colours by name, the spare ones in order for the
    others. Pass every variant a report draws at once, so a name has one colour in all its figures."""
    out, k = {}, 0
    for n in dict.fromkeys(str(x) for x in names):
        if n in VARIANT_COLOURS:
            out[n] = VARIANT_COLOURS[n]
        else:
            out[n], k = _SPARE[k % len(_SPARE)], k + 1
    return out


def title_of(result) -> str:
    """What ran: the scenario and its overrides."""
    return result.scenario.label()


def title_lines(name: str, overrides: list[str], width_chars: int) -> tuple[list[str], list[str]]:
    """(main lines, small lines) of a title naming ``name`` and its overrides (``key=value``): one
    line when it fits in ``width_chars``, else the name with the count, and the overrides listed
    beneath, wrapped."""
    one = name + (" + " + ", ".join(overrides) if overrides else "")
    if len(one) <= width_chars:
        return [one], []
    small = textwrap.wrap(", ".join(overrides), int(width_chars * 1.25), break_on_hyphens=False)
    return [f"{name} + {len(overrides)} overrides:"], small


def put_title(fig, main: list[str], small: list[str] = (), size: float = 11.0, small_size: float = 8.5) -> float:
    """The title's lines centred at the top of ``fig``; returns the figure fraction they take."""
    h = fig.get_figheight() * 72.0
    y = 1.0 - 6.0 / h
    for text, s in [(x, size) for x in main] + [(x, small_size) for x in small]:
        fig.text(0.5, y, text, ha="center", va="top", fontsize=s)
        y -= 1.32 * s / h
    return 1.0 - y + 4.0 / h


def chars_across(fig, size: float, frac: float = 0.94) -> int:
    """About how many characters of ``size`` pt fit across ``frac`` of the figure."""
    return int(frac * fig.get_figwidth() * 72.0 / (0.62 * size))


def _run_title(fig, result, headline: str | None, prefix: str = "") -> float:
    sc = result.scenario
    from .scenario import _toml_value_text
    name = Path(sc.source).stem if sc.source and not sc.source.startswith("<") else str(sc.source)
    main, small = title_lines(prefix + name, [f"{k}={_toml_value_text(v)}" for k, v in sc.overrides.items()],
                              chars_across(fig, 11.0))
    return put_title(fig, main + ([headline] if headline else []), small)


def _legend_right(a, **kw) -> None:
    a.legend(**{"loc": "center left", "bbox_to_anchor": (1.005, 0.5), "fontsize": 8, "frameon": False, **kw})


def _stage_spans(stage_start_s: dict, t_end: float) -> list[tuple[int, float, float]]:
    marks = sorted(stage_start_s.items(), key=lambda kv: kv[1])
    return [(st, t0, marks[i + 1][1] if i + 1 < len(marks) else t_end) for i, (st, t0) in enumerate(marks)]


def _stage_strip(ax, spans, names: dict) -> None:
    """The stages as coloured bands along the time axis, their names in one row above them (moved
    apart where they would overlap, with a leader to their band)."""
    ax.set_ylim(0.0, 1.0)
    ax.set_yticks([])
    ax.tick_params(axis="x", which="both", bottom=False, labelbottom=False)
    for side in ("left", "right", "top", "bottom"):
        ax.spines[side].set_visible(False)
    r = ax.figure.canvas.get_renderer()
    texts, centres = [], []
    for st, lo, hi in spans:
        ax.axvspan(lo, hi, ymin=0.0, ymax=0.4, color=STAGE_COLOURS.get(st, "0.7"), alpha=0.5, lw=0)
        c = 0.5 * (lo + hi)
        centres.append(c)
        texts.append(ax.text(c, 0.5, names.get(st, STAGE_NAMES.get(st, str(st))), ha="center", va="bottom",
                             fontsize=9.5, color="0.1", transform=ax.get_xaxis_transform()))
    if not texts:
        return
    px = [ax.transData.transform((c, 0.0))[0] for c in centres]
    widths = [t.get_window_extent(r).width for t in texts]
    new = figure_check.spread(px, widths, ax.bbox.x0 + 2, ax.bbox.x1 - 2, gap=8.0)
    inv = ax.transData.inverted()
    for t, c, p0, p1 in zip(texts, centres, px, new):
        if abs(p1 - p0) > 2.0:
            x = inv.transform((p1, 0.0))[0]
            t.set_x(x)
            ax.plot([c, x], [0.4, 0.5], color="0.4", lw=0.6, transform=ax.get_xaxis_transform())


def crank_crossings(sc, n_max_rpm: float) -> list[tuple[int, float, float]]:
    """(order, mode frequency [Hz], crank speed [rpm]) of every crossing below ``n_max_rpm`` of the
    firing orders with the cranking modes (B1 open, damper washers slipping, the damper at its
    first- and at its second-stage rate; damped modes 0.05–200 Hz of twin/linear.py): the speeds
    `hevtwin modes` marks on its Campbell diagram."""
    import scipy.linalg as sla

    from . import linear, parameters
    p = parameters.build(sc)
    out = []
    for stage in (1, 2):
        M, C, K = linear.matrices(p, carrier_locked=False, tds_stuck=False, tds_stage=stage)
        n = M.shape[0]
        Minv = np.linalg.inv(M)
        lam = sla.eigvals(np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ C]]))
        f = np.abs(lam[lam.imag > 0.0]) / (2.0 * math.pi)
        for fk in sorted(f[(f > 0.05) & (f < 200.0)]):
            out += [(k, float(fk), 60.0 * float(fk) / k) for k in ORDERS if 60.0 * fk / k <= n_max_rpm]
    return sorted(out, key=lambda c: c[2])


def _damper_stop(sc) -> tuple[float, float] | None:
    """(stage-2 start, end stop) of the torsional damper [°], from the scenario's driveline data."""
    try:
        tds = sc.component("driveline")["tds"]
        return float(tds["stage1_angle_deg"]), float(tds["stop_angle_deg"])
    except Exception:           # a scenario without the data: the twist alone
        return None


def _mean_speed(t, w):
    dt = float(np.median(np.diff(t)))
    if len(w) <= 10 or MEAN_SPEED_HZ >= 0.5 / dt:
        return None
    return filtfilt(butter2(MEAN_SPEED_HZ / (0.5 / dt)), np.asarray(w, dtype=float))


def _ylim(a, values, pad: float = 0.08, include=()) -> None:
    v = np.concatenate([np.asarray(x, dtype=float).ravel() for x in values] + [np.asarray(include, dtype=float)])
    v = v[np.isfinite(v)]
    if not len(v):
        return
    lo, hi = float(v.min()), float(v.max())
    span = hi - lo or max(abs(hi), 1.0)
    a.set_ylim(lo - pad * span, hi + pad * span)


def _jerk_phases(m) -> list[dict]:
    """metrics["jerk_phases"], the well-formed entries (phase, t_s, j_max), or none."""
    out = []
    for ph in m.get("jerk_phases") or []:
        try:
            if math.isfinite(float(ph["t_s"])) and math.isfinite(float(ph["j_max"])):
                out.append(ph)
        except (KeyError, TypeError, ValueError):
            continue
    return out


def plot_start(result, path: str | Path | None = None, crossings: list | None = None):
    """Why the car jerks, and when: the stages, the motors' and the crank's speeds (with the mode
    crossings of the crank's firing orders), the torques, the damper's twist against its end stop,
    the vehicle's acceleration and its jerk. ``crossings``: [(order, mode Hz, crank rpm)] to mark
    (default: crank_crossings of the scenario; [] for none)."""
    s, m = result.series, result.metrics
    t = np.asarray(s["t_s"], dtype=float)
    sc = result.scenario
    fig = plt.figure(figsize=(10, 15.5))
    ts, tf = m.get("t_start"), m.get("tf")
    n_ign = (m.get("models") or {}).get("ignition_speed_rpm")
    if n_ign is None and tf is not None:
        n_ign = float(np.interp(tf, t, s["w_engine_rad_s"]) * RPM)
    j_max = m.get("j_max")
    j_text = f"j_max = {j_max:.1f} m/s³" if j_max is not None and math.isfinite(j_max) else "j_max —"
    headline = (f"{j_text}, t_start = {ts:.3f} s" if ts is not None else
                "no start: the crank never reached its ignition speed" + (f" ({n_ign:.0f} rpm)" if n_ign else "")
                + f" by {t[-1]:.2f} s; largest jerk {j_text.split(' = ')[-1]}")
    top = 1.0 - _run_title(fig, result, headline)
    gs = fig.add_gridspec(8, 1, height_ratios=[0.3, 1, 1.4, 1, 0.8, 0.8, 1, 1], left=0.09, right=0.78,
                          top=top - 0.004, bottom=0.04, hspace=0.16)
    strip = fig.add_subplot(gs[0])
    ax = [fig.add_subplot(gs[i], sharex=strip) for i in range(1, 8)]
    ax_w, ax_e, ax_t, ax_te, ax_q, ax_a, ax_j = ax
    for a in ax[:-1]:
        a.tick_params(labelbottom=False)

    # motors and ring
    ax_w.plot(t, s["w_ring_rad_s"] * RPM, color=COLOURS["ring"], lw=4.0, alpha=0.4, label=LABELS["ring"], zorder=1)
    for name in ("mg1", "mg2"):
        ax_w.plot(t, s[f"w_{name}_rad_s"] * RPM, color=COLOURS[name], lw=1.3, label=LABELS[name], zorder=2)
    ax_w.set_ylabel("speed [rpm]")

    # the crank, on its own scale
    w_e = np.asarray(s["w_engine_rad_s"]) * RPM
    ax_e.plot(t, w_e, color=COLOURS["engine"], lw=0.8, label="engine (crank)")
    w_mean = _mean_speed(t, w_e)
    if w_mean is not None:
        ax_e.plot(t, w_mean, color="k", lw=1.1, label=f"mean ({MEAN_SPEED_HZ:g} Hz low-pass)")
    if n_ign:
        ax_e.axhline(n_ign, color="k", ls="--", lw=0.9, label=f"ignition speed {n_ign:.0f} rpm (ECU)")
    if crossings is None:
        try:
            crossings = crank_crossings(sc, n_ign or float(np.max(w_e)))
        except Exception:        # a scenario the linear model cannot take: no crossings drawn
            crossings = []
    for k, (_, _, n) in enumerate(crossings):
        ax_e.axhline(n, color="0.45", ls=":", lw=0.8, label="crossings: order × mode" if k == 0 else None)
    _ylim(ax_e, [w_e], include=[0.0] + ([n_ign * 1.04] if n_ign else []))
    ax_e.set_ylabel("crank speed [rpm]")

    # torques: the motors and B1, then the engine on its own axis
    for name, col in (("mg1", "T_mg1_Nm"), ("mg2", "T_mg2_Nm")):
        ax_t.plot(t, s[col], color=COLOURS[name], lw=1.3, label=LABELS[name])
    ax_t.plot(t, s["T_brake_b1_Nm"], color=COLOURS["brake"], lw=1.6, ls="--", label=LABELS["brake"], zorder=3)
    ax_t.set_ylabel("torque [N·m]")
    ax_te.plot(t, s["T_engine_Nm"], color=COLOURS["engine"], lw=0.8, label="engine")
    ax_te.axhline(0.0, color="0.6", lw=0.6)
    ax_te.set_ylabel("engine torque [N·m]")

    # the damper's twist against its end stop
    twist = np.degrees(np.asarray(s["tds_twist_rad"], dtype=float)) if "tds_twist_rad" in s else None
    lo, hi = m["jerk_window_s"]
    win = (t >= lo) & (t <= hi)
    if twist is not None:
        ax_q.plot(t, twist, color="0.15", lw=0.9, label="twist (carrier − crank)")
        stops = _damper_stop(sc)
        if stops:
            q1, qs = stops
            for sign in (1, -1):
                ax_q.axhline(sign * qs, color="k", ls="--", lw=1.0, label=f"end stop ±{qs:.1f}°" if sign > 0 else None)
                ax_q.axhline(sign * q1, color="0.55", ls=":", lw=0.8,
                             label=f"2nd stage beyond ±{q1:.0f}°" if sign > 0 else None)
        if win.any():
            k = np.flatnonzero(win)[np.argmax(np.abs(twist[win]))]
            peak = abs(float(twist[k]))
            margin = (m.get("tds_stop_margin_deg") if m.get("tds_stop_margin_deg") is not None
                      else (stops[1] - peak if stops else None))
            where = "" if margin is None else (f"({margin:.1f}° short of the stop)" if margin > 0
                                               else f"({-margin:.1f}° into the stop)")
            ax_q.plot(t[k], twist[k], "o", color="0.15", ms=5, mfc="none", label=f"peak {peak:.1f}°\n{where}")
        _ylim(ax_q, [twist], include=[sg * stops[1] for sg in (1, -1)] if stops else ())
        ax_q.set_ylabel("damper twist [°]")

    # what the car feels
    ax_a.plot(t, s["a_vehicle_m_s2"], color="k", lw=0.8, label="vehicle")
    a_w = weighted(s["a_vehicle_m_s2"], float(np.median(np.diff(t))))
    comfort = (f"\n(r.m.s. {m['a_w_rms']:.3f} m/s²,\nVDV {m['vdv']:.3f} m/s^1.75\nin the window)"
               if m.get("a_w_rms") is not None else "")
    ax_a.plot(t, a_w, color=WEIGHTED_COLOUR, lw=0.8, label=f"W_d-weighted\n(ISO 2631-1){comfort}")
    ax_a.set_ylabel("acceleration [m/s²]")
    jerk = np.asarray(s["jerk_m_s3"], dtype=float)
    ax_j.plot(t, jerk, color="k", lw=0.8, label=f"jerk ({m['jerk_filter_Hz']:.3g} Hz low-pass)")
    ax_j.axvspan(lo, hi, color=J_MAX_COLOUR, alpha=0.07, lw=0, label="evaluation window\n(j_max, comfort)")
    ax_j.set_ylabel("jerk [m/s³]")
    ax_j.set_xlabel("time [s]")
    _ylim(ax_j, [jerk], pad=0.14)
    k_max = None
    if win.any() and j_max is not None and math.isfinite(j_max):
        k_max = np.flatnonzero(win)[np.argmax(np.abs(jerk[win]))]
        ax_j.plot(t[k_max], jerk[k_max], "o", color=J_MAX_COLOUR, ms=8, mfc="none", mew=1.8,
                  label=f"j_max {j_max:.1f} m/s³\nat {t[k_max]:.3f} s\n(red line in every panel)")
        for a in ax[:-1]:
            a.axvline(t[k_max], color=J_MAX_COLOUR, lw=0.8, alpha=0.6)
        ax_j.axvline(t[k_max], color=J_MAX_COLOUR, lw=0.8, alpha=0.6)

    spans = _stage_spans(result.info.get("stage_start_s", {}), float(t[-1]))
    for a in ax:
        a.grid(alpha=0.3)
        for st, t0, _ in spans:
            if st > 1:
                a.axvline(t0, color="0.4", ls="--", lw=0.8)
    strip.set_xlim(t[0], t[-1])
    crank = "cranking, " + (f"t_start {ts:.3f} s" if ts is not None else "no start")
    _stage_strip(strip, spans, {3: crank})
    for a in (ax_w, ax_t, ax_te, ax_q, ax_a, ax_j):
        _legend_right(a)
    # the crank's legend at the top of its column, the crossings named beneath it, each at its speed
    _legend_right(ax_e, loc="upper left", bbox_to_anchor=(1.005, 1.0))
    if crossings:
        r = fig.canvas.get_renderer()
        floor = ax_e.get_legend().get_window_extent(r).y0 - 2.0
        labels = [ax_e.text(1.01, n, f"{k} × {f:.1f} Hz", transform=ax_e.get_yaxis_transform(),
                            fontsize=7.5, color="0.3", va="center", ha="left") for k, f, n in crossings]
        ys = [ax_e.transData.transform((0.0, n))[1] for _, _, n in crossings]
        hs = [lab.get_window_extent(r).height for lab in labels]
        new = figure_check.spread(ys, hs, ax_e.bbox.y0, floor, gap=0.5)
        inv = ax_e.transData.inverted()
        for lab, y in zip(labels, new):
            lab.set_y(inv.transform((0.0, y))[1])
    phases = _jerk_phases(m)
    if phases:
        at = [(float(ph["t_s"]), float(np.interp(float(ph["t_s"]), t, jerk))) for ph in phases]
        ax_j.plot([x for x, _ in at], [y for _, y in at], "v", color="0.25", ms=4, ls="none",
                  label="largest |jerk| by phase")
        _legend_right(ax_j)
        figure_check.place_labels(ax_j, at, [f"{ph['phase']} {float(ph['j_max']):.0f}" for ph in phases],
                                  fontsize=7, color="0.2", marker_pt=9)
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
    fig = plt.figure(figsize=(11, 8.6))
    top = 1.0 - _run_title(fig, result, None, prefix="Battery and motors: ")
    gs = fig.add_gridspec(2, 2, left=0.075, right=0.915, top=top - 0.035, bottom=0.135, hspace=0.36, wspace=0.3)
    ax = fig.add_subplot(gs[0, 0])
    ax.plot(t, s["P_bus_W"] / 1e3, color=COLOURS["bus"], lw=1.4, label="bus (MG1 + MG2)")
    ax.plot(t, s["P_mg1_W"] / 1e3, lw=0.9, color=COLOURS["mg1"], label="MG1")
    ax.plot(t, s["P_mg2_W"] / 1e3, lw=0.9, color=COLOURS["mg2"], label="MG2")
    ax.plot(t, s["P_discharge_limit_W"] / 1e3, color=LIMIT_COLOUR, ls="--", lw=1.2, label="discharge limit")
    ax.plot(t, s["P_charge_limit_W"] / 1e3, color=LIMIT_COLOUR, ls="-.", lw=1.2, label="charge limit")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("electrical power [kW] (> 0 discharging)")
    ax.set_xlim(t[0], t[-1])
    ax.grid(alpha=0.3)
    ax.set_title("battery power and its limits", fontsize=9)
    leg = ax.legend(fontsize=7, ncol=3, loc="upper center")
    _room_above(ax, leg)
    ax2 = fig.add_subplot(gs[0, 1])
    ax2.plot(t, s["soc_pct"], color=SOC_COLOUR)
    ax2.set_ylabel("SOC [%]", color=SOC_COLOUR)
    ax2.set_xlabel("time [s]")
    ax2.set_xlim(t[0], t[-1])
    ax2.yaxis.set_major_locator(MaxNLocator(5))
    ax2.yaxis.get_major_formatter().set_useOffset(False)
    _ylim(ax2, [s["soc_pct"]], pad=0.05)
    ax3 = ax2.twinx()
    ax3.plot(t, s["u_dc_V"], color=COLOURS["bus"], lw=1.0)
    ax3.set_ylabel("bus voltage [V]", color=COLOURS["bus"])
    ax3.yaxis.set_major_locator(MaxNLocator(5))
    _ylim(ax3, [s["u_dc_V"]], pad=0.05)
    ax2.grid(alpha=0.3)
    ax2.set_title("state of charge (left) and bus voltage (right)", fontsize=9)
    stage = np.asarray(s["stage"])
    handles = {}
    for k, (name, col) in enumerate((("mg1", "T_mg1_Nm"), ("mg2", "T_mg2_Nm"))):
        a = fig.add_subplot(gs[1, k])
        env = envelopes.get(name)
        top_T = [np.max(np.abs(s[col]))]
        if env:
            for label, (w, tmax) in env.items():
                w = np.asarray(w)
                style = "-" if "max" in label else ":"
                h, = a.plot(w * RPM, tmax, color="k", ls=style, lw=1, label=f"envelope, {label}")
                a.plot(w * RPM, -np.asarray(tmax), color="k", ls=style, lw=1)
                handles.setdefault(h.get_label(), h)
                top_T.append(np.max(np.abs(tmax)))
        # the stages drawn last to first, so the still EV point sits on top, as an open square
        for st in sorted(STAGE_NAMES, reverse=True):
            on = stage == st
            if on.any():
                x, y = s[f"w_{name}_rad_s"][on] * RPM, s[col][on]
                if st == 1:
                    h, = a.plot(x, y, "s", ms=7, mfc="none", mew=1.6, color=STAGE_COLOURS[st], ls="none",
                                label=STAGE_NAMES[st], zorder=4)
                else:
                    h, = a.plot(x, y, ".", ms=2.5, color=STAGE_COLOURS[st], ls="none", label=STAGE_NAMES[st])
                handles.setdefault(st, h)
        lim = 1.12 * max(top_T)
        a.set_ylim(-lim, lim)
        a.set_xlabel(f"{LABELS[name]} speed [rpm]")
        a.set_ylabel("torque [N·m]")
        a.set_title(f"{LABELS[name]} operating points on its torque envelope", fontsize=9, color=COLOURS[name])
        a.xaxis.set_major_locator(MaxNLocator(6))
        a.grid(alpha=0.3)
    order = [h for k, h in handles.items() if isinstance(k, str)] + [handles[st] for st in sorted(STAGE_NAMES)
                                                                      if st in handles]
    fig.legend(order, [h.get_label() for h in order], loc="lower center", ncol=len(order), fontsize=8,
               markerscale=1.5, frameon=False, bbox_to_anchor=(0.5, 0.01))
    if path is not None:
        fig.savefig(path, dpi=100)
        plt.close(fig)
    return fig


def _room_above(ax, leg, gap: float = 0.04) -> None:
    """Raise the axes' top so that its data end below its legend at the top."""
    r = ax.figure.canvas.get_renderer()
    frac = leg.get_window_extent(r).height / ax.bbox.height
    y0, y1 = ax.get_ylim()
    ax.set_ylim(y0, y0 + (y1 - y0) / max(1.0 - frac - gap, 0.3))
