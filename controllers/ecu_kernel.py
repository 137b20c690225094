"""The ECU's sample (controllers.ecu.ECU.sample), compiled with numba, beside its plain-Python reference.

One compiled call per ECU sample: the four filtered derivatives, the motors' torque-lag model, the
crank-speed filter and the mode sequence, the demanded engine acceleration (S-curve, ECVT speed
loop), the engine torque (motoring map blended to the demand after firing, or the
torque-compensation estimate), the BC split with the optional ring-priority re-split, the change-rate
limit, the envelope saturation, the far-inside screen and the battery-limit search (the compiled
:func:`controllers.power_limit_kernel.limit`). The same arithmetic, in the same order, as
``ECU.sample`` / ``ECU._limit`` / ``ECU._rate_limit`` / ``far_inside`` and the functions of
``controllers.basic_control`` and ``controllers.sequencer``, on a parameter vector packed once
(:func:`pack`) and a state vector (:func:`pull` / :func:`push` copy it from / to the Python
``ECU``, which stays the reference: ``HEVTWIN_PYTHON_ECU=1`` runs it instead).

The engine map is the engine's own (``motoring_map_params()``): the mean engine's polynomial
``-(a0 + a1|w| + a2 w²)·tanh(w/band)`` or the cylinder engine's table of the gas part plus its
friction polynomial ``·tanh(|w|/band)``. ``tanh`` there is numpy's, whose SIMD implementation
differs from the C library's (numba's) in the last bit below |x| ≈ 19: the caller passes numpy's
value for |x| < ``TANH_EXACT`` (:func:`map_tanh_argument`), beyond it both are ±1 exactly.

:func:`sample` returns ``(error, stage, T_MG1, T_MG2, brake_cmd, fire, alpha_des, t_eng, alpha_meas,
limited_by)``; ``error`` is 1 where the Python ECU would have raised (a bus voltage <= 0, a speed
beyond a motor's field-weakening limit in the limit search, a non-finite input of the search): the
state is then left as it was and the caller runs the reference. ``limited_by`` is an index into
``LIMITED_BY``.
"""
from __future__ import annotations

import math

import numpy as np

from bodies import dc_bus_kernel as _bus
from bodies.jit import compile_kernels
from bodies.jit import pymax as _pymax
from bodies.jit import pymin as _pymin

from . import power_limit_kernel as _plk
from .sequencer import CRANK, ECVT, EV, RELEASE, TIME_EPS_S

LIMITED_BY = (None, "mg1_envelope", "mg2_envelope", "discharge_limit", "charge_limit",
              "mg1_discharge_limit", "mg1_charge_limit", "mg2_discharge_limit", "mg2_charge_limit")
TANH_EXACT = 20.0           # |x| beyond which numpy's and the C library's tanh are both exactly ±1
MAP_POLYNOMIAL, MAP_TABLE = 0, 1

# --- parameter vector: the motor blocks of bodies.dc_bus_kernel first (envelopes, losses) ---
_E = _bus.P_CAP
(P_TS, P_COMP, P_SA, P_SB, P_SC, P_RATE, P_APPLY, P_OPEN, P_IGN, P_ECVT_W,
 P_ECVT_K, P_ECVT_AMAX, P_DEMAND, P_LAG, P_KD, P_KSPEED, P_RING_PRIO, P_PER_MOTOR, P_DEC1, P_DEC2,
 P_I1, P_I2, P_I0, P_JEC, P_J1, P_J2, P_MAP_KIND, P_BAND, P_M0, P_M1, P_M2, P_M3, P_M4, P_RPM,
 P_NMAP) = range(_E, _E + 35)
P_MAP = _E + 35             # table engines: speeds, then gas torques (P_NMAP each)

# --- state vector ---
(S_HAS_DE, S_PREV_DE, S_DE, S_HAS_D1, S_PREV_D1, S_D1, S_HAS_D2, S_PREV_D2, S_D2, S_HAS_DWH, S_PREV_DWH,
 S_DWH, S_CMD1, S_CMD2, S_EST1, S_EST2, S_FIRED, S_T_FIRE, S_HAS_WF, S_WF, S_LIMITED, S_STAGE, S_RELEASE,
 S_START_EV, S_START_RELEASE, S_START_CRANK, S_START_ECVT, S_RING) = range(28)
STATE_SIZE = 28
_START = {EV: S_START_EV, RELEASE: S_START_RELEASE, CRANK: S_START_CRANK, ECVT: S_START_ECVT}


def _derivative(S, i_has, x, k, ts):
    """FilteredDerivative.update: state (has previous, previous, value) at S[i_has:i_has + 3]."""
    if S[i_has] != 0.0:
        S[i_has + 2] += k * ((x - S[i_has + 1]) / ts - S[i_has + 2])
    S[i_has] = 1.0
    S[i_has + 1] = x
    return S[i_has + 2]


def _enter(S, stage, t):
    S[S_STAGE] = stage
    if stage == RELEASE:
        S[S_START_RELEASE] = t
    elif stage == CRANK:
        S[S_START_CRANK] = t
    else:
        S[S_START_ECVT] = t


def engine_map(P, w, th_np):
    """The ECU's engine map at crank speed w (numpy's tanh of the zero-speed band passed in as th_np
    where it is not ±1)."""
    band = P[P_BAND]
    if P[P_MAP_KIND] == MAP_POLYNOMIAL:            # MeanEngine.mean_motoring_torque_Nm on a float
        x = w / band
        th = th_np if abs(x) < TANH_EXACT else math.tanh(x)
        return -(P[P_M0] + P[P_M1] * abs(w) + P[P_M2] * w * w) * th
    # CylinderEngine.mean_motoring_torque_Nm on a float: gas table + friction polynomial
    a = abs(w)
    sg = float((w > 0.0) - (w < 0.0))
    n = int(P[P_NMAP])
    gas = np.interp(a, P[P_MAP:P_MAP + n], P[P_MAP + n:P_MAP + 2 * n])
    x = a / band
    th = th_np if abs(x) < TANH_EXACT else math.tanh(x)
    nk = a * P[P_RPM] / 1000.0
    fmep = P[P_M0] + P[P_M1] * nk + P[P_M2] * (nk * nk)
    fr = fmep * P[P_M3] * 1e3 * P[P_M4] / (4.0 * math.pi) * th
    return sg * gas - fr * sg


def _far_inside(p_meas, tn1, tn2, wn1, wn2, t1, t2, w1, w2, charge_max, discharge_max, each):
    """controllers.ecu.far_inside (margin 0.8, slack 3 kW)."""
    dp = abs((tn1 * wn1 + tn2 * wn2) - (t1 * w1 + t2 * w2))
    bound = 2.0 * dp + 3000.0
    if each:
        lim = 0.8 * _pymin(charge_max, discharge_max)
        if 1.3 * abs(tn1 * wn1) + 3000.0 >= lim or 1.3 * abs(tn2 * wn2) + 3000.0 >= lim:
            return False
    return p_meas + bound < 0.8 * discharge_max and p_meas - bound > -0.8 * charge_max


def _limit_search(P, p1, p2, wn1, wn2, u, chg, dis):
    """battery_aware_limit -> limit_motor_torques through the compiled search:
    (error, T1, T2, active constraint as an index into LIMITED_BY)."""
    if not (math.isfinite(p1) and math.isfinite(p2) and math.isfinite(wn1) and math.isfinite(wn2)
            and math.isfinite(u) and math.isfinite(chg) and math.isfinite(dis)) \
            or chg < 0.0 or dis < 0.0 or u <= 0.0:
        return 1, 0.0, 0.0, 0
    we1, psi1, tm1, id1, f1 = _bus.motor_ctx(P, _bus.MG1, wn1, u)
    we2, psi2, tm2, id2, f2 = _bus.motor_ctx(P, _bus.MG2, wn2, u)
    if not (f1 and f2):
        return 1, 0.0, 0.0, 0
    m1 = np.empty(5)
    m1[0], m1[1], m1[2], m1[3], m1[4] = wn1, we1, psi1, id1, tm1
    m2 = np.empty(5)
    m2[0], m2[1], m2[2], m2[3], m2[4] = wn2, we2, psi2, id2, tm2
    k1 = P[_bus.MG1 + 11:_bus.MG1 + 27].copy()
    k2 = P[_bus.MG2 + 11:_bus.MG2 + 27].copy()
    o = _plk.limit(p1, p2, m1, k1, m2, k2, u, chg, dis, P[P_I1], P[P_I2], 1.0, P[P_PER_MOTOR] != 0.0)
    lim, pm1, pm2, env1, env2 = int(o[10]), int(o[11]), int(o[12]), o[13], o[14]
    if lim:                              # the constraints' order of power_limit._compiled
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


def sample(S, P, t, w_e, w1, w2, w_wh, p_b1, u, p_bus, chg, dis, th_np):
    """ECU.sample (see the module doc); writes S only when error is 0."""
    W = S.copy()
    ts = P[P_TS]
    kd = P[P_KD]
    a_e = _derivative(W, S_HAS_DE, w_e, kd, ts)
    a_1 = _derivative(W, S_HAS_D1, w1, kd, ts)
    a_2 = _derivative(W, S_HAS_D2, w2, kd, ts)
    a_wh = _derivative(W, S_HAS_DWH, w_wh, kd, ts)
    c1, c2, d1, d2 = W[S_CMD1], W[S_CMD2], P[P_DEC1], P[P_DEC2]
    e1 = c1 + (W[S_EST1] - c1) * d1
    e2 = c2 + (W[S_EST2] - c2) * d2
    W[S_EST1], W[S_EST2] = e1, e2
    if W[S_HAS_WF] != 0.0:
        wf = W[S_WF] + P[P_KSPEED] * (w_e - W[S_WF])
    else:
        wf = w_e
    W[S_HAS_WF], W[S_WF] = 1.0, wf
    # Sequencer.update
    if W[S_STAGE] == EV and t >= W[S_RELEASE] - TIME_EPS_S:
        _enter(W, RELEASE, t)
    if W[S_STAGE] == RELEASE and p_b1 <= P[P_OPEN]:
        _enter(W, CRANK, t)
    if W[S_STAGE] == CRANK and wf >= P[P_IGN]:
        _enter(W, ECVT, t)
    stage = int(W[S_STAGE])
    if stage == ECVT and W[S_FIRED] == 0.0:
        W[S_FIRED], W[S_T_FIRE] = 1.0, t
    fired = W[S_FIRED] != 0.0
    t_r_req = -W[S_RING]
    brake_cmd = P[P_APPLY] if stage == EV else 0.0
    i1, i2, i0 = P[P_I1], P[P_I2], P[P_I0]
    if stage == EV:
        t1, t2 = 0.0, -t_r_req / i2                          # bc.ev_torques
        alpha_des, t_eng = 0.0, 0.0
    else:
        if stage == CRANK:                                   # bc.scurve_alpha
            x = t - W[S_START_CRANK]
            z = -P[P_SA] * (x - P[P_SC])
            alpha_des = 0.0 if z > 700.0 else P[P_SB] / (1.0 + math.exp(z))
        elif stage == ECVT:
            amax = P[P_ECVT_AMAX]
            alpha_des = P[P_ECVT_K] * (P[P_ECVT_W] - w_e)
            alpha_des = _pymax(-amax, _pymin(amax, alpha_des))
        else:
            alpha_des = 0.0
        if P[P_COMP] != 0.0:                                 # bc.estimate_engine_torque
            alpha_c = (i2 * a_1 - i1 * a_2) / (i2 - i1)
            t_eng = (P[P_JEC] * alpha_c + (e1 - P[P_J1] * a_1) * (i1 - 1.0)
                     + (e2 - P[P_J2] * a_2) * (i2 - 1.0))
        else:
            t_eng = engine_map(P, w_e, th_np)
            if fired:
                s = math.exp(-(t - W[S_T_FIRE]) / P[P_LAG])
                t_eng = t_eng * s + P[P_DEMAND] * (1.0 - s)
        e = t_eng - P[P_JEC] * alpha_des                     # bc.bc_torques
        t1 = ((i2 - 1.0) * t_r_req + i2 * e) / (i1 - i2) \
            + P[P_J1] * (i0 * i1 * a_wh + (1.0 - i1) * alpha_des)
        t2 = ((i1 - 1.0) * t_r_req + i1 * e) / (i2 - i1) \
            + P[P_J2] * (i0 * i2 * a_wh + (1.0 - i2) * alpha_des)
        if P[P_RING_PRIO] != 0.0:                            # bc.keep_ring_torque
            if not math.isfinite(u) or u <= 0.0:
                return 1, 0, 0.0, 0.0, 0.0, False, 0.0, 0.0, 0.0, 0
            m = _bus.motor_ctx(P, _bus.MG1, w1, u)[2]
            t1c = _pymax(-m, _pymin(m, t1))
            t2 = t2 - i1 * (t1c - t1) / i2
            t1 = t1c
    # ECU._rate_limit
    r = P[P_RATE]
    if not math.isnan(r):
        d = r * ts
        t1 = c1 + _pymax(-d, _pymin(d, t1 - c1))
        t2 = c2 + _pymax(-d, _pymin(d, t2 - c2))
    # ECU._limit: envelope, then the battery limit at the next sample's predicted point
    if not math.isfinite(u) or u <= 0.0:
        return 1, 0, 0.0, 0.0, 0.0, False, 0.0, 0.0, 0.0, 0
    m1 = _bus.motor_ctx(P, _bus.MG1, w1, u)[2]
    m2 = _bus.motor_ctx(P, _bus.MG2, w2, u)[2]
    o1 = _pymax(-m1, _pymin(m1, t1))
    o2 = _pymax(-m2, _pymin(m2, t2))
    why = 1 if o1 != t1 else (2 if o2 != t2 else 0)
    p1 = o1 + (e1 - o1) * d1
    p2 = o2 + (e2 - o2) * d2
    wn1, wn2 = w1 + a_1 * ts, w2 + a_2 * ts
    if not _far_inside(p_bus, p1, p2, wn1, wn2, e1, e2, w1, w2, chg, dis, P[P_PER_MOTOR] != 0.0):
        err, l1, l2, active = _limit_search(P, p1, p2, wn1, wn2, u, chg, dis)
        if err:
            return 1, 0, 0.0, 0.0, 0.0, False, 0.0, 0.0, 0.0, 0
        if active >= 3:                  # a battery limit (net or per motor) is active
            o1 = _pymax(-m1, _pymin(m1, (l1 - e1 * d1) / (1.0 - d1)))
            o2 = _pymax(-m2, _pymin(m2, (l2 - e2 * d2) / (1.0 - d2)))
            why = active
    W[S_CMD1], W[S_CMD2] = o1, o2
    W[S_LIMITED] = why
    S[:] = W
    return 0, stage, o1, o2, brake_cmd, fired, alpha_des, t_eng, a_e, why


def map_tanh_argument(P):
    """(signed, band) of the engine map's tanh argument: x = w/band (signed) or |w|/band."""
    return P[P_MAP_KIND] == MAP_POLYNOMIAL, P[P_BAND]


# --- between the Python ECU and the vectors (once per run / per advance_to call) -----------------------

def pack(ecu, engine, bus_params: np.ndarray) -> np.ndarray | None:
    """The parameter vector (the DC bus kernel's motor blocks, then the ECU's settings, lever and
    engine map); None when the engine has no motoring_map_params() (the reference then runs)."""
    get = getattr(engine, "motoring_map_params", None)
    if get is None or bus_params is None:
        return None
    mp = get()
    cfg, lv = ecu.cfg, ecu.lever
    if mp["kind"] == "polynomial":
        kind, coef, table = MAP_POLYNOMIAL, (*mp["coefficients"], 0.0, 0.0), ((), ())
        rpm = 0.0
    else:
        kind, coef, table = MAP_TABLE, mp["friction"], (mp["speeds_rad_s"], mp["gas_torque_Nm"])
        rpm = mp["rpm_per_rad_s"]
    r = cfg.torque_rate_limit_Nm_s
    vals = [cfg.sample_time_s, float(cfg.compensation), cfg.scurve_a_1_s, cfg.scurve_b_rad_s2,
            cfg.scurve_c_s, math.nan if r is None else r, cfg.brake_apply_pressure_Pa,
            cfg.brake_open_pressure_Pa, cfg.ignition_speed_rad_s, cfg.ecvt_engine_speed_rad_s,
            cfg.ecvt_speed_gain_1_s, cfg.ecvt_alpha_max_rad_s2, cfg.engine_demand_Nm, cfg.engine_lag_s,
            ecu.d_e.k, ecu._k_speed, float(cfg.ring_priority), float(ecu._per_motor), *ecu._decay,
            lv.i1, lv.i2, lv.i0, lv.j_engine_carrier, lv.j_mg1, lv.j_mg2, kind, mp["band_rad_s"], *coef, rpm,
            len(table[0])]
    assert len(vals) == P_MAP - _E
    if any(d.k != ecu.d_e.k or d.ts != cfg.sample_time_s for d in (ecu.d_e, ecu.d_1, ecu.d_2, ecu.d_wh)):
        return None
    return np.concatenate([bus_params[:_E], np.asarray(vals, dtype=float),
                           np.asarray(table[0], dtype=float), np.asarray(table[1], dtype=float)])


def pull(ecu, S) -> None:
    """S from the Python ECU (and its sequencer and config: ring demand, release time)."""
    for i, d in ((S_HAS_DE, ecu.d_e), (S_HAS_D1, ecu.d_1), (S_HAS_D2, ecu.d_2), (S_HAS_DWH, ecu.d_wh)):
        S[i], S[i + 1], S[i + 2] = (0.0, 0.0, d.value) if d.prev is None else (1.0, d.prev, d.value)
    S[S_CMD1], S[S_CMD2] = ecu.t_cmd
    S[S_EST1], S[S_EST2] = ecu.t_est
    S[S_FIRED] = float(ecu.fired)
    S[S_T_FIRE] = math.nan if ecu.t_fire_s is None else ecu.t_fire_s
    wf = ecu.w_e_filtered
    S[S_HAS_WF], S[S_WF] = (0.0, 0.0) if wf is None else (1.0, wf)
    S[S_LIMITED] = LIMITED_BY.index(ecu.limited_by)
    seq = ecu.seq
    S[S_STAGE], S[S_RELEASE] = seq.stage, seq.release_time_s
    for stage, i in _START.items():
        S[i] = seq.stage_start_s.get(stage, math.nan)
    S[S_RING] = ecu.cfg.ring_demand_Nm


def push(S, ecu) -> None:
    """The Python ECU from S (the config stays the Python side's)."""
    v = S.tolist()
    for i, d in ((S_HAS_DE, ecu.d_e), (S_HAS_D1, ecu.d_1), (S_HAS_D2, ecu.d_2), (S_HAS_DWH, ecu.d_wh)):
        d.prev = v[i + 1] if v[i] else None
        d.value = v[i + 2]
    ecu.t_cmd = (v[S_CMD1], v[S_CMD2])
    ecu.t_est = (v[S_EST1], v[S_EST2])
    ecu.fired = bool(v[S_FIRED])
    ecu.t_fire_s = None if math.isnan(v[S_T_FIRE]) else v[S_T_FIRE]
    ecu.w_e_filtered = v[S_WF] if v[S_HAS_WF] else None
    ecu.limited_by = LIMITED_BY[int(v[S_LIMITED])]
    seq = ecu.seq
    seq.stage = int(v[S_STAGE])
    seq.stage_start_s = {stage: v[i] for stage, i in sorted(_START.items()) if not math.isnan(v[i])}


def _build():
    global _pymax, _pymin, _derivative, _enter, engine_map, _far_inside, _limit_search, sample
    import numba as _numba
    _jit = _numba.njit(cache=True)
    _pymax, _pymin, _derivative, _enter = _jit(_pymax), _jit(_pymin), _jit(_derivative), _jit(_enter)
    engine_map, _far_inside, _limit_search, sample = _jit(engine_map), _jit(_far_inside), _jit(_limit_search), \
        _jit(sample)


# HEVTWIN_PYTHON_ECU=1 (or an interpreted PMSM / battery / limit search): controllers.ecu (reference)
COMPILED = _bus.COMPILED and _plk.COMPILED and compile_kernels(
    "HEVTWIN_PYTHON_ECU", _build, "controllers.ecu_kernel (ECU sample)")
