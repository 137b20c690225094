"""Run one scenario: build plant, engine, motors and ECU, integrate, collect.

The simulator owns time: the ECU samples every ``control.sample_time_s``
inside Exudyn's pre-step callback; the cylinder engine's gas states advance
every solver step; loads are user functions evaluated by the solver.
"""
from __future__ import annotations

import math
import time
from functools import partial
from dataclasses import dataclass

import exudyn as exu
import numpy as np

from bodies import engine_friction, vehicle
from bodies.battery import Battery
from bodies.dc_bus import DcBus
from bodies.engine_mean import MeanEngine
from bodies.layout import INDEX, N_DOF
from bodies.pmsm import PMSM
from controllers.ecu import ECU, EcuConfig, battery_aware_limit

from . import linear, parameters
from .errors import ScenarioError, SimulationError
from .plant import ExudynPlant
from .scenario import Scenario, condition_point

RPM = 2.0 * math.pi / 60.0
SOLVERS = {
    "generalized_alpha": exu.DynamicSolverType.GeneralizedAlpha,
    "trapezoidal": exu.DynamicSolverType.TrapezoidalIndex2,
    "rk44": exu.DynamicSolverType.RK44,
}


@dataclass
class RawRun:
    """What one integration produced, before metrics."""
    series: dict            # name -> ndarray, at the output sample time
    ecu_log: dict           # name -> ndarray, at the ECU sample time
    stage_start_s: dict     # stage -> time
    status: str
    message: str
    sim_time_s: float
    wall_s: float
    ignored_keys: list
    models: dict
    electrical: dict
    engine: dict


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
    )


def simulate(sc: Scenario, progress=None, full_record: bool = False) -> RawRun:
    p = parameters.build(sc)
    v0, ring_demand = condition_point(sc)
    engine = make_engine(sc, p.engine)
    mg1, mg2 = make_motors(sc)
    battery = make_battery(sc)
    bus = DcBus(battery, mg1, mg2)
    brk = p.brake
    ign = engine_friction.ignition_speed_rad_s(sc["engine.coolant_temp_C"], p.engine)
    ts = sc["control.sample_time_s"]
    h = sc["solver.step_s"]
    for key in ("control.sample_time_s", "output.sample_time_s"):
        ratio = sc[key] / h
        if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6 * ratio:
            raise ScenarioError(f"{key} = {sc[key]:g} s must be a whole multiple of solver.step_s = {h:g} s")
    cfg = ecu_config(sc, p, ring_demand, ign)
    ecu = ECU(cfg, p.lever, lambda w: float(engine.mean_motoring_torque_Nm(w)), mg1, mg2,
              battery.power_limits_W, partial(battery_aware_limit, i1=p.lever.i1, i2=p.lever.i2,
                                                     rule=sc["battery.limit_rule"]))
    if hasattr(engine, "build_maps"):
        engine.build_maps()          # motoring + heat-release maps, before the clock starts
    q0, w0, t_mg = initial_state(p, v0, ring_demand)
    ecu.t_cmd = ecu.t_est = t_mg
    plant = ExudynPlant(p, engine, mg1.torque_lag_s, mg2.torque_lag_s, q0, w0, t_mg, brk["apply_pressure_Pa"],
                        fuse_meshes=sc["solver.fuse_meshes"])
    sensors = plant.add_sensors(full=full_record)
    mbs = plant.mbs

    end_cap = sc["simulation.end_time_s"]
    after = sc["simulation.after_ignition_s"]
    log = {k: [] for k in ("t", "stage", "t_mg1_cmd", "t_mg2_cmd", "brake_cmd_Pa", "b1_pressure_Pa",
                           "alpha_e_des", "t_eng_used", "alpha_e_meas", "t_brake", "P_bus_W", "P_mg1_W",
                           "P_mg2_W", "u_dc_V", "i_batt_A", "soc_pct", "P_charge_limit_W",
                           "P_discharge_limit_W")}
    limited: dict[str, int] = {}
    engine_info: dict[str, float] = {}
    state = {"next": 0.0, "stop": None, "t": 0.0, "last_progress": 0.0}

    def pre_step(mbs_, t):
        state["t"] = t
        plant.update_brake(t)
        w_e = plant.speed("engine")
        if not abs(w_e) < 1e4:         # also catches NaN: stop before the engine model sees it
            state["stop"] = f"run diverged at t = {t:.4f} s (engine speed {w_e:.3g} rad/s)"
            return False
        plant.update_engine_load(t, h, w_e)
        if t + 0.5 * h < state["next"]:      # not yet this ECU sample (half a step of slack)
            return True
        state["next"] += ts
        plant.update_road_load()     # aero + rolling: changes < 0.1 % per ms, refreshed at 1 kHz
        w = {n: plant.speed(n) for n in ("engine", "mg1", "mg2", "vehicle", "carrier", "ring")}
        for name, val in w.items():
            if not math.isfinite(val):
                state["stop"] = f"state went non-finite at t = {t:.4f} s ({name} speed = {val})"
                return False
        if abs(w["engine"]) > 1e4 or abs(w["mg1"]) > 2e3 or abs(w["mg2"]) > 2e3:
            state["stop"] = (f"run diverged at t = {t:.4f} s (engine {w['engine']:.3g}, "
                             f"MG1 {w['mg1']:.3g}, MG2 {w['mg2']:.3g} rad/s)")
            return False
        try:
            elec = bus.sample(ts, plant.mg1.value(t), w["mg1"], plant.mg2.value(t), w["mg2"])
        except ValueError as exc:       # battery driven outside its physics (SOC, max power)
            state["stop"] = f"electrical system failed at t = {t:.4f} s: {exc}"
            return False
        chg_lim, dis_lim = battery.power_limits_W()
        out = ecu.sample(t, w["engine"], w["mg1"], w["mg2"], w["vehicle"] / p.i0,
                         plant.b1_pressure.value, bus.voltage_V, elec["P_bus_W"])
        plant.mg1.command(t, out["t_mg1_cmd"])
        plant.mg2.command(t, out["t_mg2_cmd"])
        plant.b1_pressure.cmd = out["brake_cmd_Pa"]
        if out["fire"] and not engine.fired:
            if hasattr(engine, "diagnostics"):
                engine_info["peak_cylinder_pressure_cranking_MPa"] = engine.diagnostics()["peak_pressure_max_Pa"] / 1e6
            engine.fire(sc["engine.ecvt_torque_Nm"])
        if out["limited_by"]:
            limited[out["limited_by"]] = limited.get(out["limited_by"], 0) + 1
        for k in ("stage", "t_mg1_cmd", "t_mg2_cmd", "brake_cmd_Pa", "alpha_e_des", "t_eng_used",
                  "alpha_e_meas"):
            log[k].append(out[k])
        log["t"].append(t)
        log["b1_pressure_Pa"].append(plant.b1_pressure.value)
        log["t_brake"].append(plant.brake_torque())
        for k, v in elec.items():
            log[k].append(v)
        log["P_charge_limit_W"].append(-chg_lim)
        log["P_discharge_limit_W"].append(dis_lim)
        if progress is not None and t - state["last_progress"] >= 0.05:
            state["last_progress"] = t
            progress(t, end_cap)
        t_fire = ecu.t_fire_s
        if t_fire is not None and t >= t_fire + after:
            state["stop"] = "done"
            return False
        return True

    def guarded_pre_step(mbs_, t):
        try:
            return pre_step(mbs_, t)
        except Exception as exc:        # a component model refused its inputs: stop cleanly
            state["stop"] = f"run failed at t = {t:.4f} s: {type(exc).__name__}: {exc}"
            return False

    mbs.SetPreStepUserFunction(guarded_pre_step)
    mbs.Assemble()
    ss = exu.SimulationSettings()
    ti = ss.timeIntegration
    ti.numberOfSteps = int(round(end_cap / h))
    ti.endTime = end_cap
    ti.verboseMode = 0
    ti.generalizedAlpha.spectralRadius = sc["solver.spectral_radius"]
    ti.generalizedAlpha.computeInitialAccelerations = True
    ss.solutionSettings.writeSolutionToFile = False
    ss.solutionSettings.sensorsWritePeriod = sc["output.sample_time_s"]
    ss.timeIntegration.newton.relativeTolerance = sc["solver.newton_relative_tolerance"]
    ss.displayStatistics = False
    ss.displayComputationTime = False
    wall0 = time.perf_counter()
    ok = True
    try:
        ok = exu.SolveDynamic(mbs, ss, solverType=SOLVERS[sc["solver.integrator"]])
    except Exception as exc:  # Exudyn raises on Newton failure; user-function errors land here too
        raise SimulationError(f"solver failed at t = {state['t']:.4f} s: {' '.join(str(exc).split())[:300]}") from None
    wall = time.perf_counter() - wall0
    stop = state["stop"]
    if stop not in (None, "done"):
        raise SimulationError(stop)
    if not ok and stop is None:
        raise SimulationError(f"solver did not converge at t = {state['t']:.4f} s")

    series = {}
    t_s = None
    for name, sn in sensors.items():
        d = mbs.GetSensorStoredData(sn)
        if t_s is None:
            t_s = d[:, 0]
        series[name] = d[:, 1]
    series = {"t": t_s, **series}
    if not all(np.all(np.isfinite(v)) for v in series.values()):
        raise SimulationError("non-finite values in the recorded time series")
    ecu_log = {k: np.asarray(v, dtype=float) for k, v in log.items()}
    if ecu.t_fire_s is None:
        status = "not_started"
        message = (f"engine did not reach the ignition speed {ign / RPM:.0f} rpm within "
                   f"simulation.end_time_s = {end_cap:g} s")
    else:
        status, message = "ok", ""
    ignored = list(getattr(engine, "ignored_keys", ()))
    if hasattr(engine, "diagnostics"):
        engine_info["peak_cylinder_pressure_MPa"] = engine.diagnostics()["peak_pressure_max_Pa"] / 1e6
    return RawRun(series=series, ecu_log=ecu_log, stage_start_s=dict(ecu.seq.stage_start_s),
                  status=status, message=message, sim_time_s=float(series["t"][-1]), wall_s=wall,
                  ignored_keys=ignored,
                  electrical={"battery_chemical_J": battery.energy_chemical_J, "battery_loss_J": battery.loss_J,
                              "battery_terminal_J": battery.energy_terminal_J, "charge_C": battery.charge_C,
                              "motor_work_J": bus.work_mech_J, "motor_loss_J": bus.loss_motors_J,
                              "soc_end_pct": battery.soc_pct, "capacity_Ah": battery.capacity_Ah},
                  engine=engine_info,
                  models={"engine": sc["engine.model"], "motors": "pmsm", "battery": "internal resistance",
                          "ignition_speed_rpm": ign / RPM, "ring_demand_Nm": ring_demand,
                          "vehicle_speed_m_s": v0, "limited_samples": limited})
