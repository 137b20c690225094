"""What a run records: the ECU log (a row per ECU sample, in one growing array), the sensor series
collected at the end, and the RawRun they make before metrics."""
from __future__ import annotations

from dataclasses import dataclass

import exudyn as exu
import numpy as np

from bodies.layout import DOFS, INDEX
from controllers.sequencer import STAGE_NAMES

from .assembly import RPM
from .errors import SimulationError
from .sample_kernel import LOG_KEYS
from .scenario import Scenario

ECU_KEYS = ("stage", "t_mg1_cmd", "t_mg2_cmd", "brake_cmd_Pa", "alpha_e_des", "t_eng_used", "alpha_e_meas")
ELEC_KEYS = ("P_bus_W", "P_mg1_W", "P_mg2_W", "u_dc_V", "i_batt_A", "soc_pct")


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
    scenario: Scenario | None = None     # the scenario actually run, when a retry changed its solver
    retry: dict | None = None            # {"after": the first failure, "with": the settings that worked}


class EcuLog:
    """The ECU log: ``rows[:n]``, one row of LOG_KEYS per sample (the compiled chain writes row
    ``n`` in place, the reference appends)."""

    def __init__(self, n_rows: int):
        self.rows = np.zeros((n_rows, len(LOG_KEYS)))
        self.n = 0

    def grow(self) -> None:
        self.rows = np.concatenate([self.rows, np.zeros_like(self.rows)])

    def append(self, values) -> None:
        if self.n >= len(self.rows):
            self.grow()
        self.rows[self.n] = values
        self.n += 1

    def last(self) -> dict:
        return dict(zip(LOG_KEYS, self.rows[self.n - 1].tolist()))

    def columns(self) -> dict:
        return {k: self.rows[:self.n, j].copy() for j, k in enumerate(LOG_KEYS)}


def raw_run(sim, series: dict) -> RawRun:
    """The RawRun of a finished Simulation with its collected series: status, ECU log, energy
    account of the battery and motors, what the run's models were."""
    sc, ecu, engine, battery, bus = sim.sc, sim.ecu, sim.engine, sim.battery, sim.bus
    ign = sim.ign
    if ecu.t_fire_s is None:
        status = "not_started"
        message = (f"engine did not reach the ignition speed {ign / RPM:.0f} rpm within "
                   f"simulation.end_time_s = {sim.end_cap:g} s")
    else:
        status, message = "ok", ""
    diag = engine.diagnostics()
    if diag is not None:
        sim.engine_info["peak_cylinder_pressure_MPa"] = diag["peak_pressure_max_Pa"] / 1e6
    return RawRun(series=series, ecu_log=sim.log.columns(), stage_start_s=ecu.stage_start_s,
                  status=status, message=message, sim_time_s=float(series["t"][-1]), wall_s=sim.wall_s,
                  ignored_keys=list(engine.ignored_keys),
                  electrical={"battery_chemical_J": battery.energy_chemical_J, "battery_loss_J": battery.loss_J,
                              "battery_terminal_J": battery.energy_terminal_J, "charge_C": battery.charge_C,
                              "motor_work_J": bus.work_mech_J, "motor_loss_J": bus.loss_motors_J,
                              "soc_end_pct": battery.soc_pct, "capacity_Ah": battery.capacity_Ah},
                  engine=sim.engine_info,
                  models={"engine": sc["engine.model"], "motors": "pmsm", "battery": "internal resistance",
                          "ignition_speed_rpm": ign / RPM, "ring_demand_Nm": sim.ring_demand,
                          "vehicle_speed_m_s": sim.v0, "limited_samples": sim.limited})


def collect_series(mbs, sensors: dict, out_dt: float) -> dict:
    """The sensors' records on the output grid, as one uninterrupted run writes them: {"t", name...};
    the engine torque less its implicit part (the correction item's force is -T)."""
    series, t_s, keep = {}, None, None
    for name, sn in sensors.items():
        d = mbs.GetSensorStoredData(sn)
        if keep is None:
            keep = _one_run_rows(d[:, 0], out_dt)
            t_s = d[keep, 0]
        series[name] = d[keep, 1]
    corr = series.pop("f_engine_correction", None)
    if corr is not None:
        series["T_engine"] = series["T_engine"] - corr
    series = {"t": t_s, **series}
    if not all(np.all(np.isfinite(v)) for v in series.values()):
        raise SimulationError("non-finite values in the recorded time series")
    return series


def _one_run_rows(t: np.ndarray, dt: float) -> np.ndarray:
    """Rows of the sensor record that an uninterrupted run writes: each SolveSteps call writes
    its start state again (a repeated time) and its end state (off the output grid unless the
    call ended there); the last row (the run's end) is always kept."""
    keep = np.ones(len(t), dtype=bool)
    if len(t) > 1:
        keep[1:] = np.diff(t) > 1e-12
        x = t / dt
        keep[:-1] &= np.abs(x[:-1] - np.round(x[:-1])) < 1e-6
    return keep


def outputs(sim) -> dict:
    """A running Simulation's present values: time, stage, speeds [rad/s] of every DOF, the vehicle's
    acceleration [m/s²], motor commands and actual torques, engine and brake torques [N·m],
    battery and bus values of the last ECU sample."""
    plant, mbs, t = sim.plant, sim.plant.mbs, sim.time_s
    out = {"t_s": t, "stage": sim.ecu.stage, "stage_name": STAGE_NAMES[sim.ecu.stage],
           "fired": sim.ecu.fired, "done": sim.done}
    for name in DOFS:
        out[f"w_{name}_rad_s"] = plant.speed(name)
    a_v = mbs.GetNodeOutput(plant.nodes[INDEX["vehicle"]], exu.OutputVariableType.Coordinates_tt)
    out["a_vehicle_m_s2"] = a_v * sim.p.vehicle["wheel_radius_m"] / sim.p.i0
    out["v_vehicle_m_s"] = out["w_vehicle_rad_s"] * sim.p.vehicle["wheel_radius_m"] / sim.p.i0
    out["T_mg1_Nm"], out["T_mg2_Nm"] = plant.mg1.value(t), plant.mg2.value(t)
    out["T_mg1_cmd_Nm"], out["T_mg2_cmd_Nm"] = plant.mg1.cmd, plant.mg2.cmd
    out["T_engine_Nm"] = plant.engine_torque(t)
    out["T_brake_Nm"] = plant.brake_torque()
    out["b1_pressure_Pa"] = plant.b1_pressure.value
    chg, dis = sim.battery.power_limits_W()
    out.update(soc_pct=sim.battery.soc_pct, u_dc_V=sim.bus.voltage_V,
               P_bus_W=sim.elec.get("P_bus_W", 0.0), i_batt_A=sim.elec.get("i_batt_A", 0.0),
               P_charge_limit_W=chg, P_discharge_limit_W=dis)
    return out
