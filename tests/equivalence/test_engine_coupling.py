"""The crank-angle engine's coupling to the solver step (issue 10s): the pre-step's time
semantics, the gas sub-steps and the implicit (linearised) torque; physics and numerics only."""
import numpy as np
import pytest

from bodies.cylinder.kinematics import RPM
from bodies.engine_cylinder import CylinderEngine
from twin import api
from twin.parameters import build
from twin.scenario import Scenario
from twin.workflows.tune.measures import compare

BASELINE = "scenarios/baseline.toml"
SHORT = {"simulation.end_time_s": 0.9, "output.sample_time_s": 1e-3}    # release, cranking, first firings
OLD = {"solver.engine_coupling": "explicit", "solver.engine_substep_deg": 0.0}


def engine(**kw) -> CylinderEngine:
    sc = Scenario.from_dict({})
    return CylinderEngine(build(sc).engine, coolant_temp_C=25.0, manifold_pressure_kPa=101.0, ivc_deg=50.0,
                          initial_crank_angle_deg=95.0, ert_ratio=1.0, **kw)


def drive(eng: CylinderEngine, stepper, omega: float, h: float, n: int, fire_at: int | None = None) -> list:
    th, out = 0.0, []
    for i in range(n):
        if fire_at is not None and i == fire_at:
            eng.fire(60.0)
        out.append(stepper(th, omega, h))
        th += omega * h
    return out


def test_one_substep_is_the_plain_step_bit_for_bit():
    """|omega|·h within one sub-step: the sub-stepping stepper is step_float exactly."""
    a, b = engine(), engine()
    w, h = 300 * RPM, 1e-4                       # 0.18 deg per step
    ta = drive(a, a.float_stepper(), w, h, 3000, fire_at=1500)
    tb = drive(b, b.substep_stepper(0.5), w, h, 3000, fire_at=1500)
    assert ta == tb
    assert a.diagnostics()["pressure_Pa"] == b.diagnostics()["pressure_Pa"]


def test_substeps_bring_a_coarse_step_to_the_fine_gas_solution():
    """At 1200 rpm and h = 1 ms (7.2 deg of crank per solver step) the gas states advanced in
    0.5 deg sub-steps give the torque of a 0.25 deg stepping (within its own first-order error)
    at every step end, the single coarse step misses it by far more (compression, combustion)."""
    w, h, n, m = 1200 * RPM, 1e-3, 400, 32        # 6 cycles, firing from step 100; fine: 0.225 deg
    fine = engine()
    t_fine = np.asarray(drive(fine, fine.float_stepper(), w, h / m, m * n, fire_at=m * 100))[m - 1::m]
    coarse, sub = engine(), engine()
    t_coarse = np.asarray(drive(coarse, coarse.float_stepper(), w, h, n, fire_at=100))
    t_sub = np.asarray(drive(sub, sub.substep_stepper(0.5), w, h, n, fire_at=100))
    scale = np.max(np.abs(t_fine))
    e_coarse = np.max(np.abs(t_coarse - t_fine)) / scale
    e_sub = np.max(np.abs(t_sub - t_fine)) / scale
    assert sub.n_combustions == fine.n_combustions == coarse.n_combustions > 10
    assert e_sub < 0.25 * e_coarse
    assert e_sub < 0.05


@pytest.mark.parametrize("theta", [0.3, 1.2, 1.5, 2.2, 3.0, 4.4])
def test_linearisation_is_the_torque_derivative(theta):
    """K = dT/dtheta with the gas frozen (isentropic) and D = dT/domega, as the plant's implicit
    coupling uses them, equal central differences of CylinderEngine.torque (at a low speed,
    where the inertia torque's angle dependence, left out of K, is negligible)."""
    eng = engine()
    w, h = 10.0, 1e-4
    th = 0.0
    while th < theta:
        eng.step(th, w, h)
        th += w * h
    K, D = eng.linearisation()
    d = 1e-6
    K_fd = (eng.torque(eng._theta + d, w) - eng.torque(eng._theta - d, w)) / (2 * d)
    D_fd = (eng.torque(eng._theta, w + 1e-3) - eng.torque(eng._theta, w - 1e-3)) / 2e-3
    assert K == pytest.approx(K_fd, rel=0.02, abs=0.5)
    assert D == pytest.approx(D_fd, rel=1e-3, abs=1e-5)


def run(h: float, **kw) -> dict:
    r = api.run(BASELINE, {**SHORT, "solver.step_s": h, **kw})
    assert r.metrics["status"] == "ok"
    return {"metrics": r.metrics, "series": {k: np.asarray(v) for k, v in r.series.items()}}


@pytest.fixture(scope="module")
def fine():
    return run(5e-5)


def cranking(d: dict, t_end_s: float) -> dict:
    """The run cut at t_end_s (the comparison grid ends with the shorter run)."""
    keep = d["series"]["t_s"] <= t_end_s
    return {"metrics": d["metrics"], "series": {k: v[keep] for k, v in d["series"].items()}}


def test_implicit_coupling_equals_the_explicit_one_as_h_goes_to_0(fine):
    """The two couplings differ by O(h): run at the same h = 2.5e-5 they differ by < 0.05 % of
    the engine speed trace and < 0.3 % of j_max (measured 0.005 % / 0.002 %). That comparison
    runs without the damper's friction washers: their stick-slip switches are discrete events
    that an O(h) difference can move by a step, after which the traces part by ~0.2 % (0.19 %
    with the washers at the calibrated fit). At 1e-3 the explicit coupling (held torque, one gas
    step per solver step) is further from the fine run over the cranking. (At 1e-3 both may fire
    a few ms off the fine run -- the ignition decision is a threshold on the filtered crank
    speed -- after which the traces part for that reason alone; hence the cranking window.)"""
    no_washers = {"data.driveline.tds.hysteresis_torque_Nm": 0.0}
    e_same, _ = compare(run(2.5e-5, **no_washers), run(2.5e-5, **OLD, **no_washers))
    assert e_same["speed"] < 5e-4 and e_same["j_max"] < 3e-3
    ref = cranking(fine, fine["metrics"]["tf"])
    e_fine, _ = compare(ref, run(5e-5, **OLD))
    e_new, _ = compare(ref, run(1e-3))
    e_old, _ = compare(ref, run(1e-3, **OLD))
    assert e_new["speed"] < 0.8 * e_old["speed"]         # 5th fit: 0.46 % against 0.88 %
    # still the coarse step's own error, not zero. On j_max: the speed traces have a ~0.4 % floor
    # from washer stick-slip switches moved by a step (5th fit: even h = 1e-4 differs by 0.58 %)
    assert e_new["j_max"] > 2 * e_fine["j_max"]          # 5th fit: 0.36 % against 0.011 %


@pytest.mark.parametrize("h, speed_tol", [(2.5e-4, 5e-3), (5e-4, 1e-2)])
def test_coarse_steps_stay_at_the_fine_solution(fine, h, speed_tol):
    """j_max within 1 %, t_start within one ECU sample and the engine speed within tune's 1 % of
    the fine run up to the default step, and within 0.5 % at half of it (measured at the 7th fit:
    0.52 % at 5e-4). (1 ms no longer qualifies since the 4th fit: its start fires 7 ms late, the
    filtered crank speed crossing the ignition threshold later.)"""
    e, _ = compare(fine, run(h))
    assert e["speed"] < speed_tol
    assert e["j_max"] < 1e-2
    assert e["t_start"] <= 1e-3 + 1e-9


def test_ecu_samples_the_state_at_the_start_of_a_step():
    """Exudyn calls the pre-step with the END time of the step it is about to solve; the ECU
    samples the state there, at the step's start: its first sample is at t = 0 and every
    sample on the k·ts grid, whatever the step."""
    for h in (1e-4, 5e-4):
        r = api.run(BASELINE, {"engine.model": "mean", "simulation.end_time_s": 0.05, "solver.step_s": h,
                               "output.sample_time_s": 1e-3})
        t = np.asarray(r.ecu_log["t"])
        ts = 1e-3
        assert t[0] == 0.0
        assert np.max(np.abs(t - ts * np.arange(len(t)))) < 1e-9
        assert len(t) == int(round(0.05 / ts))
