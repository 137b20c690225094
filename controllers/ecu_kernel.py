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
from bodies.config import CONFIG
from bodies.jit import kernel, pymax, pymin
from bodies.layout import Layout

from . import basic_control as bc
from . import power_limit_kernel as _plk
from . import sequencer
from .sequencer import CRANK, ECVT, EV

# HEVTWIN_PYTHON_ECU=1: all of it interpreted (the reference)
COMPILED = CONFIG.compiled("ecu") and _bus.COMPILED and _plk.COMPILED and bc.COMPILED and sequencer.COMPILED
_jit = kernel(COMPILED)
_pymax, _pymin = _jit(pymax), _jit(pymin)
_polynomial, _friction, _table = _jit(_map.polynomial_Nm), _jit(_map.friction_Nm), _jit(_map.table_Nm)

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
#: the ECU's parameters: a field named as an EcuConfig field is that setting (pack takes it from the
#: config by name); the others are derived in pack
PARAMS = Layout("ecu_params", [
    ("motors", _bus.MOTORS.size),
    "sample_time_s", "compensation", "scurve_a_1_s", "scurve_b_rad_s2", "scurve_c_s",
    "torque_rate_limit_Nm_s",                  # NaN: none
    "brake_apply_pressure_Pa", "brake_open_pressure_Pa", "ignition_speed_rad_s",
    "ecvt_engine_speed_rad_s", "ecvt_speed_gain_1_s", "ecvt_alpha_max_rad_s2", "engine_demand_Nm",
    "engine_lag_s",
    "derivative_gain", "speed_filter_gain",    # ts/(tau + ts) of the derivative and crank-speed filters
    "ring_priority", "per_motor",              # 1: on (the limit rule "per_motor")
    "lag_decay_mg1", "lag_decay_mg2",          # exp(-ts/tau) of the motors' torque lags
    "i1", "i2", "i0", "j_engine_carrier", "j_mg1", "j_mg2",     # the lever (bc.Lever)
    "crank_speed_gain_1_s", "active_damping_Nm_s_rad",
    "map_kind", "map_band_rad_s",              # MAP_POLYNOMIAL / MAP_TABLE, the zero-speed band
    ("map_coef", 5), "map_rpm_per_rad_s", "map_n"],      # polynomial or friction coefficients, table size
    tail="map_table")                          # table engines: speeds, then gas torques (map_n each)
#: one filtered derivative's state: has a previous value, the previous value, the derivative
FILTER = Layout("derivative_filter", ["has", "prev", "value"])
#: the ECU's state
STATE = Layout("ecu_state", [
    ("d_engine", FILTER.size), ("d_mg1", FILTER.size), ("d_mg2", FILTER.size), ("d_wheel", FILTER.size),
    "cmd_mg1", "cmd_mg2",                      # the last sample's commands [N·m]
    "est_mg1", "est_mg2",                      # the model of the motors' lagged torques [N·m]
    "fired", "t_fire_s", "has_w_filtered", "w_filtered",
    "limited",                                 # the last sample's limited_by mask
    "stage", "release_time_s",
    ("stage_start_s", 4),                      # the times stages EV .. ECVT began (NaN: not yet)
    "ring_demand_Nm"])
EP, ES, DF = PARAMS.index, STATE.index, FILTER.index
MP, RE, POINT_SIZE = _plk.MP, _plk.RE, _plk.POINT.size
STATE_SIZE = STATE.size
ERR_VOLTAGE, ERR_MG1_SPEED, ERR_MG2_SPEED, ERR_LIMIT_INPUT = 1, 2, 3, 4


@_jit
def derivative(S, i, x, k, ts):
    """Filtered first-order differentiator, y' ≈ low-pass (gain k = ts/(tau + ts)) of the backward
    difference of x; its state (:data:`FILTER`) at S[i:]."""
    if S[i + DF.has] != 0.0:
        S[i + DF.value] += k * ((x - S[i + DF.prev]) / ts - S[i + DF.value])
    S[i + DF.has] = 1.0
    S[i + DF.prev] = x
    return S[i + DF.value]


@_jit
def engine_map(P, w, th_np):
    """The ECU's engine map at crank speed w (numpy's tanh of the zero-speed band passed in as th_np
    where it is not ±1)."""
    band = P[EP.map_band_rad_s]
    c = EP.map_coef
    if P[EP.map_kind] == MAP_POLYNOMIAL:           # the mean-value engine
        x = w / band
        th = th_np if abs(x) < TANH_EXACT else math.tanh(x)
        return _polynomial(w, P[c], P[c + 1], P[c + 2], th)
    a = abs(w)                                     # the crank-angle engine: gas table + friction
    x = a / band
    th = th_np if abs(x) < TANH_EXACT else math.tanh(x)
    n = int(P[EP.map_n])
    fr = _friction(a, P[c], P[c + 1], P[c + 2], P[c + 3], P[c + 4], P[EP.map_rpm_per_rad_s], th)
    o = EP.map_table
    return _table(w, P[o:o + n], P[o + n:o + 2 * n], fr)


@_jit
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


@_jit
def _motor_point(P, o, w, u):
    """Motor ``o``'s operating point at speed w and bus voltage u for the limit search: (feasible,
    context vector [w, w_e, psi, i_d env, T_max], its loss block from P)."""
    return _motor_vector(P, o, w, _bus.motor_ctx(P, o, w, u))


@_jit
def _motor_vector(P, o, w, ctx):
    """:func:`_motor_point` from the motor's context ``ctx`` (bodies.dc_bus_kernel.motor_ctx) at w."""
    we, psi, tm, idv, ok = ctx
    m = np.empty(POINT_SIZE)
    m[MP.omega], m[MP.we], m[MP.psi2], m[MP.id_env], m[MP.t_max] = w, we, psi, idv, tm
    k = o + _bus.MO.loss
    return ok, m, P[k:k + _bus.LOSS_SIZE].copy()


@_jit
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
    o = _plk.limit(p1, p2, m1, k1, m2, k2, u, chg, dis, P[EP.i1], P[EP.i2], 1.0, P[EP.per_motor] != 0.0)
    lim, pm1, pm2 = int(o[RE.limit]), int(o[RE.mg1_limit]), int(o[RE.mg2_limit])
    env1, env2 = o[RE.mg1_envelope], o[RE.mg2_envelope]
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
    return 0, o[RE.T1], o[RE.T2], active


@_jit
def _mg1_available(P, w1, ctx1, u, chg, dis):
    """MG1's cranking torque available at this sample [N·m]: its envelope m1, or less where the
    per-motor battery rule holds MG1's own electrical power to the battery's limits (the torque
    the rule leaves it at speed w1; ``ctx1`` its context there). The speed feedback's anti-windup
    caps against this: the battery's limit saturates MG1 as surely as its envelope does."""
    _, _, m1, _, _ = ctx1
    if P[EP.per_motor] == 0.0 or not (math.isfinite(w1) and math.isfinite(chg) and math.isfinite(dis)) \
            or chg < 0.0 or dis < 0.0:
        return m1
    f1, c, k1 = _motor_vector(P, _bus.MG1, w1, ctx1)
    if not f1:
        return m1
    t1, _, _, _ = _plk.one_motor(1, m1, c, k1, c, k1, u, chg, dis, 1.0)
    return abs(t1)


@_jit
def _failed(err):
    return err, 0, 0.0, 0.0, 0.0, False, 0.0, 0.0, 0.0, 0


@_jit
def sample(S, P, t, w_e, w1, w2, w_wh, p_b1, u, p_bus, chg, dis, th_np):
    """One ECU sample from the measured speeds [rad/s] of crank, MG1, MG2 and wheels, the B1 line
    pressure [Pa], the bus voltage u [V], the measured bus power [W] (NaN: none), the battery's
    charge and discharge limits [W, magnitudes]; see the module doc. Writes S only when error is 0."""
    W = S.copy()
    ts = P[EP.sample_time_s]
    kd = P[EP.derivative_gain]
    a_e = derivative(W, ES.d_engine, w_e, kd, ts)
    a_1 = derivative(W, ES.d_mg1, w1, kd, ts)
    a_2 = derivative(W, ES.d_mg2, w2, kd, ts)
    a_wh = derivative(W, ES.d_wheel, w_wh, kd, ts)
    # the motors' torque response to the last command (first-order lag model)
    c1, c2, d1, d2 = W[ES.cmd_mg1], W[ES.cmd_mg2], P[EP.lag_decay_mg1], P[EP.lag_decay_mg2]
    e1 = c1 + (W[ES.est_mg1] - c1) * d1
    e2 = c2 + (W[ES.est_mg2] - c2) * d2
    W[ES.est_mg1], W[ES.est_mg2] = e1, e2
    # the ignition decision uses a low-passed crank speed: the raw speed swings with every
    # compression pulse, and a threshold on it would fire on a ripple peak
    if W[ES.has_w_filtered] != 0.0:
        wf = W[ES.w_filtered] + P[EP.speed_filter_gain] * (w_e - W[ES.w_filtered])
    else:
        wf = w_e
    W[ES.has_w_filtered], W[ES.w_filtered] = 1.0, wf
    old = int(W[ES.stage])
    stage = int(sequencer.next_stage(old, t, W[ES.release_time_s], p_b1, P[EP.brake_open_pressure_Pa], wf,
                                     P[EP.ignition_speed_rad_s]))
    for s in range(old + 1, stage + 1):              # each stage passed began now
        W[ES.stage_start_s + s - EV] = t
    W[ES.stage] = stage
    if stage == ECVT and W[ES.fired] == 0.0:
        W[ES.fired], W[ES.t_fire_s] = 1.0, t
    fired = W[ES.fired] != 0.0
    lv = bc.Lever(P[EP.i1], P[EP.i2], P[EP.i0], P[EP.j_engine_carrier], P[EP.j_mg1], P[EP.j_mg2])
    t_r_req = -W[ES.ring_demand_Nm]
    if P[EP.active_damping_Nm_s_rad] > 0.0:                               # anti-jerk damping across the drive shaft
        t_r_req += bc.active_damping_Nm(w1, w2, w_wh, P[EP.active_damping_Nm_s_rad], lv)
    brake_cmd = P[EP.brake_apply_pressure_Pa] if stage == EV else 0.0
    if not math.isfinite(u) or u <= 0.0:
        return _failed(ERR_VOLTAGE)
    ctx1 = _bus.motor_ctx(P, _bus.MG1, w1, u)
    _, _, m1, _, _ = ctx1                            # the motors' envelopes at this sample
    _, _, m2, _, _ = _bus.motor_ctx(P, _bus.MG2, w2, u)
    if stage == EV:
        t1, t2 = bc.ev_torques(t_r_req, lv)
        alpha_des, t_eng = 0.0, 0.0
    else:
        if P[EP.compensation] != 0.0:
            t_eng = bc.estimate_engine_torque(a_1, a_2, e1, e2, lv)
        else:
            t_eng = engine_map(P, w_e, th_np)
            if fired:
                s = math.exp(-(t - W[ES.t_fire_s]) / P[EP.engine_lag_s])
                t_eng = t_eng * s + P[EP.engine_demand_Nm] * (1.0 - s)
        if stage == CRANK:
            x = t - W[ES.stage_start_s + CRANK - EV]
            sa, sb, sc = P[EP.scurve_a_1_s], P[EP.scurve_b_rad_s2], P[EP.scurve_c_s]
            alpha_des = bc.scurve_alpha(x, sa, sb, sc)
            kw = P[EP.crank_speed_gain_1_s]
            if kw > 0.0:                        # speed feedback on the S-curve's target
                cap = bc.alpha_at_mg1_torque(_mg1_available(P, w1, ctx1, u, chg, dis), t_r_req, t_eng, a_wh, lv)
                alpha_des = bc.crank_speed_feedback(alpha_des, bc.scurve_speed(x, sa, sb, sc), wf, kw, cap)
        elif stage == ECVT:
            amax = P[EP.ecvt_alpha_max_rad_s2]
            alpha_des = P[EP.ecvt_speed_gain_1_s] * (P[EP.ecvt_engine_speed_rad_s] - w_e)
            alpha_des = _pymax(-amax, _pymin(amax, alpha_des))
        else:                                        # RELEASE: hold the engine still
            alpha_des = 0.0
        t1, t2 = bc.bc_torques(t_r_req, t_eng, alpha_des, a_wh, lv)
        if P[EP.ring_priority] != 0.0:
            t1, t2 = bc.keep_ring_torque(t1, t2, m1, lv)
    # the change-rate limit (NaN: none)
    r = P[EP.torque_rate_limit_Nm_s]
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
    if not far_inside(p_bus, p1, p2, wn1, wn2, e1, e2, w1, w2, chg, dis, P[EP.per_motor] != 0.0):
        err, l1, l2, active = _limit_search(P, p1, p2, wn1, wn2, u, chg, dis)
        if err:
            return _failed(err)
        if active >= 3:                  # a battery limit (net or per motor) is active
            o1 = _pymax(-m1, _pymin(m1, (l1 - e1 * d1) / (1.0 - d1)))
            o2 = _pymax(-m2, _pymin(m2, (l2 - e2 * d2) / (1.0 - d2)))
            why |= 1 << (active - 1)
    W[ES.cmd_mg1], W[ES.cmd_mg2] = o1, o2
    W[ES.limited] = why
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
    """The parameter vector (:data:`PARAMS`): the motors' blocks (bodies.dc_bus_kernel.motor_blocks),
    the ECU's settings (an EcuConfig: each field of PARAMS named as one of its fields, None as NaN),
    the lever, the motors' torque-lag time constants [s] and the engine's map (its
    ``motoring_map_params()``)."""
    ts = cfg.sample_time_s
    v = {k: (math.nan if getattr(cfg, k) is None else float(getattr(cfg, k)))
         for k in PARAMS.fields if hasattr(cfg, k)}
    if map_params["kind"] == "polynomial":
        kind, coef, table, rpm = MAP_POLYNOMIAL, (*map_params["coefficients"], 0.0, 0.0), ((), ()), 0.0
    else:
        kind, coef = MAP_TABLE, map_params["friction"]
        table, rpm = (map_params["speeds_rad_s"], map_params["gas_torque_Nm"]), map_params["rpm_per_rad_s"]
    v.update(motors=motor_blocks, derivative_gain=ts / (cfg.derivative_filter_s + ts),
             speed_filter_gain=ts / (cfg.speed_filter_s + ts), per_motor=float(cfg.limit_rule == "per_motor"),
             lag_decay_mg1=math.exp(-ts / torque_lags_s[0]), lag_decay_mg2=math.exp(-ts / torque_lags_s[1]),
             **dict(zip(bc.Lever._fields, lever)), map_kind=kind, map_band_rad_s=map_params["band_rad_s"], map_coef=coef,
             map_rpm_per_rad_s=rpm, map_n=len(table[0]))
    return PARAMS.pack(v, np.concatenate([np.asarray(table[0], dtype=float), np.asarray(table[1], dtype=float)]))


def initial_state(release_time_s: float, ring_demand_Nm: float) -> np.ndarray:
    """The state vector before the first sample: EV drive from t = 0, nothing measured yet."""
    S = STATE.zeros()
    x = STATE.view(S)
    x.stage_start_s = (0.0, math.nan, math.nan, math.nan)
    x.stage, x.release_time_s, x.ring_demand_Nm, x.t_fire_s = EV, release_time_s, ring_demand_Nm, math.nan
    return S
