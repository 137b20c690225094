"""Calibration machinery: declared parameters, residuals, write-back, application to runs."""
import tomllib

import pytest

from twin.workflows.calibrate import calibration, record
from twin.scenario import Scenario, validate_key


def test_declared_parameters_are_valid_and_few():
    sp = calibration.spec()
    assert 1 <= len(sp["parameters"]) <= 14
    for name, p in sp["parameters"].items():
        assert p["lo"] < p["hi"] and p["why"]
        validate_key(name, 0.5 * (p["lo"] + p["hi"]))           # a real data key
        if "value" in p:
            assert p["lo"] <= p["value"] <= p["hi"]
    assert {"cold", "hot"} <= set(sp["targets"])
    n_numbers = sum(m in t for t in sp["targets"].values() for m in ("j_max", "t_start"))
    assert n_numbers == 24                                       # the study's published numbers


def test_residuals():
    targets = {"a": {"j_max": 100.0, "t_start": 0.5}, "b": {"j_max": 50.0}}
    got = {"a": {"j_max": 110.0, "t_start": 0.5}, "b": {"j_max": None}}
    assert calibration.residuals(got, targets) == pytest.approx([0.1, 0.0, 1.0])
    got["a"]["engine_accel_at_ignition_rad_s2"] = 50.0
    got["b"]["engine_accel_at_ignition_rad_s2"] = 300.0
    r = calibration.residuals(got, targets, {"min_engine_accel_at_ignition_rad_s2": 100.0})
    assert r == pytest.approx([0.5, 0.0, 0.1, 0.0, 1.0])
    r = calibration.residuals(got, targets, {"min_engine_accel_at_ignition_rad_s2": 100.0,
                                             "constraint_targets": ["a"]})
    assert r == pytest.approx([0.5, 0.1, 0.0, 1.0])
    assert calibration.target_errors(got, targets) == {"a.j_max": pytest.approx(0.1), "a.t_start": 0.0,
                                                       "b.j_max": None}


def test_identifiability_table_lists_every_target_and_parameter():
    rec = {"identifiability": {"cold.j_max": {"x.a": 0.5, "x.b": -0.01}, "hot.t_start": {"x.a": 0.0, "x.b": 0.2}},
           "singular_values": [0.6, 0.1], "condition_number": 6.0}
    md = record.identifiability_markdown(rec)
    assert "| cold.j_max | +0.50 | -0.01 |" in md and "| hot.t_start | +0.00 | +0.20 |" in md
    assert "Condition number" in md and "6" in md


def test_write_back_round_trips(tmp_path):
    path = tmp_path / "cal.toml"
    path.write_text(calibration.CALIBRATION_FILE.read_text())
    sp = tomllib.loads(path.read_text())
    values = {n: 0.25 * p["lo"] + 0.75 * p["hi"] for n, p in sp["parameters"].items()}
    rec = {"date": "2026-12-14T00:00:00+00:00", "optimizer": "test", "objective": 0.01, "evaluations": 3,
           "wall_s": 1.0, "targets": {"cold": {"j_max": 109.4}}, "achieved": {"cold": {"j_max": 110.0}},
           "relative_error": {"cold.j_max": 0.0055}}
    record.write_file(path, sp, values, rec)
    back = tomllib.loads(path.read_text())
    for n, v in values.items():
        assert back["parameters"][n]["value"] == pytest.approx(v)
        assert back["parameters"][n]["why"] == sp["parameters"][n]["why"]
    assert back["targets"] == sp["targets"]
    assert back["result"]["relative_error"]["cold.j_max"] == pytest.approx(0.0055)


def test_calibrated_values_reach_the_component_data_and_scenario_overrides_win():
    vals = calibration.calibrated_values()
    if not vals:
        pytest.skip("no calibrated values yet")
    name, v = next(iter(vals.items()))
    _, comp, *path = name.split(".")
    data = Scenario.from_dict({}).component(comp)
    node = data
    for p in path:
        node = node[p]
    assert node == pytest.approx(v)
    other = Scenario.from_dict({}).with_overrides({name: v * 1.01}).component(comp)
    node = other
    for p in path:
        node = node[p]
    assert node == pytest.approx(v * 1.01)


def test_ordering_violation():
    """A published ordering ("A has the largest jerk of A-I") is a one-sided penalty: zero when
    it holds, the relative overshoot of the best other run when it does not, 1 when missing."""
    ach = {"A": {"j_max": 200.0, "t_start": 0.9}, "B": {"j_max": 150.0, "t_start": 0.7},
           "E": {"j_max": 90.0, "t_start": 0.6}}
    among = ["A", "B", "E"]
    assert calibration.ordering_violation(ach, {"run": "A", "among": among, "metric": "j_max",
                                                "extreme": "max"}) == 0.0
    assert calibration.ordering_violation(ach, {"run": "B", "among": among, "metric": "j_max",
                                                "extreme": "max"}) == pytest.approx(50.0 / 150.0)
    assert calibration.ordering_violation(ach, {"run": "E", "among": among, "metric": "t_start",
                                                "extreme": "min"}) == 0.0
    assert calibration.ordering_violation(ach, {"run": "A", "among": among, "metric": "t_start",
                                                "extreme": "min"}) == pytest.approx(0.3 / 0.9)
    # a margin asks the extreme to lead: E (0.6 s) beats B (0.7 s) by 14 %, not by 20 %
    assert calibration.ordering_violation(ach, {"run": "E", "among": among, "metric": "t_start",
                                                "extreme": "min"}, 0.2) == pytest.approx((0.6 - 0.56) / 0.6)
    assert calibration.ordering_violation(ach, {"run": "A", "among": among, "metric": "j_max",
                                                "extreme": "max"}, 0.2) == 0.0
    ach["B"]["j_max"] = None
    assert calibration.ordering_violation(ach, {"run": "A", "among": among, "metric": "j_max",
                                                "extreme": "max"}) == 1.0
    r = calibration.residuals(ach, {"A": {"j_max": 200.0}},
                              {"orderings": [{"run": "E", "among": ["A", "E"], "metric": "j_max", "extreme": "min"}]})
    assert r == [0.0, 0.0]
    r = calibration.residuals(ach, {"A": {"j_max": 200.0}},
                              {"orderings": [{"run": "A", "among": ["A", "E"], "metric": "t_start", "extreme": "min"}],
                               "ordering_weight": 5.0})
    assert r == [pytest.approx(5.0 * 0.3 / 0.9), 0.0]


@pytest.mark.parametrize("bad, needle", [({"ordering_marign": 0.01}, "unknown key 'ordering_marign'"),
                                         ({"ordering_margin": -0.1}, "ordering_margin"),
                                         ({"ordering_weight": 0.0}, "ordering_weight")])
def test_bad_constraints_are_named(bad, needle):
    from twin.errors import ScenarioError
    with pytest.raises(ScenarioError, match=needle):
        calibration.check_constraints(bad)
    calibration.check_constraints({"ordering_margin": 0.01, "ordering_weight": 5.0, "orderings": []})


def test_robust_cost():
    """linear = sum of squares; soft_l1 ~ squares for small residuals, ~ 2·f·|r| for large ones."""
    r = [0.01, -0.02, 0.5]
    assert calibration.robust_cost(r) == pytest.approx(0.0001 + 0.0004 + 0.25)
    small = calibration.robust_cost([0.001], "soft_l1", 0.1)
    assert small == pytest.approx(1e-6, rel=1e-3)
    big = calibration.robust_cost([5.0], "soft_l1", 0.1)
    assert big == pytest.approx(2 * 0.1 * 5.0, rel=0.03) and big < 25.0
    with pytest.raises(Exception, match="loss"):
        calibration.robust_cost(r, "l3")


def test_generated_sections_of_the_record_are_replaced_in_place_and_kept():
    md = "# Calibration record\n\nfit text\n"
    a = record.with_section(md, "cross-validation", "## CV\nold")
    b = record.with_section(record.with_section(a, "posterior", "## P"), "cross-validation", "## CV\nnew")
    assert "old" not in b and "new" in b and b.index("## CV") < b.index("## P") and b.startswith(md.rstrip())
    assert set(record.sections(b)) == {"cross-validation", "posterior"}
