"""Run one scenario: build plant, engine, motors and ECU, integrate, collect.

The simulator owns time: the ECU samples every ``control.sample_time_s``
inside Exudyn's pre-step callback; the cylinder engine's gas states advance
every solver step; loads are user functions evaluated by the solver.
"""
from __future__ import annotations

import math
import time
from functools import partial
from dataclasses import dataclass, replace

import exudyn as exu
import numpy as np

from bodies import engine_friction, vehicle
from bodies.battery import Battery
from bodies.dc_bus import DcBus
from bodies.engine_mean import MeanEngine
from bodies.layout import DOFS, INDEX, N_DOF
from bodies.pmsm import PMSM
from controllers.ecu import ECU, EcuConfig, battery_aware_limit
from controllers.ecu_kernel import LIMITED_BY
from controllers.sequencer import EV, STAGE_NAMES

from . import linear, parameters
from .errors import ScenarioError, SimulationError
from .plant import ExudynPlant
from .sample_kernel import LOG_KEYS, MEASURED, SampleChain
from .scenario import SCHEMA, Scenario, condition_point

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
    scenario: Scenario | None = None     # the scenario actually run, when a retry changed its solver
    retry: dict | None = None            # {"after": the first failure, "with": the settings that worked}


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


NEWTON_FAILURE = "solver did not converge"     # how a failed step's SimulationError begins (simulate retries it)
ECU_KEYS = ("stage", "t_mg1_cmd", "t_mg2_cmd", "brake_cmd_Pa", "alpha_e_des", "t_eng_used", "alpha_e_meas")
ELEC_KEYS = ("P_bus_W", "P_mg1_W", "P_mg2_W", "u_dc_V", "i_batt_A", "soc_pct")
_VEL = exu.OutputVariableType.Coordinates_t


def _solver(integrator: str):
    """Exudyn's step-wise solver object for an integrator name."""
    if integrator == "rk44":
        return exu.MainSolverExplicit()
    return exu.MainSolverImplicitSecondOrder()


class Simulation:
    """One run as an object, advanced step-wise:

        sim = Simulation(sc); sim.initialize()
        while not sim.done and sim.time_s < t_end:
            sim.set_ring_demand(...); sim.advance_to(sim.time_s + 0.01); y = sim.outputs()
        raw = sim.finish()

    ``advance_to`` solves Exudyn steps up to a time (a whole multiple of ``solver.step_s``)
    keeping the state (no re-assembly). A run stops by itself ``simulation.after_ignition_s``
    after ignition (then ``done`` is True and further ``advance_to`` calls do nothing) or at
    ``simulation.end_time_s``. ``simulate(sc)`` = initialize + advance_to(end) + finish.

    ``auto_start=False`` keeps the car in EV drive until ``request_engine_start()`` (instead of
    starting the sequence at ``control.release_time_s``); ``stop_after_ignition=False`` runs on
    to ``simulation.end_time_s`` (co-simulation).
    """

    def __init__(self, sc: Scenario, progress=None, full_record: bool = False, auto_start: bool = True,
                 stop_after_ignition: bool = True):
        self.sc = sc
        self.stop_after_ignition = stop_after_ignition
        self.progress = progress
        self.full_record = full_record
        self.auto_start = auto_start
        self.initialized = False
        self.finished = False

    # --- set-up ------------------------------------------------------------------------------
    def initialize(self) -> None:
        """Build plant, engine, motors, battery and ECU, assemble, and initialise the solver."""
        if self.initialized:
            raise RuntimeError("Simulation.initialize() called twice")
        sc = self.sc
        p = self.p = parameters.build(sc)
        self.v0, self.ring_demand = v0, ring_demand = condition_point(sc)
        engine = self.engine = make_engine(sc, p.engine)
        mg1, mg2 = self.motors = make_motors(sc)
        battery = self.battery = make_battery(sc)
        self.bus = DcBus(battery, mg1, mg2)
        brk = p.brake
        self.ign = ign = engine_friction.ignition_speed_rad_s(sc["engine.coolant_temp_C"], p.engine)
        self.ts = sc["control.sample_time_s"]
        h = self.h = sc["solver.step_s"]
        for key in ("control.sample_time_s", "output.sample_time_s"):
            ratio = sc[key] / h
            if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6 * ratio:
                raise ScenarioError(f"{key} = {sc[key]:g} s must be a whole multiple of solver.step_s = {h:g} s")
        cfg = ecu_config(sc, p, ring_demand, ign)
        if not self.auto_start:
            cfg = replace(cfg, release_time_s=math.inf)
        ecu = self.ecu = ECU(cfg, p.lever, lambda w: float(engine.mean_motoring_torque_Nm(w)), mg1, mg2,
                             battery.power_limits_W, partial(battery_aware_limit, i1=p.lever.i1, i2=p.lever.i2,
                                                             rule=sc["battery.limit_rule"]))
        ecu.seq.release_time_s = cfg.release_time_s
        engine.build_maps()              # e.g. motoring + heat-release maps, before the clock starts
        q0, w0, t_mg = initial_state(p, v0, ring_demand)
        ecu.t_cmd = ecu.t_est = t_mg
        plant = self.plant = ExudynPlant(p, engine, mg1.torque_lag_s, mg2.torque_lag_s, q0, w0, t_mg,
                                         brk["apply_pressure_Pa"], fuse_meshes=sc["solver.fuse_meshes"],
                                         engine_coupling=sc["solver.engine_coupling"],
                                         engine_substep_deg=sc["solver.engine_substep_deg"])
        self.sensors = plant.add_sensors(full=self.full_record)
        mbs = plant.mbs
        self.end_cap = sc["simulation.end_time_s"]
        n_end = self.end_cap / h
        if abs(n_end - round(n_end)) > 1e-6 * max(1.0, n_end):
            # not a whole number of steps: end at the last whole step (Exudyn would otherwise
            # stretch every step to end_time / round(n), off the step and the output grid)
            self.end_cap = max(1, math.floor(n_end)) * h
        self.after = sc["simulation.after_ignition_s"]
        self._log_rows = np.zeros((int(self.end_cap / self.ts) + 3, len(LOG_KEYS)))  # the ECU log, a row per sample
        self._log_n = 0
        self.limited: dict[str, int] = {}
        self.engine_info: dict[str, float] = {}
        self.state = {"next": 0.0, "stop": None, "t": 0.0, "last_progress": 0.0}
        self.elec: dict = {}
        self.ecu_out: dict = {}

        self._bind_pre_step()
        mbs.SetPreStepUserFunction(self._pre_step)
        mbs.Assemble()
        self._chain = SampleChain.build(self)       # the compiled per-sample chain (None: the reference)
        self._bind_ecu_sample()
        ss = self.ss = exu.SimulationSettings()
        ti = ss.timeIntegration
        ti.numberOfSteps = int(round(self.end_cap / h))
        ti.endTime = self.end_cap
        ti.verboseMode = 0
        ti.generalizedAlpha.spectralRadius = sc["solver.spectral_radius"]
        ti.generalizedAlpha.computeInitialAccelerations = True
        ti.solverType = SOLVERS[sc["solver.integrator"]]      # what exu.SolveDynamic sets
        if sc["solver.integrator"] == "trapezoidal":
            ti.generalizedAlpha.useNewmark = True
            ti.generalizedAlpha.useIndex2Constraints = True
        ss.solutionSettings.writeSolutionToFile = False
        ss.solutionSettings.sensorsWritePeriod = self.out_dt = sc["output.sample_time_s"]
        newton = ti.newton
        newton.relativeTolerance = sc["solver.newton_relative_tolerance"]
        newton.modifiedNewtonContractivity = sc["solver.newton_contractivity"]
        newton.modifiedNewtonJacUpdatePerStep = sc["solver.newton_jacobian_every_step"]
        newton.maxIterations = int(round(sc["solver.newton_max_iterations"]))
        newton.useModifiedNewton = sc["solver.newton_modified"]
        ss.displayStatistics = False
        ss.displayComputationTime = False
        self.solver = _solver(sc["solver.integrator"])
        self.wall_s = 0.0
        self._steps_done = 0
        self._chunk_end = self._sensor_clock = None
        self._h_solver = self.end_cap / ti.numberOfSteps     # the step as Exudyn computes it
        self._solver_state = "new"          # -> "stepping" (InitializeSolver done) or "closed"
        self._jac_request = None            # modified Newton's update flag at the end of the last call
        self._jac_restore = None            # ... to put back at the first step of the next call
        self.initialized = True

    # --- external inputs ------------------------------------------------------------------------
    def set_ring_demand(self, torque_Nm: float) -> None:
        """Drive torque the ring must deliver [N·m] (> 0 drives the car), from the next ECU sample."""
        self.ecu.cfg = replace(self.ecu.cfg, ring_demand_Nm=float(torque_Nm))

    def request_engine_start(self) -> bool:
        """Start the built-in start sequence (B1 release, cranking, ignition) at the next ECU
        sample; False if it has already begun."""
        seq = self.ecu.seq
        if seq.stage != EV:
            return False
        seq.release_time_s = min(seq.release_time_s, self.state["next"])
        return True

    def set_battery_limits(self, charge_kW: float | None = None, discharge_kW: float | None = None) -> None:
        """Battery power limits [kW, positive magnitudes]; None returns that limit to the
        battery's SOC/temperature map."""
        self.battery.charge_limit_kW = None if charge_kW is None else float(charge_kW)
        self.battery.discharge_limit_kW = None if discharge_kW is None else float(discharge_kW)

    def start_solver(self) -> None:
        """Initialise Exudyn's solver now (the first ``advance_to`` does it otherwise), so that
        ``outputs()`` at the start time shows the initial accelerations (an FMU's t = 0 outputs)."""
        if self._solver_state == "new":
            self._solver_state = "stepping"
            if not self.solver.InitializeSolver(self.plant.mbs, self.ss):
                raise SimulationError("Exudyn's InitializeSolver failed")

    # --- time --------------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        """Simulated time reached (end of the last solved step)."""
        return self._steps_done * self.h

    @property
    def done(self) -> bool:
        """The run has ended by itself (time after ignition elapsed, or end_time_s reached)."""
        return self.state["stop"] == "done" or self._steps_done >= self.ss.timeIntegration.numberOfSteps

    def advance_to(self, t_s: float) -> None:
        """Solve the steps up to time t_s (a whole multiple of solver.step_s, not beyond
        simulation.end_time_s). Raises ScenarioError for a bad time, SimulationError when the
        run fails."""
        if not self.initialized or self.finished:
            raise RuntimeError("advance_to needs an initialized, unfinished Simulation")
        n = t_s / self.h
        k = int(round(n))
        if abs(n - k) > 1e-6 * max(1.0, abs(n)):
            raise ScenarioError(f"advance_to({t_s:g}): not a whole multiple of solver.step_s = {self.h:g} s")
        if k > self.ss.timeIntegration.numberOfSteps:
            raise ScenarioError(f"advance_to({t_s:g}): beyond simulation.end_time_s = {self.end_cap:g} s")
        if k < self._steps_done:
            raise ScenarioError(f"advance_to({t_s:g}): before the present time {self.time_s:g} s")
        if self.done or k == self._steps_done:
            return
        solver, mbs, state = self.solver, self.plant.mbs, self.state
        last = k == self.ss.timeIntegration.numberOfSteps
        wall0 = time.perf_counter()
        ok = True
        chain = self._chain
        if chain is not None:
            chain.pull(self)            # the objects hold the state between calls
        try:
            if self._solver_state == "new" and last:
                # start to end in one call: Exudyn's own loop (SolveSteps called from Python
                # dispatches every step through the Python-overridable solver interface: ~10 %
                # slower on this model)
                self._solver_state = "closed"
                ok = solver.SolveSystem(mbs, self.ss)
            else:
                if self._solver_state == "new":
                    self._solver_state = "stepping"
                    if not solver.InitializeSolver(mbs, self.ss):
                        raise RuntimeError("InitializeSolver failed")
                self._set_call_end(k, last)
                # SolveSteps requests a fresh Newton Jacobian at its start; an uninterrupted run
                # keeps the last one (modified Newton): the first pre-step of this call puts
                # back the request flag the last call ended with, so the chunked run takes the
                # one-shot run's iterations exactly (bit-identical, any chunk size)
                self._jac_restore = self._jac_request
                ok = solver.SolveSteps(mbs, self.ss)
                self._jac_request = solver.conv.jacobianUpdateRequested
        except Exception as exc:  # Exudyn raises on Newton failure; user-function errors land here too
            self._fail(f"solver failed at t = {state['t']:.4f} s: {' '.join(str(exc).split())[:300]}")
        finally:
            self.wall_s += time.perf_counter() - wall0
            if chain is not None:
                self._push_chain()
        stop = state["stop"]
        if stop not in (None, "done"):
            self._fail(stop)
        if not ok and stop is None:
            self._fail(f"{NEWTON_FAILURE} at t = {state['t']:.4f} s")
        self._steps_done = int(round(solver.it.currentTime / self.h)) if stop == "done" else k

    def _set_call_end(self, k: int, last: bool) -> None:
        """End time of the next SolveSteps call, and the sensor clock to resume with."""
        solver = self.solver
        if not last:
            # end the call at the time an uninterrupted run reaches after k steps (its clock is a
            # running sum of the step), so no step is shortened to hit a rounded time
            t_end = solver.it.currentTime
            for _ in range(k - self._steps_done):
                t_end += self._h_solver
            solver.it.endTime = t_end
            self._chunk_end = t_end
        else:
            solver.it.endTime = self.end_cap
            self._chunk_end = None
        if self._sensor_clock is not None:
            # a new SolveSteps call restarts the sensor clock from its forced write at the end of
            # the last call: put back the clock an uninterrupted run would have
            solver.output.lastSensorsWritten = self._sensor_clock

    def _fail(self, message: str):
        self._release()
        self.finished = True
        raise SimulationError(message)

    # --- one solver step ------------------------------------------------------------------------
    def _bind_pre_step(self) -> None:
        plant = self.plant
        self._b1_pressure = plant.b1_pressure
        self._update_brake = plant.update_brake
        self._get_node = plant.mbs.GetNodeOutput
        self._n_engine = plant.nodes[INDEX["engine"]]
        self._update_engine_load = plant.engine_load_updater()
        # the mean engine coupled implicitly has nothing per step (its torque is the solver's)
        self._pre_step = self._guarded_pre_step if self._update_engine_load is not None else self._pre_step_plain
        self._measured = tuple((name, plant.nodes[INDEX[name]]) for name in MEASURED)

    def _bind_ecu_sample(self) -> None:
        """The ECU sample the pre-step calls: the compiled chain, or the Python reference."""
        plant = self.plant
        if self._chain is None:
            self._ecu_sample = self._ecu_sample_reference
            return
        self._ecu_sample = self._ecu_sample_compiled
        self._get_velocities = plant.mbs.systemData.GetODE2Coordinates_t
        self._brake_force = partial(plant.mbs.GetObjectOutput, plant.b1, exu.OutputVariableType.Force)
        self._var_set = exu.symbolic.variables.Set
        self._road_name = plant.road_const.name
        self._lag_names = tuple(mg.prefix + k for mg in (plant.mg1, plant.mg2) for k in ("cmd", "Tk", "tk"))

    def _ecu_sample_compiled(self, t):
        """One ECU sample through twin.sample_kernel: the same operations as
        _ecu_sample_reference (bit-identical), Python only for the Exudyn calls and bookkeeping."""
        chain, row = self._chain, self._log_n
        v = self._get_velocities()
        if row >= len(self._log_rows):
            self._grow_log()
        th = chain.tanh_input(v[chain.i_engine]) if chain.need_tanh else 0.0
        code, road, c1, c2, brake, fire, why, done, a1, a2 = chain.sample(
            t, v, self._b1_pressure.value, -self._brake_force(), th, chain.S, chain.P, self._log_rows, row)
        if code:                        # a component would raise, or a speed is off: the reference's way
            return self._ecu_sample_fallback(t)
        state = self.state
        state["next"] += self.ts
        self._log_n = row + 1
        var_set, (n1, n2, n3, n4, n5, n6) = self._var_set, self._lag_names
        var_set(self._road_name, road)      # aero + rolling: changes < 0.1 % per ms, refreshed at 1 kHz
        var_set(n1, c1)
        var_set(n2, a1)
        var_set(n3, t)
        var_set(n4, c2)
        var_set(n5, a2)
        var_set(n6, t)
        self._b1_pressure.cmd = brake
        if fire and not self.engine.fired:
            self._fire_engine(t)
        if why:
            name = LIMITED_BY[why]
            self.limited[name] = self.limited.get(name, 0) + 1
        if self.progress is not None and t - state["last_progress"] >= 0.05:
            state["last_progress"] = t
            self.progress(t, self.end_cap)
        if done:
            state["stop"] = "done"
            return False
        return True

    def _fire_engine(self, t):
        """Ignition at the ECU sample t (the mean engine's lag starts at t; the crank-angle
        engine fires from each cylinder's next start of combustion)."""
        engine = self.engine
        diag = engine.diagnostics()
        if diag is not None:
            self.engine_info["peak_cylinder_pressure_cranking_MPa"] = diag["peak_pressure_max_Pa"] / 1e6
        engine.fire(self.sc["engine.ecvt_torque_Nm"], t)

    def _ecu_sample_fallback(self, t):
        """A sample the compiled chain does not finish: the objects take its state, the reference
        runs the sample (and raises or stops as it does), the chain takes the state back."""
        self._push_chain()
        try:
            return self._ecu_sample_reference(t)
        finally:
            self._chain.pull(self)

    def _push_chain(self) -> None:
        """The objects from the compiled chain's state, and the last sample's bus/ECU values."""
        self._chain.push(self)
        if self._log_n:
            last = dict(zip(LOG_KEYS, self._log_rows[self._log_n - 1].tolist()))
            self.elec = {k: last[k] for k in ELEC_KEYS}
            self.ecu_out = {k: last[k] for k in ECU_KEYS}
            self.ecu_out.update(stage=int(last["stage"]), fire=self.ecu.fired, limited_by=self.ecu.limited_by)

    def _log_append(self, values) -> None:
        if self._log_n >= len(self._log_rows):
            self._grow_log()
        self._log_rows[self._log_n] = values
        self._log_n += 1

    def _grow_log(self) -> None:
        self._log_rows = np.concatenate([self._log_rows, np.zeros_like(self._log_rows)])

    def _ecu_sample_reference(self, t):
        """One ECU sample through the Python classes (the reference of the compiled chain)."""
        state, plant, ts, engine = self.state, self.plant, self.ts, self.engine
        state["next"] += ts
        plant.update_road_load()     # aero + rolling: changes < 0.1 % per ms, refreshed at 1 kHz
        get_node = self._get_node
        w = {name: get_node(n, _VEL) for name, n in self._measured}
        for name, val in w.items():
            if not math.isfinite(val):
                state["stop"] = f"state went non-finite at t = {t:.4f} s ({name} speed = {val})"
                return False
        if abs(w["engine"]) > 1e4 or abs(w["mg1"]) > 2e3 or abs(w["mg2"]) > 2e3:
            state["stop"] = (f"run diverged at t = {t:.4f} s (engine {w['engine']:.3g}, "
                             f"MG1 {w['mg1']:.3g}, MG2 {w['mg2']:.3g} rad/s)")
            return False
        try:
            elec = self.bus.sample(ts, plant.mg1.value(t), w["mg1"], plant.mg2.value(t), w["mg2"])
        except ValueError as exc:       # battery driven outside its physics (SOC, max power)
            state["stop"] = f"electrical system failed at t = {t:.4f} s: {exc}"
            return False
        chg_lim, dis_lim = self.battery.power_limits_W()
        ecu = self.ecu
        out = ecu.sample(t, w["engine"], w["mg1"], w["mg2"], w["vehicle"] / self.p.i0,
                         plant.b1_pressure.value, self.bus.voltage_V, elec["P_bus_W"])
        plant.mg1.command(t, out["t_mg1_cmd"])
        plant.mg2.command(t, out["t_mg2_cmd"])
        plant.b1_pressure.cmd = out["brake_cmd_Pa"]
        if out["fire"] and not engine.fired:
            self._fire_engine(t)
        if out["limited_by"]:
            self.limited[out["limited_by"]] = self.limited.get(out["limited_by"], 0) + 1
        row = {k: out[k] for k in ECU_KEYS}
        row.update(elec, t=t, b1_pressure_Pa=plant.b1_pressure.value, t_brake=plant.brake_torque(),
                   P_charge_limit_W=-chg_lim, P_discharge_limit_W=dis_lim)
        self._log_append([row[k] for k in LOG_KEYS])
        self.elec, self.ecu_out = elec, out
        if self.progress is not None and t - state["last_progress"] >= 0.05:
            state["last_progress"] = t
            self.progress(t, self.end_cap)
        t_fire = ecu.t_fire_s
        if t_fire is not None and self.stop_after_ignition and t >= t_fire + self.after:
            state["stop"] = "done"
            return False
        return True

    def _guarded_pre_step(self, mbs_, t):
        """The pre-step (every solver step), guarded: a component model refusing its inputs stops
        the run cleanly. Exudyn calls it with the time t at the END of the step it is about to
        solve, the state still at its start t0 = t - h: the ECU samples that state at t0 (its
        commands act from t0), the brake pressure is advanced to t (both in _pre_step_plain) and
        the engine's torque is set for the step [t0, t] (the solver evaluates loads at t). Hot
        path: bound methods, node index and objects looked up once in _bind_pre_step; the same
        operations as plant.update_brake, plant.speed and plant.update_engine_load."""
        if not self._pre_step_plain(mbs_, t):
            return False
        try:
            w_e = self._get_node(self._n_engine, _VEL)
            if not abs(w_e) < 1e4:         # also catches NaN: stop before the engine model sees it
                self.state["stop"] = f"run diverged at t = {t:.4f} s (engine speed {w_e:.3g} rad/s)"
                return False
            h = self.h
            self._update_engine_load(t - h, h, w_e)
            return True
        except Exception as exc:        # a component model refused its inputs: stop cleanly
            self.state["stop"] = f"run failed at t = {t:.4f} s: {type(exc).__name__}: {exc}"
            return False

    def _pre_step_plain(self, mbs_, t):
        """The pre-step without an engine step (the mean engine coupled implicitly: its torque, as
        the road load, is a symbolic force the solver evaluates): the ECU sample when due and the
        brake pressure; the crank-angle engine's _guarded_pre_step adds its engine step (and a
        per-step crank-speed check; here the ECU sample checks every measured speed)."""
        try:
            state = self.state
            if t - state["t"] < 0.999 * self.h:
                # Exudyn's adaptive step cut a step (its Newton solve failed) and retries it: the
                # ECU clock, the engine step and the output grid assume the fixed step, so stop
                t0 = state["t"] - self.h
                state["stop"] = (f"{NEWTON_FAILURE} in the step from t = {t0:.4f} s (Newton failed; "
                                 f"the solver cut the step to {t - t0:.3g} s, which the fixed-step model "
                                 f"cannot follow): try a smaller solver.step_s")
                return False
            state["t"] = t
            if self._jac_restore is not None:
                self.solver.conv.jacobianUpdateRequested = self._jac_restore
                self._jac_restore = None
            if self._chunk_end is not None and t + 1.5 * self.h > self._chunk_end:
                self._sensor_clock = self.solver.output.lastSensorsWritten     # before the call's last step
            t0 = t - self.h
            if t0 + 0.5 * self.h >= state["next"]:      # this ECU sample (half a step of slack)
                if not self._ecu_sample(t0):
                    return False
            bp = self._b1_pressure
            if abs(bp.value - bp.cmd) < 1.0:       # settled: HydraulicPressure.advance only keeps the time
                bp.t = t
            else:
                self._update_brake(t)
            return True
        except Exception as exc:        # a component model refused its inputs: stop cleanly
            self.state["stop"] = f"run failed at t = {t:.4f} s: {type(exc).__name__}: {exc}"
            return False

    # --- reading -------------------------------------------------------------------------------
    def outputs(self) -> dict:
        """The present values: time, stage, speeds [rad/s] of every DOF, the vehicle's
        acceleration [m/s²], motor commands and actual torques, engine and brake torques [N·m],
        battery and bus values of the last ECU sample."""
        plant, mbs, t = self.plant, self.plant.mbs, self.time_s
        out = {"t_s": t, "stage": self.ecu.seq.stage, "stage_name": STAGE_NAMES[self.ecu.seq.stage],
               "fired": self.ecu.fired, "done": self.done}
        for name in DOFS:
            out[f"w_{name}_rad_s"] = plant.speed(name)
        a_v = mbs.GetNodeOutput(plant.nodes[INDEX["vehicle"]], exu.OutputVariableType.Coordinates_tt)
        out["a_vehicle_m_s2"] = a_v * self.p.vehicle["wheel_radius_m"] / self.p.i0
        out["v_vehicle_m_s"] = out["w_vehicle_rad_s"] * self.p.vehicle["wheel_radius_m"] / self.p.i0
        out["T_mg1_Nm"], out["T_mg2_Nm"] = plant.mg1.value(t), plant.mg2.value(t)
        out["T_mg1_cmd_Nm"], out["T_mg2_cmd_Nm"] = plant.mg1.cmd, plant.mg2.cmd
        out["T_engine_Nm"] = plant.engine_torque(t)
        out["T_brake_Nm"] = plant.brake_torque()
        out["b1_pressure_Pa"] = plant.b1_pressure.value
        chg, dis = self.battery.power_limits_W()
        out.update(soc_pct=self.battery.soc_pct, u_dc_V=self.bus.voltage_V,
                   P_bus_W=self.elec.get("P_bus_W", 0.0), i_batt_A=self.elec.get("i_batt_A", 0.0),
                   P_charge_limit_W=chg, P_discharge_limit_W=dis)
        return out

    # --- the end ------------------------------------------------------------------------------
    def finish(self) -> RawRun:
        """Close the solver and collect the run (the RawRun that ``simulate`` returns)."""
        if not self.initialized or self.finished:
            raise RuntimeError("finish needs an initialized, unfinished Simulation")
        self.finished = True
        try:
            return self._collect()
        finally:
            self._release()

    def close(self) -> None:
        """Abandon the run without collecting it and free its Exudyn system (a Simulation that
        is neither finished nor closed stays in memory: its system holds user functions that
        refer back to it). Also what ``with Simulation(sc) as sim:`` does on leaving."""
        if not self.finished:
            self.finished = True
            self._release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def _collect(self) -> RawRun:
        sc, mbs, ecu, engine, battery, bus = self.sc, self.plant.mbs, self.ecu, self.engine, self.battery, self.bus
        if self._solver_state == "stepping":
            self.solver.FinalizeSolver(mbs, self.ss)
            self._solver_state = "closed"
        series, t_s = {}, None
        keep = None
        for name, sn in self.sensors.items():
            d = mbs.GetSensorStoredData(sn)
            if keep is None:
                keep = _one_run_rows(d[:, 0], self.out_dt)
                t_s = d[keep, 0]
            series[name] = d[keep, 1]
        corr = series.pop("f_engine_correction", None)
        if corr is not None:            # the implicit part of the engine torque (its item's force is -T)
            series["T_engine"] = series["T_engine"] - corr
        series = {"t": t_s, **series}
        if not all(np.all(np.isfinite(v)) for v in series.values()):
            raise SimulationError("non-finite values in the recorded time series")
        n = self._log_n
        ecu_log = {k: self._log_rows[:n, j].copy() for j, k in enumerate(LOG_KEYS)}
        ign = self.ign
        if ecu.t_fire_s is None:
            status = "not_started"
            message = (f"engine did not reach the ignition speed {ign / RPM:.0f} rpm within "
                       f"simulation.end_time_s = {self.end_cap:g} s")
        else:
            status, message = "ok", ""
        ignored = list(engine.ignored_keys)
        diag = engine.diagnostics()
        if diag is not None:
            self.engine_info["peak_cylinder_pressure_MPa"] = diag["peak_pressure_max_Pa"] / 1e6
        return RawRun(series=series, ecu_log=ecu_log, stage_start_s=dict(ecu.seq.stage_start_s),
                      status=status, message=message, sim_time_s=float(series["t"][-1]), wall_s=self.wall_s,
                      ignored_keys=ignored,
                      electrical={"battery_chemical_J": battery.energy_chemical_J, "battery_loss_J": battery.loss_J,
                                  "battery_terminal_J": battery.energy_terminal_J, "charge_C": battery.charge_C,
                                  "motor_work_J": bus.work_mech_J, "motor_loss_J": bus.loss_motors_J,
                                  "soc_end_pct": battery.soc_pct, "capacity_Ah": battery.capacity_Ah},
                      engine=self.engine_info,
                      models={"engine": sc["engine.model"], "motors": "pmsm", "battery": "internal resistance",
                              "ignition_speed_rpm": ign / RPM, "ring_demand_Nm": self.ring_demand,
                              "vehicle_speed_m_s": self.v0, "limited_samples": self.limited})

    def _release(self) -> None:
        """Free the Exudyn system: the pre-step and load user functions refer back to this object
        (a reference cycle through C++ that Python's garbage collector cannot see)."""
        plant = getattr(self, "plant", None)
        if plant is not None:
            plant.release()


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


def retry_settings(sc: Scenario) -> list[dict]:
    """The solver settings a start whose Newton solve failed is run again with, in order: full
    Newton (a fresh Jacobian every iteration: modified Newton's kept Jacobian can fail at the B1
    release's stick-slip switch), then full Newton at half the step -- unless half the step falls
    below the scenario's smallest allowed ``solver.step_s``."""
    fixes = [{"solver.newton_modified": False}]
    half = sc["solver.step_s"] / 2
    if half >= SCHEMA["solver.step_s"].lo:
        fixes.append({"solver.newton_modified": False, "solver.step_s": half})
    return fixes


def _simulate_once(sc: Scenario, progress, full_record: bool) -> RawRun:
    sim = Simulation(sc, progress=progress, full_record=full_record)
    sim.initialize()
    sim.advance_to(sim.ss.timeIntegration.numberOfSteps * sim.h)
    return sim.finish()


def simulate(sc: Scenario, progress=None, full_record: bool = False) -> RawRun:
    """One run start to end: Simulation(sc).initialize(), advance_to(end), finish(). If a step's
    Newton solve fails and ``solver.retry`` is on, the start is run again with the settings of
    :func:`retry_settings`; the RawRun then carries the scenario that ran and what it needed."""
    try:
        return _simulate_once(sc, progress, full_record)
    except SimulationError as exc:
        if not (sc["solver.retry"] and str(exc).startswith(NEWTON_FAILURE)):
            raise
        first = str(exc)
    fixes = retry_settings(sc)
    for fix in fixes:
        sc_fix = sc.with_overrides(fix)
        try:
            raw = _simulate_once(sc_fix, progress, full_record)
        except SimulationError as exc:
            if not str(exc).startswith(NEWTON_FAILURE):
                raise
            continue
        raw.scenario, raw.retry = sc_fix, {"after": first, "with": fix}
        return raw
    tried = " and with ".join(("full Newton" if "solver.step_s" not in fix else f"h = {fix['solver.step_s']:g} s")
                         for fix in fixes)
    raise SimulationError(f"{first}; the retries with {tried} failed too")
