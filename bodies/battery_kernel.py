"""The battery's table laws, written once: plain-Python functions on floats and arrays, compiled in place.

:func:`point` returns ``(E_b, R_b, charge_max_W, discharge_max_W)`` at one (SOC, temperature):
the ``bilinear``/``linear`` table lookups clamped at the edges and ``charge_limit_W`` /
``discharge_limit_W`` on the derated current limits. These are the only implementation:
:class:`bodies.battery.Battery` calls :func:`point` once per new (SOC, T) -- compiled with numba
at import (cache=True), or interpreted with ``HEVTWIN_PYTHON_ECU=1`` (the same functions, ``PY``)
-- and its construction (solving the reference currents at the anchor) runs the interpreted forms.
:data:`STATE` is the layout of the battery's state vector (``Battery.S``: the object is its view).
``tests/equivalence/test_battery_kernel.py`` checks compiled against interpreted.
"""
from __future__ import annotations

import math

import numpy as np

from .config import CONFIG
from .jit import interpreted, kernel
from .layout import Layout

# HEVTWIN_PYTHON_ECU=1: these functions interpreted
COMPILED = CONFIG.compiled("ecu")
_jit = kernel(COMPILED)
_A, _M = "float64[:]", "float64[:, :]"

#: the battery's state: SOC [%], temperature [°C], the last step's current [A], the energies [J]
#: and charge [C] since the start, the limit overrides [kW] (NaN: the map's)
STATE = Layout("battery_state", ["soc_pct", "temperature_C", "current_A", "energy_chemical_J",
                                 "energy_terminal_J", "loss_J", "charge_C", "charge_limit_kW",
                                 "discharge_limit_kW"])


@_jit
def bracket(axis, x):
    """Index i and weight w with x ≈ axis[i]·(1−w) + axis[i+1]·w, clamped to the axis."""
    if x <= axis[0]:
        return 0, 0.0
    n = len(axis)
    if x >= axis[n - 1]:
        return n - 2, 1.0
    i = np.searchsorted(axis, x, side="right") - 1
    return i, (x - axis[i]) / (axis[i + 1] - axis[i])


@_jit
def bilinear(row_axis, col_axis, table, row_x, col_x):
    """Bilinear interpolation of table[row, col] at (row_x, col_x), clamped at the edges."""
    i, u = bracket(row_axis, row_x)
    j, v = bracket(col_axis, col_x)
    return ((1.0 - u) * ((1.0 - v) * table[i, j] + v * table[i, j + 1])
            + u * ((1.0 - v) * table[i + 1, j] + v * table[i + 1, j + 1]))


@_jit
def linear(axis, values, x):
    """Piecewise-linear interpolation, clamped at the ends."""
    i, w = bracket(axis, x)
    return (1.0 - w) * values[i] + w * values[i + 1]


@_jit
def discharge_limit_W(E_V, R_ohm, U_min_V, I_max_A):
    """Discharge power limit: I = min(I_max, (E − U_min)/R, E/(2R)), P = (E − I·R)·I (>= 0)."""
    i = min(I_max_A, (E_V - U_min_V) / R_ohm, 0.5 * E_V / R_ohm)
    if i <= 0.0:
        return 0.0
    return (E_V - i * R_ohm) * i


@_jit
def charge_limit_W(E_V, R_ohm, U_max_V, I_max_A):
    """Charge power limit (magnitude): I = min(I_max, (U_max − E)/R), P = (E + I·R)·I (>= 0)."""
    i = min(I_max_A, (U_max_V - E_V) / R_ohm)
    if i <= 0.0:
        return 0.0
    return (E_V + i * R_ohm) * i


@_jit
def held_limits_W(chg_map_W, dis_map_W, chg_kW, dis_kW, E_V, R_ohm, U_max_V, U_min_V):
    """(charge_max_W, discharge_max_W) the ECU holds: the map's limits, or a scenario's override
    [kW] (NaN: none) in a limit's place -- but never past the pack's voltage bounds. An override
    replaces the map's *current* limits (the derated ratings); the cell voltage window
    [U_min, U_max] is the BMS's protection and stands whatever the ECU is set to. So a cold or
    empty pack holds an override of 60 kW to what it can give at U_min, and no override asks more
    than E_b²/(4·R_b), the most the pack can deliver at all."""
    c = chg_map_W
    if not math.isnan(chg_kW):
        c = min(1e3 * chg_kW, charge_limit_W(E_V, R_ohm, U_max_V, math.inf))
    d = dis_map_W
    if not math.isnan(dis_kW):
        d = min(1e3 * dis_kW, discharge_limit_W(E_V, R_ohm, U_min_V, math.inf))
    return c, d


@kernel(COMPILED, f"UniTuple(float64, 4)(float64, float64, {_A}, {_A}, {_M}, {_M}, float64, float64, "
                  f"{', '.join([_A] * 8)}, float64, float64, float64, float64)")
def point(s, t, temp_axis, soc_axis, ocv, res, n_cells, r_conn, dtc_ax, dtc, dtd_ax, dtd, dsc_ax, dsc,
          dsd_ax, dsd, U_max, U_min, I_chg_ref, I_dis_ref):
    """(E_b, R_b, charge_max_W, discharge_max_W) at SOC s [%], temperature t [°C]."""
    E = n_cells * bilinear(temp_axis, soc_axis, ocv, t, s)
    R = n_cells * 1e-3 * bilinear(temp_axis, soc_axis, res, t, s) + r_conn
    i_c = I_chg_ref * (linear(dtc_ax, dtc, t) * linear(dsc_ax, dsc, s))
    i_d = I_dis_ref * (linear(dtd_ax, dtd, t) * linear(dsd_ax, dsd, s))
    return E, R, charge_limit_W(E, R, U_max, i_c), discharge_limit_W(E, R, U_min, i_d)


@_jit
def current_A(P_W, E_V, R_ohm):
    """Current I [A] (> 0 discharging) that delivers terminal power P = (E − I·R)·I: the smaller
    root of R·I² − E·I + P = 0, written as 2P/(E + √(E² − 4RP)) so it is accurate for small P;
    NaN if P > E²/(4R), the most the source can deliver."""
    disc = E_V * E_V - 4.0 * R_ohm * P_W
    if disc < 0.0:
        return math.nan
    return 2.0 * P_W / (E_V + math.sqrt(disc))


STEP_OK, STEP_BEYOND_MAX_POWER, STEP_SOC_OUT = 0, 1, 2


@_jit
def step(soc_pct, E_V, R_ohm, P_W, dt_s, capacity_Ah):
    """Hold terminal power P_W for dt_s with E_b, R_b of the step's start: (error, new SOC [%],
    current [A], terminal voltage [V], chemical energy, terminal energy, I²R loss [J], charge [C]
    of the step). error: STEP_BEYOND_MAX_POWER (P > E²/4R) or STEP_SOC_OUT (SOC would leave
    [0, 100]); then the rest is unusable."""
    i = current_A(P_W, E_V, R_ohm)
    if math.isnan(i):
        return STEP_BEYOND_MAX_POWER, soc_pct, i, i, 0.0, 0.0, 0.0, 0.0
    soc_new = soc_pct - 100.0 * i * dt_s / (3600.0 * capacity_Ah)
    if not 0.0 <= soc_new <= 100.0:
        return STEP_SOC_OUT, soc_new, i, i, 0.0, 0.0, 0.0, 0.0
    u = E_V - i * R_ohm
    return STEP_OK, soc_new, i, u, E_V * i * dt_s, u * i * dt_s, i * i * R_ohm * dt_s, i * dt_s


#: the interpreted forms (what Battery's construction uses, compiled or not)
PY = {name: interpreted(f) for name, f in (("bracket", bracket), ("bilinear", bilinear), ("linear", linear),
                                           ("charge_limit_W", charge_limit_W),
                                           ("discharge_limit_W", discharge_limit_W), ("point", point),
                                           ("held_limits_W", held_limits_W))}
