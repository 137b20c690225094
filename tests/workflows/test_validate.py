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


def test_against_baseline_shows_each_cases_change_study_beside_twin():
    """A level error common to all runs cancels; an inert case shows +0 % where the study moved;
    a target without a metric, or a run that did not start, shows a dash."""
    targets = {"cold": {"j_max": 100.0, "t_start": 0.5}, "limit": {"j_max": 130.0, "t_start": 0.45},
               "slow": {"t_start": 1.0}, "stall": {"j_max": 150.0, "t_start": 1.0}, "ordering_only": {"overrides": {}}}
    got = {"cold": {"j_max": 80.0, "t_start": 0.6}, "limit": {"j_max": 80.0, "t_start": 0.54},
           "slow": {"j_max": 3.0, "t_start": None}, "ordering_only": {"j_max": 90.0, "t_start": 0.6},
           "stall": {"j_max": 3.0, "t_start": None, "status": "not_started"}}
    rows = validate.against_baseline(targets, got).splitlines()
    assert "| limit | +30 % | +0 % | -10 % | -10 % |" in rows
    assert "| slow | — | — | +100 % | — |" in rows
    assert "| stall | +50 % | no start | +100 % | no start |" in rows
    assert not any(r.startswith(("| cold ", "| ordering_only ")) for r in rows)
