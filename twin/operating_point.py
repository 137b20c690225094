"""The start condition points A-I: where on the EV/hybrid boundary a start happens.

A scenario names a point (``operating_point.name``) or gives its speed and ring demand torque;
the listed points (scenarios/data/condition_points.toml) are placed by four calibrated shape
parameters (the reference point's speed scale, the speed spread, the torque level and the tilt).
"""
from __future__ import annotations

from .errors import ScenarioError
from .scenario import Scenario


def boundary_speed_km_h(listed_km_h: float, ref_km_h: float, scale: float, spread: float) -> float:
    """Vehicle speed [km/h] of a condition point: the reference point's listed speed times ``scale``,
    the others spaced about it by (v/v_ref)^spread in ratio (1 = as listed, < 1 = closer together)."""
    return ref_km_h * scale * (listed_km_h / ref_km_h) ** spread


def boundary_torque_Nm(speed_km_h: float, listed_Nm: float, ref_speed_km_h: float, scale: float,
                       tilt: float) -> float:
    """Ring demand torque [N·m] of a condition point on the EV/hybrid boundary: the listed torque
    times the level ``scale``, tilted about the reference point's speed by (v/v_ref)^-tilt
    (tilt > 0: the low-speed points heavier, the high-speed points lighter; 0: as listed)."""
    return listed_Nm * scale * (speed_km_h / ref_speed_km_h) ** (-tilt)


def condition_point(sc: Scenario) -> tuple[float, float]:
    """(vehicle speed [m/s], ring demand torque D [N·m]) of the scenario's start condition point."""
    pts = sc.component("condition_points")
    p = pts[sc["operating_point.name"]]
    v_kmh = sc["operating_point.speed_km_h"]
    d = sc["operating_point.ring_torque_Nm"]
    v_ref = pts[pts["reference_point"]]["speed_km_h"]
    if v_kmh is None:
        v_kmh = boundary_speed_km_h(p["speed_km_h"], v_ref, pts["speed_scale"], pts["speed_spread"])
    if d is None:
        d = boundary_torque_Nm(p["speed_km_h"], p["ring_torque_Nm"], v_ref, pts["ring_torque_scale"],
                               pts["boundary_tilt"])
    w_ring = sc["operating_point.ring_speed_rad_s"]
    if w_ring is not None:
        if sc["operating_point.speed_km_h"] is not None:
            raise ScenarioError("operating_point: give speed_km_h or ring_speed_rad_s, not both")
        r_v = sc.component("vehicle")["wheel_radius_m"]
        i0 = sc.component("driveline")["final_drive"]["ratio"]
        return w_ring * r_v / i0, d
    return v_kmh / 3.6, d
