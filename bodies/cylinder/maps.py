"""Map builder of the cylinder engine: the motoring map and the heat-sizing map, measured on the
model itself by constant-speed runs and memoised per exact parameter set in a module cache
(a mixin of CylinderEngine: the runs use the engine's own step).
"""
from __future__ import annotations

import copy
from collections import OrderedDict

import numpy as np

from bodies import engine_friction as ef
from bodies import engine_map


# (17 entries per parameter set).
_MAP_CACHE: OrderedDict = OrderedDict()
_MAP_CACHE_SIZE = 17 * 256


def clear_map_cache() -> None:
    """Forget all map runs (the next build_maps() of every parameter set runs them again)."""
    _MAP_CACHE.clear()


class MotoringMaps:
    """CylinderEngine's maps (mixin): motoring torque, heat sizing; the runs use the engine's own step."""

    def build_maps(self) -> None:
        """Build (once) the motoring map and the heat-sizing map from this instance's physics.

        17 constant-speed runs of 3 cycles (~0.03 s); repeated parameters in
        one process take them from the map cache (see :func:`clear_map_cache`).
        fire() calls it; call it earlier to keep that wall time out of the
        simulation loop.
        """
        if self._motoring_map is None:
            self._build_motoring_map()
        if self._heat_map is None:
            self._build_heat_map()

    def _cycle_heat_J(self, omega: float, m_trapped: float) -> float:
        """Heat of one combustion, sized at its start from the demand at the present speed.

        Q solves T_mot(w) + dT(Q, w) = T_demand, with dT(Q, w) the cycle-mean
        torque gain of heat Q per cylinder-cycle measured on this model
        (piecewise linear in Q through 0 and the map's heat levels, linear
        extrapolation; linear in speed, clamped). Capped by the fuel a
        stoichiometric charge can burn.
        """
        q_max = self.eta_comb * self.lhv_J_kg * m_trapped / self.afr
        if self._fixed_heat_J is not None:
            return float(min(self._fixed_heat_J, q_max))
        need = self.torque_demand_Nm - float(self.mean_motoring_torque_Nm(abs(omega)))
        if need <= 0.0:
            return 0.0
        speeds, heats, gains = self._heat_map
        g = [float(np.interp(abs(omega), speeds, gains[:, j])) for j in range(len(heats))]
        qs = [0.0] + list(heats)
        gs = [0.0] + g
        for j in range(1, len(qs)):
            if need <= gs[j] or j == len(qs) - 1:
                slope = (gs[j] - gs[j - 1]) / (qs[j] - qs[j - 1])
                q = qs[j - 1] + (need - gs[j - 1]) / max(slope, 1e-9)
                return float(min(max(q, 0.0), q_max))
        return q_max  # pragma: no cover

    def _clone_at_rest(self) -> "CylinderEngine":
        twin = copy.copy(self)
        twin._fixed_heat_J = None
        twin.reset()
        return twin

    def _steady_mean(self, omega: float, heat_J=None) -> float:
        """Mean T_ERT of the last cycle of a map run from rest (motored, or fired with heat_J per cycle).

        Memoised in the module's map cache under this instance's exact
        parameters (a run is deterministic): the heat map reuses the motored
        runs of the motoring map, and every later instance with the same
        parameters in this process (a study) reuses all of them.
        """
        key = (self._map_key, float(omega), None if heat_J is None else float(heat_J))
        mean = _MAP_CACHE.get(key)
        if mean is None:
            twin = self._clone_at_rest()
            if heat_J is not None:
                twin._fixed_heat_J = heat_J
                twin.fire(0.0)
            mean = twin.run_constant_speed(omega, self._map_warmup + 1, self._map_step_rad)
            _MAP_CACHE[key] = mean
            while len(_MAP_CACHE) > _MAP_CACHE_SIZE:
                _MAP_CACHE.popitem(last=False)
        else:
            _MAP_CACHE.move_to_end(key)
        return mean

    def _build_motoring_map(self) -> None:
        speeds = self._map_speeds_rad_s
        gas = [self._steady_mean(w) - self.friction_torque_Nm(w) for w in speeds]
        self._motoring_map = (np.concatenate(([0.0], speeds)), np.concatenate(([0.0], gas)))

    def _build_heat_map(self) -> None:
        speeds = self._eff_speeds_rad_s
        gains = np.empty((len(speeds), len(self._eff_heats_J)))
        for i, w in enumerate(speeds):
            motored = self._steady_mean(w)
            for j, q in enumerate(self._eff_heats_J):
                gains[i, j] = self._steady_mean(w, q) - motored
        self._heat_map = (speeds, self._eff_heats_J.copy(), gains)

    def _friction_scalar_k(self) -> tuple:
        """(c0, c1, c2, viscosity factor, displacement) of _friction_scalar, looked up once."""
        k = self.__dict__.get("_fr_scalar_k")
        if k is None:
            fric = self.engine["friction"]
            k = self._fr_scalar_k = (fric["c0_kPa"], fric["c1_kPa_per_krpm"], fric["c2_kPa_per_krpm2"],
                                     float(ef.viscosity_factor(self.coolant_temp_C, fric)),
                                     self.engine["displacement_m3"])
        return k

    def motoring_map_params(self) -> dict:
        """What mean_motoring_torque_Nm computes on a float, for the ECU's compiled sample
        (controllers.ecu_kernel): sign(w)·interp(|w|, speeds, gas) − sign(w)·friction(|w|), the
        friction fmep(n)·vf·1e3·disp/(4π)·tanh(|w|/band), fmep = c0 + c1·n + c2·n², n = |w|·rpm/1000."""
        if self._motoring_map is None:
            self._build_motoring_map()
        speeds, gas = self._motoring_map
        return {"kind": "table", "speeds_rad_s": np.asarray(speeds, dtype=float),
                "gas_torque_Nm": np.asarray(gas, dtype=float),
                "friction": tuple(float(c) for c in self._friction_scalar_k()),
                "band_rad_s": float(self.friction_band_rad_s), "rpm_per_rad_s": ef.RPM_PER_RAD_S}

    def _friction_scalar(self, w_abs: float) -> float:
        """_friction_direct at one |w| >= 0 on Python floats (the same operations in the same order
        as engine_friction.friction_torque_Nm · smooth_sign; tests/unit/test_engine_cylinder.py checks
        that they agree exactly)."""
        return float(engine_map.friction_Nm(w_abs, *self._friction_scalar_k(), ef.RPM_PER_RAD_S,
                                            np.tanh(w_abs / self.friction_band_rad_s)))

    def mean_motoring_torque_Nm(self, omega_rad_s):
        """Cycle-mean motored T_ERT [N·m] at constant speed (friction included; < 0 for w > 0).

        Built once per instance from the cylinder model: periodic steady state
        at the data file's grid speeds (warm-up cycles, then one averaged
        cycle), then interpolated linearly in |w| (w = 0 -> 0; held beyond the
        last grid speed) for the gas + inertia part, with the friction part
        added exactly. Odd in w (a reversed crank is treated as mirrored).
        """
        if self._motoring_map is None:
            self._build_motoring_map()
        if type(omega_rad_s) is float:      # the ECU's per-sample call: the same arithmetic on a float
            speeds, gas = self._motoring_map
            return float(engine_map.table_Nm(omega_rad_s, speeds, gas, self._friction_scalar(abs(omega_rad_s))))
        w = np.asarray(omega_rad_s, dtype=float)
        speeds, gas = self._motoring_map
        out = (np.sign(w) * np.interp(np.abs(w), speeds, gas)
               - self._friction_direct(np.abs(w)) * np.sign(w))
        return float(out) if out.ndim == 0 else out
