"""No command loses a user's file: a property-based test over output places, for every command
that writes (run, study, sensitivity, optimize, validate, tune, fmu), in a short mode.

Each example lays out a place (a folder with foreign files, some named like hevtwin's own
outputs, nested folders, optionally an earlier hevtwin manifest; a file; the current directory;
a path below a file; a read-only folder), runs the command in this process, and asserts:
- every foreign file is still there, byte-identical;
- the command either succeeds and lists what it wrote in the folder's manifest, or fails with
  exit 2 and exactly one line on stderr;
- a folder holding foreign files and no manifest is refused unless --force.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import textwrap
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from twin.outdir import MANIFEST
from twin.workflows.cli import main

ROOT = Path(__file__).resolve().parents[2]
BASELINE = str(ROOT / "scenarios" / "baseline.toml")
SHORT = ["--set", "engine.model=\"mean\"", "--set", "simulation.end_time_s=0.05"]

#: names a user's folder may hold: some are hevtwin's own output names, to catch an overwrite
NAMES = st.sampled_from(["notes.txt", "metrics.json", "results.csv", "report.md", "start.png", "data.csv",
                         "versions.json", "validation.md", "tune.csv", "figures/keep.png", "sub/data.csv",
                         "sub/deeper/x.bin", ".hidden", "hevtwin.fmu"])
CONTENT = st.binary(min_size=0, max_size=64)


def _spec(tmp: Path, name: str, text: str) -> str:
    p = tmp / name
    p.write_text(textwrap.dedent(text))
    return str(p)


def _commands(tmp: Path) -> dict[str, list[str]]:
    """argv (without --out) of each writing command in a short mode."""
    base = json.dumps(BASELINE)
    study = _spec(tmp, "study.toml", f"""
        name = "tiny"
        base = {base}
        [fixed]
        "engine.model" = "mean"
        "simulation.end_time_s" = 0.05
        [sweep]
        "control.scurve_a" = [100]
        """)
    sens = _spec(tmp, "sens.toml", f"""
        base = {base}
        methods = ["morris"]
        [morris]
        trajectories = 2
        [factors]
        "engine.ivc_deg" = [50, 150]
        "engine.coolant_temp_C" = [25, 85]
        """)
    opt = _spec(tmp, "opt.toml", f"""
        base = {base}
        points = ["C"]
        trials = 2
        batch = 2
        [variables]
        "control.scurve_a" = [5, 300]
        """)
    ev = "twin.workflows.runs.standins:bowl"
    return {
        "run": ["run", BASELINE, *SHORT],
        "study": ["study", study, "--workers", "1"],
        "sensitivity": ["sensitivity", sens, "--workers", "1", "--evaluator", ev],
        "optimize": ["optimize", opt, "--workers", "1", "--evaluator", ev],
        # the slow ones are exercised on the places they must refuse (checked before any work)
        "validate": ["validate", "--quick"],
        "tune": ["tune", BASELINE, "--ladder", "default"],
    }


SLOW = {"validate", "tune"}


def _snapshot(root: Path, skip: Path | None = None) -> dict[str, bytes]:
    out = {}
    for p in root.rglob("*"):
        if p.is_file() and not p.is_symlink():
            out[p.relative_to(root).as_posix()] = p.read_bytes()
    return out


def _call(argv: list[str], cwd: Path) -> tuple[int, str]:
    err = io.StringIO()
    old = os.getcwd()
    os.chdir(cwd)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            rc = main(argv)
    finally:
        os.chdir(old)
    return rc, err.getvalue()


def _error_lines(stderr: str) -> list[str]:
    """stderr less progress lines (the study's bar, the run's notes)."""
    return [ln for ln in stderr.splitlines() if ln.startswith("hevtwin:")]


PLACES = st.sampled_from(["foreign_folder", "foreign_folder_force", "hevtwin_folder", "file", "cwd",
                          "parent_of_cwd", "below_a_file", "new_nested", "read_only"])


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(command=st.sampled_from(["run", "study", "sensitivity", "optimize", "validate", "tune"]), place=PLACES,
       files=st.dictionaries(NAMES, CONTENT, min_size=1, max_size=5))
def test_no_command_loses_a_foreign_file(tmp_path_factory, command, place, files):
    tmp = tmp_path_factory.mktemp("place")
    user = tmp / "user"                                   # everything the user owns lives here
    user.mkdir()
    for name, data in files.items():
        (user / name).parent.mkdir(parents=True, exist_ok=True)
        (user / name).write_bytes(data)
    work = user                                           # the command's current directory
    force = []
    if place in ("foreign_folder", "foreign_folder_force"):
        out = user
        work = tmp
        force = ["--force"] if place == "foreign_folder_force" else []
    elif place == "hevtwin_folder":                       # an earlier hevtwin folder the user added to
        out = user
        work = tmp
        (user / MANIFEST).write_text(json.dumps({"written_by": "hevtwin", "files": []}))
    elif place == "file":
        out = user / sorted(files)[0]
    elif place == "cwd":
        out = Path(".")
    elif place == "parent_of_cwd":
        work = user / "sub"
        work.mkdir(exist_ok=True)
        out = Path("..")
    elif place == "below_a_file":
        out = user / sorted(files)[0] / "results"
    elif place == "new_nested":
        out = user / "new" / "deep" / "results"
    else:                                                 # read_only (root may still write: either outcome)
        out = user / "ro"
        out.mkdir()
        out.chmod(0o555)
    if command in SLOW and place in ("hevtwin_folder", "new_nested", "read_only", "foreign_folder_force"):
        return                                            # would run the whole command: covered elsewhere
    before = _snapshot(user)
    if place == "hevtwin_folder":
        before.pop(MANIFEST)
    argv = _commands(tmp)[command] + ["--out", str(out)] + force
    try:
        rc, stderr = _call(argv, work)
    finally:
        if place == "read_only":
            (user / "ro").chmod(0o755)
    after = _snapshot(user)
    for name, data in before.items():
        assert after.get(name) == data, f"{command} at {place}: {name} changed or vanished"
    if rc != 0:
        lines = _error_lines(stderr)
        assert rc == 2 and len(lines) == 1 and lines[0].startswith("hevtwin: error: "), (rc, stderr)
        assert "internal error" not in stderr
    else:
        folder = (work / out).resolve()
        written = json.loads((folder / MANIFEST).read_text())["files"]
        assert written and all((folder / f).is_file() for f in written)
        assert not set(written) & set(before if folder == user else {}), "a foreign file was claimed"
    if place == "foreign_folder":
        assert rc == 2, f"{command} wrote into a folder of foreign files without --force"
    if place in ("file", "cwd", "parent_of_cwd", "below_a_file"):
        assert rc == 2, f"{command} accepted --out at {place}"


def test_rewriting_a_results_folder_replaces_only_its_own_files(tmp_path):
    out = tmp_path / "r"
    rc, err = _call(["run", BASELINE, *SHORT, "--out", str(out)], tmp_path)
    assert rc == 0, err
    (out / "notes.txt").write_text("mine")
    (out / "sub").mkdir()
    (out / "sub" / "data.csv").write_text("1,2\n")
    first = (out / "metrics.json").read_bytes()
    rc, err = _call(["run", BASELINE, *SHORT, "--set", "control.scurve_a=120", "--out", str(out)], tmp_path)
    assert rc == 0, err
    assert (out / "notes.txt").read_text() == "mine" and (out / "sub" / "data.csv").read_text() == "1,2\n"
    assert (out / "metrics.json").read_bytes() != first                # the new run's metrics
    assert not [p for p in out.iterdir() if p.name.startswith(".hevtwin-tmp-")]    # no temporary left


@pytest.mark.parametrize("content, message", [
    (b"\x00\xff\xfe binary", "not a text file"),
    (b"[engine\nmodel = 1", "not valid TOML"),
])
def test_scenario_file_that_is_not_toml_is_one_line(tmp_path, content, message):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(content)
    rc, err = _call(["run", str(bad), "--out", str(tmp_path / "r")], tmp_path)
    assert rc == 2 and message in err and len(_error_lines(err)) == 1
    assert not (tmp_path / "r").exists()
    rc, err = _call(["run", str(tmp_path), "--out", str(tmp_path / "r")], tmp_path)
    assert rc == 2 and "is a folder" in err


@pytest.mark.parametrize("argv, message", [
    (["sensitivity", "SPEC", "--trajectories", "0"], "--trajectories must be at least 1"),
    (["sensitivity", "SPEC", "--sobol-n", "0"], "--sobol-n must be at least 2"),
    (["optimize", "OPT", "--trials", "0"], "--trials must be at least 1"),
    (["optimize", "OPT", "--batch", "0"], "--batch must be at least 1"),
])
def test_zero_counts_are_refused(tmp_path, argv, message):
    cmds = _commands(tmp_path)
    argv = [cmds["sensitivity"][1] if a == "SPEC" else cmds["optimize"][1] if a == "OPT" else a for a in argv]
    rc, err = _call(argv + ["--out", str(tmp_path / "o"), "--evaluator", "twin.workflows.runs.standins:bowl"],
                    tmp_path)
    assert rc == 2 and message in err
    assert not (tmp_path / "o" / "report.md").exists()


def test_fmu_output_checks(tmp_path):
    (tmp_path / "d").mkdir()
    (tmp_path / "mine.fmu").write_bytes(b"not an fmu of ours")
    for out, message in ((tmp_path / "d", "is a folder"), (tmp_path / "mine.fmu", "not written by hevtwin"),
                         (tmp_path / "x.zip", "must end in .fmu")):
        rc, err = _call(["fmu", BASELINE, "--out", str(out)], tmp_path)
        assert rc == 2 and message in err, err
    assert (tmp_path / "mine.fmu").read_bytes() == b"not an fmu of ours"
    assert list((tmp_path / "d").iterdir()) == []


def test_fmu_without_pythonfmu_names_the_extra(tmp_path, monkeypatch):
    import sys
    monkeypatch.setitem(sys.modules, "pythonfmu", None)        # import pythonfmu -> ImportError
    rc, err = _call(["fmu", BASELINE, "--out", str(tmp_path / "x.fmu")], tmp_path)
    assert rc == 2 and "pip install 'hevtwin[fmu]'" in err and len(_error_lines(err)) == 1
    assert not (tmp_path / "x.fmu").exists()


def test_a_failed_save_leaves_the_earlier_results_as_they_were(tmp_path, monkeypatch, baseline_result):
    """All six files are staged first: a figure that fails to draw replaces none of them."""
    from twin import plotting
    out = tmp_path / "r"
    baseline_result.save(out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def broken(*a, **k):
        raise RuntimeError("figure failed")
    monkeypatch.setattr(plotting, "plot_start", broken)
    import dataclasses
    other = dataclasses.replace(baseline_result, metrics={**baseline_result.metrics, "j_max": 1.0})
    with pytest.raises(RuntimeError, match="figure failed"):
        other.save(out)                 # new metrics, but its figure fails: nothing is replaced
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
