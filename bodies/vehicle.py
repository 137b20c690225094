"""Vehicle longitudinal dynamics, referred to the ring (docs/model.md §4).

    m_v·dv/dt = T_TI·i0/r_v - F_res
    F_res = (0.5·C_d·rho·A·v² + m_v·g·f·cos(beta))·sgn(v) + m_v·g·sin(beta)

The vehicle coordinate is the ring-referred angle theta_v = i0·x_v/r_v, with
inertia J_v = m_v·(r_v/i0)² and road torque T_v = -F_res·r_v/i0.
"""
from __future__ import annotations

import math

import numpy as np


def referred_inertia_kgm2(veh: dict, i0: float) -> float:
    return veh["mass_kg"] * (veh["wheel_radius_m"] / i0) ** 2


def speed_to_ring_rad_s(v_m_s: float, veh: dict, i0: float) -> float:
    return v_m_s * i0 / veh["wheel_radius_m"]


def road_force_N(v_m_s, veh: dict, grade_rad: float = 0.0):
    """Driving resistance F_res [N] (aero + rolling with a regularised sgn(v), + grade)."""
    v = np.asarray(v_m_s, dtype=float)
    sgn = np.tanh(v / veh["zero_speed_band_m_s"])
    aero = 0.5 * veh["drag_coefficient"] * veh["air_density_kg_m3"] * veh["frontal_area_m2"] * v**2
    roll = veh["mass_kg"] * veh["gravity_m_s2"] * veh["rolling_resistance"] * math.cos(grade_rad)
    return (aero + roll) * sgn + veh["mass_kg"] * veh["gravity_m_s2"] * math.sin(grade_rad)


def road_torque_Nm(w_v_rad_s, k_v, aero, roll, grade, band, tanh=math.tanh):
    """Road torque on the ring-referred vehicle coordinate at its speed w_v (v = k_v·w_v):
    -((aero·v² + roll)·tanh(v/band) + grade)·k_v. ``tanh``: math's for floats, exudyn.symbolic's
    to record the same expression as a C++ user function (twin.plant)."""
    v = w_v_rad_s * k_v
    return -((aero * v * v + roll) * tanh(v / band) + grade) * k_v


class RoadLoad:
    """Road torque on the ring-referred vehicle coordinate as a fast scalar function of its speed."""

    def __init__(self, veh: dict, i0: float, grade_rad: float = 0.0, active: bool = True):
        r = veh["wheel_radius_m"]
        self.active = active
        self.k_v = r / i0                                        # ring-referred speed -> m/s
        self.aero = 0.5 * veh["drag_coefficient"] * veh["air_density_kg_m3"] * veh["frontal_area_m2"]
        self.roll = veh["mass_kg"] * veh["gravity_m_s2"] * veh["rolling_resistance"] * math.cos(grade_rad)
        self.grade = veh["mass_kg"] * veh["gravity_m_s2"] * math.sin(grade_rad)
        self.band = veh["zero_speed_band_m_s"]

    def params(self) -> tuple:
        """(k_v, aero, roll, grade, band): :func:`road_torque_Nm`'s constants."""
        return self.k_v, self.aero, self.roll, self.grade, self.band

    def __call__(self, w_v_rad_s: float) -> float:
        if not self.active:
            return 0.0
        return road_torque_Nm(w_v_rad_s, self.k_v, self.aero, self.roll, self.grade, self.band)
