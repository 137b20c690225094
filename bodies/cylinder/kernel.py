"""The time step of the four cylinders: the kernel, compiled with numba, beside its plain-Python
reference.

The functions below are written as plain Python: that is the reference (what runs without numba,
and the ``.py_func`` of each compiled function). At import they are compiled with numba
(cache=True: the machine code is kept in this folder's __pycache__) and rebound in place, so the
compiled functions call each other through this module's globals.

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
four cylinders is one table (rows _M, _TK, ... by firing-order index k) and
the step is one function, :func:`_advance`, compiled with numba (cache=True,
at import: ~2 s once per machine and source version, then ~0.2 s per process
plus numba's import) -- ~1.5 us per step instead of ~10 us interpreted;
without numba the same function runs as plain Python. Cylinders k and k + 2 share their
volumes, so the per-volume factors are computed per pair; the valve flows are
skipped while both valves are closed. Map runs (build_maps) step in one
compiled loop and are memoised per exact parameter set in a module cache, so
the instances of a study in one process build their maps once.
"""
from __future__ import annotations

import math

from .kinematics import FOUR_PI, N_CYL, PI
from .state import (_ARMED, _BURNING, _DER, _HBB, _HEX, _HIN, _M, _MBB, _MEX, _MIN, _N_KC, _OUT, _P, _PPEAK, _QC,
                    _QCYC, _QNEW, _QREQ, _QW, _TK, _TPORT, _TPORT_T, _V, _W, _XB)


try:                                   # numba: ~1.5 us per step instead of ~10 us interpreted
    import numba as _numba
except ImportError:                    # pragma: no cover - the same kernel runs as plain Python
    _numba = None


def _psi(pr, pr_crit, psi_crit, inv_g, k_psi):
    """The orifice's flow function at pressure ratio pr = p_down/p_up (flow.make_flow_law): choked
    below the critical ratio, else sqrt(k·x·(x − pr)) with x = pr^(1/γ)."""
    if pr <= pr_crit:
        return psi_crit
    x = pr ** inv_g
    return math.sqrt(k_psi * x * (x - pr))


def _gas_in(m, T, dm, T_in, g):
    """(mass, temperature) after dm [kg] flows in at T_in (its enthalpy, cp·T_in = g·cv·T_in)."""
    return m + dm, (m * T + g * dm * T_in) / (m + dm)


def _gas_out(m, T, dm, g):
    """(mass, temperature) after dm [kg] flows out (it takes its enthalpy, cp·T, with it)."""
    return m - dm, T * (m - g * dm) / (m - dm)


def _advance(st, kc, th1, omega, dt, alpha, t, fired):
    """One step of all four cylinders from their state to crank angle th1 at time t; returns T_ERT there.

    The physics of the module docstring, written out flat: cylinders k and
    k + 2 are 360° apart and share their volumes, so the isentropic factors
    and the Hohenberg volume and area factors are computed once per pair;
    the orifice flows are :func:`make_flow_law`'s exchange inlined; the valve
    flows are skipped while both valves are closed (no flow), the blow-by
    runs always. A combustion that starts in this step needs its heat sized
    from the maps (Python): then nothing is changed, st[_QREQ][k] = 1 marks
    the cylinder and NaN is returned; the caller puts the heat in
    st[_QNEW][k] and calls again. Beyond the friction table T_F (st[_OUT][2])
    and the returned T_ERT are NaN; the caller completes them.
    """
    phi0 = kc[0]
    lam = kc[1]
    lam2 = kc[2]
    lam3 = kc[3]
    r = kc[4]
    l_rod = kc[5]
    Ap = kc[6]
    Vc = kc[7]
    R = kc[8]
    cv = kc[9]
    g = kc[10]
    gm1 = kc[11]
    cp = kc[12]
    gR = kc[13]
    k_psi = kc[14]
    inv_g = kc[15]
    pr_crit = kc[16]
    psi_crit = kc[17]
    hoh_C = kc[18]
    stroke_pi = kc[19]
    hoh_v0 = kc[20]
    A0 = kc[21]
    A1 = kc[22]
    Tw = kc[23]
    ht_on = kc[24]
    cdA_bb = kc[25]
    p_cc = kc[26]
    sq_bb = kc[27]
    gRT_bb = kc[28]
    bb_on = kc[29]
    ivo = kc[30]
    i_dur = kc[31]
    i_k = kc[32]
    evo = kc[33]
    e_dur = kc[34]
    e_k = kc[35]
    closed_lo = kc[36]
    closed_hi = kc[37]
    i_cl = kc[38]
    i_port = kc[39]
    e_cl = kc[40]
    e_port = kc[41]
    p_man = kc[42]
    T_man = kc[43]
    sq_man = kc[44]
    gRT_man = kc[45]
    cpT_man = kc[46]
    p_exh = kc[47]
    pV_port = kc[48]
    tau_port = kc[49]
    soc = kc[50]
    burn = kc[51]
    wiebe_a = kc[52]
    wiebe_m1 = kc[53]
    wiebe_norm = kc[54]
    m2_rec = kc[55]
    ert = kc[56]
    ht = ht_on != 0.0 and dt > 0.0
    bb = bb_on != 0.0 and dt > 0.0

    phi1 = phi0 + th1
    burning = st[_BURNING]
    armed = st[_ARMED]
    QNEW = st[_QNEW]
    QREQ = st[_QREQ]
    comb = fired or burning[0] != 0.0 or burning[1] != 0.0 or burning[2] != 0.0 or burning[3] != 0.0
    if comb:                           # a combustion starting now needs its heat first
        req = False
        for k in range(N_CYL):
            if (fired or burning[k] != 0.0) and armed[k] != 0.0 and QNEW[k] != QNEW[k]:
                psi_c = (phi1 - k * PI) % FOUR_PI - soc
                if 0.0 <= psi_c < burn:
                    QREQ[k] = 1.0
                    req = True
        if req:
            return math.nan

    s = math.sin(phi1)
    c = math.cos(phi1)
    root = math.sqrt(1.0 - lam2 * s * s)
    xl = l_rod * (1.0 - root)
    Va = Vc + Ap * (r * (1.0 - c) + xl)      # k even (cylinders 1, 4)
    Vb = Vc + Ap * (r * (1.0 + c) + xl)      # k odd  (cylinders 3, 2)
    M = st[_M]
    TT = st[_TK]
    VV = st[_V]
    PP = st[_P]
    PPEAK = st[_PPEAK]
    TPORT = st[_TPORT]
    TPT = st[_TPORT_T]
    XB = st[_XB]
    QCYC = st[_QCYC]
    W = st[_W]
    QW = st[_QW]
    QC = st[_QC]
    HIN = st[_HIN]
    HEX = st[_HEX]
    HBB = st[_HBB]
    MIN = st[_MIN]
    MEX = st[_MEX]
    MBB = st[_MBB]
    # per pair (k, k + 2): mid-step volume, isentropic factors of the two half changes
    # (a resting crank gives factors of exactly 1)
    V0a = VV[0]
    V0b = VV[1]
    Vma = 0.5 * (V0a + Va)
    Vmb = 0.5 * (V0b + Vb)
    f1a = (V0a / Vma) ** gm1
    f2a = (Vma / Va) ** gm1
    f1b = (V0b / Vmb) ** gm1
    f2b = (Vmb / Vb) ** gm1
    if ht:
        # Hohenberg: h = C V^-0.06 (p/1e5)^0.8 T^-0.4 (Sp + v0)^0.8 [W/m^2K], V at step end;
        # h A dt per pair without the (p^2/T)^0.4 factor (the 1e-5^0.8 is in the 1e-4)
        hv = hoh_C * (stroke_pi * abs(omega) + hoh_v0) ** 0.8 * 1e-4 * dt
        hAa = hv * Va ** -0.06 * (A0 + A1 * Vma)
        hAb = hv * Vb ** -0.06 * (A0 + A1 * Vmb)
    else:
        hAa = hAb = 0.0
    a_bb = cdA_bb * dt
    for k in range(N_CYL):
        if k & 1:
            V1 = Vb
            Vm = Vmb
            f1 = f1b
            f2 = f2b
            hA = hAb
        else:
            V1 = Va
            Vm = Vma
            f1 = f1a
            f2 = f2a
            hA = hAa
        m = M[k]
        mcv = m * cv
        # 1. first half of the volume change, isentropic; its work m cv (T0 - T1)
        T0 = TT[k]
        T = T0 * f1
        w = mcv * (T0 - T)
        phi = (phi1 - k * PI) % FOUR_PI
        # 2. combustion (Wiebe); (phi - soc) mod 4 pi = phi - soc here (phi in [0, 4 pi), soc + burn <= 4 pi)
        if comb and (fired or burning[k] != 0.0):
            psi_c = phi - soc
            if 0.0 <= psi_c < burn:
                if armed[k] != 0.0:            # start: heat sized by the caller
                    armed[k] = 0.0
                    burning[k] = 1.0
                    XB[k] = 0.0
                    QCYC[k] = QNEW[k]
                    QNEW[k] = math.nan
                if burning[k] != 0.0:
                    y = psi_c / burn
                    xbn = (1.0 - math.exp(-wiebe_a * y ** wiebe_m1)) * wiebe_norm
                    if xbn > XB[k]:
                        dQ = QCYC[k] * (xbn - XB[k])
                        XB[k] = xbn
                        T += dQ / mcv
                        QC[k] += dQ
            else:
                if burning[k] != 0.0:          # window left within this step: release the rest
                    dQ = QCYC[k] * (1.0 - XB[k])
                    XB[k] = 1.0
                    T += dQ / mcv
                    QC[k] += dQ
                    burning[k] = 0.0
                if fired:
                    armed[k] = 1.0
        # 3. wall heat, implicit Euler
        if ht:
            P = m * R * T / Vm
            kk = hA * (P * P / T) ** 0.4 / mcv
            dT = kk * (T - Tw) / (1.0 + kk)
            QW[k] += mcv * dT
            T -= dT
        # 4. flows: make_flow_law's exchange() inlined -- orifice mass flow x dt, limited to the
        #    mass that equalises the pressures; inflow carries cp T_res, outflow cp T
        if phi <= closed_lo or phi >= closed_hi:      # else both valves are closed
            psi_i = (phi - ivo) % FOUR_PI
            if psi_i < i_dur:                         # intake valve open
                a = math.sin(psi_i * i_k)
                a = i_cl * (a * a)
                if a > i_port:
                    a = i_port
                P = m * R * T / Vm
                if P < p_man:                         # inflow from the manifold
                    pr = P / p_man
                    psi = _psi(pr, pr_crit, psi_crit, inv_g, k_psi)
                    dm = a * p_man * psi / sq_man * dt
                    dm_eq = (p_man - P) * Vm / gRT_man
                    dm = dm_eq if dm > dm_eq else dm      # at most the pressure-equalising mass
                    m, T = _gas_in(m, T, dm, T_man, g)
                    MIN[k] += dm
                    HIN[k] += dm * cpT_man
                elif P > p_man:                       # backflow into the manifold
                    pr = p_man / P
                    psi = _psi(pr, pr_crit, psi_crit, inv_g, k_psi)
                    dm = a * P * psi / math.sqrt(R * T) * dt
                    dm_eq = (P - p_man) * Vm / (gR * T)
                    dm = dm_eq if dm > dm_eq else dm      # at most the pressure-equalising mass
                    HIN[k] -= dm * cp * T
                    m, T = _gas_out(m, T, dm, g)
                    MIN[k] -= dm
            psi_e = (phi - evo) % FOUR_PI
            if psi_e < e_dur:                         # exhaust valve open
                a = math.sin(psi_e * e_k)
                a = e_cl * (a * a)
                if a > e_port:
                    a = e_port
                # port gas relaxed to the wall temperature since its last update
                Tp = Tw + (TPORT[k] - Tw) * math.exp((TPT[k] - t) / tau_port)
                P = m * R * T / Vm
                if P < p_exh:                         # backflow of port gas
                    pr = P / p_exh
                    psi = _psi(pr, pr_crit, psi_crit, inv_g, k_psi)
                    dm = a * p_exh * psi / math.sqrt(R * Tp) * dt
                    dm_eq = (p_exh - P) * Vm / (gR * Tp)
                    dm = dm_eq if dm > dm_eq else dm      # at most the pressure-equalising mass
                    m, T = _gas_in(m, T, dm, Tp, g)
                    MEX[k] += dm
                    HEX[k] += dm * cp * Tp
                elif P > p_exh:                       # outflow, mixes into the port gas
                    pr = p_exh / P
                    psi = _psi(pr, pr_crit, psi_crit, inv_g, k_psi)
                    dm = a * P * psi / math.sqrt(R * T) * dt
                    dm_eq = (P - p_exh) * Vm / (gR * T)
                    dm = dm_eq if dm > dm_eq else dm      # at most the pressure-equalising mass
                    HEX[k] -= dm * cp * T
                    mp = pV_port / Tp
                    Tp = (mp * Tp + dm * T) / (mp + dm)
                    m, T = _gas_out(m, T, dm, g)
                    MEX[k] -= dm
                TPORT[k] = Tp
                TPT[k] = t
        if bb:                                        # ring pack <-> crankcase
            P = m * R * T / Vm
            if P > p_cc:
                pr = p_cc / P
                psi = _psi(pr, pr_crit, psi_crit, inv_g, k_psi)
                dm = a_bb * P * psi / math.sqrt(R * T)
                dm_eq = (P - p_cc) * Vm / (gR * T)
                dm = dm_eq if dm > dm_eq else dm      # at most the pressure-equalising mass
                HBB[k] -= dm * cp * T
                m, T = _gas_out(m, T, dm, g)
                MBB[k] -= dm
            elif P < p_cc:
                pr = P / p_cc
                psi = _psi(pr, pr_crit, psi_crit, inv_g, k_psi)
                dm = a_bb * p_cc * psi / sq_bb
                dm_eq = (p_cc - P) * Vm / gRT_bb
                dm = dm_eq if dm > dm_eq else dm      # at most the pressure-equalising mass
                m, T = _gas_in(m, T, dm, Tw, g)
                MBB[k] += dm
                HBB[k] += dm * cp * Tw
        # 5. second half of the volume change
        T1 = T * f2
        W[k] += w + m * cv * (T - T1)
        M[k] = m
        TT[k] = T1
        P = m * R * T1 / V1
        PP[k] = P
        if P > PPEAK[k]:
            PPEAK[k] = P
    VV[0] = Va
    VV[1] = Vb
    VV[2] = Va
    VV[3] = Vb

    # torque at the step end (as CylinderEngine._torque_at)
    q = lam * c / root
    rs = r * s
    dxa = rs * (1.0 + q)                 # dx/dtheta, k even
    dxb = -rs * (1.0 - q)                # k odd
    e2 = lam * (c * c - s * s) / root + lam3 * s * s * c * c / (root * root * root)
    d2a = r * (c + e2)                   # d2x/dtheta2, k even
    d2b = r * (e2 - c)                   # k odd
    Pa = PP[0] + PP[2]
    Pb = PP[1] + PP[3]
    TP = Ap * ((Pa - 2.0 * p_cc) * dxa + (Pb - 2.0 * p_cc) * dxb)
    sI = d2a * dxa + d2b * dxb
    TI = m2_rec * (omega * omega * sI + alpha * (dxa * dxa + dxb * dxb))
    TF = _friction_from_table(kc, omega)
    T = ert * (TP + TI) + TF
    out = st[_OUT]
    out[0] = TP
    out[1] = TI
    out[2] = TF
    out[3] = T
    # the torque's linearisation at the step end, for an implicit coupling to the crank: angle
    # derivative with the gas frozen (isentropic, dP/dtheta = -g P Ap dx/dtheta / V) of T_P,
    # speed derivative of T_I (omega^2) and of the friction (table slope)
    der = st[_DER]
    der[0] = ert * Ap * ((Pa - 2.0 * p_cc) * d2a + (Pb - 2.0 * p_cc) * d2b
                         - g * Ap * (Pa * dxa * dxa / Va + Pb * dxb * dxb / Vb))
    der[1] = ert * 2.0 * m2_rec * omega * sI + _friction_slope(kc, omega)
    return T


def _advance_sub(st, kc, th0, th1, omega, dt, n, t0, fired):
    """_advance in n equal sub-steps from angle th0 at time t0 to th1 at t0 + dt (the crank at
    constant speed omega); returns T_ERT at th1. NaN when a sub-step needs the caller (see
    _advance): st[_DER][2] = the sub-steps completed before it."""
    der = st[_DER]
    dth = (th1 - th0) / n
    h = dt / n
    T = 0.0
    for i in range(1, n + 1):
        T = _advance(st, kc, th0 + i * dth if i < n else th1, omega, h, 0.0, t0 + i * h if i < n else t0 + dt,
                     fired)
        if T != T:
            der[2] = i - 1
            return T
    der[2] = n
    return T


def _friction_cell(kc, w):
    """The friction table's cell at |omega| = w: (index j of its lower node, position in the cell
    (0..1), node spacing [rad/s]); j = -1 beyond the table."""
    fr_fine_max = kc[57]
    fr_fine_dw = kc[58]
    fr_coarse_max = kc[59]
    fr_coarse_dw = kc[60]
    fr_coarse_0 = kc[61]
    if w < fr_fine_max:
        u = w / fr_fine_dw
        i = int(u)
        return _N_KC + i, u - i, fr_fine_dw
    if w < fr_coarse_max:
        u = w / fr_coarse_dw
        i = int(u)
        return int(fr_coarse_0) + i, u - i, fr_coarse_dw
    return -1, 0.0, 0.0


def _friction_from_table(kc, omega):
    """T_F from the tabulated magnitude in kc (CylinderEngine.friction_torque_Nm); NaN beyond the table."""
    j, frac, _ = _friction_cell(kc, abs(omega))
    if j < 0:
        return math.nan
    g = kc[j] + frac * (kc[j + 1] - kc[j])
    return -g if omega > 0.0 else g


def _friction_slope(kc, omega):
    """dT_F/domega of the tabulated friction (_friction_from_table); 0 beyond the table."""
    j, _, dw = _friction_cell(kc, abs(omega))
    if j < 0:
        return 0.0
    return -(kc[j + 1] - kc[j]) / dw


def _run_steps(st, kc, th, t, omega, dt, fired, i, n, n_from, acc):
    """Steps i..n-1 of CylinderEngine.run_constant_speed (as its loop of step() calls), T_ERT summed
    from step n_from on (|omega| within the friction table). Returns (i, th, t, acc); i < n: step i
    is left to the Python step (a combustion starts: heat sizing)."""
    req = st[_QREQ]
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


# Compiled ahead of the first step (at import; cache=True keeps the machine code in __pycache__:
# ~2 s the first time on a machine, ~0.2 s per process after that, plus ~0.3 s for numba's import).
_COMPILED = False
if _numba is None:  # pragma: no cover
    import warnings
    warnings.warn("bodies.cylinder.kernel: numba is not installed; the cylinder step runs interpreted "
                  "(~10 us instead of ~1.5 us per step)")
else:
    from bodies.jit import announce_first_compile
    announce_first_compile(__file__)
    try:
        _psi = _numba.njit("float64(float64, float64, float64, float64, float64)", cache=True)(_psi)
        _gas_in = _numba.njit("UniTuple(float64, 2)(float64, float64, float64, float64, float64)", cache=True)(_gas_in)
        _gas_out = _numba.njit("UniTuple(float64, 2)(float64, float64, float64, float64)", cache=True)(_gas_out)
        _friction_cell = _numba.njit("Tuple((int64, float64, float64))(float64[::1], float64)",
                                     cache=True)(_friction_cell)
        _friction_from_table = _numba.njit("float64(float64[::1], float64)", cache=True)(_friction_from_table)
        _friction_slope = _numba.njit("float64(float64[::1], float64)", cache=True)(_friction_slope)
        _advance = _numba.njit("float64(float64[:, ::1], float64[::1], float64, float64, float64, float64, "
                               "float64, boolean)", cache=True)(_advance)
        _advance_sub = _numba.njit("float64(float64[:, ::1], float64[::1], float64, float64, float64, float64, "
                                   "int64, float64, boolean)", cache=True)(_advance_sub)
        _run_steps = _numba.njit("Tuple((int64, float64, float64, float64))(float64[:, ::1], float64[::1], "
                                 "float64, float64, float64, float64, boolean, int64, int64, int64, float64)",
                                 cache=True)(_run_steps)
        _COMPILED = True
    except Exception as exc:  # pragma: no cover - an unusable numba: the same code, interpreted
        import warnings
        warnings.warn(f"bodies.cylinder.kernel: numba compilation failed ({exc}); the cylinder step runs "
                      "interpreted")
        _psi = getattr(_psi, "py_func", _psi)
        _gas_in = getattr(_gas_in, "py_func", _gas_in)
        _gas_out = getattr(_gas_out, "py_func", _gas_out)
        _friction_cell = getattr(_friction_cell, "py_func", _friction_cell)
        _friction_from_table = getattr(_friction_from_table, "py_func", _friction_from_table)
        _friction_slope = getattr(_friction_slope, "py_func", _friction_slope)
        _advance_sub = getattr(_advance_sub, "py_func", _advance_sub)
        _advance = getattr(_advance, "py_func", _advance)
        _run_steps = getattr(_run_steps, "py_func", _run_steps)


# Map cache: the cycle means of the map runs (CylinderEngine._steady_mean), keyed by the exact
# parameters of the instance, the speed and the heat; least recently used dropped beyond the size
