"""The per-ECU-sample chain (twin.sample_kernel with bodies.dc_bus_kernel and controllers.ecu_kernel)
compiled against its interpreted form: the same functions, run by Python (their ``py_func``
in-process, or everything under ``HEVTWIN_PYTHON_ECU=1`` in a fresh interpreter): piece by piece on
random in-range inputs, and whole runs (metrics, series and ECU log bit-identical), one-shot and
step-wise; and a sample the law refuses."""
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bodies import dc_bus_kernel
from bodies.jit import interpreted
from controllers import ecu_kernel
from twin import api, sample_kernel
from twin.simulate import Simulation, simulate

pytestmark = pytest.mark.skipif(not sample_kernel.COMPILED,
                                reason="numba not available (or HEVTWIN_PYTHON_ECU set)")

ROOT = Path(__file__).resolve().parents[2]
I1, I2 = -3.179, 2.342
LIMITS = {"battery.charge_limit_kW": 15.0, "battery.discharge_limit_kW": 12.0}


def _sim(over):
    sim = Simulation(api.load_scenario("scenarios/baseline.toml", over))
    sim.initialize()
    return sim


def _speeds(rng, mg1, mg2, u):
    """MG1/MG2 speeds of a random ring/carrier point where both motors have an operating point."""
    while True:
        wR, wC = rng.uniform(-20.0, 120.0), rng.uniform(-30.0, 250.0)
        w1, w2 = float(I1 * wR + (1 - I1) * wC), float(I2 * wR + (1 - I2) * wC)
        if mg1._ctx(w1, u).feasible and mg2._ctx(w2, u).feasible:
            return w1, w2


def test_bus_kernel_is_its_interpreted_form():
    """DcBus.sample (the compiled law on the bus's vector, the battery's state in it) against the
    same law interpreted on a copy, and its limits against Battery.power_limits_W."""
    sim = _sim({"engine.model": "mean"})
    bus = sim.bus
    py_sample = interpreted(dc_bus_kernel.sample)
    rng = np.random.default_rng(5)
    for k in range(400):
        u = bus.voltage_V
        w1, w2 = _speeds(rng, bus.mg1, bus.mg2, u)
        t1, t2 = rng.uniform(-1.3, 1.3, size=2) * (bus.mg1.max_torque_Nm(w1, u), bus.mg2.max_torque_Nm(w2, u))
        if k % 50 == 7:
            bus.battery.charge_limit_kW, bus.battery.discharge_limit_kW = rng.uniform(0, 40, size=2)
        elif k % 50 == 30:
            bus.battery.charge_limit_kW = bus.battery.discharge_limit_kW = None
        S = bus.S.copy()
        want = py_sample(S, bus.P, 1e-3, float(t1), w1, float(t2), w2)
        got = dc_bus_kernel.sample(bus.S, bus.P, 1e-3, float(t1), w1, float(t2), w2)
        assert got[0] == 0 and got == want
        np.testing.assert_array_equal(bus.S, S)
        assert np.shares_memory(bus.S, bus.battery.S)             # the battery's state: a block of the bus's
        assert got[7:] == bus.battery.power_limits_W()
    # beyond MG1's field-weakening limit the law refuses: nothing changes, the view raises MG1's message
    w_far = 50.0 * bus.mg1.max_speed_rad_s(bus.voltage_V)
    S = bus.S.copy()
    assert dc_bus_kernel.sample(bus.S, bus.P, 1e-3, 0.0, w_far, 0.0, 100.0)[0] == dc_bus_kernel.ERR_MG1
    np.testing.assert_array_equal(bus.S, S)
    with pytest.raises(ValueError, match="field-weakening"):
        bus.sample(1e-3, 0.0, w_far, 0.0, 100.0)
    sim.close()


def test_engine_maps_are_the_engines_own():
    """The compiled engine map against each engine's mean_motoring_torque_Nm on floats, across
    the zero-speed band (numpy's tanh passed in) and beyond."""
    for model in ("cylinder", "mean"):
        sim = _sim({"engine.model": model})
        ecu = sim.ecu
        for w in np.concatenate([np.linspace(-60.0, 60.0, 2001), np.linspace(-600.0, 900.0, 1001)]):
            w = float(w)
            th = ecu_kernel.map_tanh_input(w, ecu.map_signed, ecu.map_band)
            assert ecu_kernel.engine_map(ecu.P, w, th) == float(sim.engine.mean_motoring_torque_Nm(w))
        sim.close()


RUN_CASES = {
    "cylinder": {},
    "mean": {"engine.model": "mean"},
    "compensation": {"control.compensation": True},
    "rate limit": {"engine.model": "mean", "control.torque_rate_limit_Nm_s": 2000.0},
    "limits per_motor": {**LIMITS, "battery.limit_rule": "per_motor"},
    "limits net, mean": {**LIMITS, "battery.limit_rule": "net", "engine.model": "mean"},
    "ring priority, mean": {"engine.model": "mean", "control.ring_priority": True},
}
STEPWISE = {"engine.model": "mean", "simulation.end_time_s": 0.7}
FAILING = {"engine.model": "mean", "battery.soc_pct": 0.002, "battery.discharge_limit_kW": 80.0}


def _digest(a) -> str:
    return hashlib.sha256(np.ascontiguousarray(np.asarray(a, dtype=np.float64)).tobytes()).hexdigest()


def _plain(x):
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in sorted(x.items())}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, (bool, np.bool_, str)) or x is None:
        return x if not isinstance(x, np.bool_) else bool(x)
    return float(x).hex()


def _run_record(over) -> dict:
    res = api.run(api.load_scenario("scenarios/baseline.toml", over))
    return {"metrics": _plain({k: v for k, v in res.metrics.items() if k not in ("wall_s", "real_time_factor")}),
            "series": {k: _digest(v) for k, v in res.series.items()},
            "ecu_log": {k: _digest(v) for k, v in res.ecu_log.items()},
            "limits_active": sum(res.metrics["limits_active_samples"].values())}


def _stepwise_record(over) -> dict:
    """Chunks of 0.7 ms and 3 ms, the inputs changed between them; the outputs at every chunk."""
    sim = Simulation(api.load_scenario("scenarios/baseline.toml", over), auto_start=False)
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
    raw = sim.finish()
    return {"outputs": _plain(outs), "stage_start_s": _plain(raw.stage_start_s), "electrical": _plain(raw.electrical),
            "models": _plain(raw.models), "series": {k: _digest(v) for k, v in raw.series.items()},
            "ecu_log": {k: _digest(v) for k, v in raw.ecu_log.items()}}


def _failure_record(over) -> dict:
    try:
        simulate(api.load_scenario("scenarios/baseline.toml", over))
    except Exception as exc:
        return {"type": type(exc).__name__, "message": str(exc)}
    return {"type": None, "message": ""}


def _interpreted(call: str):
    """``call`` (a function of this module on its argument) run in a fresh interpreter with the
    sample chain interpreted (HEVTWIN_PYTHON_ECU=1)."""
    code = (f"import json, sys; sys.path.insert(0, 'tests/equivalence'); import test_sample_kernel as t; "
            f"print(json.dumps({call}))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "HEVTWIN_PYTHON_ECU": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def interpreted_runs():
    return _interpreted("{k: t._run_record(v) for k, v in t.RUN_CASES.items()}")


@pytest.mark.parametrize("case", RUN_CASES)
def test_whole_run_is_bit_identical_to_the_interpreted_chain(case, interpreted_runs):
    compiled = json.loads(json.dumps(_run_record(RUN_CASES[case])))
    assert compiled == interpreted_runs[case]
    if case.startswith("limits"):
        assert compiled["limits_active"] > 100


def test_step_wise_api_is_bit_identical_to_the_interpreted_chain():
    compiled = json.loads(json.dumps(_stepwise_record(STEPWISE)))
    assert compiled == _interpreted("t._stepwise_record(t.STEPWISE)")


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


def test_a_sample_the_law_refuses_stops_the_run_with_the_components_message():
    """A battery emptied during the run: the law refuses the sample, and the run fails with the
    battery's own message (through the DcBus view), compiled and interpreted alike."""
    compiled = _failure_record(FAILING)
    assert compiled == _interpreted("t._failure_record(t.FAILING)")
    assert compiled["type"] == "SimulationError"
    assert "electrical system failed" in compiled["message"] and "soc_pct would leave" in compiled["message"]
    assert float(compiled["message"].split("t = ")[1].split(" s")[0]) > 0.005     # after some samples


def test_a_diverged_speed_names_the_time_and_the_quantity():
    sim = _sim({"engine.model": "mean"})
    v = np.array(sim.plant.mbs.systemData.GetODE2Coordinates_t())
    P = sim.sampler.P
    assert sample_kernel.diverged(v, P) == -1
    for k, (name, bound) in enumerate(sample_kernel.MEASURED.items()):
        for bad in (np.nan, np.inf, -2.0 * bound if np.isfinite(bound) else -np.inf):
            w = v.copy()
            w[int(P[sample_kernel.SP.node + k])] = bad
            assert sample_kernel.diverged(w, P) == k == interpreted(sample_kernel.diverged)(w, P)
    msg = sample_kernel.divergence_message(0.25, "engine", float("inf"))
    assert msg.startswith("run diverged at t = 0.2500 s (engine speed = inf rad/s")
    sim.close()


def test_the_vectors_of_a_run_fit_their_declarations():
    """Every kernel vector of a run has its declared layout's length, its objects read it by name,
    and a declaration names each field once (bodies.layout.Layout)."""
    from bodies import battery_kernel
    from bodies.layout import Layout
    sim = _sim({})
    bus, ecu, sampler = sim.bus, sim.ecu, sim.sampler
    dc_bus_kernel.PARAMS.check(bus.P)
    dc_bus_kernel.STATE.check(bus.S)
    battery_kernel.STATE.check(sim.battery.S)
    ecu_kernel.PARAMS.check(ecu.P)
    ecu_kernel.STATE.check(ecu.S)
    sample_kernel.PARAMS.check(sampler.P)
    assert sim.log.rows.shape[1] == sample_kernel.LOG.size
    assert ecu.state.ring_demand_Nm == ecu.ring_demand_Nm == ecu.S[ecu_kernel.ES.ring_demand_Nm]
    assert sim.battery.soc_pct == bus.state.battery[battery_kernel.STATE.index.soc_pct]
    head = sample_kernel.PARAMS.view(sampler.P)
    np.testing.assert_array_equal(sampler.P[int(head.bus_params_at):int(head.ecu_params_at)], bus.P)
    np.testing.assert_array_equal(sampler.P[int(head.ecu_params_at):], ecu.P)
    with pytest.raises(ValueError):
        Layout("x", ["a", "a"])
    with pytest.raises(ValueError):
        Layout("x", ["a", ("b", 2)]).pack({"a": 1.0, "b": [1.0]})
    with pytest.raises(ValueError):
        Layout("x", ["a"]).check(np.zeros(2))
    sim.close()
