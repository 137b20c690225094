"""The scenario schema: every key a scenario may set, with its default, type, range and unit.

This is the public interface of scripts and studies (docs/run.md lists the keys); twin.scenario
validates against it and re-exports ``SCHEMA``, ``Field`` and ``OPTIONAL``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any


class _Optional:
    """The default of a key that may be absent ("none"); compared by identity, and pickled as this
    module's OPTIONAL, so a Scenario sent to a worker process keeps its absent keys."""
    __reduce__ = __repr__ = lambda self: "OPTIONAL"


OPTIONAL = _Optional()


@dataclass(frozen=True)
class Field:
    default: Any
    kind: type
    lo: float | None = None
    hi: float | None = None
    choices: tuple | None = None
    unit: str = ""
    doc: str = ""
    lo_open: bool = False


F = Field
SCHEMA: dict[str, Field] = {
    "engine.model": F("cylinder", str, choices=("mean", "cylinder"), doc="engine model fidelity"),
    "engine.coolant_temp_C": F(25.0, float, -40, 130, unit="°C"),
    "engine.ert_ratio": F(1.0, float, 0.0, 3.0, doc="scale of the engine ripple torque"),
    "engine.initial_crank_angle_deg": F(95.0, float, 0.0, 720.0, unit="deg",
                                        doc="cylinder 1's crank position at rest from BDC at the start of its compression "
                                            "stroke, over the 4-stroke cycle (0-180 compression ... 540-720 intake)"),
    "engine.manifold_pressure_kPa": F(101.0, float, 10.0, 250.0, unit="kPa"),
    "engine.ivc_deg": F(50.0, float, 0.0, 180.0, unit="deg", doc="intake valve closing after BDC"),
    "engine.ecvt_torque_Nm": F(40.0, float, 0.0, 145.0, unit="N·m",
                               doc="engine torque demanded after ignition"),
    "control.compensation": F(False, bool, doc="torque-compensation control instead of the map"),
    "control.scurve_a": F(100.0, float, 0.0, 1e4, unit="1/s", lo_open=True),
    "control.scurve_b": F(400.0, float, 0.0, 1e4, unit="rad/s²", lo_open=True),
    "control.scurve_c": F(0.193, float, 0.0, 10.0, unit="s"),
    "control.torque_rate_limit_Nm_s": F(OPTIONAL, float, 0.0, 1e7, unit="N·m/s", lo_open=True,
                                        doc="motor torque change-rate limit (absent = none)"),
    "control.sample_time_s": F(1e-3, float, 0.0, 0.05, unit="s", lo_open=True),
    "control.release_time_s": F(0.1, float, 0.0, 10.0, unit="s", doc="start of the B1 release"),
    "control.ecvt_engine_speed_rpm": F(1200.0, float, 0.0, 6000.0, unit="rpm"),
    "control.ecvt_speed_gain_1_s": F(8.0, float, 0.0, 1000.0, unit="1/s"),
    "control.crank_speed_gain_1_s": F(10.0, float, 0.0, 200.0, unit="1/s",
                                      doc="speed feedback on the S-curve's target speed while cranking "
                                          "(anti-windup at MG1's envelope); 0: the S-curve open loop"),
    "control.active_damping_Nm_s_rad": F(0.0, float, 0.0, 1000.0, unit="N·m·s/rad",
                                         doc="anti-jerk damping: the ring demand eased by this gain times the "
                                             "drive shaft's twist rate (motor speeds against the wheel speed); "
                                             "0: the study's BC without it"),
    "control.ecvt_alpha_max_rad_s2": F(400.0, float, 0.0, 1e4, unit="rad/s²", lo_open=True),
    # first-order filter on the ECU's differentiated speeds (they feed the compensation
    # estimate): 0.3 ms, a ~500 Hz filter far above the ~20 Hz driveline content. Calibrated in
    # the 3rd fit, where it sat at this bound; frozen there in the 4th (docs/calibration.md): an
    # unfiltered difference makes the compensation commands jump at the B1 release, and Newton
    # then fails in ~1 % of a random sensitivity sample
    "control.derivative_filter_s": F(0.0003, float, 0.0, 1.0, unit="s"),
    "control.ring_priority": F(False, bool, doc="MG1 at its envelope: re-split MG2 so the ring torque is kept"),
    "control.map": F(OPTIONAL, str, doc="ECU map file: control settings by operating point, which replace "
                                        "these keys' values at the scenario's point (twin/ecu_map.py)"),
    "control.speed_filter_s": F(0.01, float, 0.0, 1.0, unit="s",
                                doc="low-pass of the crank speed used for the ignition decision"),
    "battery.temperature_C": F(30.0, float, -40.0, 70.0, unit="°C"),
    "battery.soc_pct": F(35.0, float, 0.0, 100.0, unit="%"),
    "battery.limit_rule": F("per_motor", str, choices=("per_motor", "net"),
                            doc="which power the limits hold: each motor's own (per_motor) or the net bus"),
    "battery.charge_limit_kW": F(OPTIONAL, float, 0.0, 500.0, unit="kW", lo_open=True),
    "battery.discharge_limit_kW": F(OPTIONAL, float, 0.0, 500.0, unit="kW", lo_open=True),
    # the ratio scales the current limit; a vanishing machine (< 5 %) leaves no envelope to solve
    "motors.mg1_torque_ratio": F(1.0, float, 0.05, 5.0),
    "motors.mg2_torque_ratio": F(1.0, float, 0.05, 5.0),
    "operating_point.name": F("C", str, choices=tuple("ABCDEFGHI"), doc="start condition point"),
    # EV drive with the engine at rest spins MG1 at i1·ω_ring: 150 km/h is ≈ 16,500 rpm, the top of
    # its rotor's range (beyond it the run diverges at once); ring_speed_rad_s = 500 is ≈ 138 km/h
    "operating_point.speed_km_h": F(OPTIONAL, float, 0.0, 150.0, unit="km/h",
                                    doc="overrides the point's vehicle speed"),
    "operating_point.ring_torque_Nm": F(OPTIONAL, float, -500.0, 500.0, unit="N·m",
                                        doc="overrides the point's ring demand torque"),
    "operating_point.ring_speed_rad_s": F(OPTIONAL, float, 0.0, 500.0, unit="rad/s",
                                          doc="overrides the point's speed, given as ring speed"),
    "vehicle.grade_deg": F(0.0, float, -30.0, 30.0, unit="deg"),
    "vehicle.dynamometer": F(False, bool, doc="bench test: a speed-holding dynamometer replaces the vehicle"),
    "solver.integrator": F("generalized_alpha", str,
                           choices=("generalized_alpha", "trapezoidal", "rk44")),
    # below 1e-5 s nothing changes but the cost (the tune reference is RK44 at 1e-5 s). 5e-4 s
    # qualifies in `hevtwin tune` for both engine models (issue 10: crank-angle j_max 0.20 %,
    # jerk trace 0.71 %, omega_e 0.31 %; mean 0.07 / 0.40 / 0.01 %; t_start exact)
    "solver.step_s": F(5e-4, float, 1e-5, 1e-2, unit="s"),
    "solver.spectral_radius": F(0.8, float, 0.0, 1.0, doc="generalized-alpha rho_inf"),
    "solver.fuse_meshes": F(True, bool, doc="the 12 mesh spring-dampers as one GenericODE2 (false: 12 items)"),
    "solver.newton_relative_tolerance": F(1e-6, float, 0.0, 1e-2, lo_open=True,
                                          doc="implicit solvers' Newton tolerance (relative residual)"),
    # modified Newton keeps its Jacobian while each iteration cuts the residual by at least this
    # factor and renews it otherwise (Exudyn's newton.modifiedNewtonContractivity; Exudyn's own
    # default 0.5 keeps the Jacobian of t = 0, B1 locked, for the whole run: ~4.6 iterations per step
    # and a Newton solve that stops short of the converged solution at the TDS stick-slip)
    "solver.newton_contractivity": F(0.1, float, 0.0, 1.0, lo_open=True,
                                     doc="modified Newton: renew the Jacobian when an iteration cuts "
                                         "the residual by less than this factor"),
    "solver.newton_jacobian_every_step": F(False, bool,
                                           doc="renew the Newton Jacobian at every step (the tune "
                                               "reference's tight solve; slower)"),
    # Exudyn's default of 25 is too few at a hard B1 release (7 of the 1,576 sensitivity runs at
    # the 4th fit; 60 were not always enough); a step that needs more is cut by Exudyn, which the
    # fixed-step model refuses (SimulationError). More allowed iterations cost nothing elsewhere.
    "solver.newton_max_iterations": F(200.0, float, 1.0, 1000.0,
                                      doc="implicit solvers' Newton iterations allowed per step"),
    "solver.newton_modified": F(True, bool,
                                doc="modified Newton (the Jacobian kept while it converges); false: a fresh "
                                    "Jacobian at every iteration (slower, more robust)"),
    # a step whose Newton solve fails stops the run (the fixed-step model cannot follow Exudyn's
    # step cut); with retry the start is run again with the settings of twin.solver.retry_settings
    # in turn, and the result records which one it needed (metrics.solver_retry)
    "solver.retry": F(True, bool, doc="rerun a start whose Newton solve failed with full Newton, smaller "
                                      "steps, then a looser Newton tolerance (twin.solver.retry_settings)"),
    "solver.engine_coupling": F("implicit", str, choices=("implicit", "explicit"),
                                doc="crank-angle engine torque: linearised in the crank's motion within the "
                                    "step (implicit) or its predicted end value held (explicit); mean engine: "
                                    "its torque evaluated by the solver at every Newton iterate (implicit) or "
                                    "set per step from the speed at the step's start (explicit)"),
    "solver.engine_substep_deg": F(1.0, float, 0.0, 10.0, unit="deg",
                                   doc="crank-angle engine: gas states advanced in sub-steps of at most this "
                                       "crank angle per solver step (0: one step per solver step)"),
    # at least one step of the coarsest solver.step_s (a shorter run has no step to take)
    "simulation.end_time_s": F(3.0, float, 0.01, 100.0, unit="s",
                               doc="hard cap of the simulated time"),
    "simulation.after_ignition_s": F(0.5, float, 0.0, 100.0, unit="s",
                                     doc="simulated time kept after ignition"),
    "output.sample_time_s": F(5e-4, float, 0.0, 0.1, unit="s", lo_open=True),
    # below 1 Hz the filter removes the driveline's first modes (a few Hz) the jerk is about, and the
    # zero-phase filter's start-up solve becomes singular
    "metrics.jerk_filter_Hz": F(30.0, float, 1.0, 1000.0, unit="Hz"),
    "metrics.window_after_ignition_s": F(0.3, float, 0.0, 100.0, unit="s"),
    "metrics.jerk_from": F("acceleration", str, choices=("acceleration", "speed"),
                           doc="the jerk as the derivative of the vehicle's acceleration (the solver's), or as "
                               "the second derivative of its speed, as a test rig measures it (both through "
                               "the same low-pass at metrics.jerk_filter_Hz)"),
}
