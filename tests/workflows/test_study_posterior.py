"""hevtwin study --posterior N: every row at N posterior draws (rows with a draw index), the bands in
bands.csv, the report and the figures; --resume keeps finished draws; a user's --set beats the
draw; a draw that did not start is counted, never censored; --validity: the validity map."""
from __future__ import annotations

import csv
import io
import json
import math
import shutil
import textwrap
from pathlib import Path

import numpy as np
import pytest

from twin import figure_check
from twin.calibrated import posterior_draws, spec
from twin.workflows.cli import main
from twin.workflows.runs import executors
from twin.workflows.runs.table import COLUMNS, DRAW_COLUMNS, TIMING_COLUMNS, read_table
from twin.workflows.study import validity
from twin.workflows.study.figures import BAND, PREDICTIVE, RELEASED
from twin.workflows.study.report import write_report
from twin.workflows.study.study import expand, load_study, run_study

from synthetic_posterior import SIGMA_J, write


def _posterior(path: Path, n: int = 6, spread: float = 0.03, seed: int = 0) -> Path:
    return write(path, n, spread, seed)

ROOT = Path(__file__).resolve().parents[2]
BASE = json.dumps(str(ROOT / "scenarios" / "baseline.toml"))
FACTOR = "battery.charge_limit_kW"
# 5 kW: the crank never turns (not started, nominal and every draw); mean engine, short runs
TINY = f"""
title = "tiny"
base = {BASE}
[fixed]
"simulation.end_time_s" = 1.0
"engine.model" = "mean"
[sweep]
"{FACTOR}" = [5, 25, 45]
"""


def _write(tmp: Path, text: str, name: str = "tiny.toml") -> Path:
    p = tmp / name
    p.write_text(textwrap.dedent(text))
    return p


def _csv(path: Path) -> list[dict]:
    with open(path, encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _deterministic(rows):
    return [{c: r[c] for c in DRAW_COLUMNS if c not in TIMING_COLUMNS} for r in rows]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("posterior")
    post = _posterior(tmp / "p.csv")
    study = _write(tmp, TINY)
    summary = run_study(study, out=tmp / "out", workers=2, posterior=4, posterior_file=post, progress=io.StringIO())
    return summary, study, post, read_table(summary.table)


@pytest.fixture
def count_runs(monkeypatch):
    calls = []
    real = executors.run_tree

    def counting(tree, h=None):
        calls.append(h)
        return real(tree, h)
    monkeypatch.setattr(executors, "run_tree", counting)
    return calls


def test_draw_rows_are_ordinary_rows_with_their_index_and_the_draws_values(tiny):
    summary, _, post, rows = tiny
    assert list(rows[0]) == DRAW_COLUMNS
    assert summary.runs == 15 and summary.draws == 4 and summary.executed == 15
    assert [r["draw"] for r in rows] == [""] * 3 + [str(k) for k in range(4) for _ in range(3)]
    draws = posterior_draws(4, post)
    for r in rows[3:]:
        d = draws[int(r["draw"])]
        assert {k: json.loads(r["overrides"])[k] for k in d} == d        # the row reruns on its own
        assert float(r["jerk_filter_Hz"]) == pytest.approx(d["metrics.jerk_filter_Hz"])   # and the draw is what ran
    assert len({r["scenario_hash"] for r in rows}) == 15


def test_bands_are_the_quantiles_of_the_draw_rows_and_a_no_start_is_counted(tiny):
    summary, _, _, rows = tiny
    bands = _csv(summary.bands)
    assert [(b["factor"], json.loads(b["value"])) for b in bands] == [(FACTOR, 5), (FACTOR, 25), (FACTOR, 45)]
    for b in bands:
        mine = [r for r in rows if r["draw"] and r["value"] == b["value"]]
        assert len(mine) == 4 == int(b["draws"])
        for m in ("j_max", "a_w_rms", "vdv", "mtvv", "t_start"):
            vals = [float(r[m]) for r in mine if r[m] and (m != "t_start" or r["status"] == "ok")]
            if not vals:
                assert b[f"{m}_median"] == "" and b[f"{m}_q05"] == ""
                continue
            q05, q50, q95 = (float(b[f"{m}_{q}"]) for q in ("q05", "median", "q95"))
            assert (q05, q50, q95) == pytest.approx(tuple(np.quantile(vals, (0.05, 0.5, 0.95))), rel=1e-12)
            assert q05 <= q50 <= q95 and min(vals) <= q50 <= max(vals)
    five = bands[0]
    assert (five["started"], five["not_started"], five["failed"], five["not_started_draws"]) == ("0", "4", "0",
                                                                                              "0 1 2 3")
    assert five["t_start_median"] == ""                         # never the censored end time
    assert all(r["status"] == "not_started" and r["t_start"] == "" for r in rows if json.loads(r["value"]) == 5)
    assert bands[1]["not_started"] == "0" and bands[1]["t_start_median"] != ""


def test_the_report_and_the_figures_show_the_band(tiny, tmp_path):
    summary, study_path, _, rows = tiny
    md = summary.report.read_text()
    assert "Posterior: every row also ran at 4 draws" in md
    assert "| 5 | " in md and "no start: draws 0, 1, 2, 3" in md
    b25 = next(b for b in _csv(summary.bands) if json.loads(b["value"]) == 25)
    j = [float(b25[f"j_max_{q}"]) for q in ("median", "q05", "q95")]
    assert f"| 25 | {j[0]:.1f} [{j[1]:.1f}, {j[2]:.1f}] |" in md
    out = tmp_path / "again"
    shutil.copytree(summary.out, out)
    with figure_check.checked() as found:
        write_report(out, load_study(study_path), rows, workers=1)
    assert [(name, p) for name, p, _ in found if p] == []
    fig = found[0][2]
    for a in fig.axes:
        labels = a.get_legend_handles_labels()[1]
        assert BAND in labels and "no start" in labels
        fill = next(c for c in a.collections if c.get_label() == BAND)
        assert fill.get_paths()                                # the shaded band is drawn


def test_resume_runs_only_the_missing_draws(tiny, tmp_path, count_runs):
    summary, study, post, rows = tiny
    out = tmp_path / "out"
    shutil.copytree(summary.out, out)
    table = out / "results.csv"
    lines = table.read_text().splitlines(keepends=True)
    kept, gone = lines[:10], lines[10:]                 # the header, the 3 nominal rows, 6 of 12 draw rows
    table.write_text("".join(kept))
    lost = {r["scenario_hash"] for r in rows[9:]}
    again = run_study(study, out=out, workers=1, resume=True, posterior=4, posterior_file=post, progress=io.StringIO())
    assert len(count_runs) == again.executed == len(lost) == len(gone) == 6
    assert set(count_runs) == lost and again.reused == 9
    assert _deterministic(read_table(table)) == _deterministic(rows)


def test_a_users_set_of_a_calibrated_key_wins_over_the_draw(tmp_path):
    post = _posterior(tmp_path / "p.csv")
    study = _write(tmp_path, TINY.replace("[5, 25, 45]", "[25]"))
    summary = run_study(study, out=tmp_path / "out", workers=2, posterior=2, posterior_file=post,
                        overrides={"metrics.jerk_filter_Hz": 20.0}, progress=io.StringIO())
    rows = read_table(summary.table)
    draws = posterior_draws(2, post)
    assert len(rows) == 3 and all(float(r["jerk_filter_Hz"]) == 20.0 for r in rows)
    for r in rows[1:]:
        ov = json.loads(r["overrides"])
        assert ov["metrics.jerk_filter_Hz"] == 20.0
        key = "data.driveline.tds.stop_angle_deg"                 # the draw's other values still apply
        assert ov[key] == draws[int(r["draw"])][key]
    assert len({r["scenario_hash"] for r in rows}) == 3


def test_the_dask_scheduler_runs_the_draws_like_any_rows(tmp_path):
    distributed = pytest.importorskip("distributed")
    post = _posterior(tmp_path / "p.csv")
    study = _write(tmp_path, TINY.replace("[5, 25, 45]", "[25]"))
    local = read_table(run_study(study, out=tmp_path / "local", workers=1, posterior=2, posterior_file=post,
                                 progress=io.StringIO()).table)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        summary = run_study(study, out=tmp_path / "dask", scheduler=cluster.scheduler_address, posterior=2,
                            posterior_file=post, progress=io.StringIO())
    assert summary.executed == 3 and _deterministic(read_table(summary.table)) == _deterministic(local)


def test_a_study_without_posterior_keeps_its_table():
    study = load_study(ROOT / "scenarios" / "studies" / "coolant.toml")
    runs = expand(study)
    assert all(r.draw is None for r in runs) and list(runs[0].key_cells()) == COLUMNS[:6]


@pytest.mark.parametrize("args, said", [
    (["--posterior", "0"], "need 1 to 6"),
    (["--posterior", "7"], "need 1 to 6"),
    (["--posterior", "2", "--posterior-file", "{tmp}/none.csv"], "no posterior file"),
    (["--posterior-file", "{tmp}/p.csv"], "--posterior-file needs --posterior N"),
    (["--validity"], "--validity needs --posterior N"),
])
def test_bad_posterior_input_is_one_line_exit_2_before_any_run(tmp_path, capsys, args, said):
    _posterior(tmp_path / "p.csv")
    study = _write(tmp_path, TINY)
    out = tmp_path / "out"
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    if "--posterior-file" not in args and "--validity" not in args:
        args += ["--posterior-file", str(tmp_path / "p.csv")]
    assert main(["study", str(study), "--out", str(out), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert said in err and len(err.splitlines()) == 1
    assert not out.exists()


# --- the validity map ----------------------------------------------------------------------------

def test_mixture_band_is_the_quantiles_of_the_log_normal_mixture():
    one = validity.mixture_band([100.0], [0.1])
    assert (one["q05"], one["median"], one["q95"]) == pytest.approx((100 * math.exp(-0.1 * 1.6448536), 100.0,
                                                                     100 * math.exp(0.1 * 1.6448536)), rel=1e-6)
    rng = np.random.default_rng(1)
    y, s = np.array([80.0, 100.0, 130.0]), np.array([0.05, 0.1, 0.2])
    k = rng.integers(0, 3, 2_000_000)
    sample = y[k] * np.exp(s[k] * rng.standard_normal(k.size))
    got = validity.mixture_band(list(y), list(s))
    assert [got[q] for q in ("q05", "median", "q95")] == pytest.approx(list(np.quantile(sample, (0.05, 0.5, 0.95))),
                                                                       rel=3e-3)


def test_released_values_missing_from_a_sweep_are_added_in_order(tmp_path):
    study = load_study(_write(tmp_path, TINY))
    added = validity.add_released_values(study, {"c15": {"overrides": {FACTOR: 15.0}, "j_max": 1.0},
                                                 "c25": {"overrides": {FACTOR: 25.0}, "j_max": 1.0},
                                                 "hot": {"overrides": {"engine.coolant_temp_C": 85.0}, "j_max": 1.0}})
    assert study.specs[0].sweep[FACTOR] == [5, 15.0, 25, 45] and len(added) == 1


def test_validity_map_says_which_released_numbers_fall_inside_which_band(tiny, tmp_path, count_runs):
    summary, study, post, rows = tiny
    out = tmp_path / "out"
    shutil.copytree(summary.out, out)
    b = next(b for b in _csv(summary.bands) if json.loads(b["value"]) == 25)
    q05, q95 = float(b["j_max_q05"]), float(b["j_max_q95"])
    y = [float(r["j_max"]) for r in rows if r["draw"] and json.loads(r["value"]) == 25]
    z = 1.6448536
    # the mixture's 95 % quantile lies between min(y) e^(z sigma) and max(y) e^(z sigma)
    assert q95 < min(y) * math.exp(z * SIGMA_J)
    targets = {"inside": {"overrides": {FACTOR: 25}, "j_max": float(b["j_max_median"]),
                          "t_start": float(b["t_start_median"])},
               "near": {"overrides": {FACTOR: 25.0}, "j_max": 0.5 * (q95 + min(y) * math.exp(z * SIGMA_J))},
               "far": {"overrides": {FACTOR: 25}, "j_max": 1.2 * max(y) * math.exp(z * SIGMA_J)},
               "low": {"overrides": {FACTOR: 25}, "j_max": 0.5 * q05},
               "elsewhere": {"overrides": {"engine.coolant_temp_C": 85.0}, "j_max": 100.0}}
    with figure_check.checked() as found:
        again = run_study(study, out=out, workers=1, resume=True, posterior=4, posterior_file=post, validity=True,
                          targets=targets, progress=io.StringIO())
    assert count_runs == [] and again.executed == 0            # the map is made from the finished rows
    md = again.validity.read_text()
    verdict = {line.split(" | ")[0].lstrip("| "): line.rstrip(" |").split(" | ")[-2:]
               for line in md.splitlines() if line.startswith("| ") and " | j_max | " in line and "`" in line}
    assert verdict["inside"] == ["yes", "yes"]
    assert verdict["near"] == ["**no**", "yes"]
    assert verdict["far"] == ["**no**", "**no**"] and verdict["low"] == ["**no**", "**no**"]
    assert "| elsewhere | `engine.coolant_temp_C = 85.0` | j_max | 100 | no study row |" in md
    assert "6 numbers; 5 with a study row: 2 inside the twin's band, 3 inside its predictive band" in md
    assert "(figures/validity__tiny__battery_charge_limit_kW.png)" in md
    vfig = [(n, p, f) for n, p, f in found if f.get_suptitle().startswith("Validity")]
    assert vfig and all(p == [] for _, p, _ in vfig)
    labels = set(vfig[0][2].axes[0].get_legend_handles_labels()[1])
    assert {BAND, PREDICTIVE, RELEASED} <= labels


@pytest.mark.parametrize("name", ["bands.csv", "validity.md", "figures/validity__tiny__battery_charge_limit_kW.png"])
def test_every_file_of_the_posterior_and_the_map_is_claimed_before_any_run(tmp_path, capsys, monkeypatch, name):
    from twin.outdir import claim

    def refuse(*a, **k):
        raise AssertionError("a run started before the output folder was checked")
    monkeypatch.setattr(executors, "execute", refuse)
    post = _posterior(tmp_path / "p.csv")
    out = claim(tmp_path / "out")
    (out / name).parent.mkdir(parents=True, exist_ok=True)
    (out / name).write_text("mine")
    argv = ["study", str(_write(tmp_path, TINY)), "--out", str(out), "--posterior", "2", "--posterior-file", str(post),
            "--validity"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and name in err[0]
    assert (out / name).read_text() == "mine" and not (out / "results.csv").exists()


def test_a_draw_the_scenario_rejects_is_one_line_exit_2_before_any_run(tmp_path, capsys):
    post = _posterior(tmp_path / "p.csv")
    lines = post.read_text().splitlines()
    head = lines[1].split(",")
    row = lines[2].split(",")
    row[head.index("metrics.jerk_filter_Hz")] = "-5.0"
    post.write_text("\n".join([*lines[:2], ",".join(row), *lines[3:]]) + "\n")
    out = tmp_path / "out"
    assert main(["study", str(_write(tmp_path, TINY)), "--out", str(out), "--posterior", "6",
                 "--posterior-file", str(post)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "posterior draw 0: metrics.jerk_filter_Hz = -5" in err[0] and not out.exists()
