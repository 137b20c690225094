"""Flow laws of the cylinder engine: isentropic compressible orifice flow (Saint-Venant), choked
below the critical pressure ratio, and the cylinder <-> reservoir exchange, limited to the mass
that equalises the pressures.
"""
from __future__ import annotations

import math


def _flow_constants(gamma: float, R_J_kgK: float) -> tuple:
    """(cp, gamma R, 2 gamma/(gamma-1), 1/gamma, critical pressure ratio, Psi at it) of the flow laws."""
    g = gamma
    k_psi = 2.0 * g / (g - 1.0)
    inv_g = 1.0 / g
    pr_crit = (2.0 / (g + 1.0)) ** (g / (g - 1.0))
    a_crit = pr_crit ** inv_g
    psi_crit = math.sqrt(k_psi * a_crit * (a_crit - pr_crit))
    return g / (g - 1.0) * R_J_kgK, g * R_J_kgK, k_psi, inv_g, pr_crit, psi_crit


def make_flow_law(gamma: float, R_J_kgK: float):
    """Flow laws of an ideal gas with constant gamma and R: returns (mass_flow, exchange).

    ``mass_flow(cdA_m2, p_up_Pa, T_up_K, p_down_Pa)`` -> kg/s >= 0, isentropic
    compressible orifice flow (Saint-Venant), upstream -> downstream:
    mdot = CdA p_up / sqrt(R T_up) Psi(pr), pr = p_down/p_up,
    Psi = sqrt(2 gamma/(gamma-1) (pr^(2/gamma) - pr^((gamma+1)/gamma))), choked
    below the critical pressure ratio.

    ``exchange(m_kg, T_K, V_m3, cdA_m2, p_res_Pa, T_res_K, dt_s)`` -> (m, T,
    dm_in, dH_in): cylinder <-> infinite reservoir flow over dt at constant
    cylinder volume; new mass and temperature, and the mass and enthalpy that
    entered the cylinder (negative when it left). Inflow carries cp T_res,
    outflow cp T. The transferred mass is mass_flow * dt but never more than the
    mass that makes the cylinder pressure equal to p_res (exact for constant-cp
    mixing: dp = gamma R T_src dm / V), so the pressure never overshoots.
    """
    g = gamma
    cp, gR, k_psi, inv_g, pr_crit, psi_crit = _flow_constants(gamma, R_J_kgK)
    sqrt = math.sqrt

    def mass_flow(cdA_m2, p_up_Pa, T_up_K, p_down_Pa):
        if p_down_Pa >= p_up_Pa or cdA_m2 <= 0.0:
            return 0.0
        pr = p_down_Pa / p_up_Pa
        if pr <= pr_crit:
            psi = psi_crit
        else:
            a = pr ** inv_g                  # Psi^2 = k a (a - pr), a = pr^(1/gamma)
            psi = sqrt(k_psi * a * (a - pr))
        return cdA_m2 * p_up_Pa * psi / sqrt(R_J_kgK * T_up_K)

    def exchange(m_kg, T_K, V_m3, cdA_m2, p_res_Pa, T_res_K, dt_s):
        P = m_kg * R_J_kgK * T_K / V_m3
        if P < p_res_Pa:                                   # inflow
            dm = mass_flow(cdA_m2, p_res_Pa, T_res_K, P) * dt_s
            dm_eq = (p_res_Pa - P) * V_m3 / (gR * T_res_K)
            if dm > dm_eq:
                dm = dm_eq
            return m_kg + dm, (m_kg * T_K + g * dm * T_res_K) / (m_kg + dm), dm, dm * cp * T_res_K
        dm = mass_flow(cdA_m2, P, T_K, p_res_Pa) * dt_s    # outflow
        dm_eq = (P - p_res_Pa) * V_m3 / (gR * T_K)
        if dm > dm_eq:
            dm = dm_eq
        return m_kg - dm, T_K * (m_kg - g * dm) / (m_kg - dm), -dm, -dm * cp * T_K

    return mass_flow, exchange


def orifice_mass_flow_kg_s(cdA_m2: float, p_up_Pa: float, T_up_K: float, p_down_Pa: float,
                           gamma: float, R_J_kgK: float) -> float:
    """Isentropic orifice mass flow [kg/s], upstream -> downstream (see :func:`make_flow_law`)."""
    return make_flow_law(gamma, R_J_kgK)[0](cdA_m2, p_up_Pa, T_up_K, p_down_Pa)
