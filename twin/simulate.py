"""Run one scenario: the driver of a run (wiring, time, inputs and outputs, lifecycle).

The simulator owns time: Exudyn's pre-step callback samples the ECU every ``control.sample_time_s``
(twin/sampler.py: one call of twin.sample_kernel, compiled or interpreted), advances the brake pressure and, for the crank-angle
engine, the gas states every solver step; loads are user functions evaluated by the solver. The
parts it drives: the components (twin/assembly.py), the plant (twin/plant.py), the solver settings
and retry policy (twin/solver.py), the record (twin/recorder.py).
"""
from __future__ import annotations

import time

import exudyn as exu

from bodies.layout import INDEX
from controllers.sequencer import EV

from . import checkpoint
from .assembly import build_components, end_time_on_grid
from .errors import ScenarioError, SimulationError
from .plant import ExudynPlant
from .recorder import EcuLog, RawRun, collect_series, outputs, raw_run
from .sample_kernel import MEASURED, divergence_message
from .sampler import make_sampler
from .scenario import Scenario
from .solver import NEWTON_FAILURE, with_retry
from .stepping import ChunkedSolver

__all__ = ["RawRun", "Simulation", "simulate"]
_VEL = exu.OutputVariableType.Coordinates_t
_ENGINE_BOUND = MEASURED["engine"]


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
        c = build_components(sc, self.auto_start)
        self.p, self.engine, self.motors, self.ecu = c.p, c.engine, c.motors, c.ecu
        p, engine, (mg1, mg2) = c.p, c.engine, c.motors
        self.battery, self.bus, self.ign, self.v0, self.ring_demand = c.battery, c.bus, c.ign, c.v0, c.ring_demand
        self.ts, self.h = sc["control.sample_time_s"], sc["solver.step_s"]
        q0, w0, t_mg = c.q0, c.w0, c.t_mg
        plant = self.plant = ExudynPlant(p, engine, mg1.torque_lag_s, mg2.torque_lag_s, q0, w0, t_mg,
                                         p.brake["apply_pressure_Pa"], fuse_meshes=sc["solver.fuse_meshes"],
                                         engine_coupling=sc["solver.engine_coupling"],
                                         engine_substep_deg=sc["solver.engine_substep_deg"])
        self.sensors = plant.add_sensors(full=self.full_record)
        self.end_cap = end_time_on_grid(sc)
        self.after = sc["simulation.after_ignition_s"]
        self.log = EcuLog(int(self.end_cap / self.ts) + 3)      # a row per ECU sample
        self.limited: dict[str, int] = {}
        self.engine_info: dict[str, float] = {}
        self.state = {"next": 0.0, "stop": None, "t": 0.0, "last_progress": 0.0}
        self.elec: dict = {}
        self.ecu_out: dict = {}

        self._bind_pre_step()
        plant.mbs.SetPreStepUserFunction(self._pre_step)
        plant.mbs.Assemble()
        self.sampler = make_sampler(self)          # the per-sample chain
        self._ecu_sample = self.sampler.sample
        self.stepper = ChunkedSolver(sc, plant.mbs, self.end_cap)
        self._on_step = self.stepper.on_step        # the pre-step's hook (bound before any step)
        self.ss = self.stepper.ss
        self.out_dt = sc["output.sample_time_s"]
        self.wall_s = 0.0
        self._steps_done = 0
        self.inputs: list = []              # (step, input, arguments): what a checkpoint replays
        self.initialized = True

    # --- external inputs ------------------------------------------------------------------------
    def set_ring_demand(self, torque_Nm: float) -> None:
        """Drive torque the ring must deliver [N·m] (> 0 drives the car), from the next ECU sample."""
        self.ecu.ring_demand_Nm = float(torque_Nm)
        self.inputs.append((self._steps_done, "set_ring_demand", (float(torque_Nm),)))

    def request_engine_start(self) -> bool:
        """Start the built-in start sequence (B1 release, cranking, ignition) at the next ECU
        sample; False if it has already begun."""
        ecu = self.ecu
        if ecu.stage != EV:
            return False
        ecu.release_time_s = min(ecu.release_time_s, self.state["next"])
        self.inputs.append((self._steps_done, "request_engine_start", ()))
        return True

    def set_battery_limits(self, charge_kW: float | None = None, discharge_kW: float | None = None) -> None:
        """Battery power limits [kW, positive magnitudes]; None returns that limit to the
        battery's SOC/temperature map."""
        self.battery.charge_limit_kW = None if charge_kW is None else float(charge_kW)
        self.battery.discharge_limit_kW = None if discharge_kW is None else float(discharge_kW)
        self.inputs.append((self._steps_done, "set_battery_limits", (self.battery.charge_limit_kW,
                                                                     self.battery.discharge_limit_kW)))

    def start_solver(self) -> None:
        """Initialise Exudyn's solver now (the first ``advance_to`` does it otherwise), so that
        ``outputs()`` at the start time shows the initial accelerations (an FMU's t = 0 outputs)."""
        if not self.stepper.start():
            raise SimulationError("Exudyn's InitializeSolver failed")
        self.inputs.append((self._steps_done, "start_solver", ()))

    # --- checkpoints (twin/checkpoint.py) ----------------------------------------------------
    def checkpoint(self):
        """Everything that determines the run's future, at the present step (a Checkpoint)."""
        return checkpoint.take(self)

    def restore(self, cp) -> None:
        """Put the run back to a checkpoint of the same scenario (taken on this or another run)."""
        checkpoint.restore(self, cp)

    # --- time --------------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        """Simulated time reached (end of the last solved step)."""
        return self._steps_done * self.h

    @property
    def done(self) -> bool:
        """The run has ended by itself (time after ignition elapsed, or end_time_s reached)."""
        return self.state["stop"] == "done" or self._steps_done >= self.stepper.n_steps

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
        if k > self.stepper.n_steps:
            raise ScenarioError(f"advance_to({t_s:g}): beyond simulation.end_time_s = {self.end_cap:g} s")
        if k < self._steps_done:
            raise ScenarioError(f"advance_to({t_s:g}): before the present time {self.time_s:g} s")
        if self.done or k == self._steps_done:
            return
        state = self.state
        wall0 = time.perf_counter()
        ok = True
        self.sampler.pull()             # the motors' lag objects hold their state between calls
        try:
            ok = self.stepper.solve(self._steps_done, k)
        except Exception as exc:  # Exudyn raises on Newton failure; user-function errors land here too
            self._fail(f"solver failed at t = {state['t']:.4f} s: {' '.join(str(exc).split())[:300]}")
        finally:
            self.wall_s += time.perf_counter() - wall0
            self.sampler.push()
        stop = state["stop"]
        if stop not in (None, "done"):
            self._fail(stop)
        if not ok and stop is None:
            self._fail(f"{NEWTON_FAILURE} at t = {state['t']:.4f} s")
        self._steps_done = self.stepper.steps_at_stop() if stop == "done" else k

    def _fail(self, message: str):
        self._release()
        self.finished = True
        raise SimulationError(message)

    # --- one solver step ------------------------------------------------------------------------
    def _bind_pre_step(self) -> None:
        plant = self.plant
        self._advance_brake, self._push_brake = plant.b1_pressure.advance, plant.push_brake
        self._get_node = plant.mbs.GetNodeOutput
        self._n_engine = plant.nodes[INDEX["engine"]]
        self._update_engine_load = plant.engine_load_updater()
        # the mean engine coupled implicitly has nothing per step (its torque is the solver's)
        self._pre_step = self._guarded_pre_step if self._update_engine_load is not None else self._pre_step_plain

    def fire_engine(self, t: float) -> None:
        """Ignition at the ECU sample t (the mean engine's lag starts at t; the crank-angle
        engine fires from each cylinder's next start of combustion)."""
        engine = self.engine
        diag = engine.diagnostics()
        if diag is not None:
            self.engine_info["peak_cylinder_pressure_cranking_MPa"] = diag["peak_pressure_max_Pa"] / 1e6
        engine.fire(self.sc["engine.ecvt_torque_Nm"], t)

    def report_progress(self, t: float) -> None:
        state = self.state
        if self.progress is not None and t - state["last_progress"] >= 0.05:
            state["last_progress"] = t
            self.progress(t, self.end_cap)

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
            if not abs(w_e) < _ENGINE_BOUND:     # the sample's rule (NaN too): stop before the engine model sees it
                self.state["stop"] = divergence_message(t, "engine", w_e)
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
            self._on_step(t)
            t0 = t - self.h
            if t0 + 0.5 * self.h >= state["next"]:      # this ECU sample (half a step of slack)
                if not self._ecu_sample(t0):
                    return False
            if self._advance_brake(t):          # bodies.brake.HydraulicPressure: held once settled
                self._push_brake()
            return True
        except Exception as exc:        # a component model refused its inputs: stop cleanly
            self.state["stop"] = f"run failed at t = {t:.4f} s: {type(exc).__name__}: {exc}"
            return False

    # --- reading -------------------------------------------------------------------------------
    def outputs(self) -> dict:
        """The present values (twin.recorder.outputs): time, stage, speeds, torques, battery."""
        return outputs(self)

    # --- the end ------------------------------------------------------------------------------
    def finish(self) -> RawRun:
        """Close the solver and collect the run (the RawRun that ``simulate`` returns)."""
        if not self.initialized or self.finished:
            raise RuntimeError("finish needs an initialized, unfinished Simulation")
        self.finished = True
        try:
            self.stepper.finalize()
            return raw_run(self, collect_series(self.plant.mbs, self.sensors, self.out_dt))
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

    def _release(self) -> None:
        """Free the Exudyn system: the pre-step and load user functions refer back to this object
        (a reference cycle through C++ that Python's garbage collector cannot see)."""
        plant = getattr(self, "plant", None)
        if plant is not None:
            plant.release()



def _simulate_once(sc: Scenario, progress, full_record: bool) -> RawRun:
    sim = Simulation(sc, progress=progress, full_record=full_record)
    sim.initialize()
    sim.advance_to(sim.stepper.n_steps * sim.h)
    return sim.finish()


def simulate(sc: Scenario, progress=None, full_record: bool = False) -> RawRun:
    """One run start to end: Simulation(sc).initialize(), advance_to(end), finish(); a start whose
    Newton solve fails is run again as twin.solver.with_retry says (``solver.retry``)."""
    return with_retry(sc, lambda s: _simulate_once(s, progress, full_record))
