"""Interior-permanent-magnet synchronous motor-generator (MG1, MG2): torque
envelope, current choice (MTPA / field weakening) and losses.

Pure Python/numpy; no Exudyn. Data: ``scenarios/data/mg1.toml``, ``mg2.toml``.

Conventions (stated once, used everywhere in this module)
---------------------------------------------------------
* ``omega_rad_s`` is the mechanical rotor speed and ``torque_Nm`` the torque
  the machine puts on its rotor (its air-gap torque), both signed in the
  driveline's one positive direction. ``T·omega > 0`` is motoring,
  ``T·omega < 0`` generating.
* dq quantities are amplitude-invariant (Park transform with factor 2/3):
  ``|i_dq|`` is the phase-current peak and ``|u_dq|`` the phase-voltage peak,
  hence torque ``T = 1.5·p·(λ_a·i_q + (L_d − L_q)·i_d·i_q)`` and winding power
  ``1.5·(u_d·i_d + u_q·i_q)``.
* Steady-state voltage equations, ``ω_e = p·omega``:
  ``u_d = R_s·i_d − ω_e·L_q·i_q``, ``u_q = R_s·i_q + ω_e·(L_d·i_d + λ_a)``.
* Limits: ``|i_dq| <= i_max`` (inverter/thermal current) and
  ``|u_dq| <= u_max = m_max·u_dc/√3`` (SVPWM linear range; ``m_max`` < 1
  keeps current-control headroom). ``u_dc`` is the *present* bus voltage, so
  a sagging battery shrinks the high-speed envelope. The voltage limit is
  applied as a flux limit ``|ψ_dq| <= ψ_max = (u_max − R_s·i_max)/|ω_e|``
  with ``ψ_dq = (L_d·i_d + λ_a, L_q·i_q)``: the resistive drop is budgeted at
  its largest value, so by the triangle inequality every operating point
  satisfies the full steady-state equations, ``|u_dq| <= u_max``. The budget
  is nearly tight when motoring at full current (R_s·i and ω_e·ψ are then
  almost parallel) and costs at most 2·R_s·i_max/u_max of voltage elsewhere
  (~5 % at the nominal bus; the envelope is < 4 % below the one the full
  equations would allow, tested). It makes the geometry speed-invariant (a flux circle of radius
  ψ_max), so MTPA, MTPV and the current-circle intersection are closed form.
* Iron loss is fed from the electrical side (a parallel iron-loss branch), so
  the air-gap torque is the shaft torque and
  ``P_elec = T·omega + P_copper + P_iron + P_inverter`` (DC side, > 0 drawn
  from the bus). Bearing/windage drag belongs to the driveline, not here.
* Motoring and generating are symmetric under this voltage model
  ((omega, T) -> (−omega, −T) maps one onto the other), so one envelope
  ``max_torque_Nm`` serves both.
* Envelope: MTPA at i_max below base speed; above it the larger of the
  current-circle/flux-limit intersection and, when it lies inside the current
  circle (L_d·i_max > λ_a, e.g. with torque_ratio > 1.1), the MTPV point.
  If L_d·i_max < λ_a there is a field-weakening limit speed ``max_speed_rad_s``
  beyond which no operating point exists, not even at zero torque: there the
  envelope is 0 and ``currents`` raises.

The speed-dependent part of every calculation (``ω_e``, ``ψ_max``, the
envelope) is gathered once in a small :class:`_Ctx` so that the power limiter
can evaluate many torques at one speed cheaply.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from . import pmsm_kernel as _kernel

SQRT3 = math.sqrt(3.0)
_REL_TOL_ENVELOPE = 1e-6      # torques this far beyond the envelope are clipped, not refused
_NEWTON_TOL = 1e-12           # relative step tolerance of the scalar current solves
_NEWTON_MAX = 60


# --------------------------------------------------------------------------------------
# Pure physics
# --------------------------------------------------------------------------------------

def torque_Nm(i_d, i_q, p, lam, Ld, Lq):
    """Air-gap torque T = 1.5·p·(λ·i_q + (L_d − L_q)·i_d·i_q) [N·m] from dq currents [A]."""
    return 1.5 * p * (lam * i_q + (Ld - Lq) * i_d * i_q)


def dq_voltages_V(i_d, i_q, omega_e, Rs, lam, Ld, Lq):
    """Steady-state dq voltages (u_d, u_q) [V] at electrical speed omega_e [rad/s]."""
    return Rs * i_d - omega_e * Lq * i_q, Rs * i_q + omega_e * (Ld * i_d + lam)


def copper_loss_W(i_d, i_q, Rs):
    """Stator copper loss 1.5·R_s·(i_d² + i_q²) [W] (amplitude-invariant dq currents)."""
    return 1.5 * Rs * (i_d * i_d + i_q * i_q)


def iron_loss_W(i_d, i_q, omega_e, lam, Ld, Lq, k_h, k_e):
    """Steinmetz-like iron loss (k_h·|ω_e| + k_e·ω_e²)·(|ψ|/λ)² [W].

    Hysteresis ∝ frequency, eddy current ∝ frequency², both ∝ B² with the
    stator flux linkage |ψ| = |(L_d·i_d + λ, L_q·i_q)| standing for B, so field
    weakening lowers the iron loss. k_h, k_e are the no-load values (|ψ| = λ).
    """
    psi_sq = (Ld * i_d + lam) ** 2 + (Lq * i_q) ** 2
    w = abs(omega_e)
    return (k_h * w + k_e * w * w) * psi_sq / (lam * lam)


def inverter_loss_W(i_peak_A, u_dc_V, inv: dict):
    """Three-phase inverter loss [W] for sinusoidal phase current of peak i_peak_A.

    Conduction: in each phase one device (IGBT or diode, lumped as threshold
    V0 + slope r_on) always carries |i(t)|, averaged over a period
    (2/π)·V0·I + ½·r_on·I². Switching: energy per switching period
    E_sw ∝ |i|·u_dc, scaled from E_sw_ref at (I_ref, U_ref), averaged over a
    period (mean |i| = 2I/π), at f_sw. Zero current → zero loss.
    """
    i = abs(i_peak_A)
    cond = 3.0 * (2.0 / math.pi * inv["V0_V"] * i + 0.5 * inv["r_on_ohm"] * i * i)
    sw = (3.0 * inv["f_sw_Hz"] * inv["E_sw_ref_J"] * (2.0 / math.pi) * (i / inv["I_ref_A"])
          * (u_dc_V / inv["U_ref_V"]))
    return cond + sw


def mtpa_current_point(i_s, lam, Ld, Lq):
    """MTPA (i_d, i_q ≥ 0) for current magnitude i_s [A] (closed form, L_q > L_d)."""
    dL = Lq - Ld
    i_d = (lam - math.sqrt(lam * lam + 8.0 * dL * dL * i_s * i_s)) / (4.0 * dL)
    return i_d, math.sqrt(max(i_s * i_s - i_d * i_d, 0.0))


def phase_voltage_limit_V(u_dc_V, modulation_max):
    """Peak phase-voltage limit m_max·u_dc/√3 [V] (SVPWM linear modulation)."""
    return modulation_max * u_dc_V / SQRT3


# --------------------------------------------------------------------------------------
# Machine
# --------------------------------------------------------------------------------------

def _positive(data: dict, key: str, where: str) -> float:
    try:
        v = float(data[key])
    except KeyError:
        raise ValueError(f"{where}: missing field '{key}'") from None
    except (TypeError, ValueError):
        raise ValueError(f"{where}: field '{key}' must be a number, got {data[key]!r}") from None
    if not math.isfinite(v) or v <= 0.0:
        raise ValueError(f"{where}: field '{key}' must be a finite positive number, got {v!r}")
    return v


def _finite(value, name: str) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


class _Ctx(NamedTuple):
    """Speed/voltage context: everything that does not depend on the torque."""
    we: float         # |ω_e| [rad/s]
    omega: float      # mechanical speed [rad/s], signed
    u_dc: float       # bus voltage [V]
    psi2: float       # ψ_max² [Wb²] (flux limit from the voltage limit)
    t_max: float      # envelope [N·m] (0 beyond omega_max)
    id_env: float     # i_d of the envelope point (MTPA, MTPV or circle intersection) [A]
    feasible: bool    # an operating point exists at this speed (omega < omega_max)


class PMSM:
    """IPM motor-generator built from a data dict (``datafile.load("mg1")``).

    ``torque_ratio`` r scales the maximum-torque curve. Below 1 it is a torque
    derate: the same motor and inverter, the whole envelope multiplied by r at every
    speed (what an ECU's derating factor on the max-torque map does; the
    currents and losses of a torque are the nominal motor's). Above 1 the motor
    cannot deliver r times its curve with its own current: the maximum current
    is scaled so that the low-speed (current-limited) torque is r times its
    nominal value, and the high-speed envelope follows from the same physics
    with the larger current.
    """

    def __init__(self, data: dict, *, torque_ratio: float = 1.0):
        name = str(data.get("name", "PMSM"))
        self.name = name
        self.p = _positive(data, "pole_pairs", name)
        self.lam = _positive(data, "flux_linkage_Wb", name)
        self.Ld = _positive(data, "Ld_H", name)
        self.Lq = _positive(data, "Lq_H", name)
        self.Rs = _positive(data, "Rs_ohm", name)
        i_max_nom = _positive(data, "current_max_A", name)
        self.modulation_max = _positive(data, "modulation_max", name)
        self.u_dc_nominal_V = _positive(data, "u_dc_nominal_V", name)
        self.rated_power_W = 1e3 * _positive(data, "rated_power_kW", name)
        self.torque_lag_s = _positive(data, "torque_lag_s", name)
        if self.Lq <= self.Ld:
            raise ValueError(f"{name}: field 'Lq_H' must exceed 'Ld_H' (interior PM, saliency > 1)")
        if self.modulation_max > 1.0:
            raise ValueError(f"{name}: field 'modulation_max' must be <= 1 (fraction of u_dc/sqrt(3))")
        iron = data.get("iron")
        if not isinstance(iron, dict):
            raise ValueError(f"{name}: missing table [iron]")
        self.k_h = _positive(iron, "k_h_W_per_rad_s", f"{name}.iron")
        self.k_e = _positive(iron, "k_e_W_per_rad2_s2", f"{name}.iron")
        inv = data.get("inverter")
        if not isinstance(inv, dict):
            raise ValueError(f"{name}: missing table [inverter]")
        self.inverter = {k: _positive(inv, k, f"{name}.inverter")
                         for k in ("V0_V", "r_on_ohm", "E_sw_ref_J", "f_sw_Hz", "I_ref_A", "U_ref_V")}

        ratio = float(torque_ratio)
        if not math.isfinite(ratio) or ratio <= 0.0:
            raise ValueError(f"torque_ratio must be a finite positive number, got {torque_ratio!r}")
        self.torque_ratio = ratio
        self.envelope_scale = min(ratio, 1.0)
        self.i_max = self._current_for_mtpa_torque(max(ratio, 1.0) * self._mtpa_torque(i_max_nom), i_max_nom)
        self._idA, self._iqA = mtpa_current_point(self.i_max, self.lam, self.Ld, self.Lq)
        self.peak_torque_Nm = self._mtpa_torque(self.i_max)
        self._psiA = math.hypot(self.Ld * self._idA + self.lam, self.Lq * self._iqA)
        self._psi_min = max(self.lam - self.Ld * self.i_max, 0.0)   # smallest |psi| inside the current circle
        # K = T/(1.5p) along MTPA ≈ c1·s + c2·s² (s = |i|): Newton start for the MTPA solve
        c1 = self.lam
        self._mtpa_fit = (c1, (self.peak_torque_Nm / (1.5 * self.p) - c1 * self.i_max) / self.i_max ** 2)
        # parameters of the compiled operating point (bodies.pmsm_kernel), in its argument order
        self._k_ctx = (self.p, self.modulation_max, self.Rs, self.i_max, self.Ld, self.Lq, self.lam,
                       self._psiA, self._psi_min, self.peak_torque_Nm, self._idA, self.envelope_scale)
        self._k_cur = (self.p, self.Ld, self.Lq, self.lam, self.i_max, *self._mtpa_fit)
        inv = self.inverter
        self._k_loss = (self.p, self.Ld, self.Lq, self.lam, self.Rs, self.i_max, *self._mtpa_fit, self.k_h,
                        self.k_e, inv["V0_V"], inv["r_on_ohm"], inv["E_sw_ref_J"], inv["f_sw_Hz"], inv["I_ref_A"],
                        inv["U_ref_V"])

    # ---------------------------------------------------------------- helpers
    def _mtpa_torque(self, i_s: float) -> float:
        i_d, i_q = mtpa_current_point(i_s, self.lam, self.Ld, self.Lq)
        return torque_Nm(i_d, i_q, self.p, self.lam, self.Ld, self.Lq)

    def _current_for_mtpa_torque(self, t_target: float, i_guess: float) -> float:
        """Current magnitude whose MTPA torque is t_target (bisection; construction only)."""
        lo, hi = 0.0, i_guess
        while self._mtpa_torque(hi) < t_target:
            hi *= 2.0
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if self._mtpa_torque(mid) < t_target:
                lo = mid
            else:
                hi = mid
            if hi - lo <= 1e-14 * hi:
                break
        return hi if abs(self._mtpa_torque(hi) - t_target) <= abs(self._mtpa_torque(lo) - t_target) else lo

    def u_max_V(self, u_dc_V: float) -> float:
        """Peak phase-voltage limit [V] at bus voltage u_dc_V."""
        return phase_voltage_limit_V(u_dc_V, self.modulation_max)

    def psi_max_Wb(self, omega_rad_s: float, u_dc_V: float) -> float:
        """Flux-linkage limit (u_max − R_s·i_max)/|ω_e| [Wb] (inf at standstill)."""
        u_emf = self.u_max_V(u_dc_V) - self.Rs * self.i_max
        we = abs(omega_rad_s) * self.p
        if we == 0.0:
            return math.inf
        return max(u_emf, 0.0) / we

    def base_speed_rad_s(self, u_dc_V: float | None = None) -> float:
        """Mechanical speed [rad/s] at which the peak-torque MTPA point meets the voltage limit."""
        u = self.u_dc_nominal_V if u_dc_V is None else u_dc_V
        return max(self.u_max_V(u) - self.Rs * self.i_max, 0.0) / self._psiA / self.p

    def max_speed_rad_s(self, u_dc_V: float | None = None) -> float:
        """Field-weakening limit speed [rad/s] (inf if L_d·i_max >= λ_a): beyond it even
        i_d = −i_max cannot hold the flux within the voltage limit."""
        u = self.u_dc_nominal_V if u_dc_V is None else u_dc_V
        if self._psi_min == 0.0:
            return math.inf
        return max(self.u_max_V(u) - self.Rs * self.i_max, 0.0) / self._psi_min / self.p

    # ----------------------------------------------------------- speed context
    def _ctx(self, omega_rad_s: float, u_dc_V: float) -> _Ctx:
        """The speed context, memoised on the exact (speed, voltage): one ECU sample asks for the
        same few points several times (bus power, envelope, power-limit search)."""
        key = (omega_rad_s, u_dc_V)
        memo = self.__dict__.setdefault("_ctx_memo", {})
        c = memo.get(key)
        if c is None:
            if len(memo) >= 16:
                memo.clear()
            c = memo[key] = self._ctx_uncached(omega_rad_s, u_dc_V)
        return c

    def _checked(self, omega_rad_s: float, u_dc_V: float) -> tuple[float, float]:
        """(omega, u_dc) as floats; ValueError naming the machine for non-finite or u_dc <= 0."""
        omega = float(omega_rad_s)
        u_dc = float(u_dc_V)
        if not (math.isfinite(omega) and math.isfinite(u_dc)):
            raise ValueError(f"{self.name}: omega_rad_s and u_dc_V must be finite, got {omega_rad_s!r}, {u_dc_V!r}")
        if u_dc <= 0.0:
            raise ValueError(f"{self.name}: u_dc_V must be positive, got {u_dc!r}")
        return omega, u_dc

    def _ctx_uncached(self, omega_rad_s: float, u_dc_V: float) -> _Ctx:
        omega, u_dc = self._checked(omega_rad_s, u_dc_V)
        we, psi2, t_max, id_env, feasible = _kernel.ctx(omega, u_dc, *self._k_ctx)
        return _Ctx(we, omega, u_dc, psi2, t_max, id_env, feasible)

    # ---------------------------------------------------------------- currents
    def _currents_ctx(self, T: float, c: _Ctx):
        """(i_d, i_q) for torque T at context c; T must already be within the envelope."""
        if not c.feasible:
            raise ValueError(f"{self.name}: speed {c.omega:.1f} rad/s is beyond the field-weakening "
                             f"limit at u_dc = {c.u_dc:.1f} V (no operating point, not even at zero torque)")
        return _kernel.currents(T, c.psi2, c.id_env, *self._k_cur)

    def _clip(self, T: float, c: _Ctx) -> float:
        tm = c.t_max
        if abs(T) <= tm:
            return T
        if abs(T) <= tm * (1.0 + _REL_TOL_ENVELOPE) + 1e-12:
            return math.copysign(tm, T)
        raise ValueError(f"{self.name}: torque {T:.6g} N·m is beyond the envelope {tm:.6g} N·m at "
                         f"{c.omega:.1f} rad/s, u_dc = {c.u_dc:.1f} V (saturate first: PMSM.saturate)")

    def _losses_ctx(self, T: float, c: _Ctx):
        """(copper, iron, inverter) loss [W] at torque T and context c."""
        if not c.feasible:
            self._currents_ctx(T, c)                    # raises, naming the machine
        return _kernel.losses(T, c.we, c.u_dc, c.psi2, c.id_env, *self._k_loss)

    def _power_ctx(self, T: float, c: _Ctx) -> float:
        """Electrical (DC) power [W] at torque T (within the envelope) and context c."""
        cu, fe, inv = self._losses_ctx(T, c)
        return T * c.omega + cu + fe + inv

    # -------------------------------------------------------------- public API
    def max_torque_Nm(self, omega_rad_s: float, u_dc_V: float) -> float:
        """Envelope magnitude [N·m] at rotor speed omega_rad_s and bus voltage u_dc_V.

        MTPA torque at i_max up to the base speed, then the current-circle point
        on the voltage limit (field weakening); 0 beyond ``max_speed_rad_s``.
        The same magnitude applies to motoring and generating (see module doc).
        """
        return self._ctx(omega_rad_s, u_dc_V).t_max

    def saturate(self, torque_Nm: float, omega_rad_s: float, u_dc_V: float) -> float:
        """Torque clipped to ±max_torque_Nm(omega, u_dc)."""
        tm = self.max_torque_Nm(omega_rad_s, u_dc_V)
        return min(max(_finite(torque_Nm, "torque_Nm"), -tm), tm)

    def currents(self, torque_Nm: float, omega_rad_s: float, u_dc_V: float):
        """dq currents (i_d, i_q) [A] for a torque command.

        MTPA (minimum current for the torque) while it respects the voltage
        limit, else field weakening: the least-negative i_d on the torque
        hyperbola that meets |u| = u_max. The torque is reproduced exactly
        (i_q = T/(1.5·p·(λ + (L_d − L_q)·i_d))). A torque beyond the envelope by
        more than 1e-6 relative raises ValueError (within that, it is clipped).
        """
        c = self._ctx(omega_rad_s, u_dc_V)
        return self._currents_ctx(self._clip(_finite(torque_Nm, "torque_Nm"), c), c)

    def torque_from_currents(self, i_d: float, i_q: float) -> float:
        """Air-gap (= shaft) torque [N·m] of dq currents [A]."""
        return torque_Nm(i_d, i_q, self.p, self.lam, self.Ld, self.Lq)

    def voltages(self, i_d: float, i_q: float, omega_rad_s: float):
        """Steady-state dq voltages (u_d, u_q) [V] at mechanical speed omega_rad_s."""
        return dq_voltages_V(i_d, i_q, self.p * omega_rad_s, self.Rs, self.lam, self.Ld, self.Lq)

    def losses_W(self, torque_Nm: float, omega_rad_s: float, u_dc_V: float) -> dict:
        """Loss breakdown [W]: copper, iron, inverter and their total (all >= 0)."""
        c = self._ctx(omega_rad_s, u_dc_V)
        cu, fe, inv = self._losses_ctx(self._clip(_finite(torque_Nm, "torque_Nm"), c), c)
        return {"copper": cu, "iron": fe, "inverter": inv, "total": cu + fe + inv}

    def electrical_power_W(self, torque_Nm: float, omega_rad_s: float, u_dc_V: float) -> float:
        """DC-side electrical power [W] = T·omega + total losses; > 0 drawn from the bus."""
        c = self._ctx(omega_rad_s, u_dc_V)
        return self._power_ctx(self._clip(_finite(torque_Nm, "torque_Nm"), c), c)

    def efficiency(self, torque_Nm: float, omega_rad_s: float, u_dc_V: float) -> float:
        """Energy-conversion efficiency: P_mech/P_elec motoring, P_elec/P_mech generating.

        NaN where the mechanical power is zero or the machine would draw power
        while generating (losses larger than the mechanical input).
        """
        pm = torque_Nm * omega_rad_s
        pe = self.electrical_power_W(torque_Nm, omega_rad_s, u_dc_V)
        if pm > 0.0:
            return pm / pe
        if pm < 0.0 and pe < 0.0:
            return pe / pm
        return float("nan")

    def efficiency_map(self, torques_Nm, omegas_rad_s, u_dc_V: float) -> np.ndarray:
        """Speed–torque efficiency map, shape (len(torques), len(omegas)); NaN outside the envelope."""
        torques = np.asarray(torques_Nm, dtype=float)
        omegas = np.asarray(omegas_rad_s, dtype=float)
        out = np.full((torques.size, omegas.size), np.nan)
        for j, w in enumerate(omegas):
            tm = self.max_torque_Nm(w, u_dc_V)
            for i, t in enumerate(torques):
                if abs(t) <= tm:
                    out[i, j] = self.efficiency(t, w, u_dc_V)
        return out
