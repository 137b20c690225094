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
