"""hevtwin fmu: the FMI 2.0 co-simulation FMU (pythonfmu), simulated by fmpy in this Python.

One FMU per module (mean engine, 1.2 s simulated, communication step = output.sample_time_s).
"""
import numpy as np
import pytest

pytest.importorskip("pythonfmu")
fmpy = pytest.importorskip("fmpy")

from twin import api, metrics                                # noqa: E402
from twin.simulate import Simulation                         # noqa: E402
from twin.workflows.cli import main                          # noqa: E402

pytestmark = pytest.mark.fmu
OVERRIDES = {"engine.model": "mean", "simulation.end_time_s": 1.2}
SPEEDS = (("w_engine", "w_engine_rad_s"), ("w_mg1", "w_mg1_rad_s"), ("w_mg2", "w_mg2_rad_s"),
          ("v_vehicle", "v_vehicle_m_s"), ("w_ring", "w_ring_rad_s"), ("a_vehicle", "a_vehicle_m_s2"))


@pytest.fixture(scope="module")
def scenario():
    return api.load_scenario("scenarios/baseline.toml", OVERRIDES)


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    path = tmp_path_factory.mktemp("fmu") / "hevtwin.fmu"
    assert main(["fmu", "scenarios/baseline.toml", "--out", str(path),
                 "--set", 'engine.model="mean"', "--set", "simulation.end_time_s=1.2"]) == 0
    return str(path)


@pytest.fixture(scope="module")
def reference(scenario):
    return api.run(scenario)


def simulate(fmu, t_request=None, **kw):
    rows = [(0.0, False)] + ([(t_request, True)] if t_request is not None else [(1.2, False)])
    inp = np.array(rows, dtype=[("time", float), ("engine_start_request", np.bool_)])
    return fmpy.simulate_fmu(fmu, stop_time=1.2, output_interval=5e-4, input=inp, **kw)


def stage_starts(r) -> dict:
    """Stage -> first communication point that shows it."""
    return {k: float(r["time"][np.argmax(r["stage"] >= k)]) for k in (2, 3, 4) if (r["stage"] >= k).any()}


@pytest.fixture(scope="module")
def at_release(fmu, scenario):
    return simulate(fmu, scenario["control.release_time_s"])


def test_model_description_validates_and_carries_units(fmu):
    from fmpy.validation import validate_fmu
    assert validate_fmu(fmu) == []
    md = fmpy.read_model_description(fmu)
    var = {v.name: v for v in md.modelVariables}
    assert var["w_engine"].unit == "rad/s" and var["jerk"].unit == "m/s3" and var["T_mg1"].unit == "N.m"
    assert var["engine.coolant_temp_C"].causality == "parameter" and var["engine.coolant_temp_C"].unit == "degC"
    assert var["engine_start_request"].causality == "input" and var["ring_demand"].unit == "N.m"
    assert "hevtwin installed" in md.description


def test_fmpy_run_matches_hevtwin_run(at_release, reference, scenario):
    r, ref = at_release, reference
    m = ref.metrics
    starts = stage_starts(r)
    ts = scenario["control.sample_time_s"]
    # a request at communication point t acts at the ECU sample at t (the ECU samples the state at
    # a step's start: the sample at t is taken in the next communication step), which the FMU
    # shows at the first communication point after it
    shift = starts[2] - m["t_release"]
    assert 0.0 < shift <= ts + 1e-9
    shift = ts * np.floor(shift / ts + 1e-6)     # the release's shift on the ECU grid (0 here)
    assert starts[3] - starts[2] == pytest.approx(m["t0"] - m["t_release"], abs=ts + 1e-9)
    mf, _ = metrics.start_metrics(r["time"], r["a_vehicle"], {2: starts[2], 3: starts[3], 4: starts[4]},
                                  scenario["metrics.jerk_filter_Hz"], scenario["metrics.window_after_ignition_s"])
    assert mf["t_start"] == pytest.approx(m["t_start"], abs=ts + 1e-9)
    assert mf["j_max"] == pytest.approx(m["j_max"], rel=0.02)
    t = ref.series["t_s"]
    inside = t + shift <= r["time"][-1]
    for name, col in SPEEDS:
        y = ref.series[col][inside]
        err = np.abs(np.interp(t[inside] + shift, r["time"], r[name]) - y).max() / np.ptp(y)
        # every trace within 1 % of its range over the whole start (the step-wise Simulation
        # is the one-shot run to the bit, tests/system/test_stepper.py)
        assert err < 0.01, name


def test_fmu_is_the_stepwise_simulation(at_release, scenario):
    """Exactly what Simulation gives advanced in the same communication steps."""
    sc = scenario.with_overrides({"simulation.after_ignition_s": 1.2})
    sim = Simulation(sc, auto_start=False)
    sim.initialize()
    sim.start_solver()
    rows = [sim.outputs()]
    for k in range(1, 2401):
        if abs(sim.time_s - sc["control.release_time_s"]) < 1e-9:
            sim.request_engine_start()
        sim.advance_to(k * 5e-4)
        rows.append(sim.outputs())
    sim.finish()
    for name, col in SPEEDS:
        np.testing.assert_allclose(at_release[name], [y[col] for y in rows], rtol=0, atol=1e-9, err_msg=name)
    np.testing.assert_array_equal(at_release["stage"], [y["stage"] for y in rows])


def test_a_later_request_shifts_the_start(fmu, at_release):
    late = stage_starts(simulate(fmu, 0.2))
    early = stage_starts(at_release)
    for k in (2, 3, 4):
        assert late[k] - early[k] == pytest.approx(0.1, abs=2e-3), k
    # no request: EV drive throughout
    assert (simulate(fmu)["stage"] == 1).all()


def test_causal_jerk_is_the_filtered_difference(at_release, scenario):
    r = at_release
    dt, tau = 5e-4, 1.0 / (2 * np.pi * scenario["metrics.jerk_filter_Hz"])
    j, out = 0.0, [0.0]
    for k in range(1, len(r)):
        j += (1 - np.exp(-dt / tau)) * ((r["a_vehicle"][k] - r["a_vehicle"][k - 1]) / dt - j)
        out.append(j)
    np.testing.assert_allclose(r["jerk"], out, rtol=1e-9, atol=1e-9)


def _log():
    messages = []

    def logger(component, instance, status, category, message):
        messages.append(message.decode())
    return messages, logger


def test_a_bad_parameter_is_refused_with_a_message(fmu):
    """Refused when set (one Error line naming it), the run goes on with the kept value
    (tests/workflows/test_fmu_status.py: every refusal, FMI 2.0 and 3.0)."""
    messages, logger = _log()
    r = fmpy.simulate_fmu(fmu, stop_time=0.01, output_interval=5e-4, debug_logging=True,
                          start_values={"engine.coolant_temp_C": 500.0}, logger=logger)
    assert r["time"][-1] == pytest.approx(0.01)
    assert ("engine.coolant_temp_C = 500 is out of range [-40, 130] °C: refused, "
            "engine.coolant_temp_C keeps 25") in messages, messages


def test_bad_communication_step_fails_the_step_with_a_message(fmu):
    """do_step is refused (fmi2Discard: fmpy ends the run there), the reason in the log."""
    messages, logger = _log()
    try:
        r = fmpy.simulate_fmu(fmu, stop_time=0.01, output_interval=3.75e-4, debug_logging=True, logger=logger)
    except Exception:       # an importer may also stop with an error: either way no hang, no crash
        r = None
    assert r is None or r["time"][-1] < 3.75e-4
    assert "communication step 0.000375 s is not a whole multiple of solver.step_s = 0.0005 s" in messages


def _slave(fmu):
    """An instantiated, initialised FMI 2.0 or 3.0 co-simulation instance of the FMU."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave
    md = read_model_description(fmu)
    fmi3 = md.fmiVersion.startswith("3")
    s = (FMU3Slave if fmi3 else FMU2Slave)(guid=md.guid, unzipDirectory=extract(fmu),
                                            modelIdentifier=md.coSimulation.modelIdentifier, instanceName="state")
    s.instantiate()
    if not fmi3:
        s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    vr = {v.name: v.valueReference for v in md.modelVariables}
    return md, s, vr


def test_the_fmu_declares_and_honours_its_state(fmu):
    """Get/set and serialise/deserialise the FMU state; a step-rejection loop (a step taken, rolled
    back, retaken as two half steps) ends where the straight run does, bit for bit."""
    md, s, vr = _slave(fmu)
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    out = [vr[n] for n in ("w_engine", "a_vehicle", "T_mg1", "soc", "jerk")]
    h = 5e-4
    s.setBoolean([vr["engine_start_request"]], [True])
    t = 0.0
    for _ in range(300):                          # into the start: release and cranking
        s.doStep(t, h)
        t += h
    state = s.getFMUstate()
    blob = s.serializeFMUstate(state)
    straight = []
    for _ in range(40):
        s.doStep(t + len(straight) * h, h)
        straight.append(s.getReal(out))
    s.setFMUstate(state)                          # roll back, the same steps again
    again = []
    for _ in range(40):
        s.doStep(t + len(again) * h, h)
        again.append(s.getReal(out))
    assert again == straight
    # step rejection: 2h taken, rolled back, retaken as two steps of h
    s.setFMUstate(s.deSerializeFMUstate(blob))
    s.doStep(t, 2 * h)
    rejected = s.getReal(out)
    s.setFMUstate(state)
    s.doStep(t, h)
    s.doStep(t + h, h)
    assert s.getReal(out) == straight[1]
    # the model's outputs after one 2h step are the two-step run's (the jerk output, a difference
    # over the communication step, is the step's own estimate)
    assert rejected[:4] == straight[1][:4] and rejected[4] != straight[1][4]
    s.freeFMUstate(state)
    s.terminate()
    s.freeInstance()


@pytest.fixture(scope="module")
def fmu3(tmp_path_factory):
    pytest.importorskip("pythonfmu3")
    path = tmp_path_factory.mktemp("fmu3") / "hevtwin3.fmu"
    assert main(["fmu", "scenarios/baseline.toml", "--fmi", "3", "--out", str(path),
                 "--set", 'engine.model="mean"', "--set", "simulation.end_time_s=1.2"]) == 0
    return str(path)


def test_the_fmi3_fmu_validates_and_runs_as_the_fmi2_one(fmu3, at_release, scenario):
    from fmpy.validation import validate_fmu
    assert validate_fmu(fmu3) == []
    md = fmpy.read_model_description(fmu3)
    assert md.fmiVersion == "3.0" and md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    r3 = simulate(fmu3, scenario["control.release_time_s"])
    for name, _ in SPEEDS:
        np.testing.assert_array_equal(r3[name], at_release[name], err_msg=name)      # the same core, bit for bit
    np.testing.assert_array_equal(r3["stage"], at_release["stage"])


def test_the_fmi3_fmu_rolls_back(fmu3):
    md, s, vr = _slave(fmu3)
    out = [vr[n] for n in ("w_engine", "a_vehicle", "T_mg1", "soc")]
    h, t = 5e-4, 0.0
    s.setBoolean([vr["engine_start_request"]], [True])
    for _ in range(300):
        s.doStep(t, h)
        t += h
    state = s.getFMUState()
    blob = s.serializeFMUState(state)
    straight = []
    for k in range(20):
        s.doStep(t + k * h, h)
        straight.append(s.getFloat64(out))
    s.setFMUState(s.deserializeFMUState(blob))
    again = []
    for k in range(20):
        s.doStep(t + k * h, h)
        again.append(s.getFloat64(out))
    assert again == straight
    s.freeFMUState(state)
    s.terminate()
    s.freeInstance()
