"""hevtwin calibrate --trace: reading recordings (CSV, MDF 4), their effects, and recovery of known
values from SYNTHETIC recordings of the twin at hidden data values.

Recovery (the mean engine, a 1.25 s start): the twin at hidden values of the damper's hysteresis
and the cold ignition speed, with the damper's stop angle also moved (the damper never reaches its
stop in this start, so no channel can pin it), logged with a real file's effects (rates from
100 Hz to 10 kHz in MDF groups, rpm and km/h and bar, a sign flip, quantisation, noise, a time
offset, a missing optional channel, a 60 ms dropout and a 6 ms NaN run). The fit must recover
each pinned value within RECOVERY_TOL of its range and report the stop angle as not identifiable,
left at its prior value.
"""
from __future__ import annotations

import contextlib
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from twin import api
from twin.outdir import MANIFEST, is_hevtwin_png
from twin.scenario import Scenario
from twin.workflows.cli import main
from twin.workflows.compare import make_recording as mr
from twin.workflows.compare.align import resample
from twin.workflows.compare.fit import fit_trace, parse_fit
from twin.workflows.compare.recording import (TWIN_COLUMNS, Channel, TraceError, load_map, load_recording,
                                              split_name)

ROOT = Path(__file__).resolve().parents[2]
BASELINE = str(ROOT / "scenarios" / "baseline.toml")
MEAN = {"engine.model": "mean"}
HYS, IGN, STOP, WARM = ("data.driveline.tds.hysteresis_torque_Nm", "data.engine.ignition.cold_speed_rpm",
                        "data.driveline.tds.stop_angle_deg", "data.engine.ignition.warm_speed_rpm")
HIDDEN = {HYS: 9.0, IGN: 1040.0, STOP: 28.0}
#: a pinned key is recovered within this fraction of its declared range
RECOVERY_TOL = 0.02


@pytest.fixture(scope="module")
def hidden_run():
    return mr.twin_run(BASELINE, MEAN, HIDDEN)


@pytest.fixture(scope="module")
def recordings(hidden_run, tmp_path_factory):
    """The synthetic recording as MF4 (groups at 10 kHz, 1 kHz, 100 Hz), as CSV on a 1 kHz time
    column, and as CSV with every channel at 100 Hz; with the channel map."""
    d = tmp_path_factory.mktemp("rec")
    groups = mr.synthesise(hidden_run, seed=37)
    text = mr.label(HIDDEN, 37, "baseline.toml --set engine.model=mean")
    mr.write_mdf(d / "start.mf4", groups, text)
    mr.write_csv(d / "start.csv", groups, text)
    slow = mr.synthesise(hidden_run, seed=38, rates={c.name: 100.0 for c in mr.CHANNELS})
    mr.write_csv(d / "start_100Hz.csv", slow, text, step_s=0.01)
    (d / "channels.toml").write_text(mr.channel_map_text())
    return d


@contextlib.contextmanager
def legible():
    """Every figure saved inside is checked with twin/figure_check.py (when that module is there):
    no text overlaps or leaves the figure, no data outside its axes, no legend over data."""
    try:
        from twin import figure_check
    except ImportError:
        yield
        return
    with figure_check.checked() as found:
        yield
    assert found and all(not p for _, p, _ in found), [(n, p) for n, p, _ in found if p]


def _prior():
    return api.load_scenario(BASELINE, MEAN)


def _check_recovery(fr, hidden: dict, pinned: list[str], unpinned: list[str]) -> None:
    table = {t.key: t for t in fr.table}
    for k in pinned:
        t = table[k]
        assert t.identifiable, (k, t.why)
        assert abs(t.value - hidden[k]) <= RECOVERY_TOL * (t.hi - t.lo), (k, t.value, hidden[k])
    for k in unpinned:
        t = table[k]
        assert not t.identifiable and t.status == "not identifiable from this recording"
        assert t.value == t.prior          # left at its prior, not fitted to noise
    assert fr.cost_after < 0.5 * fr.cost_before


# --- recovery -----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["start.mf4", "start.csv", "start_100Hz.csv"])
def test_recovers_the_hidden_values_and_flags_the_stop_angle(recordings, name):
    rec = load_recording(recordings / name, recordings / "channels.toml")
    assert "T_mg2_Nm" not in rec.channels and any("MG2Trq" in n for n in rec.notes)    # optional, missing
    sc = _prior()
    fr = fit_trace(rec, sc, parse_fit([f"{HYS},{IGN},{STOP}"], sc), workers=1, starts=4, maxfev=20, refine_starts=1)
    _check_recovery(fr, HIDDEN, [HYS, IGN], [STOP])
    assert abs(fr.offset - mr.OFFSET_S) < 1e-3                      # the logger's clock, found
    assert any("masked" in n for n in fr.notes) and any("interpolated" in n for n in fr.notes) or "100Hz" in name


def test_a_csv_of_the_twins_own_columns_needs_no_map(hidden_run, tmp_path):
    """timeseries.csv's own names, subsampled to 2 ms with noise: no channel map; the stage column
    aligns it (no offset to find); a key without any influence is reported, not fitted."""
    p = tmp_path / "own.csv"
    cols = ["t_s", "w_engine_rad_s", "w_mg1_rad_s", "w_mg2_rad_s", "a_vehicle_m_s2", "T_mg1_Nm", "T_mg2_Nm", "stage"]
    mr.twin_csv(hidden_run, p, step_s=0.002, noise_fraction=0.005, columns=cols)
    rec = load_recording(p)
    assert set(rec.channels) == set(cols) - {"t_s"} and rec.channels["stage"].weight == 0.0
    sc = _prior()
    fr = fit_trace(rec, sc, parse_fit([f"{HYS},{IGN}", WARM], sc), workers=1, starts=4, maxfev=20, refine_starts=1)
    assert fr.aligned.event.name.startswith("B1 release")
    assert abs(fr.offset) < 1e-3
    _check_recovery(fr, HIDDEN, [HYS, IGN], [WARM])
    assert {t.key: t for t in fr.table}[WARM].why == "no influence on the mapped channels"


def test_calibrate_trace_writes_a_checked_folder(recordings, tmp_path, capsys):
    """The command, with its process pool of 2: fit.toml a scenario accepts, the tables, one overlay
    per channel, the resolved scenario and versions, all in the manifest."""
    out = tmp_path / "fit"
    argv = ["calibrate", "--trace", str(recordings / "start.mf4"), "--channels", str(recordings / "channels.toml"),
            "--set", 'engine.model="mean"', "--fit", f"{HYS},{IGN},{STOP}", "--starts", "2", "--maxfev", "8", "--refine", "1",
            "--workers", "2", "--out", str(out)]
    with legible():
        assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "not identifiable from this recording" in printed
    fit = tomllib.loads((out / "fit.toml").read_text())
    assert abs(fit["data"]["driveline"]["tds"]["hysteresis_torque_Nm"] - HIDDEN[HYS]) <= RECOVERY_TOL * 28
    assert "stop_angle_deg" not in fit["data"]["driveline"]["tds"]
    sc = Scenario.from_file(out / "fit.toml")                       # a scenario accepts it as it is
    assert sc.nominal(HYS) == fit["data"]["driveline"]["tds"]["hysteresis_torque_Nm"]
    ident = (out / "identifiability.csv").read_text()
    assert f"{STOP},not identifiable from this recording" in ident
    manifest = (out / MANIFEST).read_text()
    for f in ("fit.toml", "fit.json", "identifiability.csv", "channels.csv", "residuals.csv", "report.md",
              "scenario.toml", "versions.json", "overlay_w_engine_rad_s.png", "overlay_a_vehicle_m_s2.png"):
        assert (out / f).is_file() and f in manifest
    assert is_hevtwin_png(out / "overlay_T_mg1_Nm.png")
    resolved = Scenario.from_file(out / "scenario.toml")
    assert resolved.nominal(IGN) == pytest.approx(fit["data"]["engine"]["ignition"]["cold_speed_rpm"])
    assert resolved.nominal(STOP) == pytest.approx(Scenario.from_file(BASELINE).nominal(STOP))


# --- bad input: one line, exit 2, nothing written -----------------------------------------------
def _refused(capsys, argv, *needles, out: Path | None = None):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    for n in needles:
        assert n in err[0], err[0]
    if out is not None:
        assert not out.exists()


def _csv(tmp: Path, text: str, name: str = "r.csv") -> Path:
    p = tmp / name
    p.write_text(text)
    return p


def _trace_argv(path, out, *extra):
    return ["calibrate", "--trace", str(path), "--set", 'engine.model="mean"', "--fit", HYS, "--out", str(out), *extra]


def test_time_that_goes_back_is_refused(tmp_path, capsys):
    p = _csv(tmp_path, "t_s,w_engine_rad_s\n0,0\n0.001,1\n0.0005,2\n")
    _refused(capsys, _trace_argv(p, tmp_path / "o"), "goes back", "t_s", out=tmp_path / "o")


def test_unknown_unit_is_refused_naming_the_channel(tmp_path, capsys):
    p = _csv(tmp_path, "time [s],w_engine [furlong/s]\n0,0\n0.001,1\n")
    _refused(capsys, _trace_argv(p, tmp_path / "o"), "w_engine [furlong/s]", "unknown unit", out=tmp_path / "o")


def test_a_unit_of_the_wrong_kind_is_refused(tmp_path, capsys):
    p = _csv(tmp_path, "time [s],T_engine [rpm]\n0,0\n0.001,1\n")
    _refused(capsys, _trace_argv(p, tmp_path / "o"), "T_engine [rpm]", "torque", out=tmp_path / "o")


def test_a_mapped_channel_missing_is_refused(recordings, tmp_path, capsys):
    m = tmp_path / "map.toml"
    m.write_text('[channels.EngSpd]\nsignal = "w_engine_rad_s"\nunit = "rpm"\n'
                 '[channels.CrankTorque]\nsignal = "T_engine_Nm"\nunit = "N.m"\n')
    _refused(capsys, _trace_argv(recordings / "start.mf4", tmp_path / "o", "--channels", str(m)),
             "CrankTorque", "not in the recording", out=tmp_path / "o")


def test_a_bad_channel_map_is_refused_naming_the_field(recordings, tmp_path, capsys):
    m = tmp_path / "map.toml"
    m.write_text('[channels.EngSpd]\nsignal = "w_engine_rpm"\n')
    _refused(capsys, _trace_argv(recordings / "start.mf4", tmp_path / "o", "--channels", str(m)),
             "EngSpd", "w_engine_rpm", "w_engine_rad_s")
    m.write_text('[channels.EngSpd]\nsignal = "w_engine_rad_s"\nsign = 2\n')
    _refused(capsys, _trace_argv(recordings / "start.mf4", tmp_path / "o", "--channels", str(m)), "sign must be 1 or -1")


def test_too_few_samples_in_the_window_is_refused(hidden_run, tmp_path, capsys):
    s = hidden_run.series
    t = s["t_s"][::200]                                        # 10 Hz: a handful of samples
    rows = "\n".join(f"{a:.4f},{b:.4f}" for a, b in zip(t, s["w_engine_rad_s"][::200]))
    p = _csv(tmp_path, "t_s,w_engine_rad_s\n" + rows + "\n")
    _refused(capsys, _trace_argv(p, tmp_path / "o"), "w_engine_rad_s", "samples in the start window",
             out=tmp_path / "o")


def test_an_unknown_fit_key_or_a_range_beyond_the_schema_is_refused(recordings, tmp_path, capsys):
    argv = ["calibrate", "--trace", str(recordings / "start.mf4"), "--channels", str(recordings / "channels.toml"),
            "--fit", "data.vehicle.no_such_key", "--out", str(tmp_path / "o")]
    _refused(capsys, argv, "data.vehicle.no_such_key")
    argv[-3] = f"{HYS}=-5:10"
    _refused(capsys, argv, HYS, "beyond the key's range")


def test_trace_options_without_trace_are_refused(tmp_path, capsys):
    _refused(capsys, ["calibrate", "--dry-run", "--channels", "x.toml"], "--channels", "--trace")


def test_mdf_without_asammdf_names_the_extra(recordings, tmp_path, capsys, monkeypatch):
    import builtins
    real = builtins.__import__

    def no_asammdf(name, *a, **k):
        if name.startswith("asammdf"):
            raise ImportError(name)
        return real(name, *a, **k)
    monkeypatch.setattr(builtins, "__import__", no_asammdf)
    _refused(capsys, _trace_argv(recordings / "start.mf4", tmp_path / "o", "--channels",
                                 str(recordings / "channels.toml")), "asammdf", "hevtwin[trace]")


def test_the_output_folder_is_checked_before_any_run(recordings, tmp_path, capsys, monkeypatch):
    from twin.workflows.compare import fit
    monkeypatch.setattr(fit, "prior_run", lambda *a, **k: (_ for _ in ()).throw(AssertionError("a run started")))
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    _refused(capsys, _trace_argv(recordings / "start.mf4", out, "--channels", str(recordings / "channels.toml")),
             "did not write")
    assert (out / "notes.txt").read_text() == "mine" and not (out / MANIFEST).exists()


# --- the recording's effects, one by one --------------------------------------------------------
def test_units_in_column_names():
    assert split_name("w_engine [rpm]") == ("w_engine", "rpm")
    assert split_name("T_engine (N.m)") == ("T_engine", "N.m")
    assert split_name("w_engine_rpm") == ("w_engine", "rpm")
    assert split_name("w_engine_rad_s") == ("w_engine", "rad/s")


def test_rpm_sign_and_scale_become_the_twins_units(tmp_path):
    p = _csv(tmp_path, "# made by hand\ntime [ms],Eng [rpm],Mg1 [rpm],Vs [km/h]\n0,600,-600,36\n1,,-600,\n2,1200,,72\n")
    m = tmp_path / "m.toml"
    m.write_text('[channels.Eng]\nsignal = "w_engine_rad_s"\n[channels.Mg1]\nsignal = "w_mg1_rad_s"\nsign = -1\n'
                 '[channels.Vs]\nsignal = "v_vehicle_m_s"\nscale = 0.5\noffset = 1.0\n')
    rec = load_recording(p, m)
    w = rec.channels["w_engine_rad_s"]
    assert np.allclose(w.t, [0, 0.001, 0.002]) and w.x[0] == pytest.approx(600 * 2 * math.pi / 60)
    assert math.isnan(w.x[1])                                             # an empty cell: no value
    assert rec.channels["w_mg1_rad_s"].x[0] == pytest.approx(600 * 2 * math.pi / 60)
    assert rec.channels["v_vehicle_m_s"].x[0] == pytest.approx(0.5 * 10.0 + 1.0)
    assert rec.comment == "made by hand"


def test_the_map_and_the_file_must_agree_on_a_unit(recordings, tmp_path):
    m = tmp_path / "m.toml"
    m.write_text('[channels.EngSpd]\nsignal = "w_engine_rad_s"\nunit = "rad/s"\n')
    with pytest.raises(TraceError, match="the file says 'rpm'"):
        load_recording(recordings / "start.mf4", m)


def test_repeated_time_stamps_are_merged(tmp_path):
    p = _csv(tmp_path, "t_s,w_engine_rad_s\n0,1\n0.001,2\n0.001,4\n0.002,5\n")
    c = load_recording(p).channels["w_engine_rad_s"]
    assert np.allclose(c.t, [0, 0.001, 0.002]) and np.allclose(c.x, [1, 3, 5])


def test_resampling_means_a_fast_channel_and_interpolates_a_slow_one():
    grid = np.arange(0.0, 1.0, 0.002)
    t_fast = np.arange(0.0, 1.0, 1e-4)
    fast = Channel("a_vehicle_m_s2", "a", t_fast, np.sin(2 * np.pi * 3 * t_fast) + 0.1 * (-1) ** np.arange(len(t_fast)),
                   "m/s2")
    g = resample(fast, grid)
    assert np.max(np.abs(g.y[5:-5] - np.sin(2 * np.pi * 3 * grid[5:-5]))) < 0.01      # the alternation averages out
    t_slow = np.arange(0.0, 1.0, 0.01)
    slow = Channel("T_mg1_Nm", "m", t_slow, 2.0 * t_slow, "N.m")
    assert np.allclose(resample(slow, grid).y[grid <= t_slow[-1]], 2.0 * grid[grid <= t_slow[-1]])


def test_a_short_gap_is_interpolated_and_a_long_one_masked():
    t = np.arange(0.0, 1.0, 0.001)
    x = t.copy()
    x[(t > 0.2) & (t < 0.21)] = np.nan                     # 10 ms: interpolated
    keep = ~((t > 0.5) & (t < 0.6))                         # 100 ms missing: masked
    g = resample(Channel("w_engine_rad_s", "e", t[keep], x[keep], "rad/s"), np.arange(0.0, 1.0, 0.002))
    grid = np.arange(0.0, 1.0, 0.002)
    assert g.valid[(grid > 0.2) & (grid < 0.21)].all()
    assert not g.valid[(grid > 0.505) & (grid < 0.595)].any()
    assert [w for *_, w in g.gaps] == ["interpolated", "masked"]


def test_the_twins_columns_are_the_ones_the_map_knows(hidden_run):
    assert tuple(hidden_run.series) == TWIN_COLUMNS


def test_the_shipped_channel_map_reads():
    m = load_map(ROOT / "scenarios" / "traces" / "channels.toml")
    assert {e.signal for e in m.entries} >= {"w_engine_rad_s", "a_vehicle_m_s2"}


# --- slow: the full version, the crank-angle engine on the shipped recording ---------------------
@pytest.mark.slow
def test_recovers_the_shipped_recordings_hidden_values_with_the_crank_angle_engine():
    d = ROOT / "scenarios" / "traces"
    sc = api.load_scenario(BASELINE)
    for name in ("engine_start.mf4", "engine_start.csv"):
        rec = load_recording(d / name, d / "channels.toml")
        fr = fit_trace(rec, sc, parse_fit([f"{HYS},{IGN},{STOP}", WARM], sc), workers=2, starts=8, maxfev=30)
        _check_recovery(fr, mr.HIDDEN, [HYS, IGN], [STOP, WARM])


@pytest.mark.slow
def test_recovers_a_motor_torque_lag_and_the_damper_rates(tmp_path):
    """Three keys at once (the mean engine): MG1's torque lag (its range from twin/data_schema.py),
    the damper's second-stage rate and hysteresis; the warm ignition speed has no influence."""
    hidden = {HYS: 9.0, "data.mg1.torque_lag_s": 0.006, "data.driveline.tds.stage2_stiffness_Nm_rad": 850.0}
    res = mr.twin_run(BASELINE, MEAN, hidden)
    mr.write_mdf(tmp_path / "lag.mf4", mr.synthesise(res, seed=5), "SYNTHETIC")
    (tmp_path / "channels.toml").write_text(mr.channel_map_text())
    rec = load_recording(tmp_path / "lag.mf4", tmp_path / "channels.toml")
    sc = _prior()
    fr = fit_trace(rec, sc, parse_fit([",".join(hidden), WARM], sc), workers=1, starts=8, refine_starts=2)
    _check_recovery(fr, hidden, list(hidden), [WARM])
    lag = {t.key: t for t in fr.table}["data.mg1.torque_lag_s"]
    assert abs(lag.value - 0.006) < 0.05 * 0.006                      # within 5 % of the value itself


def test_keys_that_trade_off_keep_one_and_a_dead_key_is_named():
    """identifiability() on a made-up Jacobian: of two equal columns the one with the larger
    error is dropped (naming the other), a zero column has no influence, a clear one is kept."""
    from twin.workflows.compare.fit import identifiability
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal(400), rng.standard_normal(400)
    J = np.column_stack([a, a + 1e-5 * rng.standard_normal(400), np.zeros(400), b])
    r = 0.01 * rng.standard_normal(400)
    ident, se, why, sv = identifiability(J, r, 400, 1.0, 4, max_se=0.1)
    assert ident == [False, True, False, True] or ident == [True, False, False, True]
    dropped = 0 if not ident[0] else 1
    assert "trades off against #" + str(1 - dropped) in why[dropped]
    assert why[2] == "no influence on the mapped channels" and math.isinf(se[2])
    assert se[3] < 0.01 and len(sv) == 2


def test_dry_run_fits_and_writes_nothing(recordings, tmp_path, capsys):
    out = tmp_path / "none"
    argv = ["calibrate", "--trace", str(recordings / "start.csv"), "--channels", str(recordings / "channels.toml"),
            "--set", 'engine.model="mean"', "--fit", IGN, "--starts", "0", "--maxfev", "4", "--refine", "1",
            "--workers", "1", "--dry-run", "--out", str(out)]
    assert main(argv) == 0
    assert "cold_speed_rpm" in capsys.readouterr().out and not out.exists()
