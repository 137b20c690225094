"""The jerk's phases on whole runs: the compression TDCs the phases count from are where the gas
torque turns, and the phase peaks make up j_max."""
import numpy as np
import pytest

from twin import api
from twin import jerk_events as E


@pytest.mark.parametrize("ica", [65.0, 95.0, 160.0])
def test_the_gas_torque_turns_at_the_compression_tdcs(ica):
    """30° before each computed compression TDC the engine resists the crank, 30° after it drives
    it: the cylinder model and the phase count agree on where the compressions are."""
    r = api.run("scenarios/baseline.toml", {"engine.initial_crank_angle_deg": ica})
    s, m = r.series, r.metrics
    t = s["t_s"]
    travel = E.crank_travel_deg(t, s["w_engine_rad_s"], m["t0"])
    for k in range(2, 5):
        tdc = E.first_tdc_deg(ica) + 180.0 * (k - 1)
        before, after = (E.time_at_travel(t, travel, tdc + d, m["t0"]) for d in (-30.0, 30.0))
        assert np.interp(before, t, s["T_engine_Nm"]) < -50.0 < 50.0 < np.interp(after, t, s["T_engine_Nm"])


def test_the_baseline_jerk_is_set_in_the_run_up_and_the_phases_make_j_max():
    r = api.run("scenarios/baseline.toml")
    m = r.metrics
    phases = {p["phase"]: p for p in m["jerk_phases"]}
    assert list(phases) == list(E.PHASES)
    assert max(p["j_max"] for p in phases.values()) == pytest.approx(m["j_max"])
    top = phases[m["j_max_phase"]]
    assert top["j_max"] == pytest.approx(m["j_max"]) and "compression" in top["event"]
    assert "B1 release" in phases["release"]["event"] and "ignition" in phases["ignition and after"]["event"]
    assert m["j_max_phase"] in r.summary() and "jerk phases" in r.summary()
