"""Road load and the bench (dynamometer) case."""
import numpy as np
import pytest

from bodies import datafile, vehicle
from twin import api

VEH = datafile.load("vehicle")


def test_road_load_matches_the_formula():
    i0, grade = 4.044, 0.03
    load = vehicle.RoadLoad(VEH, i0, grade)
    for w in (0.0, 5.0, 72.0, 200.0):
        v = w * VEH["wheel_radius_m"] / i0
        assert load(w) == pytest.approx(-float(vehicle.road_force_N(v, VEH, grade)) * VEH["wheel_radius_m"] / i0)
    # at 20 km/h on the flat: rolling resistance 206 N plus 12 N of drag
    v = 20 / 3.6
    assert float(vehicle.road_force_N(v, VEH)) == pytest.approx(1538 * 9.81 * 0.0137 + 0.5 * 0.307 * 1.2 * 2.19 * v**2)


def test_bench_holds_the_ring_speed():
    res = api.run("scenarios/bench.toml")
    s, m = res.series, res.metrics
    assert m["status"] == "ok"
    w_dyno = s["v_vehicle_m_s"] * 4.044 / VEH["wheel_radius_m"]
    assert np.max(np.abs(w_dyno - 27.0)) < 0.005 * 27.0          # the dyno holds its speed
    assert np.mean(s["w_ring_rad_s"]) == pytest.approx(27.0, rel=0.01)   # the ring swings about it
    # EV: the coupling (torque flange) carries the 30 N·m demand before the release
    pre = s["t_s"] < 0.09
    assert np.mean(s["T_ti_shaft_Nm"][pre]) == pytest.approx(30.0, rel=0.02)
    assert m["ti_torque_ptp_Nm"] > 0
