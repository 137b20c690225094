"""Which event sets the jerk: the largest |jerk| of each phase of the start, its time, and its cause.

j_max is a maximum over events at different times; this module splits the jerk window into the
phases of the start and names what was happening at each phase's peak, so a reader sees which
event sets j_max and how close the others come.

Phases (times from the stage sequence, angles from the crank's own travel):

    release                           B1 release (stage 2) -> cranking begins (t0)
    break-away and first compression  t0 -> the crank halfway between its 1st and 2nd
                                      compression TDC (so compression 1, and the break-away
                                      before it, lie here)
    run-up to ignition                that point -> ignition (tf): compression 2 onward, the crank
                                      running up through the driveline modes' order crossings
                                      (the resonance passage)
    ignition and after                tf -> the end of the jerk window

Compression TDCs: cylinder k fires at cycle angle 360 deg, cylinder 1's cycle angle is
180 deg + ICA + theta (bodies/engine_cylinder.py) and the others lag by 180 deg each, so a
compression TDC comes every 180 deg of crank travel from (180 deg - ICA) mod 180 deg on.

Causes named at a peak (any that apply, nearest first): the compression whose TDC the crank has
just passed (within +-90 deg), the damper in or near its end stop (within 0.5 deg, +-15 ms), an
order (2 or 4) of the crank's mean speed within 15 % of a driveline mode of the cranking
driveline (damper stage 1 or 2), a motor or battery limit cutting the command at that time or
starting to cut within 30 ms before, the B1 release, the ignition.
"""
from __future__ import annotations

import math

import numpy as np

PHASES = ("release", "break-away and first compression", "run-up to ignition", "ignition and after")
ORDERS = (2, 4)
ORDER_BAND = 0.15               # an order "at" a mode: within 15 % of its frequency
STOP_BAND_RAD = math.radians(0.5)
STOP_SPAN_S = 0.015
LIMIT_LEAD_S = 0.030
MODE_MAX_HZ = 60.0


def crank_travel_deg(t_s: np.ndarray, w_rad_s: np.ndarray, t_ref_s: float) -> np.ndarray:
    """Crank angle travelled since ``t_ref_s`` [deg] (trapezoidal integral of the speed)."""
    t = np.asarray(t_s, dtype=float)
    w = np.asarray(w_rad_s, dtype=float)
    ang = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(t))])
    return np.degrees(ang - np.interp(t_ref_s, t, ang))


def first_tdc_deg(ica_deg: float) -> float:
    """Crank travel from rest to the first compression TDC [deg], for a rest position ICA [deg]."""
    return (180.0 - ica_deg) % 180.0


def compression_index(travel_deg: float, ica_deg: float) -> int:
    """Which compression (1, 2, ...) the crank is in at ``travel_deg``: the one whose TDC lies
    within -90 .. +90 deg of it (0 before the first's span begins)."""
    k = math.floor((travel_deg - first_tdc_deg(ica_deg) + 90.0) / 180.0) + 1
    return max(k, 0)


def time_at_travel(t_s: np.ndarray, travel_deg: np.ndarray, angle_deg: float, after_s: float) -> float | None:
    """First time after ``after_s`` at which the crank has travelled ``angle_deg`` (None: never)."""
    t = np.asarray(t_s, dtype=float)
    hit = np.flatnonzero((t >= after_s) & (travel_deg >= angle_deg))
    return float(t[hit[0]]) if len(hit) else None


def phase_spans(t_s, w_engine_rad_s, t_release, t0, tf, t_end, ica_deg) -> list[tuple[str, float, float]]:
    """(phase, from, to) of every phase the run reached, in order (PHASES)."""
    t = np.asarray(t_s, dtype=float)
    lo = t_release if t_release is not None else float(t[0])
    if t0 is None:
        return [(PHASES[0], lo, t_end)]
    spans = [(PHASES[0], lo, t0)]
    stop = tf if tf is not None else t_end
    travel = crank_travel_deg(t, w_engine_rad_s, t0)
    mid = time_at_travel(t, travel, first_tdc_deg(ica_deg) + 90.0, t0)
    mid = stop if mid is None else min(mid, stop)
    spans.append((PHASES[1], t0, mid))
    if mid < stop:
        spans.append((PHASES[2], mid, stop))
    if tf is not None:
        spans.append((PHASES[3], tf, t_end))
    return [(name, a, b) for name, a, b in spans if b > a]


def cranking_modes_Hz(p) -> list[tuple[float, str]]:
    """(frequency [Hz], label) of the cranking driveline's modes below MODE_MAX_HZ: carrier free,
    the damper at its stage-1 and at its stage-2 rate (twin/linear.py)."""
    from bodies.layout import DOFS
    from .linear import matrices
    import scipy.linalg as sla
    out = []
    for stage in (1, 2):
        M, C, K = matrices(p, carrier_locked=False, tds_stage=stage)
        n = M.shape[0]
        A = np.block([[np.zeros((n, n)), np.eye(n)], [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
        lam, vec = sla.eig(A)
        for k in np.flatnonzero((lam.imag > 0) & (np.abs(lam) > 2 * math.pi * 0.05)
                                & (np.abs(lam) < 2 * math.pi * MODE_MAX_HZ)):
            e = np.abs(vec[:n, k]) ** 2 * np.diag(M)
            out.append((float(abs(lam[k]) / (2 * math.pi)),
                        f"mode (mostly {DOFS[int(np.argmax(e))]}, damper stage {stage})"))
    return sorted(out)


def _limit_causes(t_peak, log_t, limits_mask) -> list[str]:
    from controllers.ecu_kernel import LIMITED_BY
    if log_t is None or limits_mask is None or len(log_t) == 0:
        return []
    log_t = np.asarray(log_t, dtype=float)
    mask = np.asarray(limits_mask, dtype=np.int64)
    near = (log_t >= t_peak - LIMIT_LEAD_S) & (log_t <= t_peak)
    if not near.any():
        return []
    out = []
    for k, name in enumerate(LIMITED_BY[1:]):
        cut = ((mask >> k) & 1).astype(bool)
        if not cut[near].any():
            continue
        first = np.flatnonzero(cut)[0]
        started = log_t[first] >= t_peak - LIMIT_LEAD_S
        out.append(f"{name.replace('_', ' ')} {'cutting in' if started else 'cutting'} "
                   f"(since {log_t[first]:.3f} s)")
    return out


def explain(phase: str, t_peak: float, *, t, w_engine, twist_rad, stop_rad, t0, tf, ica_deg, modes,
            log_t=None, limits_mask=None, w_mean=None) -> str:
    """The causes at a phase's peak, as one line (see the module's docstring)."""
    t = np.asarray(t, dtype=float)
    causes = []
    if phase == PHASES[0]:
        causes.append("B1 release")
    if phase == PHASES[3] and tf is not None:
        causes.append(f"ignition at {tf:.3f} s (+{1e3 * (t_peak - tf):.0f} ms)")
    if t0 is not None and phase in PHASES[1:3]:
        travel = float(np.interp(t_peak, t, crank_travel_deg(t, w_engine, t0)))
        k = compression_index(travel, ica_deg)
        tdc = first_tdc_deg(ica_deg) + 180.0 * (k - 1)
        causes.append("break-away (crank not yet at its first compression)" if k == 0 else
                      f"compression {k} ({travel - tdc:+.0f}° from its TDC)")
    if twist_rad is not None and stop_rad is not None:
        near = (t >= t_peak - STOP_SPAN_S) & (t <= t_peak + STOP_SPAN_S)
        peak = float(np.max(np.abs(np.asarray(twist_rad)[near]))) if near.any() else 0.0
        if peak >= stop_rad - STOP_BAND_RAD:
            causes.append(f"damper {'in' if peak > stop_rad else 'at'} its end stop "
                          f"({math.degrees(peak):.1f}° of {math.degrees(stop_rad):.1f}°)")
    if modes and t0 is not None and (tf is None or t_peak <= tf):
        w_m = w_mean if w_mean is not None else w_engine
        n_rpm = float(np.interp(t_peak, t, w_m)) * 30.0 / math.pi
        for order in ORDERS:
            f_exc = order * n_rpm / 60.0
            for f, label in modes:
                if abs(f_exc - f) <= ORDER_BAND * f:
                    causes.append(f"order {order} at {n_rpm:.0f} rpm ({f_exc:.1f} Hz) on the {f:.1f} Hz {label}")
                    break
    causes += _limit_causes(t_peak, log_t, limits_mask)
    return "; ".join(causes) if causes else "—"


def jerk_phases(t, jerk, w_engine, *, t_release, t0, tf, t_end, ica_deg, twist_rad=None, stop_rad=None,
                modes=(), log_t=None, limits_mask=None, w_mean=None) -> list[dict]:
    """Per phase of the start: its span, the largest |jerk| in it, when, and what caused it."""
    t = np.asarray(t, dtype=float)
    j = np.abs(np.asarray(jerk, dtype=float))
    out = []
    for phase, a, b in phase_spans(t, w_engine, t_release, t0, tf, t_end, ica_deg):
        w = (t >= a) & (t < b) if b < t_end else (t >= a) & (t <= b)
        if not w.any():
            continue
        i = np.flatnonzero(w)[int(np.argmax(j[w]))]
        out.append({"phase": phase, "from_s": float(a), "to_s": float(b), "j_max": float(j[i]), "t_s": float(t[i]),
                    "event": explain(phase, float(t[i]), t=t, w_engine=w_engine, twist_rad=twist_rad,
                                     stop_rad=stop_rad, t0=t0, tf=tf, ica_deg=ica_deg, modes=modes,
                                     log_t=log_t, limits_mask=limits_mask, w_mean=w_mean)})
    return out


def setting_phase(phases: list[dict]) -> str | None:
    """The phase whose peak is j_max."""
    return max(phases, key=lambda p: p["j_max"])["phase"] if phases else None
