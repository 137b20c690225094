"""Exudyn's solver driven in chunks that add up to the one-shot run, bit for bit.

A run advanced by ``Simulation.advance_to`` in calls of any size must take the uninterrupted run's
steps and Newton iterations exactly. :class:`ChunkedSolver` owns what that needs: the solver's
life (new -> stepping -> closed), each call's end time on the uninterrupted run's clock, the
modified-Newton Jacobian request flag carried from one call to the next, and the sensor clock.
"""
from __future__ import annotations

import exudyn as exu

from .solver import make_solver, simulation_settings


class ChunkedSolver:
    def __init__(self, sc, mbs, end_time_s: float):
        self.mbs = mbs
        self.ss: exu.SimulationSettings = simulation_settings(sc, end_time_s)
        self.solver = make_solver(sc["solver.integrator"])
        self.h = sc["solver.step_s"]
        self.end_time_s = end_time_s
        self.n_steps = self.ss.timeIntegration.numberOfSteps
        self._h_solver = end_time_s / self.n_steps      # the step as Exudyn computes it
        self.state = "new"                  # -> "stepping" (InitializeSolver done) or "closed"
        self._chunk_end = self._sensor_clock = None
        self._jac_request = None            # modified Newton's update flag at the end of the last call
        self._jac_restore = None            # ... to put back at the first step of the next call

    def start(self) -> bool:
        """Initialise Exudyn's solver if it is new; False if Exudyn refused."""
        if self.state == "new":
            self.state = "stepping"
            return bool(self.solver.InitializeSolver(self.mbs, self.ss))
        return True

    def solve(self, k_done: int, k: int) -> bool:
        """Solve from step k_done to step k (k = n_steps: to the end); Exudyn's success flag."""
        solver, mbs = self.solver, self.mbs
        last = k == self.n_steps
        if self.state == "new" and last:
            # start to end in one call: Exudyn's own loop (SolveSteps called from Python dispatches
            # every step through the Python-overridable solver interface: ~10 % slower on this model)
            self.state = "closed"
            return solver.SolveSystem(mbs, self.ss)
        if not self.start():
            raise RuntimeError("InitializeSolver failed")
        self._set_call_end(k_done, k, last)
        # SolveSteps requests a fresh Newton Jacobian at its start; an uninterrupted run keeps the
        # last one (modified Newton): the first pre-step of this call puts back the request flag
        # the last call ended with, so the chunked run takes the one-shot run's iterations exactly
        self._jac_restore = self._jac_request
        ok = solver.SolveSteps(mbs, self.ss)
        self._jac_request = solver.conv.jacobianUpdateRequested
        return ok

    def on_step(self, t: float) -> None:
        """From the pre-step (t: the end of the step about to be solved): the first step of a call
        gets the Jacobian flag back; before a call's last step, the sensor clock is kept."""
        if self._jac_restore is not None:
            self.solver.conv.jacobianUpdateRequested = self._jac_restore
            self._jac_restore = None
        if self._chunk_end is not None and t + 1.5 * self.h > self._chunk_end:
            self._sensor_clock = self.solver.output.lastSensorsWritten     # before the call's last step

    def steps_at_stop(self) -> int:
        """Steps solved when the run stopped itself inside a call (Exudyn's clock)."""
        return int(round(self.solver.it.currentTime / self.h))

    def finalize(self) -> None:
        if self.state == "stepping":
            self.solver.FinalizeSolver(self.mbs, self.ss)
            self.state = "closed"

    def _set_call_end(self, k_done: int, k: int, last: bool) -> None:
        """End time of the next SolveSteps call, and the sensor clock to resume with."""
        solver = self.solver
        if not last:
            # end the call at the time an uninterrupted run reaches after k steps (its clock is a
            # running sum of the step), so no step is shortened to hit a rounded time
            t_end = solver.it.currentTime
            for _ in range(k - k_done):
                t_end += self._h_solver
            solver.it.endTime = t_end
            self._chunk_end = t_end
        else:
            solver.it.endTime = self.end_time_s
            self._chunk_end = None
        if self._sensor_clock is not None:
            # a new SolveSteps call restarts the sensor clock from its forced write at the end of
            # the last call: put back the clock an uninterrupted run would have
            solver.output.lastSensorsWritten = self._sensor_clock
