"""Studies: expansion of the shipped files, serial = parallel = Dask, failures, resume, CLI errors, report."""
import io
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from twin.workflows.runs import executors
from twin.workflows.runs.progress import Progress
from twin.workflows.runs.table import COLUMNS, TIMING_COLUMNS, read_table
from twin.workflows.study.study import expand, load_study, run_study

ROOT = Path(__file__).resolve().parents[2]
BASE = json.dumps(str(ROOT / "scenarios" / "baseline.toml"))     # absolute: the study files live in tmp

# two factors, short mean-engine runs that still ignite (cold tf ~0.85 s); coolant 25 and compensation off
# are both the base, so 4 rows need only 3 simulations
MINI = f"""
title = "mini"
base = {BASE}
[fixed]
"simulation.end_time_s" = 1.0
"engine.model" = "mean"
[sweep]
"engine.coolant_temp_C" = [25, 85]
"control.compensation" = [false, true]
"""


def write(tmp: Path, text: str, name: str = "mini.toml") -> Path:
    p = tmp / name
    p.write_text(textwrap.dedent(text))
    return p


def deterministic(rows):
    """Every column but the wall times."""
    return [{c: r[c] for c in COLUMNS if c not in TIMING_COLUMNS} for r in rows]


@pytest.fixture
def count_runs(monkeypatch):
    """Counts simulations actually run (serial backend: run_tree is called in this process)."""
    calls = []
    real = executors.run_tree

    def counting(tree, h=None):
        calls.append(h)
        return real(tree, h)
    monkeypatch.setattr(executors, "run_tree", counting)
    return calls


@pytest.fixture(scope="module")
def serial_mini(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("serial")
    summary = run_study(write(tmp, MINI), out=tmp / "out", workers=1, progress=io.StringIO())
    return summary, read_table(summary.table)


def test_serial_mini_study_table(serial_mini):
    summary, rows = serial_mini
    assert [r["run"] for r in rows] == ["0", "1", "2", "3"]
    assert [(r["factor"], json.loads(r["value"])) for r in rows] == [
        ("engine.coolant_temp_C", 25), ("engine.coolant_temp_C", 85),
        ("control.compensation", False), ("control.compensation", True)]
    assert all(r["status"] == "ok" and r["error"] == "" for r in rows)
    assert summary.executed == 3                                   # the base scenario ran once
    assert rows[0]["scenario_hash"] == rows[2]["scenario_hash"]
    assert deterministic([rows[0]])[0] | {"run": "", "factor": "", "value": "", "overrides": ""} == \
        deterministic([rows[2]])[0] | {"run": "", "factor": "", "value": "", "overrides": ""}
    hot, cold = float(rows[1]["t_start"]), float(rows[0]["t_start"])
    assert hot < cold                                              # the hot engine ignites sooner
    assert json.loads(rows[1]["overrides"]) == {"simulation.end_time_s": 1.0, "engine.model": "mean",
                                                "engine.coolant_temp_C": 85}


def test_parallel_equals_serial(serial_mini, tmp_path):
    _, serial = serial_mini
    summary = run_study(write(tmp_path, MINI), out=tmp_path / "out", workers=2, progress=io.StringIO())
    assert summary.executed == 3
    assert deterministic(read_table(summary.table)) == deterministic(serial)   # bit-identical metrics


def test_dask_local_cluster_equals_local(serial_mini, tmp_path):
    distributed = pytest.importorskip("distributed")
    _, serial = serial_mini
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        summary = run_study(write(tmp_path, MINI), out=tmp_path / "out", scheduler=cluster.scheduler_address,
                            progress=io.StringIO())
    assert summary.executed == 3
    assert deterministic(read_table(summary.table)) == deterministic(serial)


def test_failed_runs_are_rows_and_the_study_goes_on(tmp_path):
    text = f"""
    base = {BASE}
    [fixed]
    "simulation.end_time_s" = 1.0
"engine.model" = "mean"
    [[variant]]
    name = "diverges"
    overrides = {{ "solver.integrator" = "rk44", "solver.step_s" = 1e-3, "output.sample_time_s" = 1e-3 }}
    [[variant]]
    name = "bad value"
    overrides = {{ "engine.coolant_temp_C" = 500 }}
    [[variant]]
    name = "base"
    [[variant]]
    name = "too short to ignite"
    overrides = {{ "simulation.end_time_s" = 0.4 }}
    """
    summary = run_study(write(tmp_path, text), out=tmp_path / "out", workers=2, progress=io.StringIO())
    rows = {json.loads(r["value"]): r for r in read_table(summary.table)}
    assert rows["diverges"]["status"] == "error"
    assert rows["diverges"]["error"].startswith("SimulationError: ")
    assert rows["bad value"]["status"] == "error"
    assert "engine.coolant_temp_C" in rows["bad value"]["error"] and "out of range" in rows["bad value"]["error"]
    assert rows["base"]["status"] == "ok" and float(rows["base"]["j_max"]) > 0
    assert rows["too short to ignite"]["status"] == "not_started"
    assert rows["too short to ignite"]["error"] == "" and rows["too short to ignite"]["t_start"] == ""
    assert all("\n" not in r["error"] for r in rows.values())
    assert rows["diverges"]["scenario_hash"] and rows["bad value"]["scenario_hash"] == ""   # no scenario there
    assert (summary.errors, summary.ok, summary.not_started) == (2, 1, 1)
    assert "## Failed runs" in summary.report.read_text()


def test_resume_after_an_interruption_runs_only_the_missing_rows(tmp_path, monkeypatch, count_runs):
    text = f"""
    base = {BASE}
    [fixed]
    "simulation.end_time_s" = 1.0
"engine.model" = "mean"
    [sweep]
    "engine.coolant_temp_C" = [25, 45, 65, 85]
    """
    study, out = write(tmp_path, text), tmp_path / "out"
    fresh = read_table(run_study(study, out=tmp_path / "fresh", workers=1, progress=io.StringIO()).table)
    assert len(count_runs) == 4

    real = executors.run_tree                           # the counting wrapper

    def interrupted(tree, h=None):
        if len(count_runs) == 6:                         # two more finished, then Ctrl-C
            raise KeyboardInterrupt
        return real(tree, h)
    monkeypatch.setattr(executors, "run_tree", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_study(study, out=out, workers=1, progress=io.StringIO())
    table = out / "results.csv"
    assert len(read_table(table)) == 2                  # flushed as they finished
    with table.open("a") as fh:                         # and a crash in the middle of writing a row
        fh.write("2,x,engine.coolant_temp_C,65,,")

    monkeypatch.setattr(executors, "run_tree", real)
    del count_runs[:]
    summary = run_study(study, out=out, workers=1, resume=True, progress=io.StringIO())
    assert len(count_runs) == 2 and summary.executed == 2 and summary.reused == 2
    assert deterministic(read_table(table)) == deterministic(fresh)

    del count_runs[:]                                   # nothing left to do
    run_study(study, out=out, workers=1, resume=True, progress=io.StringIO())
    assert count_runs == []


@pytest.mark.parametrize("body, expected", [
    (f"base = {BASE}\nswep = 1\n[sweep]\n\"engine.ert_ratio\" = [1.0]", "unknown study key 'swep'"),
    (f"base = {BASE}\n[sweep]\n\"engine.coolant_temp\" = [25, 85]", "unknown key 'engine.coolant_temp'"),
    (f"base = {BASE}\n[sweep]\n\"engine.coolant_temp_C\" = []", "sweep.engine.coolant_temp_C: empty value list"),
    ("base = \"nowhere.toml\"\n[sweep]\n\"engine.coolant_temp_C\" = [25]", "base scenario not found"),
    (f"base = {BASE}\n[[variant]]\nname = \"v\"\noverrides = {{ \"motors.mg3_torque_ratio\" = 1 }}",
     "unknown key 'motors.mg3_torque_ratio'"),
    ("include = [\"missing.toml\"]", "included study file not found"),
])
def test_malformed_study_is_one_line_exit_2(tmp_path, body, expected):
    study = write(tmp_path, body, "bad.toml")
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "twin.workflows.cli", "study", str(study), "--out", str(out)],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
    assert expected in proc.stderr and "bad.toml" in proc.stderr
    assert not out.exists()                              # nothing ran


def test_report_and_one_figure_per_factor(serial_mini):
    summary, rows = serial_mini
    md = summary.report.read_text()
    figs = sorted((summary.out / "figures").glob("*.png"))
    assert [f.name for f in figs] == ["mini__control_compensation.png", "mini__engine_coolant_temp_C.png"]
    assert all(f.stat().st_size > 10_000 for f in figs)
    for f in figs:
        assert f"(figures/{f.name})" in md
    assert f"| 85 | {float(rows[1]['j_max']):.1f} | {float(rows[1]['t_start']):.3f} | ok |" in md
    assert "## Overview" in md
    html = (summary.out / "report.html").read_text()
    assert html.count("<img ") == 2 and "<table>" in html


def test_shipped_studies_cover_model_section_10():
    study = load_study(ROOT / "scenarios" / "studies" / "all.toml")
    runs = expand(study)
    assert all(r.hash and not r.error for r in runs)       # every value of every study is a valid scenario
    shipped = {p.stem for p in (ROOT / "scenarios" / "studies").glob("*.toml")} - {"all"}
    assert {s.path.stem for s in study.specs} == shipped   # all.toml includes every study file
    factors = {r.factor for r in runs}
    for key in ("engine.coolant_temp_C", "engine.ert_ratio", "engine.initial_crank_angle_deg",
                "engine.manifold_pressure_kPa", "engine.ivc_deg", "control.scurve_a", "control.scurve_b",
                "control.scurve_c", "battery.temperature_C", "battery.soc_pct", "battery.discharge_limit_kW",
                "battery.charge_limit_kW", "motors.mg1_torque_ratio", "motors.mg2_torque_ratio",
                "control.torque_rate_limit_Nm_s", "control.compensation", "operating_point.name", "variant"):
        assert key in factors
    synthesis = [r for r in runs if r.study == "synthesis"]
    assert len(synthesis) == 27 and {r.point for r in synthesis} == set("ABCDEFGHI")
    none_run = next(r for r in runs if r.factor == "control.torque_rate_limit_Nm_s" and r.value == "none")
    base = next(r for r in runs if r.factor == "control.compensation" and r.value is False)
    assert none_run.hash == base.hash                       # "none" clears the key: the baseline again


def test_progress_prints_about_every_ten_percent_when_not_a_terminal():
    buf = io.StringIO()
    bar = Progress(37, buf)
    for i in range(37):
        bar.update(failed=i == 3)
    lines = buf.getvalue().splitlines()
    assert 10 <= len(lines) <= 11
    assert "37/37" in lines[-1] and "100%" in lines[-1] and "1 failed" in lines[-1] and "ETA" in lines[0]


def test_strict_exit_code_when_a_run_fails(tmp_path):
    text = f"""
    base = {BASE}
    [fixed]
    "simulation.end_time_s" = 0.3
"engine.model" = "mean"
    [[variant]]
    name = "bad value"
    overrides = {{ "engine.coolant_temp_C" = 500 }}
    [[variant]]
    name = "base"
    """
    study = write(tmp_path, text)
    for flags, code in (([], 0), (["--strict"], 1)):
        proc = subprocess.run([sys.executable, "-m", "twin.workflows.cli", "study", str(study), "--out", str(tmp_path / "o"),
                               "--workers", "1", *flags], capture_output=True, text=True, timeout=300)
        assert proc.returncode == code, proc.stderr
