"""The time step of the four cylinders: the kernel, compiled with numba, beside its plain-Python
reference.

The functions below are written as plain Python: that is the reference (what runs without numba
or under ``HEVTWIN_PYTHON_CYLINDER=1``, and the ``.py_func`` of each compiled function). They are
compiled with numba where they are defined (bodies/jit.py; cache=True: the machine code is kept in
this folder's __pycache__); the step's laws are small functions the compiler inlines into it.

Time integration of one step (per cylinder, operator splitting; each part
conserves mass and energy exactly, so the bookkeeping closes to round-off):
1. first half of the volume change, V0 -> Vm = (V0 + V1)/2, as an exact
   isentrope T *= (V0/Vm)^(gamma-1); the work m cv (T0 - T1) is booked as
   indicated work;
2. at Vm: Wiebe heat release between the start and end angles of the step;
3. wall heat (Hohenberg), implicit Euler (unconditionally stable);
4. flows through intake valve, exhaust valve and ring pack (blow-by), each
   an isentropic orifice flow over dt, limited to the mass that equalises
   cylinder and reservoir pressure in that step. The limiter removes the
   stiffness of the sqrt(dp) law near equal pressures (no chatter, no
   sub-stepping, stable at any step) and keeps m, T > 0; flow in either
   direction (backflow into the manifold at late IVC) is the same law;
5. second half of the volume change, Vm -> V1, isentropic.
Splitting the volume change around 2-4 (Strang) makes the booked work agree
with the loop integral of the step-end pressures (what the crank sees) to
second order in the step; a single isentrope before the flows would bias the
pumping work by dp/2 per step.
The step integrates from the state's own angle (end of the previous step) to
theta + omega*dt, so a crank that moved differently from the prediction
never breaks the bookkeeping. Cycle means converge to first order in the
step (~0.3 N·m per degree of crank per step).

Reservoirs: intake manifold at manifold_pressure_kPa and ambient temperature
(backflow mixes into it without memory); exhaust at the [pumping] exhaust
pressure, backflow drawn from a per-cylinder port gas that mixes with the
outflow and relaxes to the wall temperature; crankcase (blow-by) at
crankcase pressure and wall temperature. Wall temperature = coolant + offset.

Combustion (after fire()): each cylinder releases heat Q with a normalised
Wiebe law from its start of combustion (15° before firing TDC in the data);
Q is set at that start from the demand: T_mot(w) + dT(Q, w) = demand, where
T_mot is the motoring map and dT(Q, w) the torque gain per heat measured on
this model at fixed heat levels (build_maps), capped by a stoichiometric
charge. The fuel mass added is neglected (the heat is a source term).

Implementation (cost; the physics above is not affected): the state of the
four cylinders is one table (rows of :data:`state.ROWS` by firing-order index k), the constants
one vector (:data:`state.KC`), and the step, :func:`_advance`, applies the laws below to each
cylinder in the order above: kinematics (:func:`_volumes`), combustion (:func:`_wiebe_fraction`),
wall heat (:func:`_hohenberg_hA`, :func:`_wall_heat_K`), the orifice exchange (:func:`_exchange`,
the one flow law of both valves and the ring pack, with the mixing laws :func:`_gas_in`,
:func:`_gas_out`, :func:`_port_mix_K`), friction and the torque (:func:`_torque`). The laws are
pure functions on numbers (the step reads and books the state); compiled with numba, they are
inlined into one machine-code function
(cache=True, at import: ~2 s once per machine and source version, then ~0.2 s per process
plus numba's import) -- ~1.5 us per step instead of ~10 us interpreted;
without numba the same functions run as plain Python. Cylinders k and k + 2 share their
volumes, so the per-volume factors are computed per pair; the valve flows are
skipped while both valves are closed. Map runs (build_maps) step in one
compiled loop and are memoised per exact parameter set in a module cache, so
the instances of a study in one process build their maps once.
"""
from __future__ import annotations

import math

from bodies.config import CONFIG
from bodies.jit import kernel

from .kinematics import FOUR_PI, N_CYL, PI
from .state import DER, KC, OUT, ROW

# HEVTWIN_PYTHON_CYLINDER=1 (or no numba): interpreted, ~10 us a step instead of ~1.5 us
_COMPILED = CONFIG.compiled("cylinder")
_law = kernel(_COMPILED, inline="always")         # a law of the step: inlined into it
K, O, D = KC.index, OUT.index, DER.index
_ST, _KC = "float64[:, ::1]", "float64[::1]"      # the state table and the constants


# --- the laws of one step: pure functions on numbers ----------------------------------------------

@_law
def _psi(pr, pr_crit, psi_crit, inv_g, k_psi):
    """The orifice's flow function at pressure ratio pr = p_down/p_up (flow.make_flow_law): choked
    below the critical ratio, else sqrt(k·x·(x − pr)) with x = pr^(1/γ)."""
    if pr <= pr_crit:
        return psi_crit
    x = pr ** inv_g
    return math.sqrt(k_psi * x * (x - pr))


@_law
def _gas_in(m, T, dm, T_in, g):
    """(mass, temperature) after dm [kg] flows in at T_in (its enthalpy, cp·T_in = g·cv·T_in)."""
    return m + dm, (m * T + g * dm * T_in) / (m + dm)


@_law
def _gas_out(m, T, dm, g):
    """(mass, temperature) after dm [kg] flows out (it takes its enthalpy, cp·T, with it)."""
    return m - dm, T * (m - g * dm) / (m - dm)


@_law
def _exchange(m, T, V, area, dt, p_res, T_res, sq_res, gRT_res, gas):
    """The cylinder (m [kg], T [K] in V [m³]) and a reservoir (p_res [Pa], T_res [K]; sq_res =
    sqrt(R·T_res), gRT_res = γ·R·T_res, or both 0: computed here) through an orifice of area·dt
    [m²·s]: flow.make_flow_law's exchange. The isentropic orifice mass over dt, never more than the
    mass that equalises the pressures; inflow carries cp·T_res, outflow cp·T. ``gas``: (R, γ, γR,
    the critical pressure ratio, Psi there, 1/γ, 2γ/(γ−1)) (:func:`_gas`). Returns (m, T, dm in
    [kg], the temperature the mass carried [K]); dm < 0 flowed out, 0 when the pressures are equal."""
    R, g, gR, pr_crit, psi_crit, inv_g, k_psi = gas
    P = m * R * T / V
    if P < p_res:                                 # inflow from the reservoir
        psi = _psi(P / p_res, pr_crit, psi_crit, inv_g, k_psi)
        if sq_res == 0.0:                         # not given: of T_res
            sq_res, gRT_res = math.sqrt(R * T_res), gR * T_res
        dm = area * p_res * psi / sq_res * dt
        dm_eq = (p_res - P) * V / gRT_res
        dm = dm_eq if dm > dm_eq else dm          # at most the pressure-equalising mass
        m1, T1 = _gas_in(m, T, dm, T_res, g)
        return m1, T1, dm, T_res
    if P > p_res:                                 # outflow into the reservoir
        psi = _psi(p_res / P, pr_crit, psi_crit, inv_g, k_psi)
        dm = area * P * psi / math.sqrt(R * T) * dt
        dm_eq = (P - p_res) * V / (gR * T)
        dm = dm_eq if dm > dm_eq else dm          # at most the pressure-equalising mass
        m1, T1 = _gas_out(m, T, dm, g)
        return m1, T1, -dm, T
    return m, T, 0.0, T


@_law
def _valve_area(psi, k_rad, curtain, port):
    """Effective valve area [m²] at psi [rad] after opening: curtain·sin²(psi·k), at most the port's."""
    a = math.sin(psi * k_rad)
    a = curtain * (a * a)
    return port if a > port else a


@_law
def _port_gas_K(T_port, t_port, t, Tw, tau):
    """The exhaust port gas's temperature [K] at t: relaxed to the wall Tw since t_port (time constant tau)."""
    return Tw + (T_port - Tw) * math.exp((t_port - t) / tau)


@_law
def _port_mix_K(Tp, pV_port, dm, T):
    """The port gas's temperature [K] after dm [kg] at T flowed into it (its mass pV_port / Tp)."""
    mp = pV_port / Tp
    return (mp * Tp + dm * T) / (mp + dm)


@_law
def _wiebe_fraction(psi_c, burn, a, m1, norm):
    """The normalised Wiebe burned fraction (1 − exp(−a·y^(m+1)))·norm, y = psi_c/burn: psi_c [rad]
    since the start of combustion, burn its duration [rad] (m1 = m + 1, norm = 1/(1 − exp(−a)))."""
    y = psi_c / burn
    return (1.0 - math.exp(-a * y ** m1)) * norm


@_law
def _wall_heat_K(m, T, V, hA, mcv, R, Tw):
    """Temperature drop [K] of the gas (m [kg], T [K] in V [m³]) to the wall at Tw in this step: the
    Hohenberg coefficient (hA: h·A·dt without its (p²/T)^0.4 factor), implicit Euler."""
    P = m * R * T / V
    kk = hA * (P * P / T) ** 0.4 / mcv
    return kk * (T - Tw) / (1.0 + kk)


@_law
def _hohenberg_hA(kc, omega, dt, Va, Vma, Vb, Vmb):
    """Hohenberg's h = C V^-0.06 (p/1e5)^0.8 T^-0.4 (Sp + v0)^0.8 [W/m^2K] (V at the step end, the
    wall area at the mid-step volume) of each pair: h·A·dt without the (p²/T)^0.4 factor (the
    1e-5^0.8 is in the 1e-4)."""
    hv = kc[K.hoh_C] * (kc[K.stroke_pi] * abs(omega) + kc[K.hoh_v0]) ** 0.8 * 1e-4 * dt
    return hv * Va ** -0.06 * (kc[K.A0] + kc[K.A1] * Vma), hv * Vb ** -0.06 * (kc[K.A0] + kc[K.A1] * Vmb)


@_law
def _volumes(kc, phi1):
    """(sin, cos of phi1, sqrt(1 − λ² sin²), V of the cylinders k even, V of k odd [m³]) at
    cylinder 1's cycle angle phi1 [rad]."""
    s = math.sin(phi1)
    c = math.cos(phi1)
    root = math.sqrt(1.0 - kc[K.lam2] * s * s)
    xl = kc[K.l_rod] * (1.0 - root)
    r, Vc, Ap = kc[K.r], kc[K.Vc], kc[K.Ap]
    return s, c, root, Vc + Ap * (r * (1.0 - c) + xl), Vc + Ap * (r * (1.0 + c) + xl)


@_law
def _gas(kc):
    """The gas constants of the orifice law (:func:`_exchange`)."""
    return kc[K.R], kc[K.g], kc[K.gR], kc[K.pr_crit], kc[K.psi_crit], kc[K.inv_g], kc[K.k_psi]


@_law
def _heat_needed(kc, phi1, fired, burning, armed, q_new, q_req):
    """True when a combustion starts in this step and its heat is not sized yet: then q_req[k] = 1
    marks the cylinder (the caller sizes it from the maps)."""
    req = False
    for k in range(N_CYL):
        if (fired or burning[k] != 0.0) and armed[k] != 0.0 and q_new[k] != q_new[k]:
            psi_c = (phi1 - k * PI) % FOUR_PI - kc[K.soc]
            if 0.0 <= psi_c < kc[K.burn]:
                q_req[k] = 1.0
                req = True
    return req


@_law
def _torque(kc, s, c, root, omega, alpha, Va, Vb, PP, out, der):
    """T_ERT [N·m] at the step end from the four pressures PP (as CylinderEngine._torque_at), with
    its parts in the row out and its linearisation in the row der: the angle derivative with the gas frozen
    (isentropic, dP/dtheta = -g P Ap dx/dtheta / V) of T_P, the speed derivative of T_I (omega^2)
    and of the friction (table slope)."""
    lam, r, Ap, p_cc, m2_rec, ert = kc[K.lam], kc[K.r], kc[K.Ap], kc[K.p_cc], kc[K.m2_rec], kc[K.ert]
    q = lam * c / root
    rs = r * s
    dxa = rs * (1.0 + q)                 # dx/dtheta, k even
    dxb = -rs * (1.0 - q)                # k odd
    e2 = lam * (c * c - s * s) / root + kc[K.lam3] * s * s * c * c / (root * root * root)
    d2a = r * (c + e2)                   # d2x/dtheta2, k even
    d2b = r * (e2 - c)                   # k odd
    Pa = PP[0] + PP[2]
    Pb = PP[1] + PP[3]
    TP = Ap * ((Pa - 2.0 * p_cc) * dxa + (Pb - 2.0 * p_cc) * dxb)
    sI = d2a * dxa + d2b * dxb
    TI = m2_rec * (omega * omega * sI + alpha * (dxa * dxa + dxb * dxb))
    TF = _friction_from_table(kc, omega)
    T = ert * (TP + TI) + TF
    out[O.T_P], out[O.T_I], out[O.T_F], out[O.T_ERT] = TP, TI, TF, T
    der[D.dT_dtheta] = ert * Ap * ((Pa - 2.0 * p_cc) * d2a + (Pb - 2.0 * p_cc) * d2b
                                   - kc[K.g] * Ap * (Pa * dxa * dxa / Va + Pb * dxb * dxb / Vb))
    der[D.dT_domega] = ert * 2.0 * m2_rec * omega * sI + _friction_slope(kc, omega)
    return T


# --- friction (tabulated) ----------------------------------------------------------------------------

@kernel(_COMPILED, f"Tuple((int64, float64, float64))({_KC}, float64)")
def _friction_cell(kc, w):
    """The friction table's cell at |omega| = w: (index j of its lower node, position in the cell
    (0..1), node spacing [rad/s]); j = -1 beyond the table."""
    if w < kc[K.fr_fine_max]:
        dw = kc[K.fr_fine_dw]
        u = w / dw
        i = int(u)
        return K.friction_tables + i, u - i, dw
    if w < kc[K.fr_coarse_max]:
        dw = kc[K.fr_coarse_dw]
        u = w / dw
        i = int(u)
        return int(kc[K.fr_coarse_0]) + i, u - i, dw
    return -1, 0.0, 0.0


@kernel(_COMPILED, f"float64({_KC}, float64)")
def _friction_from_table(kc, omega):
    """T_F from the tabulated magnitude in kc (CylinderEngine.friction_torque_Nm); NaN beyond the table."""
    j, frac, _ = _friction_cell(kc, abs(omega))
    if j < 0:
        return math.nan
    g = kc[j] + frac * (kc[j + 1] - kc[j])
    return -g if omega > 0.0 else g


@kernel(_COMPILED, f"float64({_KC}, float64)")
def _friction_slope(kc, omega):
    """dT_F/domega of the tabulated friction (_friction_from_table); 0 beyond the table."""
    j, _, dw = _friction_cell(kc, abs(omega))
    if j < 0:
        return 0.0
    return -(kc[j + 1] - kc[j]) / dw


# --- the step ---------------------------------------------------------------------------------------

@kernel(_COMPILED, f"float64({_ST}, {_KC}, float64, float64, float64, float64, float64, boolean)")
def _advance(st, kc, th1, omega, dt, alpha, t, fired):
    """One step of all four cylinders from their state to crank angle th1 at time t; returns T_ERT there.

    The physics of the module docstring: cylinders k and k + 2 are 360° apart and share their
    volumes, so the isentropic factors and the Hohenberg volume and area factors are computed once
    per pair. A combustion that starts in this step needs its heat sized from the maps (Python):
    then nothing is changed, st[q_req][k] = 1 marks the cylinder and NaN is returned; the caller
    puts the heat in st[q_new][k] and calls again. Beyond the friction table T_F (st[out][T_F])
    and the returned T_ERT are NaN; the caller completes them.
    """
    ht = kc[K.ht_on] != 0.0 and dt > 0.0
    bb = kc[K.bb_on] != 0.0 and dt > 0.0
    phi1 = kc[K.phi0] + th1
    burning, armed, QNEW = st[ROW.burning], st[ROW.armed], st[ROW.q_new]
    comb = fired or burning[0] != 0.0 or burning[1] != 0.0 or burning[2] != 0.0 or burning[3] != 0.0
    if comb and _heat_needed(kc, phi1, fired, burning, armed, QNEW, st[ROW.q_req]):
        return math.nan                                # a combustion starting now needs its heat first
    s, c, root, Va, Vb = _volumes(kc, phi1)            # Va: k even (cylinders 1, 4), Vb: k odd (3, 2)
    M, TT, VV, PP, PPEAK, W, QW, QC = (st[ROW.m], st[ROW.T], st[ROW.V], st[ROW.P], st[ROW.p_peak], st[ROW.W],
                                       st[ROW.Q_wall], st[ROW.Q_comb])
    XB, QCYC, MIN, HIN, MEX, HEX = st[ROW.xb], st[ROW.q_cycle], st[ROW.m_in], st[ROW.H_in], st[ROW.m_ex], st[ROW.H_ex]
    TPORT, TPT, MBB, HBB = st[ROW.T_port], st[ROW.t_port], st[ROW.m_bb], st[ROW.H_bb]
    # the constants the cylinders use, read once (the compiler keeps them out of the state's way)
    gas, soc, burn, w_a, w_m1, w_norm = _gas(kc), kc[K.soc], kc[K.burn], kc[K.wiebe_a], kc[K.wiebe_m1], kc[K.wiebe_norm]
    R, cv, cp, Tw, closed_lo, closed_hi = kc[K.R], kc[K.cv], kc[K.cp], kc[K.Tw], kc[K.closed_lo], kc[K.closed_hi]
    ivo, i_dur, i_k, i_cl, i_port = kc[K.ivo], kc[K.i_dur], kc[K.i_k], kc[K.i_cl], kc[K.i_port]
    p_man, T_man, sq_man, gRT_man, cpT_man = kc[K.p_man], kc[K.T_man], kc[K.sq_man], kc[K.gRT_man], kc[K.cpT_man]
    evo, e_dur, e_k, e_cl, e_port = kc[K.evo], kc[K.e_dur], kc[K.e_k], kc[K.e_cl], kc[K.e_port]
    p_exh, pV_port, tau_port = kc[K.p_exh], kc[K.pV_port], kc[K.tau_port]
    a_bb, p_cc, sq_bb, gRT_bb = kc[K.cdA_bb] * dt, kc[K.p_cc], kc[K.sq_bb], kc[K.gRT_bb]
    # per pair (k, k + 2): mid-step volume, isentropic factors of the two half changes
    # (a resting crank gives factors of exactly 1), the wall heat's h·A·dt
    gm1 = kc[K.gm1]
    Vma, Vmb = 0.5 * (VV[0] + Va), 0.5 * (VV[1] + Vb)
    f1a, f2a, f1b, f2b = (VV[0] / Vma) ** gm1, (Vma / Va) ** gm1, (VV[1] / Vmb) ** gm1, (Vmb / Vb) ** gm1
    hAa, hAb = _hohenberg_hA(kc, omega, dt, Va, Vma, Vb, Vmb) if ht else (0.0, 0.0)
    for k in range(N_CYL):
        V1, Vm, f1, f2, hA = (Vb, Vmb, f1b, f2b, hAb) if k & 1 else (Va, Vma, f1a, f2a, hAa)
        m = M[k]
        mcv = m * cv
        T0 = TT[k]                                     # 1. first half of the volume change, isentropic;
        T = T0 * f1                                    # its work m cv (T0 - T1)
        w = mcv * (T0 - T)
        phi = (phi1 - k * PI) % FOUR_PI
        if comb and (fired or burning[k] != 0.0):      # 2. combustion, from its start (the heat sized by
            psi_c = phi - soc                          # the caller); (phi - soc) mod 4 pi = phi - soc here
            dQ = 0.0
            if 0.0 <= psi_c < burn:
                if armed[k] != 0.0:                    # it starts: the heat of this cycle
                    armed[k], burning[k], XB[k], QCYC[k], QNEW[k] = 0.0, 1.0, 0.0, QNEW[k], math.nan
                if burning[k] != 0.0:
                    xbn = _wiebe_fraction(psi_c, burn, w_a, w_m1, w_norm)
                    if xbn > XB[k]:
                        dQ = QCYC[k] * (xbn - XB[k])
                        XB[k] = xbn
            else:
                if burning[k] != 0.0:                  # window left within this step: release the rest
                    dQ = QCYC[k] * (1.0 - XB[k])
                    XB[k], burning[k] = 1.0, 0.0
                if fired:                              # outside its window a fired cylinder is armed
                    armed[k] = 1.0
            T += dQ / mcv
            QC[k] += dQ
        if ht:                                         # 3. wall heat, implicit Euler
            dT = _wall_heat_K(m, T, Vm, hA, mcv, R, Tw)
            QW[k] += mcv * dT
            T -= dT
        if phi <= closed_lo or phi >= closed_hi:       # 4. flows through the valves (else both closed)
            psi_i = (phi - ivo) % FOUR_PI
            if psi_i < i_dur:                          # intake, with the manifold
                a = _valve_area(psi_i, i_k, i_cl, i_port)
                m, T, dm, Ts = _exchange(m, T, Vm, a, dt, p_man, T_man, sq_man, gRT_man, gas)
                MIN[k] += dm
                HIN[k] += dm * cpT_man if dm > 0.0 else dm * cp * Ts
            psi_e = (phi - evo) % FOUR_PI
            if psi_e < e_dur:                          # exhaust, with the port gas
                a = _valve_area(psi_e, e_k, e_cl, e_port)
                Tp = _port_gas_K(TPORT[k], TPT[k], t, Tw, tau_port)
                m, T, dm, Ts = _exchange(m, T, Vm, a, dt, p_exh, Tp, 0.0, 0.0, gas)
                MEX[k] += dm
                HEX[k] += dm * cp * Ts
                TPORT[k] = _port_mix_K(Tp, pV_port, -dm, Ts) if dm < 0.0 else Tp
                TPT[k] = t
        if bb:                                         # ... and the ring pack, with the crankcase
            m, T, dm, Ts = _exchange(m, T, Vm, a_bb, 1.0, p_cc, Tw, sq_bb, gRT_bb, gas)
            MBB[k] += dm
            HBB[k] += dm * cp * Ts
        T1 = T * f2                                    # 5. second half of the volume change
        W[k] += w + m * cv * (T - T1)
        M[k] = m
        TT[k] = T1
        P = m * R * T1 / V1
        PP[k] = P
        if P > PPEAK[k]:
            PPEAK[k] = P
    VV[0], VV[1], VV[2], VV[3] = Va, Vb, Va, Vb
    return _torque(kc, s, c, root, omega, alpha, Va, Vb, PP, st[ROW.out], st[ROW.der])


@kernel(_COMPILED, f"float64({_ST}, {_KC}, float64, float64, float64, float64, int64, float64, boolean)")
def _advance_sub(st, kc, th0, th1, omega, dt, n, t0, fired):
    """_advance in n equal sub-steps from angle th0 at time t0 to th1 at t0 + dt (the crank at
    constant speed omega); returns T_ERT at th1. NaN when a sub-step needs the caller (see
    _advance): st[der][substeps] = the sub-steps completed before it."""
    der = st[ROW.der]
    dth = (th1 - th0) / n
    h = dt / n
    T = 0.0
    for i in range(1, n + 1):
        T = _advance(st, kc, th0 + i * dth if i < n else th1, omega, h, 0.0, t0 + i * h if i < n else t0 + dt,
                     fired)
        if T != T:
            der[D.substeps] = i - 1
            return T
    der[D.substeps] = n
    return T


@kernel(_COMPILED, f"Tuple((int64, float64, float64, float64))({_ST}, {_KC}, float64, float64, float64, "
                   "float64, boolean, int64, int64, int64, float64)")
def _run_steps(st, kc, th, t, omega, dt, fired, i, n, n_from, acc):
    """Steps i..n-1 of CylinderEngine.run_constant_speed (as its loop of step() calls), T_ERT summed
    from step n_from on (|omega| within the friction table). Returns (i, th, t, acc); i < n: step i
    is left to the Python step (a combustion starts: heat sizing)."""
    req = st[ROW.q_req]
    while i < n:
        th1 = th + omega * dt
        t1 = t + dt
        T = _advance(st, kc, th1, omega, dt, 0.0, t1, fired)
        if T != T and req[0] + req[1] + req[2] + req[3] != 0.0:
            break
        th = th1
        t = t1
        if i >= n_from:
            acc += T
        i += 1
    return i, th, t, acc
