"""The regression gate of `hevtwin validate` catches a changed result."""
import csv

import pytest

from twin.workflows.validate import validate


@pytest.fixture()
def reference(tmp_path, monkeypatch):
    ref = tmp_path / "regression.csv"
    monkeypatch.setattr(validate, "REFERENCE", ref)
    checks = validate._regression(tmp_path, quick=True, update=True)
    assert checks[0].passed and ref.is_file()
    return ref


def test_unchanged_baseline_passes(tmp_path, reference):
    (check,) = validate._regression(tmp_path, quick=True, update=False)
    assert check.passed, check.value


def test_shifted_reference_fails(tmp_path, reference):
    rows = list(csv.DictReader(reference.open()))
    rows[0]["j_max"] = repr(float(rows[0]["j_max"]) * 1.05)          # 5 % > the 2 % tolerance
    with reference.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (check,) = validate._regression(tmp_path, quick=True, update=False)
    assert not check.passed and "j_max" in check.value


def test_missing_reference_fails(tmp_path, monkeypatch):
    monkeypatch.setattr(validate, "REFERENCE", tmp_path / "none.csv")
    (check,) = validate._regression(tmp_path, quick=True, update=False)
    assert not check.passed


def test_a_known_disagreement_gates_on_its_own_recorded_value(tmp_path):
    sp = {"targets": {"a": {"j_max": 100.0, "t_start": 1.0}, "b": {"j_max": 50.0}}}
    known = {"a.j_max": {"twin": 70.0, "study": 100.0, "error": -0.3, "evidence": "why"}}
    got = {"a": {"j_max": 70.5, "t_start": 1.05}, "b": {"j_max": 53.0}}
    checks = validate._calibration(sp, got, known)
    assert checks[0].name.startswith("known disagreement: a j_max") and checks[0].passed      # 0.7 % drift
    assert all(c.passed for c in checks)
    moved = validate._calibration(sp, {**got, "a": {"j_max": 72.2, "t_start": 1.05}}, known)
    assert not moved[0].passed                                                               # 3.1 % drift
    missed = validate._calibration(sp, got, {})
    assert not next(c for c in missed if "a j_max" in c.name).passed                         # -29.5 %: a miss


def test_update_records_each_miss_and_keeps_its_evidence(tmp_path):
    sp = {"targets": {"a": {"j_max": 100.0, "t_start": 1.0}, "b": {"j_max": 50.0}}}
    got = {"a": {"j_max": 70.0, "t_start": 1.02}, "b": {"j_max": 60.0}}
    path = tmp_path / "known.toml"
    out = validate.write_known(sp, got, {"a.j_max": {"evidence": "the damper"}}, path)
    assert set(out) == {"a.j_max", "b.j_max"} and out["a.j_max"]["evidence"] == "the damper"
    assert validate.read_known(path)["b.j_max"]["error"] == pytest.approx(0.2)


def test_the_nearest_no_start_edge_is_found_by_stepping_out_and_bisecting():
    from twin.workflows.calibrate.cliffs import edge_along
    fails_below = lambda limit: (lambda values: [v >= limit for v in values])
    e = edge_along("c", "battery.charge_limit_kW", 52.3, fails_below(40.0), None)
    assert e.edge == pytest.approx(40.0, rel=0.02) and e.distance == pytest.approx(12.3 / 52.3, rel=0.05)
    assert not e.flagged
    near = edge_along("c", "battery.charge_limit_kW", 41.0, fails_below(40.0), None)
    assert near.flagged and near.distance < 0.05
    ica = edge_along("c", "engine.initial_crank_angle_deg", 95.0, lambda vs: [60 < v < 110 for v in vs], None)
    assert ica.edge == pytest.approx(110.0, abs=1.0) and ica.distance == pytest.approx(15.0 / 180.0, abs=0.01)
    none = edge_along("c", "battery.temperature_C", 30.0, lambda vs: [True] * len(vs), None)
    assert none.edge is None and none.distance is None and not none.flagged


def test_the_shipped_fit_passes_every_calibration_gate():
    """At the fit in use every published number is within 10 % of the study, or a known
    disagreement (scenarios/reference/known_disagreements.toml, each with its evidence) within 2 %
    of its recorded value, and the A-I orderings hold: hevtwin validate's calibration gates pass out
    of the box."""
    from twin.workflows.calibrate import structure
    from twin.workflows.calibrate.calibration import spec
    known = validate.read_known()
    assert known and all(k["evidence"] for k in known.values())
    targets, runs = structure.runs({})
    bad = [(c.name, c.value) for c in validate._calibration(spec(), runs, known) if not c.passed]
    assert bad == []
