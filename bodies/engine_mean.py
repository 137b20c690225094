"""Mean-value engine: motoring resistance from a friction + pumping map, and
after ignition the demanded torque through a first-order lag.

Torque convention: the torque the engine exerts on its crank [N·m], positive
in the forward rotation direction (negative while it is being cranked).
Same public interface as the crank-angle-resolved engine
(``step``/``torque``/``fire``/``set_demand``/``mean_motoring_torque_Nm``) so
the plant does not know which engine it drives.
"""
from __future__ import annotations

import math

import numpy as np

from . import engine_friction as ef
from . import engine_map

_MATH_OPS = (abs, math.tanh, math.exp, max)


def motoring_torque_Nm(omega_rad_s, coef, band_rad_s, ops=_MATH_OPS):
    """The unfired engine's map -(a0 + a1·|w| + a2·w²)·tanh(w/band) (friction + pumping).

    ``ops`` = (abs, tanh, exp, max): Python's for floats, ``exudyn.symbolic``'s to record the same
    expression as a C++ user function (twin.plant), evaluated at every Newton iterate."""
    f_abs, f_tanh = ops[0], ops[1]
    a0, a1, a2 = coef
    w = omega_rad_s
    return -(a0 + a1 * f_abs(w) + a2 * w * w) * f_tanh(w / band_rad_s)


def fired_torque_Nm(t_s, omega_rad_s, coef, band_rad_s, tau_s, t_fire_s, demand_Nm, ops=_MATH_OPS):
    """After firing at t_fire: the map blended to the demand, T = T_d + (T_map - T_d)·s with
    s = exp(-max(t - t_fire, 0)/tau) (one exp: the symbolic expression has no common terms)."""
    s = ops[2](-ops[3](t_s - t_fire_s, 0.0) / tau_s)
    return demand_Nm + (motoring_torque_Nm(omega_rad_s, coef, band_rad_s, ops) - demand_Nm) * s


def net_torque_Nm(t_s, omega_rad_s, coef, band_rad_s, tau_s, fired, t_fire_s, demand_Nm, ops=_MATH_OPS):
    """The mean engine's crank torque at time t and crank speed w (fired or not)."""
    if fired:
        return fired_torque_Nm(t_s, omega_rad_s, coef, band_rad_s, tau_s, t_fire_s, demand_Nm, ops)
    return motoring_torque_Nm(omega_rad_s, coef, band_rad_s, ops)


class MeanEngine:
    """Cycle-averaged engine. The ripple of the firing/compression pulses is absent
    (bodies.engine_model.EngineModel with RIPPLE = False)."""

    RIPPLE = False
    ignored_keys = ("engine.ert_ratio", "engine.initial_crank_angle_deg", "engine.ivc_deg")

    def __init__(self, engine: dict, *, coolant_temp_C: float, manifold_pressure_kPa: float, **_unused):
        self.engine = engine
        self.coolant_temp_C = coolant_temp_C
        self.manifold_pressure_kPa = manifold_pressure_kPa
        self.tau_s = engine["mean"]["torque_lag_s"]
        self._band = engine["friction"]["zero_speed_band_rad_s"]
        self._coef = ef.motoring_loss_coefficients(coolant_temp_C, manifold_pressure_kPa, engine)
        self.on_change = None       # called (no arguments) after fire/set_demand/reset: twin.plant
        self.reset()

    def reset(self) -> None:
        self.fired = False
        self.demand_Nm = 0.0
        self._t_fire = 0.0
        self._t = 0.0
        self._changed()

    def _changed(self) -> None:
        if self.on_change is not None:
            self.on_change()

    def torque_params(self) -> dict:
        """The arguments of :func:`net_torque_Nm` but time and speed."""
        return {"coef": tuple(float(c) for c in self._coef), "band_rad_s": float(self._band),
                "tau_s": float(self.tau_s), "fired": self.fired, "t_fire_s": self._t_fire,
                "demand_Nm": self.demand_Nm}

    def mean_motoring_torque_Nm(self, omega_rad_s):
        """Map torque of the unfired engine (friction + pumping), against the rotation; the same
        polynomial the plant applies, vectorised."""
        a0, a1, a2 = self._coef
        if type(omega_rad_s) is float:      # the ECU's per-sample call: the same arithmetic on a float
            return engine_map.polynomial_Nm(omega_rad_s, a0, a1, a2, float(np.tanh(omega_rad_s / self._band)))
        w = np.asarray(omega_rad_s, dtype=float)
        return engine_map.polynomial_Nm(w, a0, a1, a2, np.tanh(w / self._band))

    def motoring_map_params(self) -> dict:
        """What mean_motoring_torque_Nm computes, for the ECU's compiled sample
        (controllers.ecu_kernel): -(a0 + a1·|w| + a2·w²)·tanh(w/band)."""
        return {"kind": "polynomial", "coefficients": tuple(float(c) for c in self._coef),
                "band_rad_s": float(self._band)}

    def _motoring(self, w: float) -> float:
        return motoring_torque_Nm(w, self._coef, self._band)

    def build_maps(self) -> None:
        """Nothing to build: the motoring torque is a closed-form law."""

    def diagnostics(self) -> None:
        """No in-cylinder state to report."""
        return None

    def fire(self, torque_demand_Nm: float, t_s: float | None = None) -> None:
        """Ignite at t_s (default: the time of the last torque evaluation)."""
        self.fired = True
        self.demand_Nm = float(torque_demand_Nm)
        self._t_fire = self._t if t_s is None else float(t_s)
        self._changed()

    def set_demand(self, torque_demand_Nm: float) -> None:
        self.demand_Nm = float(torque_demand_Nm)
        self._changed()

    def torque_value(self, t_s: float, omega_rad_s: float) -> float:
        """:meth:`torque_at` without moving the engine's clock."""
        return net_torque_Nm(t_s, omega_rad_s, self._coef, self._band, self.tau_s, self.fired,
                             self._t_fire, self.demand_Nm)

    def torque_at(self, t_s: float, omega_rad_s: float) -> float:
        """Net crank torque at time t: motoring map, blended to the demand by the lag after firing."""
        self._t = t_s
        t_mot = self._motoring(omega_rad_s)
        if not self.fired:
            return t_mot
        s = math.exp(-max(t_s - self._t_fire, 0.0) / self.tau_s)
        return t_mot * s + self.demand_Nm * (1.0 - s)

    def step(self, theta_rad: float, omega_rad_s: float, dt_s: float) -> float:
        self._t += dt_s
        return self.torque_at(self._t, omega_rad_s)

    def torque(self, theta_rad: float, omega_rad_s: float) -> float:
        return self.torque_at(self._t, omega_rad_s)
