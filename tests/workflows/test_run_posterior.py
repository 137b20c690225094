"""hevtwin run --posterior N: the scenario at N posterior draws, with the median and 5-95 % band of
j_max, t_start and comfort in the summary, --json and the results folder."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from twin.bands import band, bands
from twin.calibrated import posterior_draws, spec
from twin.workflows.cli import main

from synthetic_posterior import write as _posterior

ROOT = Path(__file__).resolve().parents[2]
BASELINE = str(ROOT / "scenarios" / "baseline.toml")
SHORT = ["--set", 'engine.model="mean"']


def test_bands_are_quantiles_and_never_hide_a_start_that_did_not_happen():
    assert band([1.0, 2.0, 3.0, None, float("nan")]) == {"median": 2.0, "q05": 1.1, "q95": 2.9, "n": 3}
    ms = [{"status": "ok", "j_max": 10.0, "t_start": 0.5}, {"status": "not_started", "j_max": 30.0, "t_start": None},
          None, {"status": "ok", "j_max": 20.0, "t_start": 0.7}]
    b = bands(ms)
    assert (b["draws"], b["started"], b["not_started"], b["failed"]) == (4, 2, 1, 1)
    assert b["t_start"]["n"] == 2 and b["j_max"]["n"] == 3


def test_draws_are_spread_evenly_and_the_same_every_time(tmp_path):
    f = _posterior(tmp_path / "p.csv", 40, 0.05)
    a, b = posterior_draws(8, f), posterior_draws(8, f)
    assert a == b and len(a) == 8 and len({json.dumps(d, sort_keys=True) for d in a}) == 8
    assert set(a[0]) == set(spec()["parameters"])
    from twin.errors import ScenarioError
    with pytest.raises(ScenarioError, match="need 1 to 40"):
        posterior_draws(41, f)
    with pytest.raises(ScenarioError, match="no posterior file"):
        posterior_draws(4, tmp_path / "none.csv")


def test_run_with_posterior_draws_prints_and_writes_the_band(tmp_path, capsys):
    f = _posterior(tmp_path / "p.csv", 8, 0.03)
    out = tmp_path / "out"
    assert main(["run", BASELINE, *SHORT, "--posterior", "4", "--posterior-file", str(f), "--out", str(out),
                 "--workers", "2", "--json"]) == 0
    said = json.loads(capsys.readouterr().out)
    post = said["posterior"]
    assert post["draws"] == 4 and post["started"] + post["not_started"] + post["failed"] == 4
    rows = (out / "posterior_draws.csv").read_text().splitlines()
    assert len(rows) == 5
    j = [float(r.split(",")[-6]) for r in rows[1:] if ",ok," in r]
    assert post["j_max"]["q05"] <= post["j_max"]["median"] <= post["j_max"]["q95"]
    assert min(j) <= post["j_max"]["median"] <= max(j)
    assert "posterior" in json.loads((out / "metrics.json").read_text())


def test_a_posterior_request_beyond_the_file_is_refused_before_any_run(tmp_path, capsys):
    f = _posterior(tmp_path / "p.csv", 3, 0.03)
    out = tmp_path / "out"
    assert main(["run", BASELINE, *SHORT, "--posterior", "5", "--posterior-file", str(f), "--out", str(out)]) == 2
    assert "need 1 to 3" in capsys.readouterr().err and not out.exists()
