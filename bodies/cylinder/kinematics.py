"""Crank kinematics of the cylinder engine: constants, the exact slider crank, the cylinder
volume and the textbook 2nd-order inertia torque (conventions: bodies/engine_cylinder.py).
"""
from __future__ import annotations

import math

import numpy as np


PI = math.pi
FOUR_PI = 4.0 * math.pi
DEG = math.pi / 180.0
RPM = 2.0 * math.pi / 60.0        # rad/s per rpm
FIRING_ORDER = (1, 3, 4, 2)       # cylinder numbers in firing order (index k)
N_CYL = 4


def piston_kinematics(phi_rad, r_m: float, lambda_s: float):
    """Exact slider crank: (x, dx/dphi, d2x/dphi2) of the piston, metres per rad^n.

    x is measured from TDC (down positive), phi is the crank angle from TDC.
    """
    s = np.sin(phi_rad)
    c = np.cos(phi_rad)
    root = np.sqrt(1.0 - lambda_s**2 * s * s)
    x = r_m * (1.0 - c) + (r_m / lambda_s) * (1.0 - root)
    dx = r_m * s * (1.0 + lambda_s * c / root)
    d2x = r_m * (c + lambda_s * (c * c - s * s) / root + lambda_s**3 * s * s * c * c / root**3)
    return x, dx, d2x


def cylinder_volume_m3(phi_rad, V_s_m3: float, eps: float, lambda_s: float):
    """docs/model.md §5 cylinder volume V(phi) = V_s/2 (2/(eps-1) + 1 - cos phi + (1/lambda)(1 - sqrt(1 - lambda^2 sin^2 phi)))."""
    s = np.sin(phi_rad)
    return 0.5 * V_s_m3 * (2.0 / (eps - 1.0) + 1.0 - np.cos(phi_rad)
                           + (1.0 - np.sqrt(1.0 - lambda_s**2 * s * s)) / lambda_s)


def inertia_torque_second_order_Nm(phi_rad, m_rec_kg: float, r_m: float, lambda_s: float, omega_rad_s):
    """Textbook 2nd-order inertia torque of one crank at constant speed.

    With xddot ~ r w^2 (cos phi + lambda cos 2phi) and dx/dphi ~ r (sin phi + lambda/2 sin 2phi):
    T_I = m r^2 w^2 (lambda/4 sin phi - 1/2 sin 2phi - 3lambda/4 sin 3phi - lambda^2/4 sin 4phi).
    The truncation error is O(lambda^3) * m r^2 w^2.
    """
    p = np.asarray(phi_rad, dtype=float)
    lam = lambda_s
    return m_rec_kg * r_m**2 * np.asarray(omega_rad_s) ** 2 * (
        lam / 4.0 * np.sin(p) - 0.5 * np.sin(2 * p) - 0.75 * lam * np.sin(3 * p) - lam**2 / 4.0 * np.sin(4 * p))
