"""Hydraulic multi-plate brake (B1 carrier-to-housing, B2 sun1-to-housing).

Three states (docs/model.md §3), with capacity from the actuating pressure P_B:

    disengaged  (P_B <= P0):  T_B = 0
    sliding:                  T_B = -mu_sl·r_B·(P_B - P0)·A_B·N_B·sgn(w)
    engaged (sticking):       |T_B| <= mu_st·r_B·(P_B - P0)·A_B·N_B

P_B follows its command through a first-order hydraulic lag. In Exudyn the
pack is a CoordinateSpringDamperExt with the bristle friction model: sticking
is a stiff bristle spring, slipping a Coulomb torque; the two capacities are
its dynamic friction and static offset "forces" (torques here).
"""
from __future__ import annotations

import math


def capacities_Nm(pressure_Pa: float, brake: dict) -> tuple[float, float]:
    """(sliding, static) torque capacity [N·m] at actuating pressure P_B."""
    f = max(pressure_Pa - brake["return_spring_pressure_Pa"], 0.0) \
        * brake["piston_area_m2"] * brake["mean_radius_m"] * brake["friction_faces"]
    return brake["mu_sliding"] * f, brake["mu_static"] * f


def pressure_after_Pa(p0_Pa: float, command_Pa: float, dt_s: float, brake: dict) -> float:
    """Exact first-order lag step of the line pressure over dt."""
    return command_Pa + (p0_Pa - command_Pa) * math.exp(-dt_s / brake["pressure_lag_s"])


def add_to_exudyn(mbs, m_ground, m_member, brake: dict, pressure_Pa: float) -> int:
    """Add the brake between housing and a member; returns the object number."""
    from exudyn.itemInterface import CoordinateSpringDamperExt, NodeGenericData

    slide, static = capacities_Nm(pressure_Pa, brake)
    node = mbs.AddNode(NodeGenericData(initialCoordinates=[0.0, 0.0, 0.0], numberOfDataCoordinates=3))
    return mbs.AddObject(CoordinateSpringDamperExt(
        markerNumbers=[m_ground, m_member], nodeNumber=node,
        fDynamicFriction=slide, fStaticFrictionOffset=static - slide,
        stickingStiffness=brake["sticking_stiffness_Nm_rad"],
        stickingDamping=brake["sticking_damping_Nm_s_rad"],
        exponentialDecayStatic=brake["stick_speed_rad_s"],
        frictionProportionalZone=0.0, activeConnector=static > 0.0))


def set_pressure(mbs, obj: int, pressure_Pa: float, brake: dict) -> None:
    """Update the Exudyn brake item's capacities for a new pressure."""
    slide, static = capacities_Nm(pressure_Pa, brake)
    mbs.SetObjectParameter(obj, "fDynamicFriction", slide)
    mbs.SetObjectParameter(obj, "fStaticFrictionOffset", static - slide)
    # a pack with no capacity transmits nothing: switch it off (saves stick/slip iterations)
    mbs.SetObjectParameter(obj, "activeConnector", static > 0.0)


SETTLED_PA = 1.0        # a pressure within this of its command has settled: it is held there


class HydraulicPressure:
    """Line pressure following its command through a first-order lag (exact per step); within
    SETTLED_PA of its command it is held (no step, no change to the brake's capacities)."""

    def __init__(self, brk: dict, initial_Pa: float):
        self.brk = brk
        self.value = self.cmd = initial_Pa
        self.t = 0.0

    def advance(self, t: float) -> bool:
        """Advance to time t; returns True if the pressure changed noticeably."""
        if abs(self.value - self.cmd) < SETTLED_PA:
            self.t = t
            return False
        self.value = pressure_after_Pa(self.value, self.cmd, t - self.t, self.brk)
        self.t = t
        return True
