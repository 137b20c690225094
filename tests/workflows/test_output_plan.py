"""Every file a command writes is known before its first run: a user's file named like one the
command writes in a subfolder (a study's figure, an optimizer's robustness table) is refused up
front, with one line and exit 2, and no run is made; --force is asked for once, at the start.
Default output folders differ by the --set overrides; calibrate writes only into a checked folder
and --dry-run writes nothing."""
from __future__ import annotations

import json
import os
import textwrap
from pathlib import Path

import pytest

from twin.outdir import MANIFEST, claim, results_name
from twin.workflows.cli import main
from twin.workflows.runs import executors

ROOT = Path(__file__).resolve().parents[2]
BASELINE = str(ROOT / "scenarios" / "baseline.toml")
EV = "twin.workflows.runs.standins:bowl"


def _spec(tmp: Path, name: str, text: str) -> str:
    p = tmp / name
    p.write_text(textwrap.dedent(text))
    return str(p)


@pytest.fixture
def no_runs(monkeypatch):
    """Fail the test if any run is started."""
    def refuse(*a, **k):
        raise AssertionError("a run started before the output folder was checked")
    monkeypatch.setattr(executors, "execute", refuse)


def _refused(capsys, argv, *needles) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    for n in needles:
        assert n in err[0]


def _foreign(folder: Path, name: str, content: bytes = b"mine") -> Path:
    p = folder / name
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(content)
    return p


def test_a_study_refuses_a_users_figure_before_any_run(tmp_path, capsys, no_runs):
    study = _spec(tmp_path, "tiny.toml", f"""
        name = "tiny"
        base = {json.dumps(BASELINE)}
        [fixed]
        "engine.model" = "mean"
        [sweep]
        "control.scurve_a" = [50, 100]
        """)
    out = tmp_path / "out"
    claim(out)                                            # a hevtwin folder (its manifest, no files yet)
    mine = _foreign(out, "figures/tiny__control_scurve_a.png")
    _refused(capsys, ["study", study, "--out", str(out), "--workers", "1"], "figures/tiny__control_scurve_a.png")
    assert mine.read_bytes() == b"mine" and not (out / "results.csv").exists()


def test_sensitivity_refuses_a_users_figure_before_any_run(tmp_path, capsys, no_runs):
    sens = _spec(tmp_path, "sens.toml", f"""
        base = {json.dumps(BASELINE)}
        methods = ["morris"]
        [morris]
        trajectories = 2
        [factors]
        "engine.ivc_deg" = [50, 150]
        "engine.coolant_temp_C" = [25, 85]
        """)
    out = tmp_path / "out"
    out.mkdir()
    mine = _foreign(out, "figures/morris_j_max.png")
    _refused(capsys, ["sensitivity", sens, "--out", str(out), "--force", "--workers", "1", "--evaluator", EV],
             "figures/morris_j_max.png")
    assert mine.read_bytes() == b"mine" and not (out / "results.csv").exists()


def _opt_spec(tmp: Path) -> str:
    return _spec(tmp, "opt.toml", f"""
        base = {json.dumps(BASELINE)}
        points = ["C", "E"]
        trials = 2
        batch = 2
        [variables]
        "control.scurve_a" = [5, 300]
        [robustness]
        draws = 2
        "battery.temperature_C" = [0, 40]
        """)


def test_optimize_refuses_a_users_robustness_table_before_any_run(tmp_path, capsys, no_runs):
    out = tmp_path / "out"
    out.mkdir()
    mine = _foreign(out, "robustness/results.csv")
    _refused(capsys, ["optimize", _opt_spec(tmp_path), "--out", str(out), "--force", "--workers", "1",
                      "--evaluator", EV], "robustness/results.csv")
    assert mine.read_bytes() == b"mine" and not (out / "results.csv").exists()


def test_optimize_per_point_refuses_a_users_file_in_a_points_folder_before_any_run(tmp_path, capsys, no_runs):
    out = tmp_path / "out"
    claim(out)
    mine = _foreign(out, "per_point/E/trials.csv")
    spec = _opt_spec(tmp_path)
    argv = ["optimize", spec, "--out", str(out), "--per-point", "--workers", "1", "--evaluator", EV]
    _refused(capsys, argv, "per_point/ holds files hevtwin did not write", "--force")
    _refused(capsys, argv + ["--force"], "per_point/E/trials.csv")     # never over it, even forced
    assert mine.read_bytes() == b"mine"


def test_optimize_asks_for_force_once_and_then_writes_beside_a_users_subfolder(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    mine = _foreign(out, "robustness/notes.txt")
    spec = _opt_spec(tmp_path)
    argv = ["optimize", spec, "--out", str(out), "--workers", "1", "--evaluator", EV]
    _refused(capsys, argv, "--force")                      # a folder of the user's files, no manifest
    assert main(argv + ["--force"]) == 0
    assert mine.read_bytes() == b"mine"
    assert (out / "robustness" / "results.csv").is_file() and (out / "robustness" / MANIFEST).is_file()


def test_default_folders_differ_by_overrides(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    short = ["--set", 'engine.model="mean"', "--set", "simulation.end_time_s=0.05"]
    assert results_name("baseline") == "baseline"
    a = results_name("baseline", {"operating_point.name": "A"})
    assert a.startswith("baseline-") and a != results_name("baseline", {"operating_point.name": "B"})
    assert results_name("x", {"a": 1, "b": 2}) == results_name("x", {"b": 2, "a": 1})
    for point in ("A", "B"):
        assert main(["run", BASELINE, *short, "--set", f'operating_point.name="{point}"', "--json"]) == 0
        said = json.loads(capsys.readouterr().out)["out"]
        assert Path(said).parts[0] == "results" and (tmp_path / said / "metrics.json").is_file()
    made = sorted(p.name for p in (tmp_path / "results").iterdir())
    assert len(made) == 2 and all(m.startswith("baseline-") for m in made)


def test_calibrate_dry_run_writes_nothing_and_a_real_one_writes_only_into_its_checked_folder(
        tmp_path, monkeypatch, capsys):
    from twin.workflows.calibrate import calibration
    seen = {}

    def fake_calibrate(**kw):                  # the fit itself is tested elsewhere; here: where it writes
        seen.update(kw)
        if kw["history"] is not None:
            kw["history"].open("a").write("{}\n")
        return {"values": {}, "record": {"evaluations": 0, "wall_s": 0.0, "objective": 0.0, "relative_error": {}}}
    monkeypatch.setattr(calibration, "calibrate", fake_calibrate)
    monkeypatch.chdir(tmp_path)
    os.chmod(tmp_path, 0o555)                  # a read-only working directory
    try:
        assert main(["calibrate", "--dry-run"]) == 0
        assert seen["history"] is None and seen["write"] is False
        assert list(tmp_path.iterdir()) == []
    finally:
        os.chmod(tmp_path, 0o755)
    mine = _foreign(tmp_path / "mylog", "history.jsonl", b"my own log\n")
    monkeypatch.setattr(calibration, "CALIBRATION_FILE", tmp_path / "calibration.toml")
    (tmp_path / "calibration.toml").write_text("")
    _refused(capsys, ["calibrate", "--out", str(tmp_path / "mylog"), "--force"], "history.jsonl")
    assert mine.read_bytes() == b"my own log\n"
