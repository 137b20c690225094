"""The crank-angle-resolved engine inside the twin: its settings act through the physics."""
import numpy as np
import pytest

from twin import api


@pytest.fixture(scope="module")
def cyl():
    return api.run("scenarios/baseline.toml", {"engine.model": "cylinder"})


def test_cylinder_baseline_plausible(cyl):
    m = cyl.metrics
    assert m["status"] == "ok"
    assert 20.0 < m["j_max"] < 2000.0
    assert 0.2 < m["t_start"] < 1.5
    assert m["ignored_keys"] == []


def test_ripple_reaches_the_driveline(cyl, baseline_result):
    """The compression pulses make the crank torque swing by far more than the mean model's
    smooth resistance; the mean model's jerk is smaller."""
    s = cyl.series
    crank = (s["t_s"] > cyl.metrics["t0"] + 0.25) & (s["t_s"] < cyl.metrics["tf"])
    swing = np.ptp(s["T_engine_Nm"][crank])
    assert swing > 150.0
    assert cyl.metrics["j_max"] > baseline_result.metrics["j_max"]


@pytest.mark.parametrize("key,value", [("engine.ivc_deg", 150.0), ("engine.manifold_pressure_kPa", 60.0),
                                       ("engine.initial_crank_angle_deg", 160.0), ("engine.ert_ratio", 0.6)])
def test_engine_settings_change_the_start(cyl, key, value):
    other = api.run("scenarios/baseline.toml", {"engine.model": "cylinder", key: value})
    assert other.metrics["j_max"] != pytest.approx(cyl.metrics["j_max"], rel=1e-3)


def test_less_trapped_charge_lowers_the_jerk(cyl):
    """Late IVC and a throttled manifold trap less gas: weaker compression pulses, smaller jerk."""
    late = api.run("scenarios/baseline.toml", {"engine.model": "cylinder", "engine.ivc_deg": 150.0})
    assert late.metrics["j_max"] < cyl.metrics["j_max"]


def test_mean_model_ignores_cylinder_keys(baseline_result):
    other = api.run("scenarios/baseline.toml", {"engine.model": "mean", "engine.ivc_deg": 150.0})
    assert other.metrics["j_max"] == baseline_result.metrics["j_max"]
    assert "engine.ivc_deg" in other.metrics["ignored_keys"]
