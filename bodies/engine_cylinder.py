"""Crank-angle-resolved 4-cylinder engine: single-zone cylinders -> ripple torque T_ERT.

Python/numpy with the time step compiled by numba (no Exudyn, bodies/cylinder/kernel.py); the driveline
calls :meth:`CylinderEngine.step` once per solver step and applies the
returned torque to the crank.

Conventions (stated once, used everywhere)
------------------------------------------
* Crank rotation ``theta_rad`` since t = 0, positive forward; speed
  ``omega_rad_s``. Positive torque accelerates the crank forward.
* Cycle angle phi (rad inside the code, deg in data and docstrings) of a
  cylinder: phi = 0 at gas-exchange TDC; intake 0-180 deg, compression
  180-360, firing TDC at 360, expansion 360-540, exhaust 540-720.
  Cylinder 1: phi_1 = 180 deg + ICA + theta, ICA = cylinder 1's crank position at
  rest measured from BDC at the start of its compression stroke, over the whole
  cycle 0-720 deg (0-180 compression, 180-360 expansion, 360-540 exhaust,
  540-720 intake; 720 is 0 again). Firing order 1-3-4-2: cylinders 3, 4, 2 lag
  cylinder 1 by 180, 360, 540 deg. Internally cylinders are indexed k = 0..3
  in firing order (phi_k = phi_1 - k*pi); diagnostics report them in
  cylinder-number order 1, 2, 3, 4.
* Piston displacement x from TDC (down positive), x(phi) = r(1 - cos phi) +
  l(1 - sqrt(1 - lambda^2 sin^2 phi)); V = V_c + A_p x, which is the
  V(phi) = V_s/2 (2/(eps-1) + 1 - cos phi + (1/lambda)(1 - sqrt(...))) of docs/model.md §5.
* Gas: one zone per cylinder, states trapped mass m and temperature T, ideal
  gas P V = m R T with CONSTANT cp, cv (gamma from the data file), internal
  energy U = m cv T, enthalpy of a flow dm cp T (same zero point).
* Torque T_ERT = ert_ratio * sum_k (T_P,k + T_I,k) + T_F with
  T_P,k = (P_k - p_crankcase) A_p dx/dtheta,
  T_I,k = -m_rec xddot_k dx/dtheta, xddot = x'' omega^2 + x' alpha
  (alpha is an optional input, 0 by default, i.e. the variable-inertia term
  is dropped unless supplied), and T_F = -friction_torque_Nm(|omega|) *
  smooth_sign(omega) from :mod:`bodies.engine_friction`.

The parts (bodies/cylinder/): kinematics, flow (orifice flow laws), heat_release (Wiebe),
state (array layout) and kernel (the compiled time step beside its plain-Python reference),
data (parameters from the data file) and maps (motoring and heat-sizing maps); this module
is the engine class. The time integration of one step is described in kernel.py.
"""
from __future__ import annotations

import json
import math

import numpy as np

from bodies.cylinder.kinematics import FOUR_PI, N_CYL, PI, cylinder_volume_m3
from bodies.cylinder.flow import _flow_constants
from bodies.cylinder.state import (_ARMED, _DER, _KC_NAMES, _M, _N_KC, _N_ROWS, _OUT, _P, _PPEAK, _QNEW, _QREQ, _TK,
                                   _TPORT, _V)
from bodies.cylinder.kernel import _COMPILED, _advance, _advance_sub, _run_steps
from bodies.cylinder.data import EngineData, _number
from bodies.cylinder.maps import MotoringMaps
from bodies.cylinder.views import StateViews

from bodies.cylinder.flow import orifice_mass_flow_kg_s  # noqa: F401  (public names, as before the split)
from bodies.cylinder.heat_release import wiebe_fraction  # noqa: F401
from bodies.cylinder.kernel import _friction_from_table  # noqa: F401
from bodies.cylinder.kinematics import FIRING_ORDER, RPM, inertia_torque_second_order_Nm, piston_kinematics  # noqa
from bodies.cylinder.maps import _MAP_CACHE, clear_map_cache  # noqa: F401


class CylinderEngine(EngineData, MotoringMaps, StateViews):
    """Four single-zone cylinders on one crank; see the module docstring for conventions.

    Parameters act only through the physics: ``ivc_deg`` is the zero-lift
    intake closing after BDC (phi = 180 + ivc), ``manifold_pressure_kPa`` the
    intake reservoir pressure, ``coolant_temp_C`` sets the wall temperature
    and the friction, ``initial_crank_angle_deg`` the crank position at rest,
    ``ert_ratio`` scales gas + inertia torque (not friction).
    ``heat_transfer``, ``gas_exchange``, ``blowby`` switch those physics off
    (test hooks; all on by default).
    """

    RIPPLE = True           # bodies.engine_model.EngineModel: stepped with the crank every solver step
    ignored_keys: tuple[str, ...] = ()

    def __init__(self, engine: dict, *, coolant_temp_C: float, manifold_pressure_kPa: float,
                 ivc_deg: float, initial_crank_angle_deg: float, ert_ratio: float,
                 heat_transfer: bool = True, gas_exchange: bool = True, blowby: bool = True):
        self.engine = engine
        self.coolant_temp_C = _number(coolant_temp_C, "coolant_temp_C", lo=-60.0, hi=150.0)
        self.manifold_pressure_kPa = _number(manifold_pressure_kPa, "manifold_pressure_kPa", lo=0.0, lo_open=True)
        self.ivc_deg = _number(ivc_deg, "ivc_deg", lo=0.0, hi=180.0)
        self.initial_crank_angle_deg = _number(initial_crank_angle_deg, "initial_crank_angle_deg", lo=0.0, hi=720.0)
        self.ert_ratio = _number(ert_ratio, "ert_ratio", lo=0.0)
        self.heat_transfer = bool(heat_transfer)
        self.gas_exchange = bool(gas_exchange)
        self.blowby = bool(blowby)
        self._setup_parameters(engine)
        self._setup_friction_table(engine)
        self._setup_step_constants()
        self._motoring_map = None          # (speeds rad/s, gas+inertia mean torque N·m), built on demand
        self._heat_map = None              # (speeds rad/s, heat levels J, torque gains N·m), built on demand
        self._fixed_heat_J = None          # map runs fire with a fixed heat per cycle
        # everything the map runs depend on, exactly (the whole data file: repr keeps every float)
        self._map_key = (json.dumps(engine, sort_keys=True, default=repr), self.coolant_temp_C,
                         self.manifold_pressure_kPa, self.ivc_deg, self.initial_crank_angle_deg, self.ert_ratio,
                         self.heat_transfer, self.gas_exchange, self.blowby)
        self.reset()

    # -- state ------------------------------------------------------------
    def reset(self) -> None:
        """State at rest at theta = 0: every cylinder at ambient p and T at its own volume (phased by ICA).

        Ambient in every cylinder, whatever its valves: a stopped engine's closed cylinders have leaked
        down through the ring pack and its open ones breathe an intake and exhaust at rest (nothing
        pumps them). Where each cylinder stopped in its cycle (ICA, 0-720 deg) then decides, through
        the valve timing, which cylinders trap and compress that gas first once the crank turns.
        """
        self._theta = 0.0
        self._time = 0.0
        # cylinders k and k + 2 are 360° apart: the same volume (exactly, _advance relies on it)
        Va, Vb = (float(cylinder_volume_m3(self.phi0_rad - k * PI, self.V_s_m3, self.eps, self.lambda_s))
                  for k in range(2))
        st = [[0.0] * N_CYL for _ in range(_N_ROWS)]
        st[_V] = [Va, Vb, Va, Vb]
        st[_TK] = [self.T_amb_K] * N_CYL
        st[_M] = [self.p_amb_Pa * V / (self.R * self.T_amb_K) for V in st[_V]]
        st[_P] = [self.p_amb_Pa] * N_CYL
        st[_PPEAK] = [self.p_amb_Pa] * N_CYL
        st[_TPORT] = [self.T_amb_K] * N_CYL          # exhaust port gas, and the time it was last updated
        st[_QNEW] = [math.nan] * N_CYL               # heat of a combustion about to start (sized in Python)
        # combustion: _ARMED, _BURNING (0/1), _XB burned fraction, _QCYC heat of the present cycle;
        # bookkeeping per cylinder, cumulative since reset: _W indicated work done by the gas, _QW wall heat
        # lost, _QC combustion heat released, _HIN/_HEX/_HBB net enthalpy in through the intake valve,
        # exhaust valve, ring pack [J], _MIN/_MEX/_MBB the net masses [kg]; all zero
        self._st = np.array(st) if _COMPILED else st
        self.fired = False
        self.torque_demand_Nm = 0.0
        self.n_combustions = 0
        self._torque_at_theta(0.0, 0.0, 0.0)

    def _intake_open(self, phi: float) -> bool:
        return self.gas_exchange and (phi - self.ivo_rad) % FOUR_PI < self.i_dur_rad

    # -- firing -----------------------------------------------------------
    def fire(self, torque_demand_Nm: float, t_s: float | None = None) -> None:
        """Switch combustion on: every cylinder fires from its next start of combustion (next firing
        TDC), whatever the ECU sample ``t_s`` was.

        A cylinder already inside its combustion window waits for the next cycle.
        """
        self.set_demand(torque_demand_Nm)
        if self._fixed_heat_J is None:          # build the maps now, not inside a later step()
            self.build_maps()
        if not self.fired:
            self.fired = True
            phi1 = self.phi0_rad + self._theta
            armed = self._st[_ARMED]
            for k in range(N_CYL):
                armed[k] = 1.0 if (phi1 - k * PI - self.soc_rad) % FOUR_PI >= self.burn_rad else 0.0

    def set_demand(self, torque_demand_Nm: float) -> None:
        """Net (brake) torque the fired engine is to deliver, cycle mean at the present speed [N·m]."""
        self.torque_demand_Nm = _number(torque_demand_Nm, "torque_demand_Nm")
    # -- time step ----------------------------------------------------------
    def _setup_step_constants(self) -> None:
        """The constant vector of the compiled step (order: _KC_NAMES), friction tables appended.

        Parameters are therefore fixed at construction, as the derived ones
        (flow areas, tables) already were.
        """
        cp, gR, k_psi, inv_g, pr_crit, psi_crit = _flow_constants(self.gamma, self.R)
        lam = self.lambda_s
        # both valves are closed for cycle angles from ivc to evo or, if earlier, to an intake
        # opening before gas-exchange TDC (ivo < 0: at 720° + ivo); the exhaust closes before ivc
        # (evc - 720° <= 180° <= ivc). The margin of 1e-9 rad leaves the exact valve tests
        # (psi < duration) in charge near the edges.
        closed = ((self.ivc_rad + 1e-9, min(self.evo_rad, self.ivo_rad + FOUR_PI) - 1e-9)
                  if self.gas_exchange else (-1.0, 2.0 * FOUR_PI))
        coarse_0 = _N_KC + len(self._fr_fine)         # kc[_N_KC:coarse_0] fine table, then the coarse one
        kc = dict(
            phi0=self.phi0_rad, lam=lam, lam2=lam * lam, lam3=lam ** 3, r=self.r_m, l_rod=self.l_m,
            Ap=self.A_p_m2, Vc=self.V_c_m3, R=self.R, cv=self.cv, g=self.gamma, gm1=self.gamma - 1.0,
            cp=cp, gR=gR, k_psi=k_psi, inv_g=inv_g, pr_crit=pr_crit, psi_crit=psi_crit,
            hoh_C=self.hohenberg_C, stroke_pi=self.stroke_m / PI, hoh_v0=self.hohenberg_v0_m_s,
            A0=self._A_ht_0, A1=self._A_ht_per_V, Tw=self.T_wall_K,
            ht_on=float(self.heat_transfer),
            cdA_bb=self.cdA_blowby_m2, p_cc=self.p_crankcase_Pa, sq_bb=math.sqrt(self.R * self.T_wall_K),
            gRT_bb=gR * self.T_wall_K, bb_on=float(self.blowby and self.cdA_blowby_m2 > 0.0),
            ivo=self.ivo_rad, i_dur=self.i_dur_rad, i_k=PI / self.i_dur_rad,
            evo=self.evo_rad, e_dur=self.e_dur_rad, e_k=PI / self.e_dur_rad,
            closed_lo=closed[0], closed_hi=closed[1],
            i_cl=self._i_curtain * self.i_lift_m, i_port=self._i_port,
            e_cl=self._e_curtain * self.e_lift_m, e_port=self._e_port,
            p_man=self.p_man_Pa, T_man=self.T_man_K, sq_man=math.sqrt(self.R * self.T_man_K),
            gRT_man=gR * self.T_man_K, cpT_man=cp * self.T_man_K,
            p_exh=self.p_exh_Pa, pV_port=self.p_exh_Pa * self.V_port_m3 / self.R, tau_port=self.tau_port_s,
            soc=self.soc_rad, burn=self.burn_rad, wiebe_a=self.wiebe_a, wiebe_m1=self.wiebe_m + 1.0,
            wiebe_norm=self._wiebe_norm, m2_rec=-2.0 * self.m_rec_kg, ert=self.ert_ratio,
            fr_fine_max=self._fr_fine_max, fr_fine_dw=self._fr_fine_dw,
            fr_coarse_max=self._fr_coarse_max, fr_coarse_dw=self._fr_coarse_dw, fr_coarse_0=float(coarse_0))
        assert tuple(kc) == _KC_NAMES
        vec = list(kc.values()) + self._fr_fine + self._fr_coarse
        self._kc = np.array(vec) if _COMPILED else vec

    def step(self, theta_rad: float, omega_rad_s: float, dt_s: float, alpha_rad_s2: float = 0.0) -> float:
        """Advance the gas from the state's angle to theta + omega*dt over dt; return T_ERT there [N·m]."""
        if not (dt_s >= 0.0 and abs(omega_rad_s) < 1e5 and abs(theta_rad) < 1e12 and abs(alpha_rad_s2) < 1e9):
            raise ValueError(f"step: bad input theta_rad={theta_rad}, omega_rad_s={omega_rad_s}, "
                             f"dt_s={dt_s}, alpha_rad_s2={alpha_rad_s2}")
        omega_rad_s = float(omega_rad_s)
        dt_s = float(dt_s)
        th1 = float(theta_rad) + omega_rad_s * dt_s
        t = self._time + dt_s
        T = _advance(self._st, self._kc, th1, omega_rad_s, dt_s, float(alpha_rad_s2), t, self.fired)
        if T != T:
            T = self._advance_again(th1, omega_rad_s, dt_s, float(alpha_rad_s2), t)
        self._time = t
        self._theta = th1
        return T

    def step_float(self, theta_rad: float, omega_rad_s: float, dt_s: float) -> float:
        """:meth:`step` for Python-float inputs and alpha = 0 (the driveline's once-per-solver-step
        call): the same checks and kernel call, without the conversions (bit-identical)."""
        if not (dt_s >= 0.0 and abs(omega_rad_s) < 1e5 and abs(theta_rad) < 1e12):
            return self.step(theta_rad, omega_rad_s, dt_s)          # raises the ValueError
        th1 = theta_rad + omega_rad_s * dt_s
        t = self._time + dt_s
        T = _advance(self._st, self._kc, th1, omega_rad_s, dt_s, 0.0, t, self.fired)
        if T != T:
            T = self._advance_again(th1, omega_rad_s, dt_s, 0.0, t)
        self._time = t
        self._theta = th1
        return T

    def float_stepper(self):
        """:meth:`step_float` as a closure with the kernel and this engine bound (the driveline
        calls it once per solver step: one Python frame and the attribute look-ups fewer)."""
        advance, again, eng, step = _advance, self._advance_again, self, self.step

        def step_float(theta_rad: float, omega_rad_s: float, dt_s: float) -> float:
            if not (dt_s >= 0.0 and abs(omega_rad_s) < 1e5 and abs(theta_rad) < 1e12):
                return step(theta_rad, omega_rad_s, dt_s)          # raises the ValueError
            th1 = theta_rad + omega_rad_s * dt_s
            t = eng._time + dt_s
            T = advance(eng._st, eng._kc, th1, omega_rad_s, dt_s, 0.0, t, eng.fired)
            if T != T:
                T = again(th1, omega_rad_s, dt_s, 0.0, t)
            eng._time = t
            eng._theta = th1
            return T
        return step_float

    def substep_stepper(self, max_substep_deg: float):
        """:meth:`float_stepper` with the gas advanced in sub-steps of at most ``max_substep_deg``
        of crank each (the crank at the step's constant speed): the gas states then resolve
        the combustion and compression on a crank-angle grid whatever the solver step. With
        one sub-step (|omega|·dt <= max_substep_deg) the result is step_float's, bit for bit.
        :meth:`linearisation` gives the torque's derivatives at the step end."""
        if not max_substep_deg > 0.0:
            raise ValueError(f"max_substep_deg must be > 0, got {max_substep_deg!r}")
        inv = 1.0 / math.radians(max_substep_deg)
        advance_sub, again, eng, step = _advance_sub, self._advance_again, self, self.step
        der = self._st[_DER]

        def step_sub(theta_rad: float, omega_rad_s: float, dt_s: float) -> float:
            if not (dt_s >= 0.0 and abs(omega_rad_s) < 1e5 and abs(theta_rad) < 1e12):
                return step(theta_rad, omega_rad_s, dt_s)          # raises the ValueError
            th1 = theta_rad + omega_rad_s * dt_s
            x = abs(omega_rad_s) * dt_s * inv
            n = int(x)
            if n < x or n < 1:
                n += 1
            th0, t0 = eng._theta, eng._time
            T = advance_sub(eng._st, eng._kc, th0, th1, omega_rad_s, dt_s, n, t0, eng.fired)
            while T != T:                   # a combustion starts in sub-step i (or friction off the table)
                i = int(der[2]) + 1
                h = dt_s / n
                thi, ti = (th0 + i * ((th1 - th0) / n), t0 + i * h) if i < n else (th1, t0 + dt_s)
                T = again(thi, omega_rad_s, h, 0.0, ti)
                if i == n:
                    break
                th0, t0, dt_s, n = thi, ti, dt_s - i * h, n - i
                T = advance_sub(eng._st, eng._kc, th0, th1, omega_rad_s, dt_s, n, t0, eng.fired)
            eng._time = t0 + dt_s
            eng._theta = th1
            return T
        return step_sub

    def linearisation(self) -> tuple[float, float]:
        """(dT_ERT/dtheta with the gas frozen, dT_ERT/domega) at the last step's end [N·m/rad,
        N·m·s/rad]: the torque near that point is T + K·(theta - theta_1) + D·(omega - omega_1)."""
        der = self._st[_DER]
        return float(der[0]), float(der[1])

    def linearisation_view(self):
        """The live array behind :meth:`linearisation` ([K, D], updated in place by every step): for
        a hot path that reads it each step without a call."""
        return self._st[_DER]

    def _advance_again(self, th1, omega, dt, alpha, t) -> float:
        """The rare outcomes of _advance: a combustion starts (size its heat here, then step),
        the speed is beyond the friction table (friction computed directly), or a NaN torque."""
        st = self._st
        req = st[_QREQ]
        if any(req[k] != 0.0 for k in range(N_CYL)):
            for k in range(N_CYL):
                if req[k] != 0.0:
                    req[k] = 0.0
                    st[_QNEW][k] = self._cycle_heat_J(omega, float(st[_M][k]))
                    self.n_combustions += 1
            T = _advance(st, self._kc, th1, omega, dt, alpha, t, self.fired)
            if T == T:
                return T
        out = st[_OUT]
        if out[2] != out[2]:                # |w| beyond the friction table
            out[2] = self.friction_torque_Nm(omega)
            out[3] = self.ert_ratio * (out[0] + out[1]) + out[2]
        return float(out[3])

    def _torque_at(self, s, c, root, P, omega, alpha) -> float:
        """T_ERT from the four pressures at the crank position (s, c) = (sin, cos) of phi_1."""
        lam = self.lambda_s
        r = self.r_m
        q = lam * c / root
        dxa = r * s * (1.0 + q)              # dx/dtheta, k even
        dxb = -r * s * (1.0 - q)             # k odd
        e2 = lam * (c * c - s * s) / root + lam**3 * s * s * c * c / (root * root * root)
        d2a = r * (c + e2)
        d2b = r * (-c + e2)
        pcc = self.p_crankcase_Pa
        TP = self.A_p_m2 * ((P[0] + P[2] - 2.0 * pcc) * dxa + (P[1] + P[3] - 2.0 * pcc) * dxb)
        TI = -2.0 * self.m_rec_kg * (omega * omega * (d2a * dxa + d2b * dxb) + alpha * (dxa * dxa + dxb * dxb))
        TF = self.friction_torque_Nm(omega)
        T = self.ert_ratio * (TP + TI) + TF
        self._last = (TP, TI, TF, T)
        return T

    def torque(self, theta_rad: float, omega_rad_s: float, alpha_rad_s2: float = 0.0) -> float:
        """T_ERT for the present gas at angle theta (isentropic change to V(theta)); no state change."""
        last = self._last
        T = self._torque_at_theta(theta_rad, omega_rad_s, alpha_rad_s2)
        self._last = last
        return T

    def _torque_at_theta(self, theta_rad, omega_rad_s, alpha_rad_s2):
        phi1 = self.phi0_rad + theta_rad
        s = math.sin(phi1)
        c = math.cos(phi1)
        lam = self.lambda_s
        root = math.sqrt(1.0 - lam * lam * s * s)
        xl = self.l_m * (1.0 - root)
        Va = self.V_c_m3 + self.A_p_m2 * (self.r_m * (1.0 - c) + xl)
        Vb = self.V_c_m3 + self.A_p_m2 * (self.r_m * (1.0 + c) + xl)
        P0, V0 = self._P, self._V
        P = [P0[k] * (V0[k] / (Vb if k & 1 else Va)) ** self.gamma for k in range(N_CYL)]
        return self._torque_at(s, c, root, P, omega_rad_s, alpha_rad_s2)

    # -- motoring map ---------------------------------------------------------
    def run_constant_speed(self, omega_rad_s: float, cycles: float, step_rad: float, record: bool = False):
        """Drive this instance at constant speed from its present state; return mean T_ERT of the last cycle.

        With ``record`` also returns a dict of per-step arrays (theta, T_ERT,
        T_P, T_I, T_F, pressures and volumes in firing-order index k).
        """
        n = int(round(cycles * FOUR_PI / step_rad))
        n_cycle = int(round(FOUR_PI / step_rad))
        dt = step_rad / abs(omega_rad_s)
        step = self.step
        th = self._theta
        acc = 0.0
        if not record and n > 0 and abs(omega_rad_s) < self._fr_coarse_max:
            # the same steps in one compiled loop, back in Python for the heat of each combustion
            n_from = n - n_cycle
            T = step(th, omega_rad_s, dt)                   # checks the input like every step
            if n_from <= 0:
                acc += T
            th, t, i = self._theta, self._time, 1
            w, dt = float(omega_rad_s), float(dt)           # as step() takes them
            while True:
                i, th, t, acc = _run_steps(self._st, self._kc, th, t, w, dt, self.fired, i, n, n_from, acc)
                self._theta, self._time = th, t
                if i >= n:
                    return acc / n_cycle
                T = step(th, w, dt)
                th = self._theta
                t = self._time
                if i >= n_from:
                    acc += T
                i += 1
        rec = {key: [] for key in ("theta", "T_ERT", "T_P", "T_I", "T_F", "P", "V")} if record else None
        for i in range(n):
            T = step(th, omega_rad_s, dt)
            th = self._theta
            if i >= n - n_cycle:
                acc += T
            if record:
                TP, TI, TF, _ = self._last
                rec["theta"].append(th)
                rec["T_ERT"].append(T)
                rec["T_P"].append(TP)
                rec["T_I"].append(TI)
                rec["T_F"].append(TF)
                rec["P"].append(list(self._P))
                rec["V"].append(list(self._V))
        mean = acc / n_cycle
        if record:
            return mean, {key: np.asarray(v) for key, v in rec.items()}
        return mean
