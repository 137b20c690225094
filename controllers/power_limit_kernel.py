"""The battery-limit search of :func:`controllers.power_limit.limit_motor_torques`, written once:
plain Python on floats and float arrays, compiled in place with numba (``HEVTWIN_PYTHON_ECU=1``
keeps it interpreted, the reference). The rule is described in controllers/power_limit.py.

Two :class:`bodies.pmsm.PMSM` motors, whose electrical power ``T·ω + copper + iron + inverter`` is
the compiled :func:`bodies.pmsm_kernel.losses` (so the whole bracketed false-position search is one
compiled call). Each motor is passed as its speed context ``m = [omega, we, psi2, id_env, t_max]``
(feasible contexts only, layout :data:`POINT`) and its loss parameters ``k = PMSM._k_loss``
(:data:`bodies.pmsm_kernel.LOSS`). The result is a float array (layout :data:`RESULT`), decoded
into ``info`` by ``controllers.power_limit``: the torques and powers, the ring and carrier torques
commanded (after the envelope clip), shift, scale, feasible, evaluations, the battery limit
(0 none, 1 discharge, 2 charge), each motor's per-motor limit (same codes), each envelope's clip.
"""
from __future__ import annotations

import numpy as np

from bodies import pmsm_kernel as _pk
from bodies.config import CONFIG
from bodies.jit import kernel
from bodies.layout import Layout

# HEVTWIN_PYTHON_ECU=1 (or an interpreted PMSM): interpreted, the reference
COMPILED = CONFIG.compiled("ecu") and _pk.COMPILED
_jit = kernel(COMPILED)

#: a motor's operating point for the search (of its speed context)
POINT = Layout("motor_point", ["omega", "we", "psi2", "id_env", "t_max"])
#: the search's result
RESULT = Layout("limit_result", ["T1", "T2", "P1", "P2", "D0", "C0", "shift", "scale", "feasible",
                                 "evaluations", "limit", "mg1_limit", "mg2_limit", "mg1_envelope",
                                 "mg2_envelope"])
MP, KL, RE = POINT.index, _pk.LOSS.index, RESULT.index
RESULT_SIZE = RESULT.size

_MAX_ITER = 60
NONE, DISCHARGE, CHARGE = 0, 1, 2


@_jit
def _power(T, m, k, u):
    cu, fe, inv = _pk.losses(T, m[MP.we], u, m[MP.psi2], m[MP.id_env], k[KL.p], k[KL.Ld], k[KL.Lq], k[KL.lam],
                             k[KL.Rs], k[KL.i_max], k[KL.c1], k[KL.c2], k[KL.k_h], k[KL.k_e], k[KL.V0],
                             k[KL.r_on], k[KL.E_sw_ref], k[KL.f_sw], k[KL.I_ref], k[KL.U_ref])
    return T * m[MP.omega] + cu + fe + inv


@_jit
def _viol(q, lim, cmax, dmax):
    if lim == DISCHARGE:
        return q - dmax
    return -cmax - q


@_jit
def _eval(x, kind, b1, b2, d1, d2, m1, k1, m2, k2, u, lim, cmax, dmax):
    """(violation, a, b, q1, q2). kind 1/2: motor 1/2 alone at x·d; 3: (b1 + x·d1, b2 + x·d2);
    4: (x·d1, x·d2)."""
    if kind == 1:
        a = x * d1
        q = _power(a, m1, k1, u)
        return _viol(q, lim, cmax, dmax), a, 0.0, q, 0.0
    if kind == 2:
        a = x * d2
        q = _power(a, m2, k2, u)
        return _viol(q, lim, cmax, dmax), a, 0.0, q, 0.0
    if kind == 3:
        a, b = b1 + x * d1, b2 + x * d2
    else:
        a, b = x * d1, x * d2
    q1, q2 = _power(a, m1, k1, u), _power(b, m2, k2, u)
    return _viol(q1 + q2, lim, cmax, dmax), a, b, q1, q2


@_jit
def _solve(kind, b1, b2, d1, d2, m1, k1, m2, k2, u, lim, cmax, dmax,
           x_ok, r_ok, pa, pb, pq1, pq2, x_bad, r_bad, tol_W):
    """_solve of controllers.power_limit; (x_ok, violation, a, b, q1, q2, n)."""
    g_ok, g_bad = r_ok, r_bad
    n = 0
    kept = 0
    while n < _MAX_ITER and r_ok < -tol_W and abs(x_bad - x_ok) > 1e-12:
        x = x_ok - g_ok * (x_bad - x_ok) / (g_bad - g_ok)
        if not min(x_ok, x_bad) < x < max(x_ok, x_bad):
            x = 0.5 * (x_ok + x_bad)
        r, a, b, q1, q2 = _eval(x, kind, b1, b2, d1, d2, m1, k1, m2, k2, u, lim, cmax, dmax)
        n += 1
        if r > 0.0:
            x_bad, r_bad, g_bad = x, r, r
            if kept == 1:
                g_ok *= 0.5
            kept = 1
        else:
            x_ok, r_ok, g_ok = x, r, r
            pa, pb, pq1, pq2 = a, b, q1, q2
            if kept == -1:
                g_bad *= 0.5
            kept = -1
    return x_ok, r_ok, pa, pb, pq1, pq2, n


@_jit
def one_motor(which, T, m1, k1, m2, k2, u, cmax, dmax, tol_W):
    """limit_one_motor of controllers.power_limit for motor ``which`` (1/2): (T, P, limit, n)."""
    if which == 1:
        P = _power(T, m1, k1, u)
    else:
        P = _power(T, m2, k2, u)
    if -cmax <= P <= dmax:
        return T, P, NONE, 1
    lim = DISCHARGE if P > dmax else CHARGE
    r0, a0, _, q0, _ = _eval(0.0, which, 0.0, 0.0, T, T, m1, k1, m2, k2, u, lim, cmax, dmax)
    if r0 > 0.0:
        return 0.0, q0, lim, 2
    _, _, a, _, q, _, n = _solve(which, 0.0, 0.0, T, T, m1, k1, m2, k2, u, lim, cmax, dmax,
                                 0.0, r0, a0, 0.0, q0, 0.0, 1.0, _viol(P, lim, cmax, dmax), tol_W)
    return a, q, lim, n + 2


@kernel(COMPILED, "float64[:](float64, float64, float64[:], float64[:], float64[:], float64[:], "
                  "float64, float64, float64, float64, float64, float64, boolean)")
def limit(T1_cmd, T2_cmd, m1, k1, m2, k2, u, cmax, dmax, i1, i2, tol_W, per_motor):
    """limit_motor_torques of controllers.power_limit (inputs already checked); see the module doc."""
    out = np.zeros(RESULT_SIZE)
    t1m, t2m = m1[MP.t_max], m2[MP.t_max]
    T1 = min(max(T1_cmd, -t1m), t1m)
    T2 = min(max(T2_cmd, -t2m), t2m)
    out[RE.mg1_envelope] = 1.0 if T1 != T1_cmd else 0.0
    out[RE.mg2_envelope] = 1.0 if T2 != T2_cmd else 0.0
    if per_motor:
        T1, P1, pm1, n1 = one_motor(1, T1, m1, k1, m2, k2, u, cmax, dmax, tol_W)
        T2, P2, pm2, n2 = one_motor(2, T2, m1, k1, m2, k2, u, cmax, dmax, tol_W)
        out[RE.mg1_limit], out[RE.mg2_limit] = pm1, pm2
    else:
        P1, P2 = _power(T1, m1, k1, u), _power(T2, m2, k2, u)
    P = P1 + P2
    D0 = i1 * T1 + i2 * T2
    C0 = (1.0 - i1) * T1 + (1.0 - i2) * T2
    out[RE.D0], out[RE.C0] = D0, C0
    out[RE.shift], out[RE.scale], out[RE.feasible], out[RE.evaluations] = 0.0, 1.0, 1.0, 2.0
    if P > dmax:
        lim = DISCHARGE
    elif P < -cmax:
        lim = CHARGE
    else:
        out[RE.T1], out[RE.T2], out[RE.P1], out[RE.P2] = T1, T2, P1, P2
        return out
    out[RE.limit] = lim
    evals = 2
    a1 = -C0 * i2 / (i2 - i1)
    a2 = C0 * i1 / (i2 - i1)
    s_max = 1.0
    if a1 > 0.0:
        s_max = min(s_max, (t1m - T1) / a1)
    elif a1 < 0.0:
        s_max = min(s_max, (T1 + t1m) / -a1)
    if a2 > 0.0:
        s_max = min(s_max, (t2m - T2) / a2)
    elif a2 < 0.0:
        s_max = min(s_max, (T2 + t2m) / -a2)
    s_max = max(s_max, 0.0)
    r0 = _viol(P, lim, cmax, dmax)
    s = 0.0
    rb, pa, pb, pq1, pq2 = r0, T1, T2, P1, P2
    done = False
    scale = 1.0
    if C0 != 0.0 and s_max > 0.0:
        rs, sa, sb, sq1, sq2 = _eval(s_max, 3, T1, T2, a1, a2, m1, k1, m2, k2, u, lim, cmax, dmax)
        evals += 1
        if rs <= 0.0:
            s, _, pa, pb, pq1, pq2, n = _solve(3, T1, T2, a1, a2, m1, k1, m2, k2, u, lim, cmax, dmax,
                                               s_max, rs, sa, sb, sq1, sq2, 0.0, r0, tol_W)
            evals += n
            done = True
        elif rs < r0:
            s, rb, pa, pb, pq1, pq2 = s_max, rs, sa, sb, sq1, sq2
    if not done:
        b1, b2 = pa, pb
        rz, za, zb, zq1, zq2 = _eval(0.0, 4, 0.0, 0.0, b1, b2, m1, k1, m2, k2, u, lim, cmax, dmax)
        evals += 1
        if rz > 0.0:
            out[RE.feasible] = 0.0
            pa, pb, pq1, pq2 = za, zb, zq1, zq2
            scale = 0.0
        else:
            scale, _, pa, pb, pq1, pq2, n = _solve(4, 0.0, 0.0, b1, b2, m1, k1, m2, k2, u, lim, cmax, dmax,
                                                   0.0, rz, za, zb, zq1, zq2, 1.0, rb, tol_W)
            evals += n
    T1, T2, P1, P2 = pa, pb, pq1, pq2
    if per_motor:                 # _finish: the net rule's shift may push one motor past its own limit
        T1, P1, _, n1 = one_motor(1, T1, m1, k1, m2, k2, u, cmax, dmax, 1.0)
        T2, P2, _, n2 = one_motor(2, T2, m1, k1, m2, k2, u, cmax, dmax, 1.0)
        evals += n1 + n2
    out[RE.T1], out[RE.T2], out[RE.P1], out[RE.P2] = T1, T2, P1, P2
    out[RE.shift], out[RE.scale], out[RE.evaluations] = s, scale, evals
    return out
