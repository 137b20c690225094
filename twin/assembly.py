"""The components of one run, made from a scenario: engine, motors, battery, the initial state of
EV drive, the ECU's settings, and the checks of the time grid. The run loop (twin/simulate.py)
wires them into Exudyn; nothing here touches the solver."""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from bodies import vehicle
from bodies.battery import Battery
from bodies.dc_bus import DcBus
from bodies.engine_friction import ignition_speed_rad_s
from bodies.engine_mean import MeanEngine
from bodies.layout import INDEX, N_DOF
from bodies.pmsm import PMSM
from controllers.ecu import ECU, EcuConfig

from . import linear, parameters
from .errors import ScenarioError
from .operating_point import condition_point
from .scenario import Scenario

RPM = 2.0 * math.pi / 60.0


def make_engine(sc: Scenario, eng: dict):
    kw = dict(coolant_temp_C=sc["engine.coolant_temp_C"], manifold_pressure_kPa=sc["engine.manifold_pressure_kPa"],
              ivc_deg=sc["engine.ivc_deg"], initial_crank_angle_deg=sc["engine.initial_crank_angle_deg"],
              ert_ratio=sc["engine.ert_ratio"])
    if sc["engine.model"] == "mean":
        return MeanEngine(eng, **kw)
    from bodies.engine_cylinder import CylinderEngine
    return CylinderEngine(eng, **kw)


def make_motors(sc: Scenario):
    return (PMSM(sc.component("mg1"), torque_ratio=sc["motors.mg1_torque_ratio"]),
            PMSM(sc.component("mg2"), torque_ratio=sc["motors.mg2_torque_ratio"]))


def make_battery(sc: Scenario) -> Battery:
    """Battery at the scenario's SOC and temperature; explicit power limits override its map."""
    try:
        return Battery(sc.component("battery"), soc_pct=sc["battery.soc_pct"],
                       temperature_C=sc["battery.temperature_C"],
                       charge_limit_kW=sc["battery.charge_limit_kW"],
                       discharge_limit_kW=sc["battery.discharge_limit_kW"])
    except ValueError as exc:
        raise ScenarioError(f"battery: {exc}") from None


def initial_state(p: parameters.PlantParams, v_m_s: float, ring_demand_Nm: float):
    """EV drive with B1 locked: rigid-mode speeds and the quasi-static deflections
    under the MG2 drive torque and the road load (so the run starts without a transient)."""
    w_ring = vehicle.speed_to_ring_rad_s(v_m_s, p.vehicle, p.i0)
    f = np.zeros(N_DOF)
    t_mg2 = ring_demand_Nm / p.lever.i2
    f[INDEX["mg2"]] = t_mg2
    f[INDEX["vehicle"]] = vehicle.RoadLoad(p.vehicle, p.i0, p.grade_rad, active=p.road_load)(w_ring)
    q0, _, phi = linear.quasi_static_deflection(p, f, carrier_locked=True)
    return q0, w_ring * phi, (0.0, t_mg2)


def ecu_config(sc: Scenario, p: parameters.PlantParams, ring_demand_Nm: float, ign_rad_s: float) -> EcuConfig:
    """The ECU's settings: the scenario's control keys plus what the ECU knows of the plant."""
    brk = p.brake
    return EcuConfig(
        sample_time_s=sc["control.sample_time_s"], ring_demand_Nm=ring_demand_Nm,
        compensation=sc["control.compensation"],
        scurve_a_1_s=sc["control.scurve_a"], scurve_b_rad_s2=sc["control.scurve_b"],
        scurve_c_s=sc["control.scurve_c"], torque_rate_limit_Nm_s=sc["control.torque_rate_limit_Nm_s"],
        release_time_s=sc["control.release_time_s"], brake_apply_pressure_Pa=brk["apply_pressure_Pa"],
        brake_open_pressure_Pa=brk["return_spring_pressure_Pa"], ignition_speed_rad_s=ign_rad_s,
        ecvt_engine_speed_rad_s=max(sc["control.ecvt_engine_speed_rpm"] * RPM, ign_rad_s),
        ecvt_speed_gain_1_s=sc["control.ecvt_speed_gain_1_s"],
        ecvt_alpha_max_rad_s2=sc["control.ecvt_alpha_max_rad_s2"],
        engine_demand_Nm=sc["engine.ecvt_torque_Nm"],
        engine_lag_s=p.engine["mean"]["torque_lag_s"],     # the ECU's model of the torque build-up
        derivative_filter_s=sc["control.derivative_filter_s"],
        speed_filter_s=sc["control.speed_filter_s"],
        ring_priority=sc["control.ring_priority"],
        limit_rule=sc["battery.limit_rule"],
        crank_speed_gain_1_s=sc["control.crank_speed_gain_1_s"],
        active_damping_Nm_s_rad=sc["control.active_damping_Nm_s_rad"],
    )


def check_time_grid(sc: Scenario) -> None:
    """The ECU and output sample times must be whole multiples of the solver step."""
    h = sc["solver.step_s"]
    for key in ("control.sample_time_s", "output.sample_time_s"):
        ratio = sc[key] / h
        if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6 * ratio:
            raise ScenarioError(f"{key} = {sc[key]:g} s must be a whole multiple of solver.step_s = {h:g} s")


def end_time_on_grid(sc: Scenario) -> float:
    """simulation.end_time_s, or the last whole solver step before it (Exudyn would otherwise
    stretch every step to end_time / round(n), off the step and the output grid)."""
    h, end = sc["solver.step_s"], sc["simulation.end_time_s"]
    n_end = end / h
    if abs(n_end - round(n_end)) > 1e-6 * max(1.0, n_end):
        return max(1, math.floor(n_end)) * h
    return end


@dataclass
class Components:
    """What one run is made of, before it is wired into Exudyn."""
    p: parameters.PlantParams
    v0: float                    # vehicle speed at the condition point [m/s]
    ring_demand: float           # ring demand torque D [N·m]
    engine: object               # bodies.engine_model.EngineModel
    motors: tuple                # (MG1, MG2): bodies.pmsm.PMSM
    battery: Battery
    bus: DcBus
    ign: float                   # ignition speed [rad/s]
    ecu: ECU
    q0: np.ndarray               # initial coordinates, velocities and motor torques of EV drive
    w0: np.ndarray
    t_mg: tuple


def build_components(sc: Scenario, auto_start: bool = True) -> Components:
    """Engine, motors, battery, bus and ECU of a scenario, and EV drive's initial state; the time
    grid checked. ``auto_start=False``: the ECU waits for a start request instead of
    ``control.release_time_s``."""
    p = parameters.build(sc)
    v0, ring_demand = condition_point(sc)
    engine = make_engine(sc, p.engine)
    mg1, mg2 = make_motors(sc)
    battery = make_battery(sc)
    bus = DcBus(battery, mg1, mg2)
    ign = ignition_speed_rad_s(sc["engine.coolant_temp_C"], p.engine)
    check_time_grid(sc)
    cfg = ecu_config(sc, p, ring_demand, ign)
    if not auto_start:
        cfg = replace(cfg, release_time_s=math.inf)
    engine.build_maps()              # e.g. motoring + heat-release maps, before the clock starts
    ecu = ECU(cfg, p.lever, engine.motoring_map_params(), mg1, mg2, battery.power_limits_W)
    q0, w0, t_mg = initial_state(p, v0, ring_demand)
    ecu.t_cmd = ecu.t_est = t_mg
    return Components(p, v0, ring_demand, engine, (mg1, mg2), battery, bus, ign, ecu, q0, w0, t_mg)
