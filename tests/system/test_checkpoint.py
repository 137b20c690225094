"""Checkpoints of the step-wise API (twin/checkpoint.py): restore gives the uninterrupted run, bit
for bit, on the same Simulation or a fresh one, through bytes too; another scenario is refused."""
import numpy as np
import pytest

from twin import api
from twin.checkpoint import Checkpoint
from twin.errors import ScenarioError
from twin.simulate import Simulation

SC = api.load_scenario("scenarios/baseline.toml", {"simulation.end_time_s": 1.0})


def _drive(sim, t_from, t_to):
    """Advance in 10 ms chunks, changing the inputs on the way; the float outputs at every chunk."""
    outs = []
    t = t_from
    while t < t_to - 1e-9 and not sim.done:
        t = round(t + 0.01, 10)
        if abs(t - 0.05) < 1e-9:
            sim.set_ring_demand(120.0)
        if abs(t - 0.12) < 1e-9:
            assert sim.request_engine_start()
        if abs(t - 0.3) < 1e-9:
            sim.set_battery_limits(charge_kW=20.0)
        sim.advance_to(t)
        outs.append(sorted((k, v) for k, v in sim.outputs().items() if isinstance(v, float)))
    return outs


def _series_equal(a, b):
    for k in a.series:
        np.testing.assert_array_equal(a.series[k], b.series[k], err_msg=k)
    for k in a.ecu_log:
        np.testing.assert_array_equal(a.ecu_log[k], b.ecu_log[k], err_msg=k)


@pytest.fixture(scope="module")
def straight():
    sim = Simulation(SC, auto_start=False)
    sim.initialize()
    outs = _drive(sim, 0.0, 0.6)
    return outs, sim.finish()


def test_restore_on_the_same_run_continues_bit_identically(straight):
    outs, raw = straight
    sim = Simulation(SC, auto_start=False)
    sim.initialize()
    first = _drive(sim, 0.0, 0.35)
    cp = sim.checkpoint()
    assert cp.time_s == pytest.approx(0.35)
    _drive(sim, 0.35, 0.5)                        # go on, then come back
    sim.restore(cp)
    assert sim.time_s == pytest.approx(0.35)
    again = first + _drive(sim, 0.35, 0.6)
    assert again == outs
    _series_equal(sim.finish(), raw)


def test_restore_into_a_fresh_run_and_through_bytes(straight):
    outs, raw = straight
    sim = Simulation(SC, auto_start=False)
    sim.initialize()
    first = _drive(sim, 0.0, 0.35)
    data = sim.checkpoint().to_bytes()
    sim.close()
    fresh = Simulation(SC, auto_start=False)
    fresh.restore(Checkpoint.from_bytes(data))
    assert first + _drive(fresh, 0.35, 0.6) == outs
    _series_equal(fresh.finish(), raw)


def test_a_checkpoint_of_another_scenario_or_run_is_refused():
    sim = Simulation(SC, auto_start=False)
    sim.initialize()
    sim.advance_to(0.05)
    cp = sim.checkpoint()
    sim.close()
    other = Simulation(SC.with_overrides({"control.scurve_b": 300.0}), auto_start=False)
    with pytest.raises(ScenarioError, match="another scenario"):
        other.restore(cp)
    with pytest.raises(ScenarioError, match="auto_start"):
        Simulation(SC, auto_start=True).restore(cp)
    with pytest.raises(ScenarioError, match="not a hevtwin checkpoint"):
        Checkpoint.from_bytes(b"\x00\x01")
