"""The compiled per-ECU-sample chain (twin.sample_kernel with bodies.dc_bus_kernel and
controllers.ecu_kernel) against its plain-Python reference (the DcBus and Battery classes and the
ECU's view, twin.sampler.ReferenceSampler): piece by piece on random in-range inputs, and whole runs (metrics,
series and ECU log bit-identical), one-shot and step-wise."""
import numpy as np
import pytest

from bodies import dc_bus_kernel
from controllers import ecu_kernel
from twin import api, sample_kernel
from twin.simulate import Simulation, simulate

pytestmark = pytest.mark.skipif(not sample_kernel.COMPILED,
                                reason="numba not available (or HEVTWIN_PYTHON_ECU set)")

I1, I2 = -3.179, 2.342
LIMITS = {"battery.charge_limit_kW": 15.0, "battery.discharge_limit_kW": 12.0}


def _sim(over):
    sim = Simulation(api.load_scenario("scenarios/baseline.toml", over))
    sim.initialize()
    assert sim.sampler.chain is not None
    return sim


def _speeds(rng, mg1, mg2, u):
    """MG1/MG2 speeds of a random ring/carrier point where both motors have an operating point."""
    while True:
        wR, wC = rng.uniform(-20.0, 120.0), rng.uniform(-30.0, 250.0)
        w1, w2 = float(I1 * wR + (1 - I1) * wC), float(I2 * wR + (1 - I2) * wC)
        if mg1._ctx(w1, u).feasible and mg2._ctx(w2, u).feasible:
            return w1, w2


def test_bus_kernel_is_the_python_bus():
    sim = _sim({"engine.model": "mean"})
    bus, chain = sim.bus, sim.sampler.chain
    P = chain.P[int(chain.P[sample_kernel.C_BUS]):int(chain.P[sample_kernel.C_ECU])]
    S = np.zeros(dc_bus_kernel.STATE_SIZE)
    rng = np.random.default_rng(5)
    for k in range(400):
        u = bus.voltage_V
        w1, w2 = _speeds(rng, bus.mg1, bus.mg2, u)
        t1, t2 = rng.uniform(-1.3, 1.3, size=2) * (bus.mg1.max_torque_Nm(w1, u), bus.mg2.max_torque_Nm(w2, u))
        if k % 50 == 7:
            bus.battery.charge_limit_kW, bus.battery.discharge_limit_kW = rng.uniform(0, 40, size=2)
        elif k % 50 == 30:
            bus.battery.charge_limit_kW = bus.battery.discharge_limit_kW = None
        dc_bus_kernel.pull(bus, S)
        got = dc_bus_kernel.sample(S, P, 1e-3, float(t1), w1, float(t2), w2)
        want = bus.sample(1e-3, float(t1), w1, float(t2), w2)
        assert got[0] == 0
        assert got[1:7] == pytest.approx([want[k] for k in ("P_bus_W", "P_mg1_W", "P_mg2_W", "u_dc_V", "i_batt_A",
                                                              "soc_pct")], rel=1e-9, abs=1e-9)
        assert got[7:] == pytest.approx(bus.battery.power_limits_W(), rel=1e-9)
        after = np.zeros_like(S)
        dc_bus_kernel.pull(bus, after)
        np.testing.assert_allclose(S, after, rtol=1e-9, atol=1e-9)
    # beyond MG1's field-weakening limit the class raises: the kernel says so and changes nothing
    w_far = 50.0 * bus.mg1.max_speed_rad_s(bus.voltage_V)
    before = S.copy()
    assert dc_bus_kernel.sample(S, P, 1e-3, 0.0, w_far, 0.0, 100.0)[0] == 1
    np.testing.assert_array_equal(S, before)
    with pytest.raises(ValueError):
        bus.sample(1e-3, 0.0, w_far, 0.0, 100.0)
    sim.close()


def test_engine_maps_are_the_engines_own():
    """The compiled engine map against each engine's mean_motoring_torque_Nm on floats, across
    the zero-speed band (numpy's tanh passed in) and beyond."""
    for model in ("cylinder", "mean"):
        sim = _sim({"engine.model": model})
        chain = sim.sampler.chain
        P = chain.P[int(chain.P[sample_kernel.C_ECU]):]
        for w in np.concatenate([np.linspace(-60.0, 60.0, 2001), np.linspace(-600.0, 900.0, 1001)]):
            w = float(w)
            assert ecu_kernel.engine_map(P, w, chain.tanh_input(w)) == float(sim.engine.mean_motoring_torque_Nm(w))
        sim.close()


def _reference(monkeypatch, fn):
    with monkeypatch.context() as m:
        m.setattr(sample_kernel, "COMPILED", False)
        return fn()


def _assert_same_result(a, b):
    drop = ("wall_s", "real_time_factor")
    assert {k: v for k, v in a.metrics.items() if k not in drop} == \
        {k: v for k, v in b.metrics.items() if k not in drop}
    assert set(a.series) == set(b.series) and set(a.ecu_log) == set(b.ecu_log)
    for k in a.series:
        np.testing.assert_array_equal(a.series[k], b.series[k], err_msg=k)
    for k in a.ecu_log:
        np.testing.assert_array_equal(a.ecu_log[k], b.ecu_log[k], err_msg=k)


RUN_CASES = {
    "cylinder": {},
    "mean": {"engine.model": "mean"},
    "compensation": {"control.compensation": True},
    "rate limit": {"engine.model": "mean", "control.torque_rate_limit_Nm_s": 2000.0},
    "limits per_motor": {**LIMITS, "battery.limit_rule": "per_motor"},
    "limits net, mean": {**LIMITS, "battery.limit_rule": "net", "engine.model": "mean"},
    "ring priority, mean": {"engine.model": "mean", "control.ring_priority": True},
}


@pytest.mark.parametrize("case", RUN_CASES)
def test_whole_run_is_bit_identical_to_the_reference(case, monkeypatch):
    sc = api.load_scenario("scenarios/baseline.toml", RUN_CASES[case])
    compiled = api.run(sc)
    reference = _reference(monkeypatch, lambda: api.run(sc))
    _assert_same_result(compiled, reference)
    if case.startswith("limits"):
        assert sum(compiled.metrics["limits_active_samples"].values()) > 100


def _stepwise(sc):
    """Chunks of 0.7 ms and 3 ms, the inputs changed between them; the outputs at every chunk."""
    sim = Simulation(sc, auto_start=False)
    sim.initialize()
    outs = []
    k = 0
    while not sim.done and sim.time_s < 0.7 - 1e-9:
        k += 1
        if k == 20:
            sim.set_ring_demand(150.0)
        if k == 40:
            assert sim.request_engine_start()
        if k == 90:
            sim.set_battery_limits(charge_kW=20.0, discharge_kW=14.0)
        if k == 150:
            sim.set_battery_limits()
        sim.advance_to(min(round(sim.time_s / sim.h) + (7 if k % 2 else 30), sim.ss.timeIntegration.numberOfSteps) * sim.h)
        outs.append(sim.outputs())
    return outs, sim.finish()


def test_step_wise_api_is_bit_identical_to_the_reference(monkeypatch):
    sc = api.load_scenario("scenarios/baseline.toml", {"engine.model": "mean", "simulation.end_time_s": 0.7})
    outs, raw = _stepwise(sc)
    ref_outs, ref_raw = _reference(monkeypatch, lambda: _stepwise(sc))
    assert outs == ref_outs
    assert raw.stage_start_s == ref_raw.stage_start_s and raw.electrical == ref_raw.electrical
    assert raw.models == ref_raw.models
    for k in raw.ecu_log:
        np.testing.assert_array_equal(raw.ecu_log[k], ref_raw.ecu_log[k], err_msg=k)
    for k in raw.series:
        np.testing.assert_array_equal(raw.series[k], ref_raw.series[k], err_msg=k)


def test_chunked_compiled_run_is_the_one_shot_run():
    sc = api.load_scenario("scenarios/baseline.toml", {"engine.model": "mean", **LIMITS})
    one = simulate(sc)
    sim = Simulation(sc)
    sim.initialize()
    while not sim.done:
        sim.advance_to(min(round(sim.time_s / sim.h) + 23, sim.ss.timeIntegration.numberOfSteps) * sim.h)
    chunked = sim.finish()
    for k in one.ecu_log:
        np.testing.assert_array_equal(chunked.ecu_log[k], one.ecu_log[k], err_msg=k)
    for k in one.series:
        np.testing.assert_array_equal(chunked.series[k], one.series[k], err_msg=k)
    assert chunked.electrical == one.electrical and chunked.models == one.models


def test_a_sample_the_kernel_cannot_finish_runs_the_reference(monkeypatch):
    """A battery emptied during the run: the compiled chain hands the sample to the reference,
    which fails the run with its own message, as the reference alone does."""
    over = {"engine.model": "mean", "battery.soc_pct": 0.002, "battery.discharge_limit_kW": 80.0}
    sc = api.load_scenario("scenarios/baseline.toml", over)
    with pytest.raises(Exception) as compiled:
        simulate(sc)
    with pytest.raises(Exception) as reference:
        _reference(monkeypatch, lambda: simulate(sc))
    assert type(compiled.value) is type(reference.value)
    assert str(compiled.value) == str(reference.value)
    assert "soc_pct would leave" in str(compiled.value)
    assert float(str(compiled.value).split("t = ")[1].split(" s")[0]) > 0.005     # after some compiled samples
