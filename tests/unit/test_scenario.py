"""Scenario validation: every bad input is a one-line error naming the key."""
import math

import pytest

from twin.errors import ScenarioError
from twin.scenario import SCHEMA, Scenario, parse_override


@pytest.mark.parametrize("tree,needle", [
    ({"engine": {"foo": 1}}, "engine.foo"),
    ({"enginee": {"model": "mean"}}, "enginee.model"),
    ({"battery": {"soc_pct": 120}}, "battery.soc_pct"),
    ({"battery": {"soc_pct": -1}}, "battery.soc_pct"),
    ({"solver": {"step_s": 0.0}}, "solver.step_s"),
    ({"solver": {"step_s": -1e-4}}, "solver.step_s"),
    ({"operating_point": {"name": "Z"}}, "operating_point.name"),
    ({"engine": {"coolant_temp_C": math.nan}}, "engine.coolant_temp_C"),
    ({"engine": {"coolant_temp_C": math.inf}}, "engine.coolant_temp_C"),
    ({"engine": {"coolant_temp_C": "hot"}}, "engine.coolant_temp_C"),
    ({"control": {"compensation": 1}}, "control.compensation"),
    ({"engine": {"model": "quantum"}}, "engine.model"),
    ({"data": {"engine": {"inertia_kgm2": -0.18}}}, "data.engine.inertia_kgm2"),
    ({"data": {"engine": {"no_such": 1.0}}}, "data.engine.no_such"),
    ({"data": {"nocomponent": {"x": 1.0}}}, "data.nocomponent.x"),
])
def test_bad_input_names_the_key(tree, needle):
    with pytest.raises(ScenarioError) as exc:
        Scenario.from_dict(tree)
    msg = str(exc.value)
    assert needle in msg and "\n" not in msg


def test_defaults_are_valid_and_complete():
    sc = Scenario.from_dict({})
    assert set(sc.values) == set(SCHEMA)
    assert sc["control.torque_rate_limit_Nm_s"] is None


def test_resolved_toml_round_trips(tmp_path):
    sc = Scenario.from_file("scenarios/baseline.toml").with_overrides({"engine.coolant_temp_C": 85,
                                                                        "data.engine.inertia_kgm2": 0.2})
    path = tmp_path / "s.toml"
    path.write_text(sc.to_toml())
    back = Scenario.from_file(path)
    from twin.workflows.calibrate.calibration import calibrated_values
    pinned = {k: v for k, v in calibrated_values().items() if k.startswith("data.")}
    # the resolved file carries every value, plus the calibrated data pinned as explicit overrides
    assert back.explicit() == {**sc.explicit(), **pinned}
    assert back.component("engine")["inertia_kgm2"] == 0.2
    for comp in ("engine", "driveline", "condition_points", "vehicle"):
        assert back.component(comp) == sc.component(comp)


def test_override_parsing():
    assert parse_override("engine.coolant_temp_C=85") == ("engine.coolant_temp_C", 85)
    assert parse_override("control.compensation=true") == ("control.compensation", True)
    assert parse_override("operating_point.name=A") == ("operating_point.name", "A")
    assert parse_override('operating_point.name="B"') == ("operating_point.name", "B")
    with pytest.raises(ScenarioError):
        parse_override("engine.coolant_temp_C")


def test_optional_key_accepts_none():
    sc = Scenario.from_dict({"control": {"torque_rate_limit_Nm_s": 2000.0}})
    assert sc["control.torque_rate_limit_Nm_s"] == 2000.0
    assert sc.with_overrides({"control.torque_rate_limit_Nm_s": "none"})["control.torque_rate_limit_Nm_s"] is None


def test_shipped_scenarios_load():
    base = Scenario.from_file("scenarios/baseline.toml")
    hot = Scenario.from_file("scenarios/hot_start.toml")
    bench = Scenario.from_file("scenarios/bench.toml")
    assert base["engine.coolant_temp_C"] == 25.0 and hot["engine.coolant_temp_C"] == 85.0
    assert {k: v for k, v in hot.explicit().items() if k != "engine.coolant_temp_C"} == \
        {k: v for k, v in base.explicit().items() if k != "engine.coolant_temp_C"}   # only the coolant differs
    assert bench["vehicle.dynamometer"] and bench["operating_point.ring_speed_rad_s"] == 27.0


def test_condition_point_boundary_shape():
    """A-I shape parameters: the reference point keeps its listed speed-scaled torque whatever
    the tilt; a positive tilt makes the low-speed points heavier and the high-speed ones lighter;
    the speed scale moves every point along the speed axis."""
    from twin.operating_point import boundary_torque_Nm, condition_point
    assert boundary_torque_Nm(20.0, 140.0, 20.0, 0.7, 1.3) == pytest.approx(98.0)
    assert boundary_torque_Nm(10.0, 180.0, 20.0, 1.0, 1.0) == pytest.approx(360.0)
    assert boundary_torque_Nm(40.0, 70.0, 20.0, 1.0, 0.0) == pytest.approx(70.0)
    base = {"data.condition_points.boundary_tilt": 0.0, "data.condition_points.speed_scale": 1.0,
            "data.condition_points.ring_torque_scale": 1.0, "data.condition_points.speed_spread": 1.0}
    pts = Scenario.from_dict({}).component("condition_points")
    for name in "ACI":
        sc = Scenario.from_dict({"operating_point": {"name": name}}).with_overrides(base)
        assert condition_point(sc) == pytest.approx((pts[name]["speed_km_h"] / 3.6, pts[name]["ring_torque_Nm"]))
    tilted = {**base, "data.condition_points.boundary_tilt": 1.0, "data.condition_points.speed_scale": 1.5}
    d = {n: condition_point(Scenario.from_dict({"operating_point": {"name": n}}).with_overrides(tilted)) for n in "ACI"}
    assert d["C"][1] == pytest.approx(pts["C"]["ring_torque_Nm"])
    assert d["A"][1] > pts["A"]["ring_torque_Nm"] and d["I"][1] < pts["I"]["ring_torque_Nm"]
    assert d["A"][0] == pytest.approx(1.5 * pts["A"]["speed_km_h"] / 3.6)
    narrow = {**base, "data.condition_points.speed_spread": 0.5}
    v = {n: condition_point(Scenario.from_dict({"operating_point": {"name": n}}).with_overrides(narrow))[0]
         for n in "ACI"}
    assert v["C"] == pytest.approx(pts["C"]["speed_km_h"] / 3.6)
    assert v["A"] / v["C"] == pytest.approx((pts["A"]["speed_km_h"] / pts["C"]["speed_km_h"]) ** 0.5)
    assert v["I"] / v["C"] == pytest.approx((pts["I"]["speed_km_h"] / pts["C"]["speed_km_h"]) ** 0.5)


def test_limit_rule_is_a_checked_choice():
    sc = Scenario.from_dict({}).with_overrides({"battery.limit_rule": "net"})
    assert sc["battery.limit_rule"] == "net"
    with pytest.raises(ScenarioError, match="battery.limit_rule"):
        Scenario.from_dict({}).with_overrides({"battery.limit_rule": "sum"})


def test_a_scenario_survives_pickling_with_its_absent_keys():
    """A Scenario sent to a worker process (pickled) keeps its absent optional keys absent."""
    import pickle

    from twin import api
    sc = api.load_scenario("scenarios/baseline.toml")
    back = pickle.loads(pickle.dumps(sc))
    assert back.hash() == sc.hash() and back.explicit() == sc.explicit()
    assert back["control.torque_rate_limit_Nm_s"] is None
