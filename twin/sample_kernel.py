"""One ECU sample of a run, written once: a plain function over the components' vectors, compiled
in place with numba (``HEVTWIN_PYTHON_ECU=1`` keeps it interpreted, the reference).

:func:`sample` does, on numbers only: the measured speeds' divergence check (:data:`MEASURED`), the
road load at the measured vehicle speed, the motors' actual (lagged) torques, the DC bus and battery
(:func:`bodies.dc_bus_kernel.sample`), the ECU (:func:`controllers.ecu_kernel.sample`), the motors'
new lag states and one row of the ECU log (:data:`LOG`). It returns what the simulator hands to
Exudyn (road torque, motor commands, brake command) and the run's bookkeeping (fire, limiting
constraints, done); twin/sampler.py keeps the Exudyn calls, the engine's fire and the progress.

The state it steps lives in the components' own vectors, passed in (no copies): the bus's
(``DcBus.S``, the battery's state a block of it) and the ECU's (``ECU.S``); the motors' lag states
(:data:`LAG`) are the sampler's. Their parameters are copied once per run into one vector. A sample it cannot finish changes nothing and returns an error
code: ``DIVERGED`` (a measured speed not within its bound: NaN, ±inf or beyond it; the second value
says which), ``BUS`` or ``ECU`` (the component would refuse: the sampler asks its view for the
message).
"""
from __future__ import annotations

import math

from bodies import dc_bus_kernel as _bus
from bodies.config import CONFIG
from bodies.jit import kernel
from bodies.layout import Layout
from bodies.motor_lag import lagged_torque_Nm
from bodies.vehicle import road_torque_Nm
from controllers import ecu_kernel as _ecu

# HEVTWIN_PYTHON_ECU=1 (or a part interpreted): interpreted, the reference
COMPILED = CONFIG.compiled("ecu") and _bus.COMPILED and _ecu.COMPILED
_jit = kernel(COMPILED)
_lag, _road = _jit(lagged_torque_Nm), _jit(road_torque_Nm)

#: the measured speeds and the bound of each [rad/s]: a run has diverged when a speed is not
#: within its bound (|w| < bound fails: beyond it, ±inf or NaN). One rule, here: the sample and
#: the crank-angle engine's per-step check (twin/simulate.py) both apply it.
MEASURED = {"engine": 1e4, "mg1": 2e3, "mg2": 2e3, "vehicle": math.inf, "carrier": math.inf, "ring": math.inf}
N_MEASURED = len(MEASURED)
MI = Layout("measured", list(MEASURED)).index      # their positions in the blocks below

#: the chain's parameters: its own, then the bus's and the ECU's (their vectors, copied once)
PARAMS = Layout("sample_params", [
    ("node", N_MEASURED),                  # ODE2 indices of the MEASURED speeds
    ("speed_bound_rad_s", N_MEASURED),     # their bounds
    "i0", "road_on", "road_k_v", "road_aero", "road_roll", "road_grade", "road_band",   # vehicle.RoadLoad
    "tau_mg1_s", "tau_mg2_s", "sample_time_s",
    "after_ignition_s",                    # inf: run on after ignition
    "bus_params_at", "ecu_params_at"],     # where the bus's and the ECU's parameters start in P
    tail="params")                         # the bus's and the ECU's parameters, copied once
#: the motors' lag states (bodies.motor_lag.LaggedTorque: command, torque at and time of the last)
LAG = Layout("lag_state", ["cmd_mg1", "t_k_val_mg1", "t_k_mg1", "cmd_mg2", "t_k_val_mg2", "t_k_mg2"])
#: one row of the ECU log
LOG = Layout("ecu_log", ["t", "stage", "t_mg1_cmd", "t_mg2_cmd", "brake_cmd_Pa", "b1_pressure_Pa",
                         "alpha_e_des", "t_eng_used", "alpha_e_meas", "t_brake", "P_bus_W", "P_mg1_W",
                         "P_mg2_W", "u_dc_V", "i_batt_A", "soc_pct", "P_charge_limit_W",
                         "P_discharge_limit_W", "limits_mask"])
LOG_KEYS = LOG.names
SP, LG, LR, ECU_S = PARAMS.index, LAG.index, LOG.index, _ecu.STATE.index
OK, DIVERGED, BUS, ECU = 0, 1, 2, 3


@_jit
def diverged(v, P):
    """The index (in MEASURED) of the first measured speed of the ODE2 velocities v that is not
    within its bound, or -1."""
    for k in range(N_MEASURED):
        if not abs(v[int(P[SP.node + k])]) < P[SP.speed_bound_rad_s + k]:
            return k
    return -1


@_jit
def _failed(code, detail, a1, a2):
    return code, detail, 0.0, 0.0, 0.0, 0.0, False, 0, False, a1, a2


@_jit
def sample(t, v, p_b1, t_brake, th_np, P, lag, S_bus, S_ecu, log, row):
    """One ECU sample at time t: v the solver's ODE2 velocities, p_b1 the B1 line pressure, t_brake
    B1's torque (logged), th_np numpy's tanh of the engine map's band argument (see
    controllers.ecu_kernel), P this chain's parameters (the bus's and the ECU's in its tail), lag
    the motors' lag states, then the bus's (the battery's in it) and the ECU's states, log the ECU
    log (row ``row`` is written).

    Returns (error, detail, road torque, T_MG1 cmd, T_MG2 cmd, brake cmd, fire, limited_by, done,
    T_MG1 actual, T_MG2 actual); with an error nothing is changed (see the module doc)."""
    k = diverged(v, P)
    if k >= 0:
        return _failed(DIVERGED, float(k), 0.0, 0.0)
    node = SP.node                                # (floats: numpy's scalars differ in Python's operators)
    w_e, w1 = float(v[int(P[node + MI.engine])]), float(v[int(P[node + MI.mg1])])
    w2, w_v = float(v[int(P[node + MI.mg2])]), float(v[int(P[node + MI.vehicle])])
    # vehicle.RoadLoad at the measured vehicle speed (aero + rolling + grade)
    road = 0.0
    if P[SP.road_on] != 0.0:
        road = _road(w_v, P[SP.road_k_v], P[SP.road_aero], P[SP.road_roll], P[SP.road_grade], P[SP.road_band])
    # the motors' actual torques (bodies.motor_lag.LaggedTorque.value)
    cmd1, cmd2 = lag[LG.cmd_mg1], lag[LG.cmd_mg2]
    a1 = _lag(t, cmd1, lag[LG.t_k_val_mg1], lag[LG.t_k_mg1], P[SP.tau_mg1_s])
    a2 = _lag(t, cmd2, lag[LG.t_k_val_mg2], lag[LG.t_k_mg2], P[SP.tau_mg2_s])
    P_bus, P_ecu = P[int(P[SP.bus_params_at]):int(P[SP.ecu_params_at])], P[int(P[SP.ecu_params_at]):]
    Wb = S_bus.copy()                             # committed only when the ECU takes the sample too
    err, p_bus, p1, p2, u, i_b, soc, chg, dis = _bus.sample(Wb, P_bus, P[SP.sample_time_s], a1, w1, a2, w2)
    if err:
        return _failed(BUS, float(err), a1, a2)
    err, stage, c1, c2, brake, fire, alpha, t_eng, a_e, why = _ecu.sample(
        S_ecu, P_ecu, t, w_e, w1, w2, w_v / P[SP.i0], p_b1, u, p_bus, chg, dis, th_np)
    if err:
        return _failed(ECU, float(err), a1, a2)
    S_bus[:] = Wb
    # bodies.motor_lag.LaggedTorque.command
    lag[LG.cmd_mg1], lag[LG.t_k_val_mg1], lag[LG.t_k_mg1] = c1, a1, t
    lag[LG.cmd_mg2], lag[LG.t_k_val_mg2], lag[LG.t_k_mg2] = c2, a2, t
    r = log[row]
    r[LR.t], r[LR.stage], r[LR.t_mg1_cmd], r[LR.t_mg2_cmd], r[LR.brake_cmd_Pa] = t, stage, c1, c2, brake
    r[LR.b1_pressure_Pa], r[LR.alpha_e_des], r[LR.t_eng_used], r[LR.alpha_e_meas] = p_b1, alpha, t_eng, a_e
    r[LR.t_brake], r[LR.P_bus_W], r[LR.P_mg1_W], r[LR.P_mg2_W] = t_brake, p_bus, p1, p2
    r[LR.u_dc_V], r[LR.i_batt_A], r[LR.soc_pct] = u, i_b, soc
    r[LR.P_charge_limit_W], r[LR.P_discharge_limit_W], r[LR.limits_mask] = -chg, dis, why
    done = fire and t >= S_ecu[ECU_S.t_fire_s] + P[SP.after_ignition_s]
    return OK, 0.0, road, c1, c2, brake, fire, why, done, a1, a2


def divergence_message(t: float, name: str, value: float) -> str:
    """The one message of a diverged run: the time and the quantity."""
    return (f"run diverged at t = {t:.4f} s ({name} speed = {value:.4g} rad/s, "
            f"not within ±{MEASURED[name]:g} rad/s)")
