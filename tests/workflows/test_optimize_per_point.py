"""hevtwin optimize --per-point: the ECU map by condition point beats one setting where the best
setting differs by point, is read back by the ECU through control.map, and keeps the hardware global."""
import io
import json
import textwrap
import tomllib
from pathlib import Path

import pytest

from twin import ecu_map
from twin.errors import HevtwinError, ScenarioError
from twin.scenario import Scenario
from twin.workflows.optimize.optimize import run_optimize
from twin.workflows.runs.standins import BOWL_A_BY_POINT

ROOT = Path(__file__).resolve().parents[2]
BASE = json.dumps(str(ROOT / "scenarios" / "baseline.toml"))
EVAL = "twin.workflows.runs.standins:bowl_by_point"
SPEC = f"""
base = {BASE}
points = ["A", "C"]
mode = "constrained"
t_start_max = 0.6
trials = 40
batch = 8
per_point_trials = 40
seed = 1
[variables]
"control.scurve_a" = [5, 300]
"engine.ivc_deg" = [50, 150]
[compare]
BC = {{}}
"""


def test_the_map_finds_each_points_own_optimum_and_beats_the_single_setting(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text(textwrap.dedent(SPEC))
    out = tmp_path / "out"
    s = run_optimize(spec, out=out, workers=1, evaluator=EVAL, per_point=True, progress=io.StringIO())
    tree = tomllib.loads((out / "ecu_map.toml").read_text())
    assert tree["keys"] == ["control.scurve_a"]                  # the hardware (IVC) is not mapped
    for p, a_best in BOWL_A_BY_POINT.items():                    # each point near its own bowl minimum
        assert abs(tree["points"][p]["control.scurve_a"] - a_best) < 15.0, (p, tree["points"][p])
    single_a = s.best["control.scurve_a"]
    assert 40.0 < single_a < 200.0                               # one a for both: a compromise
    rows = {r["point"]: r for r in __import__("csv").DictReader((out / "per_point.csv").open())}
    for p in BOWL_A_BY_POINT:                                    # the map, re-run through control.map, is smoother
        assert float(rows[p]["ECU map j_max"]) < float(rows[p]["single setting j_max"])
    report = (out / "per_point.md").read_text()
    assert "smoother than the single setting at 2 of 2 points" in report
    assert (out / "per_point" / "A" / "report.md").is_file()


def test_a_scenario_reads_the_map_at_its_point(tmp_path):
    path = tmp_path / "map.toml"
    path.write_text(ecu_map.dumps(["control.scurve_b", "control.compensation"],
                                  {"A": {"control.scurve_b": 250.0, "control.compensation": True},
                                   "C": {"control.scurve_b": 300.0, "control.compensation": False}}, "t", "test"))
    sc = Scenario.from_file(ROOT / "scenarios" / "baseline.toml").with_overrides({"control.map": str(path)})
    assert (sc["control.scurve_b"], sc["control.compensation"]) == (300.0, False)
    a = sc.with_overrides({"operating_point.name": "A"})
    assert (a["control.scurve_b"], a["control.compensation"]) == (250.0, True)
    assert a.with_overrides({"control.scurve_b": 100.0})["control.scurve_b"] == 250.0   # the map wins
    assert a.hash() != sc.hash()
    with pytest.raises(ScenarioError, match="no entry for point B"):
        sc.with_overrides({"operating_point.name": "B"})


@pytest.mark.parametrize("text, field", [
    ('keys = ["engine.ivc_deg"]\n[points.C]\n"engine.ivc_deg" = 90.0\n', "not an ECU setting"),
    ('keys = ["control.scurve_b"]\n[points.C]\n"control.scurve_b" = -1.0\n', "out of range"),
    ('keys = ["control.scurve_b"]\n[points.Z]\n"control.scurve_b" = 200.0\n', "not one of"),
    ('keys = ["control.scurve_b", "control.scurve_a"]\n[points.C]\n"control.scurve_b" = 200.0\n', "control.scurve_a"),
    ('keys = ["control.nope"]\n[points.C]\n"control.nope" = 1.0\n', "unknown key 'control.nope'"),
])
def test_a_malformed_map_is_one_line_naming_the_field(tmp_path, text, field):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=field):
        Scenario.from_file(ROOT / "scenarios" / "baseline.toml").with_overrides({"control.map": str(path)})


def test_per_point_refuses_a_shared_storage(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text(textwrap.dedent(SPEC))
    with pytest.raises(HevtwinError, match="--storage"):
        run_optimize(spec, out=tmp_path / "o", workers=1, evaluator=EVAL, per_point=True,
                     storage=f"sqlite:///{tmp_path / 'x.db'}", progress=io.StringIO())
    assert not (tmp_path / "o").exists()
