"""Data of the cylinder engine: input checks and the parameters derived from the engine data
file (geometry, gas, valves, combustion, friction table), as a mixin of CylinderEngine.
"""
from __future__ import annotations

import math

import numpy as np

from bodies import checks
from bodies import engine_friction as ef

from .kinematics import DEG, N_CYL, PI, RPM


def _field(d: dict, path: str):
    cur = d
    for key in path.split("."):
        if not isinstance(cur, dict) or key not in cur:
            raise ValueError(f"engine data: missing field '{path}'")
        cur = cur[key]
    return cur


_number = checks.number


def _data(engine: dict, path: str, **limits) -> float:
    return _number(_field(engine, path), f"engine['{path.replace('.', chr(39) + '][' + chr(39))}']", **limits)


class EngineData:
    """CylinderEngine's parameters from the data file (mixin; see bodies/engine_cylinder.py)."""

    def _setup_parameters(self, e: dict) -> None:
        B = _data(e, "geometry.bore_m", lo=0.0, lo_open=True)
        S = _data(e, "geometry.stroke_m", lo=0.0, lo_open=True)
        eps = _data(e, "geometry.compression_ratio", lo=1.0, lo_open=True)
        l_rod = _data(e, "geometry.conrod_m", lo=0.5 * S, lo_open=True)
        self.m_rec_kg = _data(e, "geometry.reciprocating_mass_kg", lo=0.0)
        head = _data(e, "geometry.head_area_factor", lo=0.0)
        self.p_crankcase_Pa = 1e3 * _data(e, "geometry.crankcase_pressure_kPa", lo=0.0, lo_open=True)
        disp = _data(e, "displacement_m3", lo=0.0, lo_open=True)
        self.A_p_m2 = 0.25 * PI * B * B
        self.V_s_m3 = self.A_p_m2 * S
        if abs(N_CYL * self.V_s_m3 / disp - 1.0) > 0.02:
            raise ValueError(f"engine['geometry'] bore_m/stroke_m give {N_CYL * self.V_s_m3:.4e} m^3, "
                             f"inconsistent with engine['displacement_m3'] = {disp:.4e}")
        self.bore_m, self.stroke_m, self.eps = B, S, eps
        self.r_m = 0.5 * S
        self.l_m = l_rod
        self.lambda_s = self.r_m / l_rod
        self.V_c_m3 = self.V_s_m3 / (eps - 1.0)
        # heat-transfer area = head + crown + exposed liner = 2 head A_p + pi B V/A_p
        self._A_ht_0 = 2.0 * head * self.A_p_m2
        self._A_ht_per_V = PI * B / self.A_p_m2

        self.gamma = _data(e, "gas.gamma", lo=1.0, lo_open=True, hi=1.7)
        self.R = _data(e, "gas.gas_constant_J_kgK", lo=0.0, lo_open=True)
        self.cv = self.R / (self.gamma - 1.0)
        self.p_amb_Pa = 1e3 * _data(e, "gas.ambient_pressure_kPa", lo=0.0, lo_open=True)
        self.T_amb_K = 273.15 + _data(e, "gas.ambient_temp_C", lo=-100.0, hi=100.0)
        self.cdA_blowby_m2 = _data(e, "gas.blowby_area_m2", lo=0.0)
        self.p_man_Pa = 1e3 * self.manifold_pressure_kPa
        self.T_man_K = self.T_amb_K
        self.p_exh_Pa = 1e3 * _data(e, "pumping.exhaust_pressure_kPa", lo=0.0, lo_open=True)

        v = "valves."
        self.cd_valve = _data(e, v + "discharge_coefficient", lo=0.0, lo_open=True, hi=1.0)
        self.port_ratio = _data(e, v + "port_to_valve_diameter", lo=0.0, lo_open=True)
        self.ivo_rad = _data(e, v + "intake_open_deg", lo=-90.0, hi=90.0) * DEG
        self.ivc_rad = (180.0 + self.ivc_deg) * DEG
        if self.ivc_rad - self.ivo_rad <= 90.0 * DEG:
            raise ValueError("ivc_deg: intake event shorter than 90 deg")
        self.i_dur_rad = self.ivc_rad - self.ivo_rad
        self.i_lift_m = _data(e, v + "intake_max_lift_m", lo=0.0, lo_open=True)
        self.i_d_m = _data(e, v + "intake_diameter_m", lo=0.0, lo_open=True)
        self.i_n = _data(e, v + "intake_count", lo=1.0)
        self.evo_rad = _data(e, v + "exhaust_open_deg", lo=360.0, hi=720.0) * DEG
        evc = _data(e, v + "exhaust_close_deg", lo=540.0, hi=900.0) * DEG
        if evc <= self.evo_rad:
            raise ValueError("engine['valves']['exhaust_close_deg'] must follow exhaust_open_deg")
        self.e_dur_rad = evc - self.evo_rad
        self.e_lift_m = _data(e, v + "exhaust_max_lift_m", lo=0.0, lo_open=True)
        self.e_d_m = _data(e, v + "exhaust_diameter_m", lo=0.0, lo_open=True)
        self.e_n = _data(e, v + "exhaust_count", lo=1.0)
        self.V_port_m3 = _data(e, v + "exhaust_port_volume_m3", lo=0.0, lo_open=True)
        self.tau_port_s = _data(e, v + "exhaust_port_time_constant_s", lo=0.0, lo_open=True)
        # flow area Cd n min(curtain pi d L, port throat pi (port_ratio d)^2/4), sin^2 lift
        # L = L_max sin^2(pi psi/duration), psi = angle since the zero-lift opening
        self._i_curtain = self.cd_valve * self.i_n * PI * self.i_d_m
        self._i_port = self.cd_valve * self.i_n * 0.25 * PI * (self.port_ratio * self.i_d_m) ** 2
        self._e_curtain = self.cd_valve * self.e_n * PI * self.e_d_m
        self._e_port = self.cd_valve * self.e_n * 0.25 * PI * (self.port_ratio * self.e_d_m) ** 2

        h = "heat_transfer."
        self.hohenberg_C = _data(e, h + "hohenberg_C", lo=0.0)
        self.hohenberg_v0_m_s = _data(e, h + "hohenberg_velocity_offset_m_s", lo=0.0)
        self.T_wall_K = 273.15 + self.coolant_temp_C + _data(e, h + "wall_temp_offset_K", lo=0.0)

        c = "combustion."
        self.soc_rad = _data(e, c + "start_deg", lo=180.0, hi=540.0) * DEG
        self.burn_rad = _data(e, c + "duration_deg", lo=0.0, lo_open=True, hi=180.0) * DEG
        self.wiebe_a = _data(e, c + "wiebe_a", lo=0.0, lo_open=True)
        self.wiebe_m = _data(e, c + "wiebe_m", lo=0.0)
        self._wiebe_norm = 1.0 / (1.0 - math.exp(-self.wiebe_a))     # inlined wiebe_fraction
        self.lhv_J_kg = _data(e, c + "fuel_lhv_J_kg", lo=0.0, lo_open=True)
        self.afr = _data(e, c + "stoich_afr", lo=0.0, lo_open=True)
        self.eta_comb = _data(e, c + "combustion_efficiency", lo=0.0, hi=1.0)
        self._eff_speeds_rad_s = np.array([_number(x, "engine['combustion']['efficiency_map_speeds_rpm']",
                                                   lo=0.0, lo_open=True) for x in
                                           _field(e, c + "efficiency_map_speeds_rpm")]) * RPM
        self._eff_heats_J = np.array([_number(x, "engine['combustion']['efficiency_map_heat_J']",
                                              lo=0.0, lo_open=True) for x in _field(e, c + "efficiency_map_heat_J")])
        if np.any(np.diff(self._eff_speeds_rad_s) <= 0) or np.any(np.diff(self._eff_heats_J) <= 0):
            raise ValueError("engine['combustion'] efficiency_map_speeds_rpm / efficiency_map_heat_J must increase")

        cm = "cylinder_model."
        self._map_speeds_rad_s = np.array([_number(x, "engine['cylinder_model']['motoring_map_speeds_rpm']",
                                                   lo=0.0, lo_open=True)
                                           for x in _field(e, cm + "motoring_map_speeds_rpm")]) * RPM
        if np.any(np.diff(self._map_speeds_rad_s) <= 0):
            raise ValueError("engine['cylinder_model']['motoring_map_speeds_rpm'] must increase")
        self._map_step_rad = _data(e, cm + "map_step_deg", lo=0.0, lo_open=True, hi=10.0) * DEG
        self._map_warmup = int(_data(e, cm + "map_warmup_cycles", lo=1.0))

        self.friction_band_rad_s = _data(e, "friction.zero_speed_band_rad_s", lo=0.0, lo_open=True)
        # cycle angle of cylinder 1 at theta = 0 (ICA 720 deg is ICA 0: the same cycle position, exactly)
        self.phi0_rad = PI + (self.initial_crank_angle_deg % 720.0) * DEG

    def _setup_friction_table(self, e: dict) -> None:
        """Tabulate T_F magnitude G(|w|) = friction_torque_Nm(|w|)*smooth_sign(|w|) once (vectorised).

        A scalar numpy call costs ~3.5 us, more than the whole step. Two
        uniform grids: 0.01 rad/s over the smooth_sign band, 0.5 rad/s up to
        1000 rad/s; linear interpolation error < 1e-4 N·m. Beyond the grid the
        functions are called directly. The compiled step reads the same tables
        (appended to its constant vector).
        """
        band = self.friction_band_rad_s
        self._fr_fine_dw = 0.01
        self._fr_fine_max = 10.0 * band
        self._fr_coarse_dw = 0.5
        self._fr_coarse_max = 1000.0
        wf = np.arange(0.0, self._fr_fine_max + 2 * self._fr_fine_dw, self._fr_fine_dw)
        wc = np.arange(0.0, self._fr_coarse_max + 2 * self._fr_coarse_dw, self._fr_coarse_dw)
        self._fr_fine = self._friction_direct(wf).tolist()
        self._fr_coarse = self._friction_direct(wc).tolist()

    def _friction_direct(self, w_abs):
        """G(|w|) from the shared helpers (no table)."""
        return (ef.friction_torque_Nm(w_abs, self.coolant_temp_C, self.engine)
                * ef.smooth_sign(w_abs, self.friction_band_rad_s))

    def friction_torque_Nm(self, omega_rad_s: float) -> float:
        """T_F = -friction(|w|) * smooth_sign(w) [N·m] (against rotation), from the table."""
        w = abs(omega_rad_s)
        if w < self._fr_fine_max:
            u = w / self._fr_fine_dw
            tab = self._fr_fine
        elif w < self._fr_coarse_max:
            u = w / self._fr_coarse_dw
            tab = self._fr_coarse
        else:
            return -math.copysign(float(self._friction_direct(w)), omega_rad_s)
        i = int(u)
        g = tab[i] + (u - i) * (tab[i + 1] - tab[i])
        return -g if omega_rad_s > 0.0 else g
