"""The DC bus's per-sample step, compiled with numba, beside its plain-Python reference.

:func:`sample` is :meth:`bodies.dc_bus.DcBus.sample` with two :class:`bodies.pmsm.PMSM` motors and
a :class:`bodies.battery.Battery`: the motors' operating points at the last sample's bus voltage
(envelope clip, electrical power ``T·ω + copper + iron + inverter``, the compiled
:mod:`bodies.pmsm_kernel`), the trapezoidal battery step and the energy ledger, then the new
terminal voltage and the battery power limits (the compiled :mod:`bodies.battery_kernel` table
point). The same arithmetic, in the same order, as the Python classes, on a parameter vector packed
once (:func:`pack`) and a state vector (:func:`pull` / :func:`push` copy it from / to the Python
objects, which stay the reference: ``HEVTWIN_PYTHON_ECU=1`` runs them instead).

Parameter vector (``pack``): motor blocks at ``MG1``/``MG2`` (``PMSM._k_ctx``, 12 values, then
``PMSM._k_loss``, 16 values), the battery's capacity, cell count, connection resistance, voltage
bounds, reference currents and table sizes, then its tables (``Battery._k_point``) flattened.

State vector (``STATE_SIZE`` values, names below): the bus's previous sample and ledger, the
battery's SOC, temperature, current, energy accumulators and the limit overrides (NaN: the map).

:func:`sample` returns ``(error, P_bus, P_mg1, P_mg2, u_dc, i_batt, soc, charge_max, discharge_max)``;
``error`` is 0, or 1 when a Python class would have raised (a non-finite torque, a bus voltage
<= 0, a speed beyond a motor's field-weakening limit, a battery power beyond E²/(4R) or a SOC
leaving [0, 100]): the state is then left as it was and the caller runs the reference, which
raises its own message.
"""
from __future__ import annotations

import math

import numpy as np

from . import battery_kernel as _bk
from . import pmsm_kernel as _pk
from .jit import compile_kernels
from .jit import pymax as _pymax
from .jit import pymin as _pymin

# --- parameter vector ---
CTX_SIZE, LOSS_SIZE = 12, 16         # a motor block: PMSM._k_ctx, then PMSM._k_loss
MOTOR_SIZE = CTX_SIZE + LOSS_SIZE
MG1, MG2 = 0, MOTOR_SIZE
_B = 2 * MOTOR_SIZE
P_CAP, P_NCELL, P_RCONN, P_UMAX, P_UMIN, P_ICHG, P_IDIS = range(_B, _B + 7)
P_NT, P_NS, P_N1, P_N2, P_N3, P_N4 = range(_B + 7, _B + 13)        # table sizes
P_TABLES = _B + 13                   # temp axis, soc axis, ocv, res, 4 derating curves (axis, values)

# --- state vector ---
(S_HAS_PREV, S_PB0, S_PM0, S_PL0, S_WORK, S_LOSS_M, S_SOC, S_TEMP, S_CUR, S_ECHEM, S_ETERM, S_LOSS_B,
 S_CHARGE, S_CHG_KW, S_DIS_KW) = range(15)
STATE_SIZE = 15


def motor_ctx(P, o, omega, u):
    """(we, psi2, t_max, id_env, feasible) of PMSM._ctx for the motor block at o."""
    return _pk.ctx(omega, u, P[o], P[o + 1], P[o + 2], P[o + 3], P[o + 4], P[o + 5], P[o + 6], P[o + 7],
                   P[o + 8], P[o + 9], P[o + 10], P[o + 11])


def motor_power(P, o, T, omega, we, u, psi2, id_env):
    """Electrical power [W] of PMSM._power_ctx at a feasible context."""
    k = o + CTX_SIZE
    cu, fe, inv = _pk.losses(T, we, u, psi2, id_env, P[k], P[k + 1], P[k + 2], P[k + 3], P[k + 4], P[k + 5],
                             P[k + 6], P[k + 7], P[k + 8], P[k + 9], P[k + 10], P[k + 11], P[k + 12], P[k + 13],
                             P[k + 14], P[k + 15])
    return T * omega + cu + fe + inv


def battery_point(P, s, t):
    """(E_b, R_b, charge_max_W, discharge_max_W) of the battery's map at SOC s, temperature t."""
    nT, nS = int(P[P_NT]), int(P[P_NS])
    o = P_TABLES
    ta = P[o:o + nT]
    o += nT
    sa = P[o:o + nS]
    o += nS
    ocv = P[o:o + nT * nS].reshape((nT, nS))
    o += nT * nS
    res = P[o:o + nT * nS].reshape((nT, nS))
    o += nT * nS
    n1, n2, n3, n4 = int(P[P_N1]), int(P[P_N2]), int(P[P_N3]), int(P[P_N4])
    a1, v1 = P[o:o + n1], P[o + n1:o + 2 * n1]
    o += 2 * n1
    a2, v2 = P[o:o + n2], P[o + n2:o + 2 * n2]
    o += 2 * n2
    a3, v3 = P[o:o + n3], P[o + n3:o + 2 * n3]
    o += 2 * n3
    a4, v4 = P[o:o + n4], P[o + n4:o + 2 * n4]
    return _bk.point(s, t, ta, sa, ocv, res, P[P_NCELL], P[P_RCONN], a1, v1, a2, v2, a3, v3, a4, v4,
                     P[P_UMAX], P[P_UMIN], P[P_ICHG], P[P_IDIS])


def power_limits(S, P, E, R, chg_map, dis_map):
    """Battery.power_limits_W: the map's limits unless overridden [kW] (NaN: no override), within
    the pack's voltage bounds (bodies.battery_kernel.held_limits_W)."""
    return _bk.held_limits_W(chg_map, dis_map, S[S_CHG_KW], S[S_DIS_KW], E, R, P[P_UMAX], P[P_UMIN])


def _operating_point(P, o, T, omega, u):
    """(error, torque clipped to the envelope, electrical power) of dc_bus._operating_point."""
    if not (math.isfinite(T) and math.isfinite(omega) and math.isfinite(u)) or u <= 0.0:
        return 1, 0.0, 0.0
    we, psi2, tm, id_env, feasible = motor_ctx(P, o, omega, u)
    if not feasible:
        return 1, 0.0, 0.0
    t = _pymin(_pymax(T, -tm), tm)
    return 0, t, motor_power(P, o, t, omega, we, u, psi2, id_env)


def sample(S, P, dt, t1_Nm, w1, t2_Nm, w2):
    """DcBus.sample, then Battery.power_limits_W (see the module doc); writes S only when error is 0."""
    soc, temp = S[S_SOC], S[S_TEMP]
    E, R, _, _ = battery_point(P, soc, temp)
    u = E - S[S_CUR] * R
    e1, t1, p1 = _operating_point(P, MG1, t1_Nm, w1, u)
    e2, t2, p2 = _operating_point(P, MG2, t2_Nm, w2, u)
    if e1 or e2:
        return 1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    p_mech = t1 * w1 + t2 * w2
    p_bus = p1 + p2
    p_loss = p_bus - p_mech
    cur = S[S_CUR]
    if S[S_HAS_PREV] != 0.0:
        # Battery.step(0.5·(P_bus + P_bus,prev), dt) with E_b, R_b at the step's start
        Pw = 0.5 * (p_bus + S[S_PB0])
        if not (math.isfinite(dt) and math.isfinite(Pw)) or dt < 0.0:
            return 1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        err, soc_new, i, ub, d_chem, d_term, d_loss, d_q = _bk.step(soc, E, R, Pw, dt, P[P_CAP])
        if err:
            return 1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        S[S_ECHEM] += d_chem
        S[S_ETERM] += d_term
        S[S_LOSS_B] += d_loss
        S[S_CHARGE] += d_q
        S[S_SOC] = soc = soc_new
        S[S_CUR] = cur = i
        S[S_WORK] += 0.5 * (p_mech + S[S_PM0]) * dt
        S[S_LOSS_M] += 0.5 * (p_loss + S[S_PL0]) * dt
    S[S_HAS_PREV] = 1.0
    S[S_PB0], S[S_PM0], S[S_PL0] = p_bus, p_mech, p_loss
    E, R, chg_map, dis_map = battery_point(P, soc, temp)
    chg, dis = power_limits(S, P, E, R, chg_map, dis_map)
    return 0, p_bus, p1, p2, E - cur * R, cur, soc, chg, dis


# --- between the Python objects and the vectors (once per run / per advance_to call) ---------------

def motor_blocks(mg1, mg2) -> np.ndarray:
    """The motor blocks of the parameter vector (MG1 at ``MG1``, MG2 at ``MG2``) of two
    :class:`bodies.pmsm.PMSM`: the speed-context, then the loss parameters of each."""
    return np.asarray([*mg1._k_ctx, *mg1._k_loss, *mg2._k_ctx, *mg2._k_loss], dtype=float)


def pack(bus) -> np.ndarray | None:
    """The parameter vector of a DcBus with two PMSMs and a Battery with its compiled table point;
    None when one of them is something else (the reference then runs)."""
    mg1, mg2, b = bus.mg1, bus.mg2, bus.battery
    if any(getattr(m, "_k_ctx", None) is None or getattr(m, "_k_loss", None) is None for m in (mg1, mg2)):
        return None
    kp = getattr(b, "_k_point", None)
    if kp is None:
        return None
    ta, sa, ocv, res, n_cells, r_conn, d1a, d1, d2a, d2, d3a, d3, d4a, d4, u_max, u_min, i_c, i_d = kp
    head = [*motor_blocks(mg1, mg2).tolist(),
            b.capacity_Ah, n_cells, r_conn, u_max, u_min, i_c, i_d,
            len(ta), len(sa), len(d1a), len(d2a), len(d3a), len(d4a)]
    assert len(head) == P_TABLES
    parts = [np.asarray(head, dtype=float)] + [np.ascontiguousarray(a, dtype=float).ravel()
                                               for a in (ta, sa, ocv, res, d1a, d1, d2a, d2, d3a, d3, d4a, d4)]
    return np.concatenate(parts)


def _kw(v):
    return math.nan if v is None else float(v)


def pull(bus, S) -> None:
    """S from the DcBus and its Battery."""
    b = bus.battery
    prev = bus._prev
    S[S_HAS_PREV] = 0.0 if prev is None else 1.0
    S[S_PB0], S[S_PM0], S[S_PL0] = (0.0, 0.0, 0.0) if prev is None else prev
    S[S_WORK], S[S_LOSS_M] = bus.work_mech_J, bus.loss_motors_J
    S[S_SOC], S[S_TEMP], S[S_CUR] = b._soc, b._temp, b.current_A
    S[S_ECHEM], S[S_ETERM], S[S_LOSS_B], S[S_CHARGE] = b.energy_chemical_J, b.energy_terminal_J, b.loss_J, b.charge_C
    S[S_CHG_KW], S[S_DIS_KW] = _kw(b.charge_limit_kW), _kw(b.discharge_limit_kW)


def push(S, bus) -> None:
    """The DcBus and its Battery from S (the overrides are the Python side's: not written back)."""
    b = bus.battery
    v = S.tolist()
    bus._prev = (v[S_PB0], v[S_PM0], v[S_PL0]) if v[S_HAS_PREV] else None
    bus.work_mech_J, bus.loss_motors_J = v[S_WORK], v[S_LOSS_M]
    b._soc, b.current_A = v[S_SOC], v[S_CUR]
    b.energy_chemical_J, b.energy_terminal_J, b.loss_J, b.charge_C = v[S_ECHEM], v[S_ETERM], v[S_LOSS_B], v[S_CHARGE]


def _build():
    global _pymax, _pymin, motor_ctx, motor_power, battery_point, power_limits, _operating_point, sample
    import numba as _numba
    _jit = _numba.njit(cache=True)
    _pymax, _pymin = _jit(_pymax), _jit(_pymin)
    motor_ctx, motor_power, battery_point = _jit(motor_ctx), _jit(motor_power), _jit(battery_point)
    power_limits, _operating_point, sample = _jit(power_limits), _jit(_operating_point), _jit(sample)


# HEVTWIN_PYTHON_ECU=1 (or an interpreted PMSM / battery table): the Python classes (reference)
COMPILED = _pk.COMPILED and _bk.COMPILED and compile_kernels(
    "HEVTWIN_PYTHON_ECU", _build, "bodies.dc_bus_kernel (DC bus sample)")
