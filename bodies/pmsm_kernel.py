"""The PMSM's operating point, written once: plain-Python functions on floats, compiled in place.

:func:`ctx` (the speed context: envelope and flux limit), :func:`currents` (MTPA Newton / field-
weakening root) and :func:`losses` (copper, iron, inverter) are the only implementation of these
laws; :class:`bodies.pmsm.PMSM` is a thin view that checks inputs and calls them. They are compiled
with numba at import (cache=True, ~1 us a call instead of ~10 us); ``HEVTWIN_PYTHON_PMSM=1`` (or
a missing numba) leaves them interpreted: the same functions (each compiled one's ``py_func``).
:data:`CTX` and :data:`LOSS` are the layouts of their parameters (after the operating point's
own arguments), the order of :class:`bodies.pmsm.PMSM`'s ``_k_ctx`` and ``_k_loss``.
``tests/equivalence/test_pmsm_kernel.py`` checks compiled against interpreted; tests/unit/test_pmsm.py
checks the physics.
"""
from __future__ import annotations

import math

from .config import CONFIG
from .jit import interpreted, kernel
from .layout import Layout

# HEVTWIN_PYTHON_PMSM=1: these functions interpreted
COMPILED = CONFIG.compiled("pmsm")
_F = "float64"


def _jit(n_args, returns):
    return kernel(COMPILED, f"{returns}({', '.join([_F] * n_args)})")


SQRT3 = math.sqrt(3.0)
_NEWTON_TOL = 1e-12
_NEWTON_MAX = 60


@_jit(13, f"Tuple(({_F}, {_F}, {_F}, {_F}, boolean))")
def physical_ctx(omega, u_dc, p, modulation_max, Rs, i_max, Ld, Lq, lam, psiA, psi_min, peak, idA):
    """(we, psi2, t_max, id_env, feasible) of the motor at its current limit i_max: MTPA below base
    speed, then the flux-limited current circle or the MTPV point."""
    we = abs(omega) * p
    u_emf = modulation_max * u_dc / SQRT3 - Rs * i_max
    psim = math.inf if we == 0.0 else max(u_emf, 0.0) / we
    if psiA <= psim:
        return we, psim * psim, peak, idA, True
    psi2 = psim * psim
    if psi_min > psim:
        return we, psi2, 0.0, -i_max, False
    I = i_max
    a, b = lam / Ld, 1.0 / Ld - 1.0 / Lq
    psid = (a - math.sqrt(a * a + 8.0 * b * b * psi2)) / (4.0 * b)
    idv = (psid - lam) / Ld
    iqv = math.sqrt(max(psi2 - psid * psid, 0.0)) / Lq
    if idv * idv + iqv * iqv <= I * I:
        return we, psi2, 1.5 * p * (lam * iqv + (Ld - Lq) * idv * iqv), idv, True
    A = Ld * Ld - Lq * Lq
    B = 2.0 * Ld * lam
    C = lam * lam + Lq * Lq * I * I - psi2
    sq = math.sqrt(max(B * B - 4.0 * A * C, 0.0))
    r1 = (-B + sq) / (2.0 * A)
    r2 = (-B - sq) / (2.0 * A)
    # max over the roots <= idA, default -I (as the reference's generator)
    have = False
    x = -I
    if r1 <= idA:
        x = r1
        have = True
    if r2 <= idA and (not have or r2 > x):
        x = r2
    x = min(max(x, -I), idA)
    iq = math.sqrt(max(I * I - x * x, 0.0))
    return we, psi2, 1.5 * p * (lam * iq + (Ld - Lq) * x * iq), x, True


@_jit(14, f"Tuple(({_F}, {_F}, {_F}, {_F}, boolean))")
def ctx(omega, u_dc, p, modulation_max, Rs, i_max, Ld, Lq, lam, psiA, psi_min, peak, idA, envelope_scale):
    """(we, psi2, t_max, id_env, feasible) of PMSM._ctx_uncached (inputs already checked): the
    physical envelope at i_max (:func:`physical_ctx`) times ``envelope_scale`` (a torque derate,
    <= 1; the envelope's i_d stays the physical one)."""
    we, psi2, t_max, id_env, feasible = physical_ctx(omega, u_dc, p, modulation_max, Rs, i_max, Ld, Lq, lam,
                                                     psiA, psi_min, peak, idA)
    return we, psi2, envelope_scale * t_max, id_env, feasible


@_jit(10, f"Tuple(({_F}, {_F}))")
def currents(T, psi2, id_env, p, Ld, Lq, lam, i_max, c1, c2):
    """(i_d, i_q) [A] for torque T within the envelope at a feasible context (flux bound psi2, the
    envelope's i_d id_env): MTPA by Newton on the current magnitude s (T_MTPA(s) = 1.5p·i_q·g with
    the closed-form MTPA point at s, started from the fit K ≈ c1·s + c2·s²); where that point
    breaks the flux bound, i_d moves below MTPA along the torque hyperbola to |ψ| = ψ_max
    (Newton from the MTPA point, safeguarded by bisection on [id_env, x], ending on the
    feasible side)."""
    dL = Ld - Lq                       # < 0
    Ks = T / (1.5 * p)                 # signed: i_q = Ks/g(i_d), g = λ + dL·i_d
    K = abs(Ks)
    x = 0.0
    if K > 0.0:
        dq = Lq - Ld
        s = K / c1 if c2 <= 0.0 else 2.0 * K / (c1 + math.sqrt(c1 * c1 + 4.0 * c2 * K))
        tol = 1e-10 * i_max
        for _ in range(_NEWTON_MAX):
            x = (lam - math.sqrt(lam * lam + 8.0 * dq * dq * s * s)) / (4.0 * dq)
            q = math.sqrt(max(s * s - x * x, 0.0))
            g = lam + dL * x
            step = (q * g - K) / math.hypot(dL * q, g)
            s -= step
            if abs(step) <= tol:
                break
        x = (lam - math.sqrt(lam * lam + 8.0 * dq * dq * s * s)) / (4.0 * dq)
    iq = K / (lam + dL * x)
    psid = Ld * x + lam
    if psid * psid + (Lq * iq) ** 2 > psi2:
        lo = min(id_env, x)
        hi = x
        tol_h = 1e-11 * psi2
        tol_x = _NEWTON_TOL * i_max
        xx = hi
        for _ in range(_NEWTON_MAX):
            g = lam + dL * xx
            qq = K / g
            pd = Ld * xx + lam
            h = pd * pd + (Lq * qq) ** 2 - psi2
            dh = 2.0 * Ld * pd - 2.0 * Lq * Lq * qq * qq * dL / g
            if h > 0.0:
                hi = xx
            else:
                lo = xx
                if h >= -tol_h:
                    break
            if hi - lo <= tol_x:
                break
            step = h / dh if dh > 0.0 else 0.0
            if 0.0 <= step < tol_x:
                step = tol_x
            xn = xx - step
            if not (lo < xn < hi):
                xn = 0.5 * (lo + hi)
            xx = xn
        x = lo
        iq = K / (lam + dL * x)
    return x, (iq if Ks >= 0.0 else -iq)


@_jit(21, f"Tuple(({_F}, {_F}, {_F}))")
def losses(T, we, u_dc, psi2, id_env, p, Ld, Lq, lam, Rs, i_max, c1, c2, k_h, k_e,
           V0, r_on, E_sw_ref, f_sw, I_ref, U_ref):
    """(copper, iron, inverter) [W] at torque T and a feasible context: the currents, then
    copper 1.5·R_s·|i|², iron (k_h·ω_e + k_e·ω_e²)·|ψ|²/λ², inverter conduction + switching."""
    i_d, i_q = currents(T, psi2, id_env, p, Ld, Lq, lam, i_max, c1, c2)
    cu = 1.5 * Rs * (i_d * i_d + i_q * i_q)
    psi_sq = (Ld * i_d + lam) ** 2 + (Lq * i_q) ** 2
    w = abs(we)
    fe = (k_h * w + k_e * w * w) * psi_sq / (lam * lam)
    i = abs(math.sqrt(i_d * i_d + i_q * i_q))
    cond = 3.0 * (2.0 / math.pi * V0 * i + 0.5 * r_on * i * i)
    sw = 3.0 * f_sw * E_sw_ref * (2.0 / math.pi) * (i / I_ref) * (u_dc / U_ref)
    return cu, fe, cond + sw


def _parameters(f, n_own: int) -> tuple:
    """The names of a law's parameters after its first n_own arguments."""
    code = interpreted(f).__code__
    return code.co_varnames[n_own:code.co_argcount]


#: the parameters of ctx and losses after the operating point (PMSM._k_ctx, PMSM._k_loss): the
#: laws' own signatures are the declaration
CTX = Layout("motor_ctx", _parameters(ctx, 2))
LOSS = Layout("motor_loss", _parameters(losses, 5))
