"""The scenario's [solver] section applied to Exudyn, and the retry policy of a failed start.

:func:`simulation_settings` is the one place that turns ``solver.*``, ``output.sample_time_s``
and the end time into Exudyn's SimulationSettings; :func:`retry_settings` says what a start whose
Newton solve failed is run again with (``solver.retry``; the loop is twin.simulate.simulate).
"""
from __future__ import annotations

import exudyn as exu

from .scenario import SCHEMA, Scenario

SOLVERS = {
    "generalized_alpha": exu.DynamicSolverType.GeneralizedAlpha,
    "trapezoidal": exu.DynamicSolverType.TrapezoidalIndex2,
    "rk44": exu.DynamicSolverType.RK44,
}
NEWTON_FAILURE = "solver did not converge"     # how a failed step's SimulationError begins (simulate retries it)


def make_solver(integrator: str):
    """Exudyn's step-wise solver object for an integrator name."""
    if integrator == "rk44":
        return exu.MainSolverExplicit()
    return exu.MainSolverImplicitSecondOrder()


def simulation_settings(sc: Scenario, end_time_s: float) -> exu.SimulationSettings:
    """Exudyn's settings of a run to ``end_time_s`` (on the step grid) at the scenario's solver keys."""
    h = sc["solver.step_s"]
    ss = exu.SimulationSettings()
    ti = ss.timeIntegration
    ti.numberOfSteps = int(round(end_time_s / h))
    ti.endTime = end_time_s
    ti.verboseMode = 0
    ti.generalizedAlpha.spectralRadius = sc["solver.spectral_radius"]
    ti.generalizedAlpha.computeInitialAccelerations = True
    ti.solverType = SOLVERS[sc["solver.integrator"]]      # what exu.SolveDynamic sets
    if sc["solver.integrator"] == "trapezoidal":
        ti.generalizedAlpha.useNewmark = True
        ti.generalizedAlpha.useIndex2Constraints = True
    ss.solutionSettings.writeSolutionToFile = False
    ss.solutionSettings.sensorsWritePeriod = sc["output.sample_time_s"]
    newton = ti.newton
    newton.relativeTolerance = sc["solver.newton_relative_tolerance"]
    newton.modifiedNewtonContractivity = sc["solver.newton_contractivity"]
    newton.modifiedNewtonJacUpdatePerStep = sc["solver.newton_jacobian_every_step"]
    newton.maxIterations = int(round(sc["solver.newton_max_iterations"]))
    newton.useModifiedNewton = sc["solver.newton_modified"]
    ss.displayStatistics = False
    ss.displayComputationTime = False
    return ss


def retry_settings(sc: Scenario) -> list[dict]:
    """The solver settings a start whose Newton solve failed is run again with, in order: full
    Newton (a fresh Jacobian every iteration: modified Newton's kept Jacobian can fail at the B1
    release's stick-slip switch), then half the step, then full Newton at half the step, then a
    quarter of the step -- each only while the step stays at or above the scenario's smallest
    allowed ``solver.step_s`` --, and last ten times the Newton tolerance at the scenario's step.
    Measured on the shipped sensitivity design (41,792 runs): 58 starts need full Newton, 40 half
    the step, 10 full Newton at half the step, 5 a quarter of the step and 2 the looser tolerance
    (tests/system/test_stepper.py holds one that needs half the step, one a quarter and one the
    tolerance); at a hard release modified
    Newton at half the step can converge where full Newton fails at both steps. The looser
    tolerance is for a crank stalled for seconds (a cold, full pack that accepts almost no charge):
    nearly static, each step's residual starts so small that a relative cut of 1e-6 lies below
    round-off, at every step size."""
    fixes = [{"solver.newton_modified": False}]
    half = sc["solver.step_s"] / 2
    if half >= SCHEMA["solver.step_s"].lo:
        fixes += [{"solver.step_s": half}, {"solver.newton_modified": False, "solver.step_s": half}]
    if half / 2 >= SCHEMA["solver.step_s"].lo:
        fixes.append({"solver.step_s": half / 2})
    loose = float(f"{10.0 * sc['solver.newton_relative_tolerance']:.12g}")
    if loose <= SCHEMA["solver.newton_relative_tolerance"].hi:
        fixes.append({"solver.newton_relative_tolerance": loose})
    return fixes


def with_retry(sc: Scenario, run_once):
    """``run_once(sc)`` (a RawRun); if a step's Newton solve fails and ``solver.retry`` is on, again
    with each of :func:`retry_settings` in turn: the RawRun then carries the scenario that ran and
    what it needed (``scenario``, ``retry``)."""
    from .errors import SimulationError
    try:
        return run_once(sc)
    except SimulationError as exc:
        if not (sc["solver.retry"] and str(exc).startswith(NEWTON_FAILURE)):
            raise
        first = str(exc)
    fixes = retry_settings(sc)
    for fix in fixes:
        sc_fix = sc.with_overrides(fix)
        try:
            raw = run_once(sc_fix)
        except SimulationError as exc:
            if not str(exc).startswith(NEWTON_FAILURE):
                raise
            continue
        raw.scenario, raw.retry = sc_fix, {"after": first, "with": fix}
        return raw
    def said(fix):
        h = f"h = {fix['solver.step_s']:g} s" if "solver.step_s" in fix else ""
        tol = f"a Newton tolerance of {fix['solver.newton_relative_tolerance']:g}" \
            if "solver.newton_relative_tolerance" in fix else ""
        return " at ".join(x for x in ("full Newton" if "solver.newton_modified" in fix else "", h, tol) if x)
    tried = ", ".join(said(f) for f in fixes[:-1]) + (" and " if len(fixes) > 1 else "") + said(fixes[-1])
    raise SimulationError(f"{first}; the retries with {tried} failed too")
