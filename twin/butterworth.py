"""Zero-phase 2nd-order Butterworth low-pass without scipy.signal (whose import alone costs
~1 s in every fresh process: each study worker, each `hevtwin run`).

The same filter as ``scipy.signal.sosfiltfilt(butter(2, wn, output="sos"), x, padtype="even")``
(tests/unit/test_metrics.py checks the agreement to round-off):

* design: the analog prototype s² + √2·s + 1, pre-warped to the digital cut-off
  (K = tan(π·wn/2), wn the cut-off over the Nyquist frequency), bilinear transform, one biquad
  b = g·(1, 2, 1), a = (1, a1, a2);
* filtering: transposed direct form II (the order of scipy's sosfilt), forward then backward,
  on the signal extended by an even reflection of 9 samples at each end (scipy's default pad
  length for one section), each pass started from the steady state of its first sample.
"""
from __future__ import annotations

import math

import numpy as np

from bodies.config import CONFIG
from bodies.jit import kernel

# HEVTWIN_PYTHON_METRICS=1: interpreted
COMPILED = CONFIG.compiled("metrics")
PAD = 9          # scipy's default pad length for one second-order section: 3·(2·1 + 1)


def butter2(wn: float) -> tuple[float, float, float, float, float]:
    """(b0, b1, b2, a1, a2) of the digital 2nd-order Butterworth low-pass, cut-off ``wn`` in
    (0, 1) of the Nyquist frequency."""
    if not 0.0 < wn < 1.0:
        raise ValueError(f"butter2: cut-off {wn} must lie in (0, 1) of the Nyquist frequency")
    k = math.tan(0.5 * math.pi * wn)
    k2, r2 = k * k, math.sqrt(2.0) * k
    d = 1.0 + r2 + k2
    g = k2 / d
    return g, 2.0 * g, g, 2.0 * (k2 - 1.0) / d, (1.0 - r2 + k2) / d


def steady_state(c: tuple) -> tuple[float, float]:
    """Initial state (z0, z1) of the transposed direct form II in steady state with a unit
    constant input: scipy's lfilter_zi for one section, (I - Aᵀ)·z = b[1:] - a[1:]·b0 solved
    in closed form."""
    b0, b1, b2, a1, a2 = c
    B0, B1 = b1 - a1 * b0, b2 - a2 * b0
    z0 = (B0 + B1) / (1.0 + a1 + a2)
    return z0, B1 - a2 * z0


@kernel(COMPILED, "f8[:](f8[:], f8, f8, f8, f8, f8, f8, f8)")
def _pass(x: np.ndarray, b0: float, b1: float, b2: float, a1: float, a2: float,
          z0: float, z1: float) -> np.ndarray:
    """One biquad pass over x, transposed direct form II, from the state (z0, z1)."""
    y = np.empty_like(x)
    for i in range(x.shape[0]):
        xi = x[i]
        yi = b0 * xi + z0
        z0 = b1 * xi - a1 * yi + z1
        z1 = b2 * xi - a2 * yi
        y[i] = yi
    return y


def filtfilt(c: tuple, x: np.ndarray) -> np.ndarray:
    """Zero-phase (forward-backward) biquad filtering of x with scipy's even padding."""
    x = np.ascontiguousarray(x, dtype=float)
    if x.shape[0] <= PAD:
        raise ValueError(f"filtfilt: the signal needs more than {PAD} samples, got {x.shape[0]}")
    ext = np.concatenate((x[PAD:0:-1], x, x[-2:-(PAD + 2):-1]))
    s0, s1 = steady_state(c)
    y = _pass(ext, *c, s0 * ext[0], s1 * ext[0])
    r = np.ascontiguousarray(y[::-1])
    y = _pass(r, *c, s0 * r[0], s1 * r[0])[::-1]
    return np.ascontiguousarray(y[PAD:-PAD])
