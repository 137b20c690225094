"""python -m twin.workflows.optimize.samplers: the hypervolume of known fronts, and the comparison on the
bowl stand-in (a curve per sampler and seed, the report, a rerun that redoes nothing, a bad sampler)."""
import csv
import json
from pathlib import Path

import pytest

from twin.workflows.optimize.samplers import REF, hv_curve, hypervolume, main

ROOT = Path(__file__).resolve().parents[2]
SPEC = str(ROOT / "scenarios" / "optimize" / "default.toml")
BOWL = "twin.workflows.runs.standins:bowl"


def test_hypervolume_of_known_fronts():
    front = [(0.2, 0.6), (0.5, 0.3)]
    assert hypervolume(front) == pytest.approx(0.8 * 0.4 + 0.5 * 0.3)          # 0.47
    assert hypervolume(front + [(0.6, 0.7), (1.2, 0.1), (0.1, 1.0)]) == pytest.approx(0.47)   # dominated, outside
    assert hypervolume([]) == 0.0 and hypervolume([(0.0, 0.0)]) == pytest.approx(1.0)
    assert hypervolume([(1.0, 2.0)], ref=(2.0, 4.0)) == pytest.approx(2.0)
    # normalised by the reference point; a failed trial is an evaluation that adds nothing
    evals = [(0, (0.5 * REF[0], 0.5 * REF[1])), (1, None), (2, (0.2 * REF[0], 0.8 * REF[1]))]
    assert hv_curve(evals) == pytest.approx([0.25, 0.25, 0.31])


def table(out: Path, name: str) -> list[dict]:
    with (out / name / "trials.csv").open() as fh:
        return sorted(csv.DictReader(fh), key=lambda r: int(r["trial"]))


def test_samplers_on_the_bowl_stand_in(tmp_path, capsys):
    out = tmp_path / "cmp"
    argv = [SPEC, "--samplers", "nsga2,random", "--seeds", "1,2", "--trials", "12", "--batch", "4",
            "--workers", "1", "--evaluator", BOWL, "--out", str(out)]
    assert main(argv) == 0
    md = (out / "samplers.md").read_text()
    rows = [line.split(" | ") for line in md.splitlines() if line.startswith(("| nsga2 |", "| random |"))]
    assert len(rows) == 4 and (out / "samplers.png").stat().st_size > 10_000
    assert "seeds 1, 2" in md and "Per evaluation once the samplers diverge" in md
    for name, row in zip(("nsga2-s1", "nsga2-s2", "random-s1", "random-s2"), rows):
        trials = table(out, name)
        assert len(trials) == 12 and all(t["state"] == "COMPLETE" for t in trials)
        vals = [(float(t["j_max_worst"]), float(t["t_start_worst"])) for t in trials]
        curve = hv_curve(list(enumerate(vals)))
        assert all(b >= a for a, b in zip(curve, curve[1:])) and 0 < curve[0] < curve[-1] < 1
        assert row[5] == f"{curve[-1]:.4f}" and row[4] == f"{curve[5]:.4f}"      # final, at half the budget
        j, t = min(v for v in vals if v[1] <= 1.05)                              # bowl: every start is feasible
        assert (row[7], row[8]) == (f"{j:.2f}", f"{t:.3f}")
        spec = (out / "specs" / f"{name}.toml").read_text()
        assert f'sampler = "{name.split("-")[0]}"' in spec and f"seed = {name[-1]}" in spec
    assert table(out, "random-s1")[3]["j_max_worst"] != table(out, "random-s2")[3]["j_max_worst"]
    # a rerun finds every search finished: nothing is searched or run again
    record = json.loads((out / "samplers.json").read_text())
    stamp = (out / "nsga2-s1" / "results.csv").stat().st_mtime_ns
    capsys.readouterr()
    assert main(argv) == 0
    assert "searching" not in capsys.readouterr().err
    assert json.loads((out / "samplers.json").read_text()) == record
    assert (out / "nsga2-s1" / "results.csv").stat().st_mtime_ns == stamp


def test_an_unknown_sampler_is_one_line(tmp_path, capsys):
    assert main([SPEC, "--samplers", "nsga2,cmaes", "--out", str(tmp_path / "x"), "--evaluator", BOWL]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "unknown sampler 'cmaes'" in err and not (tmp_path / "x").exists()
