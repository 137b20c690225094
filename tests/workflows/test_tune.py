"""Solver tuning (twin/workflows/tune/): pure ladder / error / recommendation /
write-back functions, then small Exudyn runs (a tiny ladder, the CLI, the live server's API)."""
from __future__ import annotations

import json
import math
import re
import time
import tomllib
import urllib.error
import urllib.request
from dataclasses import replace

import numpy as np
import pytest

from twin import api
from twin.workflows import cli
from twin.workflows import tune
from twin.workflows.tune import Row, Setting, Tolerances

BASE = Setting("generalized_alpha", 1e-4, 0.8, 1e-3, 5e-4)
FAST = {"engine.model": "mean", "simulation.end_time_s": 0.45}   # ~0.1 s per run, the engine does not fire


# --- the ladder ------------------------------------------------------------------------------

@pytest.mark.parametrize("base", [BASE, Setting("generalized_alpha", 1e-4, 0.6, 1.5e-3, 7e-4)])
def test_default_ladder_is_ordered_valid_and_covers_every_dimension(base):
    ref = tune.reference_setting(replace(base, output_sample_s=5e-4, control_sample_s=1e-3)) \
        if base is not BASE else tune.reference_setting(base)
    lad = tune.default_ladder(base, ref)
    assert lad == sorted(lad, key=tune.order_key)
    assert len({s.key() for s in lad}) == len(lad)                       # no duplicates
    assert ref.key() not in {s.key() for s in lad}
    for s in lad:
        assert tune.validate_setting(s) == [], s
        assert s.control_sample_s >= s.step_s and s.output_sample_s >= s.step_s
        assert tune.is_multiple(s.control_sample_s, s.step_s) and tune.is_multiple(s.output_sample_s, s.step_s)
    assert {s.integrator for s in lad} == set(tune.INTEGRATOR_ORDER)
    ga = [s for s in lad if s.integrator == "generalized_alpha"]
    assert {s.spectral_radius for s in ga} >= {0.0, 0.5, 1.0, base.spectral_radius}
    assert len({s.control_sample_s for s in ga}) >= 3 and len({s.output_sample_s for s in ga}) >= 3
    assert any(s.integrator == "rk44" and s.step_s > 2.5e-5 for s in lad)   # the stability probe
    steps = [s.step_s for s in lad if s.integrator == "generalized_alpha"]
    assert steps == sorted(steps) and min(steps) > ref.step_s


def test_validate_setting_names_each_problem():
    assert tune.validate_setting(BASE) == []
    assert "shorter than the step" in " ".join(tune.validate_setting(replace(BASE, control_sample_s=5e-5)))
    assert "not a whole multiple" in " ".join(tune.validate_setting(replace(BASE, step_s=2e-4)))  # 0.5 ms output
    assert "spectral radius" in " ".join(tune.validate_setting(replace(BASE, spectral_radius=1.5)))
    assert tune.snap_up(5e-4, 2e-3) == 2e-3 and tune.snap_up(1e-3, 2.5e-4) == 1e-3
    with pytest.raises(tune.ScenarioError, match="reference"):
        tune.reference_setting(replace(BASE, output_sample_s=3.5e-5))


# --- error metrics ---------------------------------------------------------------------------

def test_trace_error_identical_is_zero_and_a_known_offset_is_that_offset():
    t = np.linspace(0.0, 1.0, 2001)
    y = 3.0 * np.sin(2 * np.pi * 3 * t)
    same = tune.trace_error(t, y, t, y.copy())
    assert same.abs_max == 0.0 and same.rel_max == 0.0
    off = tune.trace_error(t, y, t, y + 0.15)
    assert off.abs_max == pytest.approx(0.15, rel=1e-12)
    assert off.rel_max == pytest.approx(0.15 / np.max(np.abs(y)), rel=1e-12)   # normalised by max |reference|
    # a candidate on another (coarser, shorter) grid: a linear trace interpolates exactly
    t2 = np.linspace(0.0, 0.8, 161)
    lin = tune.trace_error(t, 2.0 * t, t2, 2.0 * t2 - 0.05)
    assert lin.abs_max == pytest.approx(0.05, rel=1e-9)
    assert lin.rel_max == pytest.approx(0.05 / 1.6, rel=1e-9)                  # only the common span counts
    # the window starts at t_from: an offset before it does not count
    early = np.where(t < 0.3, 1.0, 0.0)
    assert tune.trace_error(t, np.ones_like(t), t, np.ones_like(t) + early, t_from=0.3).abs_max == 0.0
    assert math.isinf(tune.trace_error(t, y, t, np.where(t > 0.5, np.nan, y)).rel_max)


def test_growing_error_tells_instability_from_a_transient():
    t = np.linspace(0.0, 1.0, 1000)
    assert tune.growing(1e-6 * np.exp(20 * t) * np.sin(300 * t))
    assert not tune.growing(np.exp(-((t - 0.3) / 0.05) ** 2))
    assert not tune.growing(np.zeros(100))
    shifted = np.where(t > 0.4, np.sin(200 * t), 0.0)             # a later ignition: level, not growing
    assert not tune.growing(shifted)
    assert tune.growing(np.r_[np.zeros(50), np.nan])


def test_compare_scalar_metrics_and_ecu_slips():
    t = np.linspace(0, 1, 101)
    s = {k: np.sin(t) for k in tune.TRACES.values()}
    ref = {"metrics": {"j_max": 10.0, "t_start": 0.5, "t_release": 0.1}, "series": {"t_s": t, **s}}
    run = {"metrics": {"j_max": 10.5, "t_start": 0.503, "t_release": 0.1}, "series": {"t_s": t, **s}}
    errs, _ = tune.compare(ref, run)
    assert errs["j_max"] == pytest.approx(0.05) and errs["t_start"] == pytest.approx(0.003)
    assert errs["jerk"] == errs["speed"] == errs["accel"] == 0.0
    assert tune.rel_diff(None, None) == 0.0 and math.isinf(tune.abs_diff(0.5, None))
    ts, h = 1e-3, 1e-5
    nominal = np.r_[h, np.arange(1, 50) * ts]
    assert tune.ecu_slips(nominal, ts, h) == 0
    late = nominal.copy()
    late[30:] += h
    assert tune.ecu_slips(late, ts, h) == 20


# --- evaluation and recommendation ------------------------------------------------------------

def _row(wall, errs=None, status="ok", ref=False, h=1e-4, growing=None):
    e = {"j_max": 0.001, "jerk": 0.01, "speed": 0.001, "accel": 0.01, "t_start": 0.0}
    e.update(errs or {})
    r = Row(setting=replace(BASE, step_s=h), is_reference=ref, status=status, wall_s=wall, j_max=30.0,
            errors=e, growing=growing or {})
    return tune.evaluate(r, Tolerances(t_start=1e-3))


def test_recommend_picks_the_cheapest_within_tolerance():
    rows = [_row(0.05, {"j_max": 0.2}, h=1e-3),           # cheapest, but over the j_max tolerance
            _row(0.30, h=5e-5), _row(0.12, h=5e-4), _row(0.20, h=1e-4),
            Row(setting=replace(BASE, integrator="rk44", step_s=5e-5), status="diverged", message="t = 0.001 s"),
            _row(0.01, ref=True, h=2e-5)]                 # the reference is never recommended
    assert rows[0].failed == ["j_max"] and not rows[0].qualifies
    rec = tune.recommend(rows, Tolerances(t_start=1e-3))
    assert rec.row is rows[2]
    # equally cheap (within 10 % of the least wall): the one with more margin to its tolerances
    a, b = _row(0.100, {"jerk": 0.049}, h=5e-4), _row(0.105, {"jerk": 0.01}, h=2.5e-4)
    assert tune.recommend([a, b], Tolerances(t_start=1e-3)).row is b
    assert tune.recommend([a, b]).row is a                     # without tolerances: plain cheapest


def test_recommend_refuses_when_nothing_qualifies():
    rows = [_row(0.1, {"jerk": 0.2}), _row(0.2, {"j_max": 0.03}), _row(0.01, ref=True)]
    rec = tune.recommend(rows, Tolerances(t_start=1e-3))
    assert rec.row is None and "no setting" in rec.reason and "jerk" in rec.reason
    assert tune.recommend([], Tolerances()).row is None


def test_a_criterion_most_of_the_ladder_fails_is_named():
    rows = [_row(0.1 * k, {"t_start": 0.014}) for k in range(1, 6)] + [_row(0.9)]
    notes = tune.common_failures(rows)
    assert len(notes) == 1 and "t_start (abs., s) (5 of 6)" in notes[0] and "j_max" not in notes[0]
    assert tune.common_failures(rows[-1:] * 5) == []


def test_evaluate_flags_unstable_only_for_a_large_growing_error():
    grown = _row(0.1, {"jerk": 3.0}, growing={"jerk": True})
    assert grown.status == "unstable" and "UNSTABLE" in grown.flags()
    big_transient = _row(0.1, {"jerk": 3.0}, growing={"jerk": False})
    assert big_transient.status == "ok" and big_transient.failed == ["jerk"]
    assert _row(0.1, {"speed": math.inf}).status == "unstable"
    not_started = tune.evaluate(Row(setting=BASE, status="not_started", wall_s=0.1, j_max=1.0,
                                    errors=dict.fromkeys(tune.CRITERIA, 0.0)), Tolerances(t_start=1e-3), "ok")
    assert "status" in not_started.failed


# --- write-back (text level) ------------------------------------------------------------------

def test_update_toml_text_keeps_comments_and_other_tables():
    text = ("# my scenario\n[engine]\nmodel = \"mean\"  # fast\n\n[solver]\n# solver block\n"
            "integrator = \"rk44\"\nstep_s = 2e-5   # keep this comment\n\n[simulation]\nend_time_s = 2.0\n")
    s = Setting("generalized_alpha", 5e-4, 0.5, 2e-3, 1e-3)
    new = tune.update_toml_text(text, tune.writeback_values(s), comment="# hevtwin tune: test")
    tree = tomllib.loads(new)
    assert tree["solver"] == {"integrator": "generalized_alpha", "step_s": 5e-4, "spectral_radius": 0.5}
    assert tree["control"] == {"sample_time_s": 2e-3} and tree["output"] == {"sample_time_s": 1e-3}
    assert tree["engine"] == {"model": "mean"} and tree["simulation"] == {"end_time_s": 2.0}
    for kept in ("# my scenario", "# fast", "# solver block", "# keep this comment", "# hevtwin tune: test"):
        assert kept in new
    # the added key sits inside [solver], before [simulation]
    assert new.index("spectral_radius") < new.index("[simulation]")
    again = tune.update_toml_text(new, tune.writeback_values(s), comment="# hevtwin tune: second")
    assert again.count("# hevtwin tune:") == 1 and tomllib.loads(again) == tree


# --- runs (Exudyn) ---------------------------------------------------------------------------

def test_tiny_ladder_against_reference_flags_divergence(tmp_path):
    sc = api.load_scenario("scenarios/baseline.toml", FAST)
    base = tune.base_setting(sc)
    ref = tune.reference_setting(base)
    ladder = [replace(base, step_s=5e-4), replace(base, step_s=1e-3, output_sample_s=1e-3),
              replace(base, integrator="rk44", step_s=5e-5)]           # rk44 is unstable above h ≈ 2.5e-5
    rep = tune.tune(sc, ladder, ref, Tolerances(), repeat=1)
    by = {(r.setting.integrator, r.setting.step_s): r for r in rep.rows}
    rk = by[("rk44", 5e-5)]
    assert rk.status == "diverged" and "t = " in rk.message and not rk.qualifies
    assert rep.reference.status == rep.rows[0].status                  # not_started: a short cap
    for h in (5e-4, 1e-3):
        r = by[("generalized_alpha", h)]
        assert r.ran and r.wall_s > 0 and r.rtf > 0
        assert 0.0 < r.errors["jerk"] < 1.0 and r.errors["j_max"] < 0.2 and r.errors["t_start"] == 0.0
    table = rep.table()
    assert "REF" in table and "DIVERGED" in table and "relative to the reference's max |value|" in table
    assert ("RECOMMENDED" in table) == (rep.recommendation.row is not None)
    assert any(f in table for f in (" ok", "over:"))
    out = rep.save(tmp_path / "tune")
    assert (out / "error_vs_cost.png").stat().st_size > 10_000
    data = json.loads((out / "tune.json").read_text())
    assert [r["status"] for r in data["rows"]].count("diverged") == 1
    assert (out / "tune.csv").read_text().count("\n") == len(ladder) + 2


def test_cli_tune_quick_writes_back_a_loadable_scenario(tmp_path, capsys):
    out, target = tmp_path / "out", tmp_path / "tuned.toml"
    argv = ["tune", "scenarios/baseline.toml", "--set", 'engine.model="mean"', "--set", "simulation.end_time_s=0.45",
            "--ladder", "quick", "--repeat", "1", "--quiet", "--out", str(out), "--tol-jerk", "0.05",
            "--tol-jerk-trace", "0.3", "--tol-speed", "0.05"]
    assert cli.main([*argv, "--write-back", str(target)]) == 0
    printed = capsys.readouterr().out
    assert "recommended" in printed and "write-back" in printed
    rec = json.loads((out / "tune.json").read_text())["recommendation"]
    assert rec is not None
    sc = api.load_scenario(target)                                   # loads as a scenario ...
    for key, value in rec["overrides"].items():                      # ... carrying the chosen setting
        assert sc[key] == pytest.approx(value) if isinstance(value, float) else sc[key] == value
    text = target.read_text()
    assert "# hevtwin tune:" in text and "# Baseline engine start" in text     # a copy, comments kept
    base = api.load_scenario("scenarios/baseline.toml")
    assert sc["battery.charge_limit_kW"] == base["battery.charge_limit_kW"]

    # an existing scenario is updated in place: its other tables and comments survive
    own = tmp_path / "own.toml"
    own.write_text("# mine\n[solver]\nintegrator = \"trapezoidal\"  # was\n\n[battery]\nsoc_pct = 60.0  # full-ish\n")
    assert cli.main([*argv, "--write-back", str(own)]) == 0
    new = own.read_text()
    assert "# mine" in new and "# full-ish" in new and "# was" in new
    sc2 = api.load_scenario(own)
    rec2 = json.loads((out / "tune.json").read_text())["recommendation"]     # timing may pick another one
    assert sc2["battery.soc_pct"] == 60.0 and sc2["solver.step_s"] == pytest.approx(rec2["overrides"]["solver.step_s"])


def test_cli_tune_refuses_and_writes_nothing_when_no_setting_qualifies(tmp_path, capsys):
    target = tmp_path / "never.toml"
    code = cli.main(["tune", "scenarios/baseline.toml", "--set", 'engine.model="mean"', "--set",
                     "simulation.end_time_s=0.3", "--ladder", "quick", "--repeat", "1", "--quiet",
                     "--out", str(tmp_path / "o"), "--tol-jerk", "1e-9", "--write-back", str(target)])
    captured = capsys.readouterr()
    assert code == 2 and not target.exists()
    assert "recommended   none" in captured.out
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hevtwin: error:") and "nothing written" in err[0]


# --- the live server's API (no browser) --------------------------------------------------------

def _post(url, body):
    req = urllib.request.Request(url + "api/run", data=json.dumps(body).encode(),
                                 headers={"Content-Type": "application/json"})
    return json.loads(urllib.request.urlopen(req, timeout=10).read())["job"]


def _wait(url, job, timeout=60):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        s = json.loads(urllib.request.urlopen(f"{url}api/job/{job}?have=cand,ref", timeout=10).read())
        if s["state"] != "running" and s["reference_state"] != "running":
            return s
        time.sleep(0.05)
    raise AssertionError(f"job {job} did not finish: {s}")


def test_server_supersedes_stale_runs_and_reports_failures():
    from twin.workflows.tune.server import TuneServer
    srv = TuneServer("scenarios/baseline.toml", {"engine.model": "mean"}, port=0).start()
    try:
        assert srv.httpd.server_address[0] == "127.0.0.1"
        url = srv.url
        slow = _post(url, {"solver": {"step_s": 1e-5}})                      # ~1.2 s
        time.sleep(0.3)
        t0 = time.monotonic()
        fast = _post(url, {"solver": {"step_s": 5e-4}})
        assert time.monotonic() - t0 < 1.0                                  # answered at once
        s_fast = _wait(url, fast)
        s_slow = _wait(url, slow)
        assert s_slow["state"] == "superseded" and "metrics" not in s_slow    # its result never lands
        assert s_fast["state"] == "done" and s_fast["errors"]["values"]["j_max"] < 0.05
        assert s_fast["reference_state"] == "done" and s_fast["latest"] == fast

        bad = _wait(url, _post(url, {"solver": {"integrator": "rk44", "step_s": 5e-5}}))
        # one of two divergence checks catches it first, by the CPU's last bits: either names the time
        assert bad["state"] == "failed" and re.search(r"(diverged|non-finite) at t = \d+\.\d+ s", bad["error"])
        invalid = _wait(url, _post(url, {"solver": {"step_s": 1e-3, "control_sample_s": 5e-4}}))
        assert invalid["state"] == "failed" and "shorter than the step" in invalid["error"]
        unknown = _wait(url, _post(url, {"scenario": {"battery.soc_pct": 50}}))
        assert unknown["state"] == "failed" and "battery.soc_pct" in unknown["error"]
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(urllib.request.Request(url + "api/run", data=b"[1,", method="POST"), timeout=10)
        assert e.value.code == 400
        cfg = json.loads(urllib.request.urlopen(url + "api/config", timeout=10).read())
        assert cfg["reference"]["step_s"] == tune.REFERENCE_STEP_S and "A" in cfg["operating_points"]
    finally:
        srv.stop()


def test_a_start_one_ecu_sample_off_is_within_one_sample():
    """t_start lies on the ECU grid: one sample off, as a difference of sums of steps, passes;
    two samples, or a hair more than one, do not."""
    from twin.workflows.tune.recommend import within
    assert 0.653 - 0.652 > 1e-3 and within(0.653 - 0.652, 1e-3)
    assert not within(0.654 - 0.652, 1e-3) and not within(1.001e-3, 1e-3)
