"""Evaluation indexes of an engine start (docs/model.md §8).

Vehicle jerk. The vehicle's longitudinal acceleration a_v is the solver's
acceleration of the vehicle coordinate (a_v = r_v/i0 · theta_v''), recorded
every ``output.sample_time_s`` (default 0.5 ms). It is low-passed by a
2nd-order Butterworth filter at ``metrics.jerk_filter_Hz`` (default 30 Hz)
run forward and backward (zero phase, 4th-order magnitude roll-off), then
differentiated by central differences: j = d a_v/dt. The cut-off keeps the
driveline modes (≈ 6–26 Hz) that passengers feel and removes the kHz mesh
vibration that no seat transmits; it changes j_max, so it is part of the
result record.

    j_max    = max |j| over the start process: from the B1 release (stage 2)
               to ``metrics.window_after_ignition_s`` after ignition (or to
               the end of the run when the engine never fired)
    t_0      = beginning of cranking (stage 3: B1 fully open)
    t_f      = ignition (engine speed reached the ignition speed, stage 4)
    t_start  = t_f - t_0

Beside the jerk, what the occupant feels (twin/comfort.py, ISO 2631-1): the W_d-weighted
acceleration's r.m.s. ``a_w_rms``, ``mtvv`` (running r.m.s., 1 s), ``vdv`` (fourth-power dose),
its ``crest_factor``, and the peak-to-peak of the low-passed acceleration ``a_pp``, over the same
window.
"""
from __future__ import annotations

import math

import numpy as np

from controllers.ecu_kernel import LIMITED_BY
from controllers.sequencer import CRANK, ECVT, RELEASE

from . import jerk_events as _events
from .butterworth import butter2, filtfilt
from .comfort import comfort_metrics


def lowpass(x: np.ndarray, dt_s: float, cutoff_Hz: float) -> np.ndarray:
    """Zero-phase 2nd-order Butterworth low-pass (forward-backward; twin/butterworth.py, the
    same filter as scipy.signal.sosfiltfilt of butter(2, ...) with even padding)."""
    nyq = 0.5 / dt_s
    if cutoff_Hz >= nyq:
        return np.asarray(x, dtype=float).copy()
    return filtfilt(butter2(cutoff_Hz / nyq), x)


def jerk(t: np.ndarray, a: np.ndarray, cutoff_Hz: float) -> np.ndarray:
    """Filtered derivative of the acceleration [m/s³] on the (uniform) sample grid."""
    return _jerk(t, a, cutoff_Hz)[0]


def _jerk(t: np.ndarray, a: np.ndarray, cutoff_Hz: float) -> tuple[np.ndarray, np.ndarray]:
    """(jerk, the low-passed acceleration it is the derivative of)."""
    dt = float(np.median(np.diff(t)))
    a_f = lowpass(a, dt, cutoff_Hz)
    return np.gradient(a_f, t), a_f


def jerk_from_speed(t: np.ndarray, v: np.ndarray, cutoff_Hz: float) -> np.ndarray:
    """The jerk as the second derivative of the vehicle speed [m/s³]: the speed low-passed (the same
    zero-phase filter), then differentiated twice by central differences."""
    dt = float(np.median(np.diff(t)))
    v_f = lowpass(v, dt, cutoff_Hz)
    return np.gradient(np.gradient(v_f, t), t)


def start_metrics(t: np.ndarray, a_v: np.ndarray, stage_start_s: dict, cutoff_Hz: float,
                  window_after_s: float, v: np.ndarray | None = None) -> tuple[dict, np.ndarray]:
    """Metrics dict and the jerk trace (``v`` given: the jerk from the speed, jerk_from_speed; the
    comfort indexes stay on the acceleration)."""
    j, a_f = _jerk(t, a_v, cutoff_Hz)
    if v is not None:
        j = jerk_from_speed(t, v, cutoff_Hz)
    t_rel = stage_start_s.get(RELEASE)
    t0 = stage_start_s.get(CRANK)
    tf = stage_start_s.get(ECVT)
    lo = t_rel if t_rel is not None else t[0]
    hi = tf + window_after_s if tf is not None else t[-1]
    w = (t >= lo) & (t <= hi)
    m = {
        "j_max": float(np.max(np.abs(j[w]))) if w.any() else math.nan,
        "t_start": (tf - t0) if (tf is not None and t0 is not None) else None,
        "t0": t0,
        "tf": tf,
        "t_release": t_rel,
        "jerk_window_s": [float(lo), float(hi)],
        "jerk_filter_Hz": cutoff_Hz,
        "j_rms": float(np.sqrt(np.mean(j[w] ** 2))) if w.any() else math.nan,
        "a_v_initial": float(a_v[0]),
        "a_v_min_window": float(np.min(a_f[w])) if w.any() else math.nan,
    }
    m.update(comfort_metrics(t, a_v, (lo, hi), a_f))
    return m, j


def limits_binding_samples(limits_mask) -> dict[str, int]:
    """Per limit, the ECU samples at which it cut a motor command, from the ECU log's
    ``limits_mask`` column (controllers.ecu_kernel: bit k-1 for ``LIMITED_BY[k]``). Where two limits
    cut in the same sample (MG1's and MG2's envelopes, or an envelope and the battery), both count:
    unlike ``limits_active_samples``, which names one limit per sample."""
    return {name: n for name, (n, _, _) in limits_binding_spans(np.zeros(len(limits_mask)), limits_mask).items()}


def limits_binding_spans(t_s, limits_mask) -> dict[str, tuple[int, float, float]]:
    """Per limit that cut a command at some ECU sample: (samples, first and last sample time [s]),
    from the ECU log's sample times and ``limits_mask`` column (see limits_binding_samples)."""
    t = np.asarray(t_s, dtype=float)
    m = np.asarray(limits_mask, dtype=np.int64)
    out = {}
    for k, name in enumerate(LIMITED_BY[1:]):
        cut = ((m >> k) & 1).astype(bool)
        if cut.any():
            out[name] = (int(cut.sum()), float(t[cut][0]), float(t[cut][-1]))
    return out


def accel_before(t, w, t_end, span_s: float):
    """Mean crank acceleration over the span before t_end [rad/s²] (None if the engine never fired):
    how decisively the engine was still speeding up when it reached the ignition speed."""
    if t_end is None:
        return None
    w_end, w_start = np.interp([t_end, t_end - span_s], t, w)
    return float((w_end - w_start) / span_s)


def driveline_metrics(series: dict, window_s, tds_params: dict) -> dict:
    """Over the jerk window: the TI shaft torque's peak-to-peak (what a bench's torque flange
    between ring side and dyno measures), and the damper's largest swing with its margin to the
    end stop (the slow cranks' jerk hinges on whether the swing reaches the stop)."""
    from bodies import tds
    lo, hi = window_s
    w = (series["t_s"] >= lo) & (series["t_s"] <= hi)
    if not w.any():
        return {"ti_torque_ptp_Nm": None, "tds_twist_peak_deg": None, "tds_stop_margin_deg": None}
    peak, margin = tds.twist_peak_and_stop_margin_rad(series["tds_twist_rad"][w], tds_params)
    return {"ti_torque_ptp_Nm": float(np.ptp(series["T_ti_shaft_Nm"][w])),
            "tds_twist_peak_deg": math.degrees(peak), "tds_stop_margin_deg": math.degrees(margin)}


def jerk_events(series: dict, m: dict, p, ica_deg: float, ecu_log: dict) -> dict:
    """The largest |jerk| per phase of the start with its time and cause (twin/jerk_events.py):
    ``jerk_phases`` (a list, in phase order) and ``j_max_phase`` (the phase that sets j_max)."""
    t = series["t_s"]
    w = series["w_engine_rad_s"]
    dt = float(np.median(np.diff(t)))
    w_mean = lowpass(w, dt, 25.0) if 25.0 < 0.5 / dt else w      # the crank's mean speed, below its pulses
    phases = _events.jerk_phases(
        t, series["jerk_m_s3"], w, t_release=m["t_release"], t0=m["t0"], tf=m["tf"], t_end=m["jerk_window_s"][1],
        ica_deg=ica_deg, twist_rad=series["tds_twist_rad"], stop_rad=p.tds["qs"], modes=_events.cranking_modes_Hz(p),
        log_t=ecu_log["t"], limits_mask=ecu_log["limits_mask"], w_mean=w_mean)
    return {"jerk_phases": phases, "j_max_phase": _events.setting_phase(phases)}
