"""The ECU's sample law, written once: a plain function over a parameter and a state vector,
compiled in place with numba; ``HEVTWIN_PYTHON_ECU=1`` keeps it interpreted, the reference.

One call per ECU sample: the four filtered derivatives, the motors' torque-lag model, the crank-speed
filter and the mode sequence (:func:`controllers.sequencer.next_stage`), the demanded engine
acceleration (S-curve, ECVT speed loop), the engine torque (motoring map blended to the demand
after firing, or the torque-compensation estimate), the optional anti-jerk damping of the ring
demand, the BC split with the optional ring-priority
re-split (:mod:`controllers.basic_control`), the change-rate limit, the envelope saturation, the
far-inside screen and the battery-limit search (:func:`controllers.power_limit_kernel.limit`).
:class:`controllers.ecu.ECU` is the view a Python caller uses (named settings and state, error
messages); twin/sample_kernel.py calls :func:`sample` directly on the ECU's vectors.

The engine map is the engine's own (``motoring_map_params()``): the mean engine's polynomial
``-(a0 + a1|w| + a2 w²)·tanh(w/band)`` or the cylinder engine's table of the gas part plus its
friction polynomial ``·tanh(|w|/band)``. ``tanh`` there is numpy's, whose SIMD implementation
differs from the C library's (numba's) in the last bit below |x| ≈ 19: the caller passes numpy's
value for |x| < ``TANH_EXACT`` (:func:`map_tanh_input`), beyond it both are ±1 exactly.

:func:`sample` returns ``(error, stage, T_MG1, T_MG2, brake_cmd, fire, alpha_des, t_eng, alpha_meas,
limited_by)``; ``error`` is 0 or one of ``ERR_*`` (the inputs it cannot use: a bus voltage that is
not positive, a speed beyond a motor's field-weakening limit in the limit search, a non-finite
input of the search), and then the state is left as it was. ``limited_by`` is a bit mask of the
limits that cut the commands in this sample: bit k-1 for ``LIMITED_BY[k]`` (:func:`limit_names`).
The battery's limit search names one constraint, the first active (net, per motor); either
envelope's bit is set beside it when that envelope clipped BC's command first.
"""
from __future__ import annotations

import math

import numpy as np

from bodies import dc_bus_kernel as _bus
from bodies import engine_map as _map
from bodies.jit import compile_kernels
from bodies.jit import pymax as _pymax
from bodies.jit import pymin as _pymin

from . import basic_control as bc
from . import power_limit_kernel as _plk
from . import sequencer
from .sequencer import CRANK, ECVT, EV

LIMITED_BY = (None, "mg1_envelope", "mg2_envelope", "discharge_limit", "charge_limit",
              "mg1_discharge_limit", "mg1_charge_limit", "mg2_discharge_limit", "mg2_charge_limit")


def limit_names(mask: int) -> tuple[str, ...]:
    """The limits a ``limited_by`` bit mask names, in ``LIMITED_BY`` order."""
    return tuple(name for k, name in enumerate(LIMITED_BY[1:]) if int(mask) >> k & 1)


def primary_limit(mask: int) -> str | None:
    """The one limit that set the sample's commands: the battery's when it was active (its search
    ran on the envelope-clipped commands), else MG1's envelope, else MG2's (None: no limit)."""
    m = int(mask)
    if m >> 2:                          # one battery constraint at most (bits 2 and up)
        return LIMITED_BY[m.bit_length()]
    return LIMITED_BY[1] if m & 1 else (LIMITED_BY[2] if m & 2 else None)


TANH_EXACT = 20.0           # |x| beyond which numpy's and the C library's tanh are both exactly ±1
MAP_POLYNOMIAL, MAP_TABLE = 0, 1

# --- parameter vector: the motor blocks of bodies.dc_bus_kernel first (envelopes, losses) ---
_E = _bus.P_CAP
(P_TS, P_COMP, P_SA, P_SB, P_SC, P_RATE, P_APPLY, P_OPEN, P_IGN, P_ECVT_W,
 P_ECVT_K, P_ECVT_AMAX, P_DEMAND, P_LAG, P_KD, P_KSPEED, P_RING_PRIO, P_PER_MOTOR, P_DEC1, P_DEC2,
 P_I1, P_I2, P_I0, P_JEC, P_J1, P_J2, P_KW, P_KAD, P_MAP_KIND, P_BAND, P_M0, P_M1, P_M2, P_M3, P_M4, P_RPM,
 P_NMAP) = range(_E, _E + 37)
P_MAP = _E + 37             # table engines: speeds, then gas torques (P_NMAP each)

# --- state vector ---
(S_HAS_DE, S_PREV_DE, S_DE, S_HAS_D1, S_PREV_D1, S_D1, S_HAS_D2, S_PREV_D2, S_D2, S_HAS_DWH, S_PREV_DWH,
 S_DWH, S_CMD1, S_CMD2, S_EST1, S_EST2, S_FIRED, S_T_FIRE, S_HAS_WF, S_WF, S_LIMITED, S_STAGE, S_RELEASE,
 S_START_EV, S_START_RELEASE, S_START_CRANK, S_START_ECVT, S_RING) = range(28)
STATE_SIZE = 28
_polynomial, _friction, _table = _map.polynomial_Nm, _map.friction_Nm, _map.table_Nm
ERR_VOLTAGE, ERR_MG1_SPEED, ERR_MG2_SPEED, ERR_LIMIT_INPUT = 1, 2, 3, 4


def derivative(S, i_has, x, k, ts):
    """Filtered first-order differentiator, y' ≈ low-pass (gain k = ts/(tau + ts)) of the backward
    difference of x; state (has previous, previous x, value) at S[i_has:i_has + 3]."""
    if S[i_has] != 0.0:
        S[i_has + 2] += k * ((x - S[i_has + 1]) / ts - S[i_has + 2])
    S[i_has] = 1.0
    S[i_has + 1] = x
    return S[i_has + 2]


def engine_map(P, w, th_np):
    """The ECU's engine map at crank speed w (numpy's tanh of the zero-speed band passed in as th_np
    where it is not ±1)."""
    band = P[P_BAND]
    if P[P_MAP_KIND] == MAP_POLYNOMIAL:            # the mean-value engine
        x = w / band
        th = th_np if abs(x) < TANH_EXACT else math.tanh(x)
        return _polynomial(w, P[P_M0], P[P_M1], P[P_M2], th)
    a = abs(w)                                     # the crank-angle engine: gas table + friction
    x = a / band
    th = th_np if abs(x) < TANH_EXACT else math.tanh(x)
    n = int(P[P_NMAP])
    fr = _friction(a, P[P_M0], P[P_M1], P[P_M2], P[P_M3], P[P_M4], P[P_RPM], th)
    return _table(w, P[P_MAP:P_MAP + n], P[P_MAP + n:P_MAP + 2 * n], fr)


def far_inside(p_meas, tn1, tn2, wn1, wn2, t1, t2, w1, w2, charge_max, discharge_max, each):
    """Conservative screen: True when the power at the next sample certainly stays within the
    battery limits, so the limit search can be skipped. The change of mechanical power is counted
    twice (losses change with it) plus 3 kW of slack for the copper/inverter losses of a torque
    change, against 80 % of each limit. With ``each`` (the per-motor rule) every motor's own
    predicted power, its mechanical power with 30 % for losses plus the slack, must also lie inside
    80 % of both limits. A NaN measured power (none measured) never passes."""
    dp = abs((tn1 * wn1 + tn2 * wn2) - (t1 * w1 + t2 * w2))
    bound = 2.0 * dp + 3000.0
    if each:
        lim = 0.8 * _pymin(charge_max, discharge_max)
        if 1.3 * abs(tn1 * wn1) + 3000.0 >= lim or 1.3 * abs(tn2 * wn2) + 3000.0 >= lim:
            return False
    return p_meas + bound < 0.8 * discharge_max and p_meas - bound > -0.8 * charge_max


def _motor_point(P, o, w, u):
    """Motor ``o``'s operating point at speed w and bus voltage u for the limit search: (feasible,
    context vector [w, w_e, psi, i_d env, T_max], its loss block from P)."""
    return _motor_vector(P, o, w, _bus.motor_ctx(P, o, w, u))


def _motor_vector(P, o, w, ctx):
    """:func:`_motor_point` from the motor's context ``ctx`` (bodies.dc_bus_kernel.motor_ctx) at w."""
    we, psi, tm, idv, ok = ctx
    m = np.empty(5)
    m[0], m[1], m[2], m[3], m[4] = w, we, psi, idv, tm
    return ok, m, P[o + _bus.CTX_SIZE:o + _bus.MOTOR_SIZE].copy()


def _limit_search(P, p1, p2, wn1, wn2, u, chg, dis):
    """The battery limit at the predicted point through the compiled search (the motors' envelopes
    first): (error, T1, T2, active constraint as an index into LIMITED_BY)."""
    if not (math.isfinite(p1) and math.isfinite(p2) and math.isfinite(wn1) and math.isfinite(wn2)
            and math.isfinite(u) and math.isfinite(chg) and math.isfinite(dis)) \
            or chg < 0.0 or dis < 0.0 or u <= 0.0:
        return ERR_LIMIT_INPUT, 0.0, 0.0, 0
    f1, m1, k1 = _motor_point(P, _bus.MG1, wn1, u)
    f2, m2, k2 = _motor_point(P, _bus.MG2, wn2, u)
    if not f1:
        return ERR_MG1_SPEED, 0.0, 0.0, 0
    if not f2:
        return ERR_MG2_SPEED, 0.0, 0.0, 0
    o = _plk.limit(p1, p2, m1, k1, m2, k2, u, chg, dis, P[P_I1], P[P_I2], 1.0, P[P_PER_MOTOR] != 0.0)
    lim, pm1, pm2, env1, env2 = int(o[10]), int(o[11]), int(o[12]), o[13], o[14]
    if lim:                              # the first active constraint: battery, per motor, envelope
        active = 2 + lim
    elif pm1:
        active = 4 + pm1
    elif pm2:
        active = 6 + pm2
    elif env1 != 0.0:
        active = 1
    elif env2 != 0.0:
        active = 2
    else:
        active = 0
    return 0, o[0], o[1], active


def _mg1_available(P, w1, ctx1, u, chg, dis):
    """MG1's cranking torque available at this sample [N·m]: its envelope m1, or less where the
    per-motor battery rule holds MG1's own electrical power to the battery's limits (the torque
    the rule leaves it at speed w1; ``ctx1`` its context there). The speed feedback's anti-windup
    caps against this: the battery's limit saturates MG1 as surely as its envelope does."""
    m1 = ctx1[2]
    if P[P_PER_MOTOR] == 0.0 or not (math.isfinite(w1) and math.isfinite(chg) and math.isfinite(dis)) \
            or chg < 0.0 or dis < 0.0:
        return m1
    f1, c, k1 = _motor_vector(P, _bus.MG1, w1, ctx1)
    if not f1:
        return m1
    return abs(_plk.one_motor(1, m1, c, k1, c, k1, u, chg, dis, 1.0)[0])


def _failed(err):
    return err, 0, 0.0, 0.0, 0.0, False, 0.0, 0.0, 0.0, 0


def sample(S, P, t, w_e, w1, w2, w_wh, p_b1, u, p_bus, chg, dis, th_np):
    """One ECU sample from the measured speeds [rad/s] of crank, MG1, MG2 and wheels, the B1 line
    pressure [Pa], the bus voltage u [V], the measured bus power [W] (NaN: none), the battery's
    charge and discharge limits [W, magnitudes]; see the module doc. Writes S only when error is 0."""
    W = S.copy()
    ts = P[P_TS]
    kd = P[P_KD]
    a_e = derivative(W, S_HAS_DE, w_e, kd, ts)
    a_1 = derivative(W, S_HAS_D1, w1, kd, ts)
    a_2 = derivative(W, S_HAS_D2, w2, kd, ts)
    a_wh = derivative(W, S_HAS_DWH, w_wh, kd, ts)
    # the motors' torque response to the last command (first-order lag model)
    c1, c2, d1, d2 = W[S_CMD1], W[S_CMD2], P[P_DEC1], P[P_DEC2]
    e1 = c1 + (W[S_EST1] - c1) * d1
    e2 = c2 + (W[S_EST2] - c2) * d2
    W[S_EST1], W[S_EST2] = e1, e2
    # the ignition decision uses a low-passed crank speed: the raw speed swings with every
    # compression pulse, and a threshold on it would fire on a ripple peak
    if W[S_HAS_WF] != 0.0:
        wf = W[S_WF] + P[P_KSPEED] * (w_e - W[S_WF])
    else:
        wf = w_e
    W[S_HAS_WF], W[S_WF] = 1.0, wf
    old = int(W[S_STAGE])
    stage = int(sequencer.next_stage(old, t, W[S_RELEASE], p_b1, P[P_OPEN], wf, P[P_IGN]))
    for s in range(old + 1, stage + 1):              # each stage passed began now
        W[S_START_EV + s - EV] = t
    W[S_STAGE] = stage
    if stage == ECVT and W[S_FIRED] == 0.0:
        W[S_FIRED], W[S_T_FIRE] = 1.0, t
    fired = W[S_FIRED] != 0.0
    lv = bc.Lever(P[P_I1], P[P_I2], P[P_I0], P[P_JEC], P[P_J1], P[P_J2])
    t_r_req = -W[S_RING]
    if P[P_KAD] > 0.0:                               # anti-jerk damping across the drive shaft
        t_r_req += bc.active_damping_Nm(w1, w2, w_wh, P[P_KAD], lv)
    brake_cmd = P[P_APPLY] if stage == EV else 0.0
    if not math.isfinite(u) or u <= 0.0:
        return _failed(ERR_VOLTAGE)
    ctx1 = _bus.motor_ctx(P, _bus.MG1, w1, u)
    m1 = ctx1[2]                                     # the motors' envelopes at this sample
    m2 = _bus.motor_ctx(P, _bus.MG2, w2, u)[2]
    if stage == EV:
        t1, t2 = bc.ev_torques(t_r_req, lv)
        alpha_des, t_eng = 0.0, 0.0
    else:
        if P[P_COMP] != 0.0:
            t_eng = bc.estimate_engine_torque(a_1, a_2, e1, e2, lv)
        else:
            t_eng = engine_map(P, w_e, th_np)
            if fired:
                s = math.exp(-(t - W[S_T_FIRE]) / P[P_LAG])
                t_eng = t_eng * s + P[P_DEMAND] * (1.0 - s)
        if stage == CRANK:
            x = t - W[S_START_CRANK]
            alpha_des = bc.scurve_alpha(x, P[P_SA], P[P_SB], P[P_SC])
            if P[P_KW] > 0.0:                        # speed feedback on the S-curve's target
                cap = bc.alpha_at_mg1_torque(_mg1_available(P, w1, ctx1, u, chg, dis), t_r_req, t_eng, a_wh, lv)
                alpha_des = bc.crank_speed_feedback(alpha_des, bc.scurve_speed(x, P[P_SA], P[P_SB], P[P_SC]),
                                                    wf, P[P_KW], cap)
        elif stage == ECVT:
            amax = P[P_ECVT_AMAX]
            alpha_des = P[P_ECVT_K] * (P[P_ECVT_W] - w_e)
            alpha_des = _pymax(-amax, _pymin(amax, alpha_des))
        else:                                        # RELEASE: hold the engine still
            alpha_des = 0.0
        t1, t2 = bc.bc_torques(t_r_req, t_eng, alpha_des, a_wh, lv)
        if P[P_RING_PRIO] != 0.0:
            t1, t2 = bc.keep_ring_torque(t1, t2, m1, lv)
    # the change-rate limit (NaN: none)
    r = P[P_RATE]
    if not math.isnan(r):
        d = r * ts
        t1 = c1 + _pymax(-d, _pymin(d, t1 - c1))
        t2 = c2 + _pymax(-d, _pymin(d, t2 - c2))
    # envelope saturation, then the battery power limit applied to the power the motors will
    # actually draw at the next sample: speeds extrapolated with the measured accelerations, torques
    # through the motors' first-order lag. If that predicted point violates a limit, it is limited
    # (controllers.power_limit's rule) and the commands are chosen so the lagged torques arrive
    # exactly there (deadbeat on the known lag).
    o1 = _pymax(-m1, _pymin(m1, t1))
    o2 = _pymax(-m2, _pymin(m2, t2))
    why = (1 if o1 != t1 else 0) | (2 if o2 != t2 else 0)
    p1 = o1 + (e1 - o1) * d1
    p2 = o2 + (e2 - o2) * d2
    wn1, wn2 = w1 + a_1 * ts, w2 + a_2 * ts
    if not far_inside(p_bus, p1, p2, wn1, wn2, e1, e2, w1, w2, chg, dis, P[P_PER_MOTOR] != 0.0):
        err, l1, l2, active = _limit_search(P, p1, p2, wn1, wn2, u, chg, dis)
        if err:
            return _failed(err)
        if active >= 3:                  # a battery limit (net or per motor) is active
            o1 = _pymax(-m1, _pymin(m1, (l1 - e1 * d1) / (1.0 - d1)))
            o2 = _pymax(-m2, _pymin(m2, (l2 - e2 * d2) / (1.0 - d2)))
            why |= 1 << (active - 1)
    W[S_CMD1], W[S_CMD2] = o1, o2
    W[S_LIMITED] = why
    S[:] = W
    return 0, stage, o1, o2, brake_cmd, fired, alpha_des, t_eng, a_e, why


def map_tanh_input(w_e, signed, band):
    """numpy's tanh of the engine map's band argument (w/band, or |w|/band for a table map) where
    it is not ±1 (else 0: unused)."""
    x = (w_e if signed else abs(w_e)) / band
    if -TANH_EXACT < x < TANH_EXACT:
        return np.tanh(x)
    return 0.0


# --- the vectors ------------------------------------------------------------------------------------

def pack(cfg, lever, map_params: dict, motor_blocks: np.ndarray, torque_lags_s: tuple) -> np.ndarray:
    """The parameter vector: the motors' blocks (bodies.dc_bus_kernel.motor_blocks), the ECU's
    settings (an EcuConfig), the lever, the motors' torque-lag time constants [s] and the engine's
    map (its ``motoring_map_params()``)."""
    if map_params["kind"] == "polynomial":
        kind, coef, table = MAP_POLYNOMIAL, (*map_params["coefficients"], 0.0, 0.0), ((), ())
        rpm = 0.0
    else:
        kind, coef = MAP_TABLE, map_params["friction"]
        table = (map_params["speeds_rad_s"], map_params["gas_torque_Nm"])
        rpm = map_params["rpm_per_rad_s"]
    r = cfg.torque_rate_limit_Nm_s
    ts = cfg.sample_time_s
    vals = [ts, float(cfg.compensation), cfg.scurve_a_1_s, cfg.scurve_b_rad_s2,
            cfg.scurve_c_s, math.nan if r is None else r, cfg.brake_apply_pressure_Pa,
            cfg.brake_open_pressure_Pa, cfg.ignition_speed_rad_s, cfg.ecvt_engine_speed_rad_s,
            cfg.ecvt_speed_gain_1_s, cfg.ecvt_alpha_max_rad_s2, cfg.engine_demand_Nm, cfg.engine_lag_s,
            ts / (cfg.derivative_filter_s + ts), ts / (cfg.speed_filter_s + ts), float(cfg.ring_priority),
            float(cfg.limit_rule == "per_motor"), *(math.exp(-ts / tau) for tau in torque_lags_s),
            *lever, cfg.crank_speed_gain_1_s, cfg.active_damping_Nm_s_rad, kind, map_params["band_rad_s"],
            *coef, rpm, len(table[0])]
    assert len(vals) == P_MAP - _E and len(motor_blocks) == _E
    return np.concatenate([np.asarray(motor_blocks, dtype=float), np.asarray(vals, dtype=float),
                           np.asarray(table[0], dtype=float), np.asarray(table[1], dtype=float)])


def initial_state(release_time_s: float, ring_demand_Nm: float) -> np.ndarray:
    """The state vector before the first sample: EV drive from t = 0, nothing measured yet."""
    S = np.zeros(STATE_SIZE)
    S[S_START_EV:S_START_ECVT + 1] = (0.0, math.nan, math.nan, math.nan)
    S[S_STAGE], S[S_RELEASE], S[S_RING], S[S_T_FIRE] = EV, release_time_s, ring_demand_Nm, math.nan
    return S


def _build():
    global _pymax, _pymin, derivative, engine_map, far_inside, _motor_vector, _motor_point, _limit_search
    global _mg1_available, _failed, sample
    global _polynomial, _friction, _table
    import numba as _numba
    _jit = _numba.njit(cache=True)
    _polynomial, _friction, _table = _jit(_polynomial), _jit(_friction), _jit(_table)
    _pymax, _pymin, derivative, _failed = _jit(_pymax), _jit(_pymin), _jit(derivative), _jit(_failed)
    _motor_vector = _jit(_motor_vector)
    _motor_point, _mg1_available = _jit(_motor_point), _jit(_mg1_available)
    engine_map, far_inside, _limit_search, sample = _jit(engine_map), _jit(far_inside), _jit(_limit_search), \
        _jit(sample)


# HEVTWIN_PYTHON_ECU=1: all of it interpreted (the reference)
COMPILED = _bus.COMPILED and _plk.COMPILED and bc.COMPILED and sequencer.COMPILED and compile_kernels(
    "HEVTWIN_PYTHON_ECU", _build, "controllers.ecu_kernel (ECU sample)")
