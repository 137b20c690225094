"""What the occupant feels: ISO 2631-1 frequency-weighted acceleration and its comfort indexes.

The weighting (ISO 2631-1:1997, Annex A; the filter parameters as ISO 8041 tabulates them) is a
product of analogue filters in the Laplace variable s = j·2πf, ω_i = 2π·f_i:

    band limiting   H_h = s² / (s² + ω1·s/Q1 + ω1²)               high-pass at f1, Q1 = 1/√2
                    H_l = ω2² / (s² + ω2·s/Q2 + ω2²)               low-pass at f2,  Q2 = 1/√2
    a-v transition  H_t = (1 + s/ω3) / (1 + s/(Q4·ω4) + s²/ω4²)
    upward step     H_s = (ω5/ω6)²·(1 + s/(Q5·ω5) + s²/ω5²) / (1 + s/(Q6·ω6) + s²/ω6²)
    W = K·H_h·H_l·H_t·H_s

W_d (horizontal, x and y, seated, standing or recumbent: the longitudinal acceleration of a car
occupant) has f1 = 0.4 Hz, f2 = 100 Hz, f3 = f4 = 2 Hz, Q4 = 0.63 and no upward step; W_k
(vertical, seat surface) f3 = f4 = 12.5 Hz, Q4 = 0.63, f5 = 2.37 Hz, Q5 = 0.91, f6 = 3.35 Hz,
Q6 = 0.91. The time-domain filter is each analogue section through the bilinear transform,
pre-warped at its own corner frequency, run forward from the steady state of the first sample
(the car's acceleration before the start has been constant: no start-up transient). The indexes
need an output step of at most 4 ms (the 100 Hz band limit below Nyquist); coarser records get
NaN.

Indexes over a window [t_lo, t_hi] of the weighted acceleration a_w (ISO 2631-1 clause 6):

    a_w,rms = sqrt(1/T ∫ a_w² dt)                          basic evaluation method (6.2)
    MTVV    = max over t of sqrt(1/τ ∫_{t−τ}^{t} a_w² dt), τ = 1 s   running r.m.s. (6.3.1)
    VDV     = (∫ a_w⁴ dt)^(1/4)  [m/s^1.75]                 fourth-power vibration dose (6.3.2)
    crest factor = max |a_w| / a_w,rms                      (6.2.1; above 9 the basic method
                                                             underestimates, 6.3 applies)
    a_pp    = max a − min a over the window of the acceleration the jerk is taken from (the
              unweighted acceleration low-passed at the jerk filter's cut-off) [m/s²]
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .butterworth import _pass as _biquad
from .butterworth import steady_state


@dataclass(frozen=True)
class Weighting:
    """Parameters of an ISO 2631-1 / ISO 8041 frequency weighting [Hz]; inf: section absent."""
    name: str
    f1: float
    f2: float
    f3: float
    f4: float
    q4: float
    f5: float = math.inf
    q5: float = 1.0
    f6: float = math.inf
    q6: float = 1.0
    k: float = 1.0
    q1: float = 1.0 / math.sqrt(2.0)
    q2: float = 1.0 / math.sqrt(2.0)


W_D = Weighting("W_d", f1=0.4, f2=100.0, f3=2.0, f4=2.0, q4=0.63)
W_K = Weighting("W_k", f1=0.4, f2=100.0, f3=12.5, f4=12.5, q4=0.63, f5=2.37, q5=0.91, f6=3.35, q6=0.91)
RUNNING_RMS_WINDOW_S = 1.0          # ISO 2631-1 6.3.1: τ = 1 s for the MTVV
MAX_STEP_S = 4e-3                   # coarsest record the weighting is computed on (fs = 250 Hz)


def _sections(w: Weighting) -> list[tuple[list[float], list[float], float]]:
    """Analogue sections (numerator, denominator in descending powers of s, corner [Hz])."""
    w1, w2, w3, w4 = (2.0 * math.pi * f for f in (w.f1, w.f2, w.f3, w.f4))
    out = [([1.0, 0.0, 0.0], [1.0, w1 / w.q1, w1 * w1], w.f1),
           ([0.0, 0.0, w2 * w2], [1.0, w2 / w.q2, w2 * w2], w.f2)]
    if math.isfinite(w.f4):
        out.append(([0.0, 1.0 / w3, 1.0], [1.0 / (w4 * w4), 1.0 / (w.q4 * w4), 1.0], w.f4))
    if math.isfinite(w.f5) and math.isfinite(w.f6):
        w5, w6 = 2.0 * math.pi * w.f5, 2.0 * math.pi * w.f6
        g = (w5 / w6) ** 2
        out.append(([g / (w5 * w5), g / (w.q5 * w5), g], [1.0 / (w6 * w6), 1.0 / (w.q6 * w6), 1.0], w.f6))
    return out


def response(f_Hz, w: Weighting = W_D) -> np.ndarray:
    """The weighting's complex frequency response at f [Hz] (the analogue filter)."""
    s = 2j * math.pi * np.asarray(f_Hz, dtype=float)
    h = np.full(s.shape, w.k, dtype=complex)
    for num, den, _ in _sections(w):
        h *= np.polyval(num, s) / np.polyval(den, s)
    return h


def digital_sections(fs_Hz: float, w: Weighting = W_D) -> list[tuple[float, float, float, float, float]]:
    """The digital weighting at sample rate fs: one biquad (b0, b1, b2, a1, a2) per analogue
    section, by the bilinear transform s = K·(1 − z⁻¹)/(1 + z⁻¹) with K = ω_c/tan(ω_c/(2·fs)),
    pre-warped at the section's corner ω_c (the gain K·w.k in the first)."""
    if not fs_Hz > 2.0 * w.f2:
        raise ValueError(f"{w.name} needs a sample rate above {2 * w.f2:g} Hz, got {fs_Hz:g} Hz")
    out = []
    for (n0, n1, n2), (d0, d1, d2), f_c in _sections(w):
        wc = 2.0 * math.pi * f_c
        k = wc / math.tan(wc / (2.0 * fs_Hz))
        k2 = k * k
        num = (n0 * k2 + n1 * k + n2, 2.0 * (n2 - n0 * k2), n0 * k2 - n1 * k + n2)
        den = (d0 * k2 + d1 * k + d2, 2.0 * (d2 - d0 * k2), d0 * k2 - d1 * k + d2)
        out.append((num[0] / den[0], num[1] / den[0], num[2] / den[0], den[1] / den[0], den[2] / den[0]))
    b0, b1, b2, a1, a2 = out[0]
    out[0] = (w.k * b0, w.k * b1, w.k * b2, a1, a2)
    return out


def weighted(a: np.ndarray, dt_s: float, w: Weighting = W_D) -> np.ndarray:
    """The frequency-weighted acceleration a_w [m/s²] of a uniformly sampled acceleration, each
    section started from the steady state of its first input sample (transposed direct form II,
    twin/butterworth.py; no scipy.signal, whose import costs a fresh process ~1 s)."""
    y = np.ascontiguousarray(a, dtype=float)
    for c in digital_sections(1.0 / dt_s, w):
        z0, z1 = steady_state(c)
        y = _biquad(y, *c, z0 * y[0], z1 * y[0])
    return y


def running_rms(a_w: np.ndarray, dt_s: float, tau_s: float = RUNNING_RMS_WINDOW_S) -> np.ndarray:
    """Running r.m.s. with linear integration over the last τ (ISO 2631-1 eq. 6): at the start
    of the record the integral covers what there is, still divided by τ."""
    c = np.concatenate(([0.0], np.cumsum(np.asarray(a_w, dtype=float) ** 2) * dt_s))
    n = max(1, int(round(tau_s / dt_s)))
    lo = np.maximum(np.arange(1, len(c)) - n, 0)
    return np.sqrt((c[1:] - c[lo]) / tau_s)


def comfort_metrics(t: np.ndarray, a: np.ndarray, window_s: tuple[float, float], a_lowpassed: np.ndarray,
                    w: Weighting = W_D) -> dict:
    """The comfort indexes of the module doc over the window [s] (the jerk window of the run):
    ``a`` the raw acceleration [m/s²] that is weighted, ``a_lowpassed`` the one of a_pp."""
    t = np.asarray(t, dtype=float)
    dt = float(np.median(np.diff(t)))
    lo, hi = window_s
    m = (t >= lo) & (t <= hi)
    if not m.any() or dt > MAX_STEP_S:
        nan = math.nan
        return {"a_w_rms": nan, "mtvv": nan, "vdv": nan, "crest_factor": nan, "a_pp": nan}
    a_w = weighted(a, dt, w)
    rms = float(np.sqrt(np.mean(a_w[m] ** 2)))
    peak = float(np.max(np.abs(a_w[m])))
    return {"a_w_rms": rms,
            "mtvv": float(np.max(running_rms(a_w, dt)[m])),
            "vdv": float(np.sum(a_w[m] ** 4) * dt) ** 0.25,
            "crest_factor": peak / rms if rms > 0.0 else math.nan,
            "a_pp": float(np.max(a_lowpassed[m]) - np.min(a_lowpassed[m]))}
