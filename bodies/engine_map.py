"""The engines' cycle-mean motoring maps on a float, written once: plain functions compiled in place
by the ECU's kernel (controllers/ecu_kernel.py, its engine map) and called interpreted by the
engines' own ``mean_motoring_torque_Nm`` (bodies/engine_mean.py, bodies/cylinder/maps.py).

``th`` is the zero-speed band's tanh, passed in: the engines take numpy's, whose SIMD
implementation differs from the C library's in the last bit, so the compiled ECU gets the same
number from its caller.
"""
from __future__ import annotations

import math

import numpy as np


def polynomial_Nm(w_rad_s, a0, a1, a2, th):
    """Mean-value engine: -(a0 + a1·|w| + a2·w²)·tanh(w/band) [N·m] (friction + pumping, against
    the rotation); works on floats and numpy arrays alike."""
    return -(a0 + a1 * abs(w_rad_s) + a2 * w_rad_s * w_rad_s) * th


def friction_Nm(w_abs_rad_s, c0_kPa, c1_kPa_krpm, c2_kPa_krpm2, viscosity_factor, displacement_m3,
                rpm_per_rad_s, th):
    """Crank-angle engine's friction at |w| [N·m] (> 0): fmep(n)·vf·1e3·V_d/(4π)·tanh(|w|/band),
    fmep = c0 + c1·n + c2·n² [kPa], n = |w|·rpm/1000 [krpm]."""
    n = w_abs_rad_s * rpm_per_rad_s / 1000.0
    fmep = c0_kPa + c1_kPa_krpm * n + c2_kPa_krpm2 * (n * n)
    return fmep * viscosity_factor * 1e3 * displacement_m3 / (4.0 * math.pi) * th


def table_Nm(w_rad_s, speeds_rad_s, gas_torque_Nm, friction_abs_Nm):
    """Crank-angle engine: sign(w)·interp(|w|, speeds, gas) − sign(w)·friction(|w|) [N·m] (odd in w)."""
    sg = float((w_rad_s > 0.0) - (w_rad_s < 0.0))
    return sg * np.interp(abs(w_rad_s), speeds_rad_s, gas_torque_Nm) - friction_abs_Nm * sg
