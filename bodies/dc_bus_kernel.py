"""The DC bus's per-sample step, written once: a plain function over a parameter and two state
vectors, compiled in place with numba (``HEVTWIN_PYTHON_ECU=1`` keeps it interpreted, the reference).

:func:`sample` is one sample of the bus of two :class:`bodies.pmsm.PMSM` motors and a
:class:`bodies.battery.Battery`: the motors' operating points at the last sample's bus voltage
(envelope clip, electrical power ``T·ω + copper + iron + inverter``, :mod:`bodies.pmsm_kernel`), the
trapezoidal battery step and the energy ledger, then the new terminal voltage and the battery power
limits (the :mod:`bodies.battery_kernel` table point). :class:`bodies.dc_bus.DcBus` is its view (the
bus's state vector ``S`` by name, one sample with the messages of a failed one); the battery's state
(:data:`bodies.battery_kernel.STATE`) is a block of it, and the Battery's ``S`` a view of that block.

Parameter vector (:data:`PARAMS`, ``pack``): the motor blocks (:data:`MOTORS`: each the PMSM's
``_k_ctx``, then its ``_k_loss``), the battery's capacity, cell count, connection resistance,
voltage bounds, reference currents and table sizes, then its tables flattened (the tail).

:func:`sample` returns ``(error, P_bus, P_mg1, P_mg2, u_dc, i_batt, soc, charge_max, discharge_max)``;
``error`` is 0, or one of ``ERR_*`` (a motor without an operating point: a non-finite torque or
speed, a bus voltage <= 0, a speed beyond its field-weakening limit; the battery step refused:
a non-finite power or step, a power beyond E²/(4R), a SOC leaving [0, 100], then the second value
is the power it was asked for): the state is then left as it was, and the view raises the
component's own message.
"""
from __future__ import annotations

import math

import numpy as np

from . import battery_kernel as _bk
from . import pmsm_kernel as _pk
from .config import CONFIG
from .jit import kernel, pymax, pymin
from .layout import Layout

# HEVTWIN_PYTHON_ECU=1 (or an interpreted PMSM / battery table): interpreted, the reference
COMPILED = CONFIG.compiled("ecu") and _pk.COMPILED and _bk.COMPILED
_jit = kernel(COMPILED)
_pymax, _pymin = _jit(pymax), _jit(pymin)

# --- parameter vector ---
#: one motor: its speed-context parameters, then its loss parameters
MOTOR = Layout("motor", [("ctx", _pk.CTX.size), ("loss", _pk.LOSS.size)])
#: both motors (the head of the bus's and of the ECU's parameter vectors)
MOTORS = Layout("motors", [("mg1", MOTOR.size), ("mg2", MOTOR.size)])
PARAMS = Layout("bus_params", [("motors", MOTORS.size), "capacity_Ah", "n_cells", "r_conn_ohm", "U_max_V",
                               "U_min_V", "I_charge_ref_A", "I_discharge_ref_A",
                               "n_temp", "n_soc", "n_dtc", "n_dtd", "n_dsc", "n_dsd"],   # table sizes
                tail="tables")      # temp axis, soc axis, ocv, res, 4 derating curves (axis, values)
#: the bus's state: the previous sample's powers (has_prev: there is one), the energy ledger [J],
#: then the battery's state (the Battery's own vector is a view of this block: DcBus)
STATE = Layout("bus_state", ["has_prev", "P_bus_prev_W", "P_mech_prev_W", "P_loss_prev_W", "work_mech_J",
                             "loss_motors_J", ("battery", _bk.STATE.size)])
MG1, MG2 = MOTORS.index.mg1, MOTORS.index.mg2
MO, C, L, BP, BS, BT = MOTOR.index, _pk.CTX.index, _pk.LOSS.index, PARAMS.index, STATE.index, _bk.STATE.index
LOSS_SIZE = _pk.LOSS.size
BATTERY_END = BS.battery + _bk.STATE.size
ERR_MG1, ERR_MG2, ERR_BATTERY = 1, 2, 3


@_jit
def motor_ctx(P, o, omega, u):
    """(we, psi2, t_max, id_env, feasible) of PMSM._ctx for the motor block at o."""
    c = o + MO.ctx
    return _pk.ctx(omega, u, P[c + C.p], P[c + C.modulation_max], P[c + C.Rs], P[c + C.i_max], P[c + C.Ld],
                   P[c + C.Lq], P[c + C.lam], P[c + C.psiA], P[c + C.psi_min], P[c + C.peak], P[c + C.idA],
                   P[c + C.envelope_scale])


@_jit
def motor_power(P, o, T, omega, we, u, psi2, id_env):
    """Electrical power [W] of PMSM._power_ctx at a feasible context."""
    k = o + MO.loss
    cu, fe, inv = _pk.losses(T, we, u, psi2, id_env, P[k + L.p], P[k + L.Ld], P[k + L.Lq], P[k + L.lam],
                             P[k + L.Rs], P[k + L.i_max], P[k + L.c1], P[k + L.c2], P[k + L.k_h], P[k + L.k_e],
                             P[k + L.V0], P[k + L.r_on], P[k + L.E_sw_ref], P[k + L.f_sw], P[k + L.I_ref],
                             P[k + L.U_ref])
    return T * omega + cu + fe + inv


@_jit
def battery_point(P, s, t):
    """(E_b, R_b, charge_max_W, discharge_max_W) of the battery's map at SOC s, temperature t."""
    nT, nS = int(P[BP.n_temp]), int(P[BP.n_soc])
    o = BP.tables
    ta = P[o:o + nT]
    o += nT
    sa = P[o:o + nS]
    o += nS
    ocv = P[o:o + nT * nS].reshape((nT, nS))
    o += nT * nS
    res = P[o:o + nT * nS].reshape((nT, nS))
    o += nT * nS
    n1, n2, n3, n4 = int(P[BP.n_dtc]), int(P[BP.n_dtd]), int(P[BP.n_dsc]), int(P[BP.n_dsd])
    a1, v1 = P[o:o + n1], P[o + n1:o + 2 * n1]
    o += 2 * n1
    a2, v2 = P[o:o + n2], P[o + n2:o + 2 * n2]
    o += 2 * n2
    a3, v3 = P[o:o + n3], P[o + n3:o + 2 * n3]
    o += 2 * n3
    a4, v4 = P[o:o + n4], P[o + n4:o + 2 * n4]
    return _bk.point(s, t, ta, sa, ocv, res, P[BP.n_cells], P[BP.r_conn_ohm], a1, v1, a2, v2, a3, v3, a4, v4,
                     P[BP.U_max_V], P[BP.U_min_V], P[BP.I_charge_ref_A], P[BP.I_discharge_ref_A])


@_jit
def power_limits(B, P, E, R, chg_map, dis_map):
    """Battery.power_limits_W: the map's limits unless overridden [kW] (NaN: no override), within
    the pack's voltage bounds (bodies.battery_kernel.held_limits_W); B the battery's state."""
    return _bk.held_limits_W(chg_map, dis_map, B[BT.charge_limit_kW], B[BT.discharge_limit_kW], E, R,
                             P[BP.U_max_V], P[BP.U_min_V])


@_jit
def _operating_point(P, o, T, omega, u):
    """(feasible, torque clipped to the envelope, electrical power) of the motor block at o."""
    if not (math.isfinite(T) and math.isfinite(omega) and math.isfinite(u)) or u <= 0.0:
        return False, 0.0, 0.0
    we, psi2, tm, id_env, feasible = motor_ctx(P, o, omega, u)
    if not feasible:
        return False, 0.0, 0.0
    t = _pymin(_pymax(T, -tm), tm)
    return True, t, motor_power(P, o, t, omega, we, u, psi2, id_env)


@_jit
def _failed(err, detail):
    return err, detail, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0


@_jit
def sample(S, P, dt, t1_Nm, w1, t2_Nm, w2):
    """One bus sample, then the battery's power limits (see the module doc): S the bus's state
    (the battery's in it); writes it only when error is 0."""
    B = S[BS.battery:BATTERY_END]
    soc, temp = B[BT.soc_pct], B[BT.temperature_C]
    E, R, _, _ = battery_point(P, soc, temp)
    u = E - B[BT.current_A] * R
    ok1, t1, p1 = _operating_point(P, MG1, t1_Nm, w1, u)
    if not ok1:
        return _failed(ERR_MG1, 0.0)
    ok2, t2, p2 = _operating_point(P, MG2, t2_Nm, w2, u)
    if not ok2:
        return _failed(ERR_MG2, 0.0)
    p_mech = t1 * w1 + t2 * w2
    p_bus = p1 + p2
    p_loss = p_bus - p_mech
    cur = B[BT.current_A]
    if S[BS.has_prev] != 0.0:
        # Battery.step(0.5·(P_bus + P_bus,prev), dt) with E_b, R_b at the step's start
        Pw = 0.5 * (p_bus + S[BS.P_bus_prev_W])
        if not (math.isfinite(dt) and math.isfinite(Pw)) or dt < 0.0:
            return _failed(ERR_BATTERY, Pw)
        err, soc_new, i, ub, d_chem, d_term, d_loss, d_q = _bk.step(soc, E, R, Pw, dt, P[BP.capacity_Ah])
        if err:
            return _failed(ERR_BATTERY, Pw)
        B[BT.energy_chemical_J] += d_chem
        B[BT.energy_terminal_J] += d_term
        B[BT.loss_J] += d_loss
        B[BT.charge_C] += d_q
        B[BT.soc_pct] = soc = soc_new
        B[BT.current_A] = cur = i
        S[BS.work_mech_J] += 0.5 * (p_mech + S[BS.P_mech_prev_W]) * dt
        S[BS.loss_motors_J] += 0.5 * (p_loss + S[BS.P_loss_prev_W]) * dt
    S[BS.has_prev] = 1.0
    S[BS.P_bus_prev_W], S[BS.P_mech_prev_W], S[BS.P_loss_prev_W] = p_bus, p_mech, p_loss
    E, R, chg_map, dis_map = battery_point(P, soc, temp)
    chg, dis = power_limits(B, P, E, R, chg_map, dis_map)
    return 0, p_bus, p1, p2, E - cur * R, cur, soc, chg, dis


# --- the vectors (once per run) ---------------------------------------------------------------------

def motor_blocks(mg1, mg2) -> np.ndarray:
    """The motor blocks (:data:`MOTORS`) of two :class:`bodies.pmsm.PMSM`: each its speed-context,
    then its loss parameters."""
    for name, m in (("mg1", mg1), ("mg2", mg2)):
        if getattr(m, "_k_ctx", None) is None or getattr(m, "_k_loss", None) is None:
            raise TypeError(f"DC bus: {name} must be a bodies.pmsm.PMSM, got {type(m).__name__}")
    return MOTORS.pack({"mg1": MOTOR.pack({"ctx": mg1._k_ctx, "loss": mg1._k_loss}),
                        "mg2": MOTOR.pack({"ctx": mg2._k_ctx, "loss": mg2._k_loss})})


def pack(mg1, mg2, battery) -> np.ndarray:
    """The parameter vector (:data:`PARAMS`) of two PMSMs and a Battery."""
    kp = getattr(battery, "_k_tables", None)
    if kp is None:
        raise TypeError(f"DC bus: the battery must be a bodies.battery.Battery, got {type(battery).__name__}")
    ta, sa, ocv, res, n_cells, r_conn, d1a, d1, d2a, d2, d3a, d3, d4a, d4, u_max, u_min, i_c, i_d = kp
    head = {"motors": motor_blocks(mg1, mg2), "capacity_Ah": battery.capacity_Ah, "n_cells": n_cells,
            "r_conn_ohm": r_conn, "U_max_V": u_max, "U_min_V": u_min, "I_charge_ref_A": i_c,
            "I_discharge_ref_A": i_d, "n_temp": len(ta), "n_soc": len(sa), "n_dtc": len(d1a),
            "n_dtd": len(d2a), "n_dsc": len(d3a), "n_dsd": len(d4a)}
    tables = np.concatenate([np.ascontiguousarray(a, dtype=float).ravel()
                             for a in (ta, sa, ocv, res, d1a, d1, d2a, d2, d3a, d3, d4a, d4)])
    return PARAMS.pack(head, tables)
