"""The battery's per-sample table point, compiled with numba, beside its plain-Python reference.

:func:`point` returns ``(E_b, R_b, charge_max_W, discharge_max_W)`` at one (SOC, temperature):
the same arithmetic, in the same order, as the pure functions of ``bodies.battery``
(``bilinear``/``linear`` table lookups clamped at the edges, ``charge_limit_W`` /
``discharge_limit_W`` on the derated current limits) that :class:`bodies.battery.Battery` runs as
its reference when ``HEVTWIN_PYTHON_ECU=1`` is set or numba is missing. One compiled call per new
(SOC, T) -- the SOC moves every ECU sample -- instead of eight interpreted table brackets.
``tests/equivalence/test_battery_kernel.py`` checks compiled against the Python functions.
"""
from __future__ import annotations

import numpy as np

from .jit import compile_kernels


def _bracket(axis, x):
    if x <= axis[0]:
        return 0, 0.0
    n = axis.shape[0]
    if x >= axis[n - 1]:
        return n - 2, 1.0
    i = np.searchsorted(axis, x, side="right") - 1
    return i, (x - axis[i]) / (axis[i + 1] - axis[i])


def _bilinear(row_axis, col_axis, table, row_x, col_x):
    i, u = _bracket(row_axis, row_x)
    j, v = _bracket(col_axis, col_x)
    return ((1.0 - u) * ((1.0 - v) * table[i, j] + v * table[i, j + 1])
            + u * ((1.0 - v) * table[i + 1, j] + v * table[i + 1, j + 1]))


def _linear(axis, values, x):
    i, w = _bracket(axis, x)
    return (1.0 - w) * values[i] + w * values[i + 1]


def point(s, t, temp_axis, soc_axis, ocv, res, n_cells, r_conn, dtc_ax, dtc, dtd_ax, dtd, dsc_ax, dsc,
          dsd_ax, dsd, U_max, U_min, I_chg_ref, I_dis_ref):
    """(E_b, R_b, charge_max_W, discharge_max_W) at SOC s [%], temperature t [°C]."""
    E = n_cells * _bilinear(temp_axis, soc_axis, ocv, t, s)
    R = n_cells * 1e-3 * _bilinear(temp_axis, soc_axis, res, t, s) + r_conn
    i_c = I_chg_ref * (_linear(dtc_ax, dtc, t) * _linear(dsc_ax, dsc, s))
    i_d = I_dis_ref * (_linear(dtd_ax, dtd, t) * _linear(dsd_ax, dsd, s))
    i = min(i_c, (U_max - E) / R)                     # charge_limit_W
    chg = 0.0 if i <= 0.0 else (E + i * R) * i
    i = min(i_d, (E - U_min) / R, 0.5 * E / R)        # discharge_limit_W
    dis = 0.0 if i <= 0.0 else (E - i * R) * i
    return E, R, chg, dis


def _build():
    global _bracket, _bilinear, _linear, point
    import numba as _numba
    _jit = _numba.njit(cache=True)
    _bracket = _jit(_bracket)
    _bilinear = _jit(_bilinear)
    _linear = _jit(_linear)
    _A, _M = "float64[:]", "float64[:, :]"
    point = _numba.njit(f"UniTuple(float64, 4)(float64, float64, {_A}, {_A}, {_M}, {_M}, float64, float64, "
                        f"{', '.join([_A] * 8)}, float64, float64, float64, float64)", cache=True)(point)


# HEVTWIN_PYTHON_ECU=1: the plain-Python functions of bodies.battery (reference)
COMPILED = compile_kernels("HEVTWIN_PYTHON_ECU", _build, "bodies.battery_kernel (battery tables)")
