"""hevtwin compare: the twin at its current data against a recording; j_max and t_start measured
from the recording by the twin's own definitions; exit 0 within, 1 beyond the tolerances, 2 on
bad input. And the shipped SYNTHETIC recording (scenarios/traces): it reads in both formats, the
two agree, and its generator is deterministic."""
from __future__ import annotations

import contextlib
import json
from pathlib import Path

import numpy as np
import pytest

from twin import api
from twin.outdir import MANIFEST, is_hevtwin_png
from twin.workflows.cli import main
from twin.workflows.compare import make_recording as mr
from twin.workflows.compare.cli import DEFAULT_TOLERANCES, compare
from twin.workflows.compare.recording import load_recording

ROOT = Path(__file__).resolve().parents[2]
BASELINE = str(ROOT / "scenarios" / "baseline.toml")
TRACES = ROOT / "scenarios" / "traces"
MEAN = {"engine.model": "mean"}


@contextlib.contextmanager
def legible():
    """Every figure saved inside is checked with twin/figure_check.py (when that module is there)."""
    try:
        from twin import figure_check
    except ImportError:
        yield
        return
    with figure_check.checked() as found:
        yield
    assert found and all(not p for _, p, _ in found), [(n, p) for n, p, _ in found if p]


@pytest.fixture(scope="module")
def own(tmp_path_factory):
    """The twin (mean engine, current data) as a CSV of its own columns at 1 kHz, with noise."""
    res = api.run(api.load_scenario(BASELINE, MEAN))
    p = tmp_path_factory.mktemp("own") / "own.csv"
    mr.twin_csv(res, p, step_s=0.001, noise_fraction=0.002,
                columns=["t_s", "w_engine_rad_s", "w_mg1_rad_s", "a_vehicle_m_s2", "T_mg1_Nm", "p_b1_Pa", "stage"])
    return res, p


def test_the_recorded_metrics_follow_the_twins_definitions(own):
    """j_max and t_start measured from a recording of the twin itself are the twin's."""
    res, p = own
    cmp, *_ = compare(load_recording(p), api.load_scenario(BASELINE, MEAN))
    rec, tw = cmp["recorded"], cmp["twin"]
    assert rec["how"]["t0"] == rec["how"]["tf"] == "stage channel"
    assert rec["t_start"] == pytest.approx(tw["t_start"], abs=1.5e-3)         # the 1 ms rows
    assert rec["j_max"] == pytest.approx(tw["j_max"], rel=0.03)
    assert cmp["passed"] and max(cmp["nrmse"].values()) < 0.01


def test_without_a_stage_channel_the_start_comes_from_pressure_and_speed(own, tmp_path):
    """No stage: B1 open where its pressure falls to the open pressure, ignition where the
    ECU-filtered engine speed reaches the ignition speed: the twin's t_start within 2 ms."""
    res, p = own
    lines = p.read_text().splitlines()
    head = lines[1].split(",")
    k = head.index("stage")
    q = tmp_path / "nostage.csv"
    q.write_text("\n".join(",".join(c for i, c in enumerate(ln.split(",")) if i != k) for ln in lines[1:]) + "\n")
    cmp, *_ = compare(load_recording(q), api.load_scenario(BASELINE, MEAN))
    assert "B1 pressure" in cmp["recorded"]["how"]["t0"] and "ignition speed" in cmp["recorded"]["how"]["tf"]
    assert cmp["recorded"]["t_start"] == pytest.approx(cmp["twin"]["t_start"], abs=2e-3)


def test_exit_codes_gate_a_pipeline(own, tmp_path, capsys):
    _, p = own
    argv = ["compare", str(p), "--set", 'engine.model="mean"']
    assert main(argv + ["--out", str(tmp_path / "a")]) == 0
    assert "PASS" in capsys.readouterr().out
    # the hidden-value recording against the twin at its current data: beyond a tight tolerance
    off = mr.twin_run(BASELINE, MEAN, {"data.engine.ignition.cold_speed_rpm": 1100.0})
    q = tmp_path / "other.csv"
    mr.twin_csv(off, q, step_s=0.001, noise_fraction=0.002, columns=["t_s", "w_engine_rad_s", "T_mg1_Nm", "stage"])
    with legible():
        assert main(["compare", str(q), "--set", 'engine.model="mean"', "--out", str(tmp_path / "b"),
                     "--tol", "T_mg1_Nm=0.02", "--tol", "t_start=0.01"]) == 1
    out = capsys.readouterr().out
    assert "FAIL" in out and "T_mg1_Nm" in out
    cmp = json.loads((tmp_path / "b" / "compare.json").read_text())
    assert set(cmp["failed"]) == {"T_mg1_Nm", "t_start"} and cmp["tolerances"]["T_mg1_Nm"] == 0.02
    for f in ("compare.json", "channels.csv", "report.md", "scenario.toml", "versions.json", "overlay_T_mg1_Nm.png"):
        assert f in (tmp_path / "b" / MANIFEST).read_text()
    assert is_hevtwin_png(tmp_path / "b" / "overlay_w_engine_rad_s.png")
    # bad input: one line, exit 2, nothing written
    assert main(["compare", str(q), "--tol", "T_mg1_Nm", "--out", str(tmp_path / "c")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1 and not (tmp_path / "c").exists()
    assert main(["compare", str(q), "--tol", "w_engine_rpm=0.1", "--out", str(tmp_path / "c")]) == 2
    assert "w_engine_rpm" in capsys.readouterr().err and not (tmp_path / "c").exists()


def test_the_default_tolerances_are_the_documented_ones():
    text = (ROOT / "docs" / "trace.md").read_text()
    for k, v in DEFAULT_TOLERANCES.items():
        assert f"`{k}` {v:g}" in text


# --- the shipped recording --------------------------------------------------------------------
def test_the_shipped_recording_reads_alike_in_both_formats():
    mf4 = load_recording(TRACES / "engine_start.mf4", TRACES / "channels.toml")
    csv = load_recording(TRACES / "engine_start.csv", TRACES / "channels.toml")
    assert set(mf4.channels) == set(csv.channels) and "T_mg2_Nm" not in mf4.channels
    assert "SYNTHETIC" in mf4.comment and "SYNTHETIC" in csv.comment
    assert round(mf4.channels["a_vehicle_m_s2"].rate_Hz) == 10000 and round(mf4.channels["T_mg1_Nm"].rate_Hz) == 100
    for s in ("w_engine_rad_s", "T_mg1_Nm", "v_vehicle_m_s"):
        a, b = mf4.channels[s], csv.channels[s]
        ok = np.isfinite(b.x)
        assert np.allclose(np.interp(b.t[ok], a.t[np.isfinite(a.x)], a.x[np.isfinite(a.x)]), b.x[ok],
                           atol=1e-3 * np.ptp(b.x[ok]))
    size = sum(f.stat().st_size for f in TRACES.iterdir())
    assert size < 400e3


def test_the_generator_is_deterministic(tmp_path):
    res = mr.twin_run(BASELINE, {**MEAN, "simulation.end_time_s": 0.4}, mr.HIDDEN)
    for name in ("a", "b"):
        g = mr.synthesise(res, seed=37)
        mr.write_csv(tmp_path / f"{name}.csv", g, "SYNTHETIC test")
        mr.write_mdf(tmp_path / f"{name}.mf4", g, "SYNTHETIC test")
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    assert (tmp_path / "a.mf4").read_bytes() == (tmp_path / "b.mf4").read_bytes()
    assert (TRACES / "channels.toml").read_text() == mr.channel_map_text()


def test_compare_on_the_shipped_recording(tmp_path, capsys):
    """The twin at the hidden values reproduces the shipped recording (crank-angle engine)."""
    argv = ["compare", str(TRACES / "engine_start.mf4"), "--channels", str(TRACES / "channels.toml"),
            "--out", str(tmp_path / "o"), "--tol", "channels=0.02", "--tol", "j_max=0.03", "--tol", "t_start=0.01"]
    for k, v in mr.HIDDEN.items():
        argv += ["--set", f"{k}={v}"]
    assert main(argv) == 0, capsys.readouterr().out
