"""Torsional damper spring (TDS) between crank and carrier.

Elastic torque against the twist q = theta_C - theta_E [rad] (positive when
the carrier leads the crank, i.e. while the motors crank the engine):

    |q| <= q1        : T = k1·q
    q1 < |q| <= qs   : T = sgn(q)·(k1·q1 + k2·(|q| - q1))
    |q| > qs         : T = ... + k_stop·(|q| - qs)          (end stop)

plus viscous damping and hysteresis from friction washers (a Coulomb torque
of +-T_h that sticks while the twist rate reverses). T is the torque the TDS
exerts on the carrier with a minus sign and on the crank with a plus sign.

In Exudyn the curve is built from two native CoordinateSpringDamperExt items:
one carries k1, the washers' stick-slip friction (bristle model) and the end
stop; the other has no spring of its own but a "limit stop" at +-q1 whose
contact stiffness k2 - k1 adds the stage-2 rate.
"""
from __future__ import annotations

import math

import numpy as np


def params(tds: dict) -> dict:
    """SI parameter set (angles in rad) from the data file's [tds] table."""
    p = {
        "k1": tds["stage1_stiffness_Nm_rad"], "q1": math.radians(tds["stage1_angle_deg"]),
        "k2": tds["stage2_stiffness_Nm_rad"], "qs": math.radians(tds["stop_angle_deg"]),
        "k_stop": tds["stop_stiffness_Nm_rad"], "c_stop": tds["stop_damping_Nm_s_rad"],
        "c": tds["viscous_damping_Nm_s_rad"], "T_h": tds["hysteresis_torque_Nm"],
        "k_stick": tds["sticking_stiffness_Nm_rad"], "c_stick": tds["sticking_damping_Nm_s_rad"],
    }
    if not (0 < p["q1"] < p["qs"]):
        raise ValueError("tds: need 0 < stage1_angle_deg < stop_angle_deg")
    if p["k2"] < p["k1"]:
        raise ValueError("tds: stage2_stiffness_Nm_rad must be >= stage1_stiffness_Nm_rad")
    return p


def elastic_torque_Nm(q_rad, p: dict):
    """Two-stage spring + end stop torque [N·m] at twist q [rad] (odd in q)."""
    q = np.asarray(q_rad, dtype=float)
    a = np.abs(q)
    t = p["k1"] * a + (p["k2"] - p["k1"]) * np.maximum(a - p["q1"], 0.0) \
        + p["k_stop"] * np.maximum(a - p["qs"], 0.0)
    return np.sign(q) * t


def twist_peak_and_stop_margin_rad(q_rad, p: dict) -> tuple[float, float]:
    """(largest |twist| [rad] of a twist trace, stop margin [rad]): the margin is the stop angle
    less that peak, negative when the damper went into its end stop by that much."""
    peak = float(np.max(np.abs(np.asarray(q_rad, dtype=float))))
    return peak, p["qs"] - peak


def elastic_energy_J(q_rad, p: dict):
    """Potential energy of the elastic curve, integral of elastic_torque_Nm dq [J]."""
    a = np.abs(np.asarray(q_rad, dtype=float))
    return (0.5 * p["k1"] * a**2 + 0.5 * (p["k2"] - p["k1"]) * np.maximum(a - p["q1"], 0.0) ** 2
            + 0.5 * p["k_stop"] * np.maximum(a - p["qs"], 0.0) ** 2)


def add_to_exudyn(mbs, m_engine, m_carrier, p: dict) -> list[int]:
    """Add the TDS between the crank and carrier coordinate markers; returns the object numbers.

    Exudyn's q = q_m1 - q_m0 = theta_C - theta_E with marker order [engine, carrier].
    """
    import exudyn as exu  # noqa: F401  (keeps the pure part importable without exudyn)
    from exudyn.itemInterface import CoordinateSpringDamperExt, NodeGenericData

    n_main = mbs.AddNode(NodeGenericData(initialCoordinates=[0.0, 0.0, 0.0], numberOfDataCoordinates=3))
    main = mbs.AddObject(CoordinateSpringDamperExt(
        markerNumbers=[m_engine, m_carrier], nodeNumber=n_main,
        stiffness=p["k1"], damping=p["c"],
        fDynamicFriction=p["T_h"], fStaticFrictionOffset=0.0,
        stickingStiffness=p["k_stick"], stickingDamping=p["c_stick"],
        frictionProportionalZone=0.0,
        useLimitStops=True, limitStopsUpper=p["qs"], limitStopsLower=-p["qs"],
        limitStopsStiffness=p["k_stop"], limitStopsDamping=p["c_stop"]))
    n_stage = mbs.AddNode(NodeGenericData(initialCoordinates=[0.0, 0.0, 0.0], numberOfDataCoordinates=3))
    stage2 = mbs.AddObject(CoordinateSpringDamperExt(
        markerNumbers=[m_engine, m_carrier], nodeNumber=n_stage,
        stiffness=0.0, damping=0.0,
        useLimitStops=True, limitStopsUpper=p["q1"], limitStopsLower=-p["q1"],
        limitStopsStiffness=p["k2"] - p["k1"], limitStopsDamping=0.0))
    return [main, stage2]
