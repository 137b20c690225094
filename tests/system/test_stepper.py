"""The step-wise simulation API (twin.simulate.Simulation): chunks, inputs, outputs."""
import numpy as np
import pytest

from twin import api
from twin.errors import ScenarioError
from twin.simulate import Simulation, simulate

SHORT = {"engine.model": "mean", "simulation.end_time_s": 0.6, "simulation.after_ignition_s": 0.05}


def _scenario(**extra):
    return api.load_scenario("scenarios/baseline.toml", {**SHORT, **extra})


def _chunked(sc, chunk_s, start_at=None):
    sim = Simulation(sc, auto_start=start_at is None)
    sim.initialize()
    n = round(sc["simulation.end_time_s"] / chunk_s)
    for k in range(1, n + 1):
        if start_at is not None and abs(sim.time_s - start_at) < 1e-9:
            assert sim.request_engine_start()
        sim.advance_to(k * chunk_s)
        y = sim.outputs()
        assert y["t_s"] == pytest.approx(sim.time_s)
        if sim.done:
            break
    return sim.finish()


def _irregular(sc, steps):
    """Advanced by a repeating pattern of step counts (1 step up to 5 ms)."""
    sim = Simulation(sc)
    sim.initialize()
    i = 0
    while not sim.done:
        k = min(round(sim.time_s / sim.h) + steps[i % len(steps)], sim.ss.timeIntegration.numberOfSteps)
        sim.advance_to(k * sim.h)
        i += 1
    return sim.finish()


def _assert_same_run(one, other):
    assert one.stage_start_s == other.stage_start_s
    assert set(one.series) == set(other.series) and set(one.ecu_log) == set(other.ecu_log)
    for k, v in one.series.items():
        np.testing.assert_array_equal(other.series[k], v, err_msg=k)
    for k, v in one.ecu_log.items():
        np.testing.assert_array_equal(other.ecu_log[k], v, err_msg=k)
    assert one.electrical == other.electrical


@pytest.mark.parametrize("chunk_s", [0.0005, 0.003, 0.01, "irregular"])
def test_chunks_give_the_one_run_trajectory(chunk_s):
    """Bit-identical to one simulate() call over the whole run (release, stick-slip of B1 and
    the TDS washers, ignition), whatever the chunk size: each SolveSteps call would start with a
    fresh modified-Newton Jacobian; Simulation puts back the solver's request flag so the
    Jacobian of the last call is reused as in the uninterrupted run."""
    sc = _scenario()
    one = simulate(sc)
    other = _irregular(sc, [1, 7, 3, 50, 13]) if chunk_s == "irregular" else _chunked(sc, chunk_s)
    _assert_same_run(one, other)


def test_chunks_give_the_one_run_trajectory_cylinder_engine():
    sc = _scenario(**{"engine.model": "cylinder"})
    _assert_same_run(simulate(sc), _chunked(sc, 0.002))


def test_start_request_shifts_the_start_events():
    sc = _scenario()
    auto = simulate(sc)
    t_rel = sc["control.release_time_s"]
    late = _chunked(sc, 0.01, start_at=t_rel + 0.05)
    for stage, t in auto.stage_start_s.items():
        if stage == 1:
            continue
        assert late.stage_start_s[stage] == pytest.approx(t + 0.05, abs=2e-3), stage


def test_advance_to_refuses_off_grid_times_and_setters_act():
    sc = _scenario()
    sim = Simulation(sc, auto_start=False)
    sim.initialize()
    with pytest.raises(ScenarioError):
        sim.advance_to(0.5 * sc["solver.step_s"] + 0.01)
    sim.advance_to(0.02)
    a0 = sim.outputs()["a_vehicle_m_s2"]
    sim.set_ring_demand(2.0 * sim.ring_demand)
    sim.set_battery_limits(charge_kW=20.0, discharge_kW=30.0)
    sim.advance_to(0.05)
    y = sim.outputs()
    assert y["stage_name"] == "EV" and y["a_vehicle_m_s2"] > a0
    assert y["P_charge_limit_W"] == 20e3 and y["P_discharge_limit_W"] == 30e3
    raw = sim.finish()
    assert raw.status == "not_started" and raw.sim_time_s == pytest.approx(0.05)
    with Simulation(sc) as abandoned:           # closed (system freed) without finish()
        abandoned.initialize()
        abandoned.advance_to(0.01)
    assert abandoned.finished


def test_run_stops_after_ignition_unless_told_not_to():
    sc = _scenario(**{"simulation.end_time_s": 1.0})
    stopped = _chunked(sc, 0.05)
    assert stopped.status == "ok"
    assert stopped.sim_time_s == pytest.approx(stopped.stage_start_s[4] + 0.05, abs=2e-3)
    sim = Simulation(sc, stop_after_ignition=False)
    sim.initialize()
    sim.advance_to(1.0)
    assert sim.done and sim.outputs()["fired"]
    assert sim.finish().sim_time_s == pytest.approx(1.0)


def test_a_newton_failure_stops_the_run_instead_of_a_silent_step_cut(monkeypatch):
    """Exudyn halves a step whose Newton solve fails and retries it; the model's pre-step, ECU
    clock and output grid assume the fixed step, so the run must stop there with the time, not
    go on as a silently wrong run. Newton is made to fail: full Newton, 2 iterations, an
    unreachable tolerance."""
    import exudyn as exu
    import twin.simulate as sim_mod
    from twin.errors import SimulationError
    original = exu.SimulationSettings

    def failing_newton():
        ss = original()
        ss.timeIntegration.newton.useModifiedNewton = False
        return ss

    monkeypatch.setattr(sim_mod.exu, "SimulationSettings", failing_newton)
    with pytest.raises(SimulationError, match=r"did not converge in the step from t = 0\.\d{4} s \(Newton failed"):
        api.run("scenarios/baseline.toml", {"engine.model": "mean", "solver.newton_relative_tolerance": 1e-15,
                                            "solver.newton_max_iterations": 2, "simulation.end_time_s": 0.2})


# A hard B1 release: a point of the sensitivity study's Morris design (at the 4th fit) whose
# release step needs more than Exudyn's default of 25 Newton iterations (7 of the 1,576 runs did
# and stopped with the named failure; with the default 200 six converge, the seventh needs the
# solver retry).
HARD_RELEASE = {"operating_point.name": "G", "control.compensation": True, "engine.ert_ratio": 0.6,
                "engine.coolant_temp_C": 85.0, "engine.initial_crank_angle_deg": 290 / 3,
                "engine.manifold_pressure_kPa": 60.0, "engine.ivc_deg": 50.0, "control.scurve_a": 19.57433820584432,
                "control.scurve_b": 1250 / 3, "control.scurve_c": 0.65 / 3, "battery.temperature_C": -10.0,
                "battery.soc_pct": 190 / 3, "battery.discharge_limit_kW": 185 / 3, "battery.charge_limit_kW": 55.0,
                "motors.mg1_torque_ratio": 1.4, "motors.mg2_torque_ratio": 11 / 15,
                "control.torque_rate_limit_Nm_s": 1e4, "simulation.end_time_s": 0.25}


def test_a_hard_b1_release_converges_with_the_default_newton_iterations():
    """The release step that needs more than Exudyn's 25 iterations converges within the default
    solver.newton_max_iterations (without the retry), which is what Exudyn is given."""
    from twin.simulate import Simulation
    res = api.run("scenarios/baseline.toml", dict(HARD_RELEASE, **{"solver.retry": False}))
    assert res.metrics["status"] in ("ok", "not_started") and res.metrics["sim_time_s"] == pytest.approx(0.25)
    sim = Simulation(api.load_scenario("scenarios/baseline.toml", {"solver.newton_max_iterations": 40}))
    sim.initialize()
    assert sim.ss.timeIntegration.newton.maxIterations == 40


def test_a_failed_newton_solve_is_retried_and_the_run_records_how(monkeypatch):
    """With solver.retry (default) a start whose Newton solve fails is run again with full
    Newton, then at half the step; the result carries the scenario that ran (so it reruns
    exactly) and metrics.solver_retry. Without retry the failure stands."""
    import twin.simulate as sim_mod
    from twin.errors import SimulationError
    real, calls = sim_mod._simulate_once, []

    def flaky(sc, progress, full_record):      # modified Newton "fails", full Newton works
        calls.append((sc["solver.newton_modified"], sc["solver.step_s"]))
        if sc["solver.newton_modified"]:
            raise SimulationError("solver did not converge in the step from t = 0.1570 s (Newton failed)")
        return real(sc, progress, full_record)

    monkeypatch.setattr(sim_mod, "_simulate_once", flaky)
    short = {"engine.model": "mean", "simulation.end_time_s": 0.3}
    res = api.run("scenarios/baseline.toml", short)
    assert calls == [(True, 5e-4), (False, 5e-4)]
    assert res.metrics["solver_retry"]["with"] == {"solver.newton_modified": False}
    assert res.scenario["solver.newton_modified"] is False and res.metrics["sim_time_s"] == pytest.approx(0.3)
    assert "rerun with solver.newton_modified = false" in res.summary()
    # studies key their rows by the scenario they asked for; the retried one is named beside it
    assert res.metrics["scenario_hash"] == api.load_scenario("scenarios/baseline.toml", short).hash()
    assert res.metrics["solver_retry"]["scenario_hash"] == res.scenario.hash() != res.metrics["scenario_hash"]
    with pytest.raises(SimulationError, match="did not converge"):
        api.run("scenarios/baseline.toml", dict(short, **{"solver.retry": False}))


def test_retries_that_fail_too_end_in_one_named_error(monkeypatch):
    import twin.simulate as sim_mod
    from twin.errors import SimulationError
    calls = []

    def failing(sc, progress, full_record):
        calls.append((sc["solver.newton_modified"], sc["solver.step_s"], sc["solver.newton_relative_tolerance"]))
        raise SimulationError("solver did not converge in the step from t = 0.1570 s (Newton failed)")

    monkeypatch.setattr(sim_mod, "_simulate_once", failing)
    with pytest.raises(SimulationError, match=r"t = 0\.1570 s .*retries with full Newton, h = 0\.00025 s, full "
                                              r"Newton at h = 0\.00025 s, h = 0\.000125 s and a Newton "
                                              r"tolerance of 1e-05 failed too"):
        api.run("scenarios/baseline.toml", {"engine.model": "mean"})
    assert calls == [(True, 5e-4, 1e-6), (False, 5e-4, 1e-6), (True, 2.5e-4, 1e-6), (False, 2.5e-4, 1e-6),
                     (True, 1.25e-4, 1e-6), (True, 5e-4, 1e-5)]
    calls.clear()                    # at the smallest allowed step there is no half step to try
    with pytest.raises(SimulationError, match=r"retries with full Newton and a Newton tolerance of 1e-05 failed too"):
        api.run("scenarios/baseline.toml", {"engine.model": "mean", "solver.step_s": 1e-5,
                                            "output.sample_time_s": 5e-4})
    assert calls == [(True, 1e-5, 1e-6), (False, 1e-5, 1e-6), (True, 1e-5, 1e-5)]


#: a sensitivity run (Sobol' N = 1024, point G) whose release step (t = 0.1625 s) fails with
#: modified and full Newton at h = 5e-4 s and with full Newton at 2.5e-4 s, and converges with
#: modified Newton at 2.5e-4 s (found again on the ninth-pass fit: the model decides which
#: designs are hard)
HARD_G = {"engine.coolant_temp_C": 77.97506151720881, "engine.ert_ratio": 1.0717200964689253,
          "engine.initial_crank_angle_deg": 75.04144339356571, "engine.manifold_pressure_kPa": 85.8694450641051,
          "engine.ivc_deg": 70.40326306596398, "control.scurve_a": 9.584614816840862,
          "control.scurve_b": 77.67638643272221, "control.scurve_c": 0.12358485646545887,
          "battery.temperature_C": 20.215437971055508, "battery.soc_pct": 36.96924649178982,
          "battery.discharge_limit_kW": 66.74633740447462, "battery.charge_limit_kW": 30.615726113319397,
          "motors.mg1_torque_ratio": 0.8497183253988623, "motors.mg2_torque_ratio": 0.862120491079986,
          "control.torque_rate_limit_Nm_s": "none", "control.compensation": True, "operating_point.name": "G"}


#: one (Sobol' N = 2048 on the ninth-pass fit, point G, MG1 ratio 0.53, a stop position of 155°,
#: a cold battery) that fails every retry down to full Newton at 2.5e-4 s and converges at a
#: quarter step
HARD_G4 = {"engine.coolant_temp_C": 84.65431885793805, "engine.ert_ratio": 1.3843648932874202,
           "engine.initial_crank_angle_deg": 155.53443408571184, "engine.manifold_pressure_kPa": 75.86989990528673,
           "engine.ivc_deg": 71.6218126937747, "control.scurve_a": 89.9692055093573,
           "control.scurve_b": 101.6983647365123, "control.scurve_c": 0.20042963647283613,
           "battery.temperature_C": -6.227950723841786, "battery.soc_pct": 40.52055187523365,
           "battery.discharge_limit_kW": 43.165701259858906, "battery.charge_limit_kW": 33.83131630718708,
           "motors.mg1_torque_ratio": 0.532861793693155, "motors.mg2_torque_ratio": 0.9921974023804068,
           "control.torque_rate_limit_Nm_s": "none", "control.compensation": True, "operating_point.name": "G"}


#: one (Morris, the shipped sensitivity design, point G) with a pack at -10 C and 90 % SOC, which
#: accepts only 11.2 kW: the crank stalls, creeps at 2 rpm, and after 1.9 s no step size meets the
#: Newton tolerance of 1e-6 (the nearly static residual is near round-off); 1e-5 does
STALLED_G = {"engine.coolant_temp_C": 25.0, "engine.ert_ratio": 1.4, "engine.initial_crank_angle_deg": 96.66666666666667,
             "engine.manifold_pressure_kPa": 87.33333333333333, "engine.ivc_deg": 50.0,
             "control.scurve_a": 76.6309432393553, "control.scurve_b": 600.0, "control.scurve_c": 0.21666666666666667,
             "battery.temperature_C": -10.0, "battery.soc_pct": 90.0, "battery.discharge_limit_kW": 80.0,
             "battery.charge_limit_kW": 41.666666666666664, "motors.mg1_torque_ratio": 1.1,
             "motors.mg2_torque_ratio": 1.4, "control.torque_rate_limit_Nm_s": 2000, "control.compensation": True,
             "operating_point.name": "G"}


def test_a_stalled_crank_is_rescued_by_a_looser_newton_tolerance():
    """The last retry, ten times the Newton tolerance, lets a crank that never starts run to its end
    (a not-started run, a result) instead of failing."""
    from twin.solver import retry_settings
    res = api.run("scenarios/baseline.toml", STALLED_G)
    retry = res.metrics["solver_retry"]          # which rung rescued it hangs on the CPU's last bits
    assert retry is None or retry["with"] in retry_settings(api.load_scenario("scenarios/baseline.toml", STALLED_G))
    assert res.metrics["status"] == "not_started"
    assert max(abs(res.series["w_engine_rad_s"][res.series["t_s"] > 1.0])) < 5.0     # stalled, creeping
    loose = api.run("scenarios/baseline.toml", dict(STALLED_G, **{"solver.newton_relative_tolerance": 1e-5,
                                                                   "solver.retry": False}))
    assert loose.metrics["status"] == "not_started" and loose.metrics["sim_time_s"] == res.metrics["sim_time_s"]


@pytest.mark.parametrize("case", [HARD_G, HARD_G4], ids=["half_step", "quarter_step"])
def test_a_hard_release_is_rescued_and_agrees_with_a_finer_straight_run(case):
    """A release that fails at the default step on the machine these cases were found on ends as a
    start all the same, and agrees with a straight run at h = 1.25e-4 s (t_start within 1 %, j_max
    within 5 %; measured 0.0 % / 0.9 % and 0.0 % / 0.4 %). Which retry rescued it depends on the
    last bits of the CPU (numba and BLAS pick their kernels by host), so the test asks only that
    a retry, if one was needed, is one of the ladder's and is recorded."""
    from twin.solver import retry_settings
    res = api.run("scenarios/baseline.toml", case)
    assert res.metrics["status"] == "ok" and res.metrics["t_start"] is not None
    retry = res.metrics["solver_retry"]
    if retry is not None:
        assert retry["with"] in retry_settings(api.load_scenario("scenarios/baseline.toml", case))
        assert res.scenario.hash() == retry["scenario_hash"]
    fine = api.run("scenarios/baseline.toml", dict(case, **{"solver.step_s": 1.25e-4}))
    assert res.metrics["t_start"] == pytest.approx(fine.metrics["t_start"], rel=1e-2)
    assert res.metrics["j_max"] == pytest.approx(fine.metrics["j_max"], rel=5e-2)


def test_full_newton_reaches_the_modified_newton_solution():
    """The first retry's setting changes how the solve gets there, not where: the baseline's crank
    with full Newton stays within tune's engine-speed tolerance (1 %) of the default run (measured
    0.35 %: the damper washers' stick-slip switches settle a little differently)."""
    a = api.run("scenarios/baseline.toml", {"simulation.end_time_s": 0.6})
    b = api.run("scenarios/baseline.toml", {"simulation.end_time_s": 0.6, "solver.newton_modified": False})
    wa, wb = a.series["w_engine_rad_s"], b.series["w_engine_rad_s"]
    assert np.max(np.abs(wa - wb)) < 1e-2 * np.max(np.abs(wa))
