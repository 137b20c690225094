"""The simulator's per-ECU-sample chain in one compiled call (numba), beside its Python reference.

``twin.sampler.CompiledSampler`` runs every ECU sample with it: the road load at the
measured vehicle speed, the measured speeds' checks, the motors' actual (lagged) torques, the DC
bus and battery (:mod:`bodies.dc_bus_kernel`), the ECU (:mod:`controllers.ecu_kernel`), the motors'
new lag states and one row of the ECU log. :func:`sample` does all of it on numbers only and
returns what the simulator must hand to Exudyn (road torque, motor commands, brake command) and the
run's bookkeeping (fire, limiting constraint, done); Python keeps the Exudyn calls, the engine's
fire and the progress callback. The Python classes stay the reference (``HEVTWIN_PYTHON_ECU=1``),
and are what the compiled chain falls back to for a sample it cannot finish (a component that
would raise, a non-finite or diverged speed: :func:`sample` returns error 1 and changes nothing).

Between calls of ``Simulation.advance_to`` the Python objects hold the state (:meth:`SampleChain.pull`
at the start of a call, :meth:`SampleChain.push` at its end), so ``outputs()``, the setters and
``finish()`` see and change them as before.
"""
from __future__ import annotations

import math

import numpy as np

from bodies import dc_bus_kernel as _bus
from bodies import vehicle
from bodies.jit import compile_kernels
from bodies.layout import INDEX
from bodies.motor_lag import lagged_torque_Nm
from bodies.vehicle import road_torque_Nm
from controllers import ecu_kernel as _ecu

LOG_KEYS = ("t", "stage", "t_mg1_cmd", "t_mg2_cmd", "brake_cmd_Pa", "b1_pressure_Pa", "alpha_e_des",
            "t_eng_used", "alpha_e_meas", "t_brake", "P_bus_W", "P_mg1_W", "P_mg2_W", "u_dc_V", "i_batt_A",
            "soc_pct", "P_charge_limit_W", "P_discharge_limit_W", "limits_mask")
_lag, _road = lagged_torque_Nm, road_torque_Nm      # the laws (compiled by _build)
MEASURED = ("engine", "mg1", "mg2", "vehicle", "carrier", "ring")

# --- parameter vector: this header, then the DC bus's and the ECU's vectors ---
(C_I_ENGINE, C_I_MG1, C_I_MG2, C_I_VEHICLE, C_I_CARRIER, C_I_RING, C_I0, C_ROAD_ON, C_KV, C_AERO, C_ROLL,
 C_GRADE, C_BAND, C_TAU1, C_TAU2, C_TS, C_AFTER, C_BUS, C_ECU) = range(19)
HEADER_SIZE = 19

# --- state vector: the motors' lag states, then the DC bus's and the ECU's states ---
L_CMD1, L_TK1, L_T1, L_CMD2, L_TK2, L_T2 = range(6)
S_BUS = 6
S_ECU = S_BUS + _bus.STATE_SIZE
STATE_SIZE = S_ECU + _ecu.STATE_SIZE


def sample(t, v, p_b1, t_brake, th_np, S, P, L, row):
    """One ECU sample at time t: v the solver's ODE2 velocities, p_b1 the B1 line pressure, t_brake
    B1's torque (logged), th_np numpy's tanh of the engine map's band argument (see
    controllers.ecu_kernel), L the ECU log (row ``row`` is written).

    Returns (error, road torque, T_MG1 cmd, T_MG2 cmd, brake cmd, fire, limited_by, done,
    T_MG1 actual, T_MG2 actual); with error 1 nothing is changed."""
    w_e = v[int(P[C_I_ENGINE])]
    w1 = v[int(P[C_I_MG1])]
    w2 = v[int(P[C_I_MG2])]
    w_v = v[int(P[C_I_VEHICLE])]
    if not (math.isfinite(w_e) and math.isfinite(w1) and math.isfinite(w2) and math.isfinite(w_v)
            and math.isfinite(v[int(P[C_I_CARRIER])]) and math.isfinite(v[int(P[C_I_RING])])):
        return 1, 0.0, 0.0, 0.0, 0.0, False, 0, False, 0.0, 0.0
    if abs(w_e) > 1e4 or abs(w1) > 2e3 or abs(w2) > 2e3:
        return 1, 0.0, 0.0, 0.0, 0.0, False, 0, False, 0.0, 0.0
    # vehicle.RoadLoad at the measured vehicle speed (aero + rolling + grade)
    road = 0.0
    if P[C_ROAD_ON] != 0.0:
        road = _road(w_v, P[C_KV], P[C_AERO], P[C_ROLL], P[C_GRADE], P[C_BAND])
    # the motors' actual torques (bodies.motor_lag.LaggedTorque.value)
    cmd1, cmd2 = S[L_CMD1], S[L_CMD2]
    a1 = _lag(t, cmd1, S[L_TK1], S[L_T1], P[C_TAU1])
    a2 = _lag(t, cmd2, S[L_TK2], S[L_T2], P[C_TAU2])
    Pb = P[int(P[C_BUS]):int(P[C_ECU])]
    Pe = P[int(P[C_ECU]):]
    Sb = S[S_BUS:S_ECU]
    Wb = Sb.copy()
    err, p_bus, p1, p2, u, i_b, soc, chg, dis = _bus.sample(Wb, Pb, P[C_TS], a1, w1, a2, w2)
    if err:
        return 1, 0.0, 0.0, 0.0, 0.0, False, 0, False, 0.0, 0.0
    err, stage, c1, c2, brake, fire, alpha, t_eng, a_e, why = _ecu.sample(
        S[S_ECU:], Pe, t, w_e, w1, w2, w_v / P[C_I0], p_b1, u, p_bus, chg, dis, th_np)
    if err:
        return 1, 0.0, 0.0, 0.0, 0.0, False, 0, False, 0.0, 0.0
    Sb[:] = Wb
    # bodies.motor_lag.LaggedTorque.command
    S[L_CMD1], S[L_TK1], S[L_T1] = c1, a1, t
    S[L_CMD2], S[L_TK2], S[L_T2] = c2, a2, t
    r = L[row]
    r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8] = t, stage, c1, c2, brake, p_b1, alpha, t_eng, a_e
    r[9], r[10], r[11], r[12], r[13], r[14], r[15], r[16], r[17] = t_brake, p_bus, p1, p2, u, i_b, soc, -chg, dis
    r[18] = why
    t_fire = S[S_ECU + _ecu.S_T_FIRE]
    done = fire and t >= t_fire + P[C_AFTER]          # C_AFTER = inf: run on after ignition
    return 0, road, c1, c2, brake, fire, why, done, a1, a2


def _build():
    global sample, _lag, _road
    import numba as _numba
    _lag = _numba.njit(cache=True)(lagged_torque_Nm)
    _road = _numba.njit(cache=True)(road_torque_Nm)
    sample = _numba.njit(cache=True)(sample)


# HEVTWIN_PYTHON_ECU=1 (or a part interpreted): twin.sampler.ReferenceSampler
COMPILED = _bus.COMPILED and _ecu.COMPILED and compile_kernels(
    "HEVTWIN_PYTHON_ECU", _build, "twin.sample_kernel (per-sample chain)")


class SampleChain:
    """The parameter and state vectors of one Simulation, and the copies to and from its objects."""

    def __init__(self, P: np.ndarray, map_signed: bool, map_band: float, need_tanh: bool):
        self.P = P
        self.S = np.zeros(STATE_SIZE)
        self.sample = sample
        self.map_signed, self.map_band, self.need_tanh = map_signed, map_band, need_tanh
        self.i_engine = int(P[C_I_ENGINE])

    @classmethod
    def build(cls, sim) -> "SampleChain | None":
        """The chain of an initialised Simulation, or None (not compiled, or parts that are not
        the ones the kernels know: then the reference runs)."""
        if not COMPILED:
            return None
        plant = sim.plant
        road = plant.road_torque
        if type(road) is not vehicle.RoadLoad:
            return None
        pb = _bus.pack(sim.bus)
        if pb is None:
            return None
        ecu = sim.ecu
        mbs = plant.mbs
        idx = [mbs.GetNodeODE2Index(plant.nodes[INDEX[name]]) for name in MEASURED]
        after = sim.after if sim.stop_after_ignition else math.inf
        head = [*idx, sim.p.i0, float(road.active), road.k_v, road.aero, road.roll, road.grade, road.band,
                plant.mg1.tau, plant.mg2.tau, sim.ts, after, HEADER_SIZE, HEADER_SIZE + len(pb)]
        assert len(head) == HEADER_SIZE
        P = np.concatenate([np.asarray(head, dtype=float), pb, ecu.P])
        return cls(P, ecu.map_signed, ecu.map_band, not ecu.cfg.compensation)

    def tanh_input(self, w_e: float) -> float:
        """numpy's tanh of the engine map's band argument where it is not ±1 (else unused: 0)."""
        if not self.need_tanh:
            return 0.0
        return _ecu.map_tanh_input(w_e, self.map_signed, self.map_band)

    def pull(self, sim) -> None:
        """The state vector from the Simulation's objects, with what the step-wise API changes
        between calls (ring demand, start request, battery limit overrides and temperature; the
        ECU's other settings are packed once)."""
        S = self.S
        mg1, mg2 = sim.plant.mg1, sim.plant.mg2
        S[L_CMD1], S[L_TK1], S[L_T1] = mg1.cmd, mg1.t_k_val, mg1.t_k
        S[L_CMD2], S[L_TK2], S[L_T2] = mg2.cmd, mg2.t_k_val, mg2.t_k
        _bus.pull(sim.bus, S[S_BUS:S_ECU])
        S[S_ECU:] = sim.ecu.S

    def push(self, sim) -> None:
        """The Simulation's objects from the state vector (after a call of advance_to)."""
        S = self.S
        v = S[:S_BUS].tolist()
        for mg, (c, tk_val, tk) in ((sim.plant.mg1, v[0:3]), (sim.plant.mg2, v[3:6])):
            mg.cmd, mg.t_k_val, mg.t_k = c, tk_val, tk
        _bus.push(S[S_BUS:S_ECU], sim.bus)
        sim.ecu.S[:] = S[S_ECU:]
