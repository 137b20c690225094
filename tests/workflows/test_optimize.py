"""hevtwin optimize: the known minimum of a stand-in, the Pareto front, --resume, a smoke run on the
twin, malformed specs."""
import csv
import io
import json
import textwrap
import tomllib
from pathlib import Path

import pytest

from twin.errors import ScenarioError
from twin.workflows.cli import main
from twin.workflows.optimize.optimize import load_spec, run_optimize, seed_params
from twin.workflows.runs.standins import BOWL_MIN
from twin.workflows.runs.table import read_table

ROOT = Path(__file__).resolve().parents[2]
BASE = json.dumps(str(ROOT / "scenarios" / "baseline.toml"))
BOWL = "twin.workflows.runs.standins:bowl"

SPEC = f"""
base = {BASE}
points = ["A", "C"]
mode = "constrained"
t_start_max = 0.5
trials = 60
batch = 8
seed = 1
[variables]
"control.scurve_a" = [5, 300]
"engine.ivc_deg" = [50, 150]
"control.compensation" = {{ values = [false, true] }}
[compare]
BC = {{}}
synthesis = {{ "engine.ivc_deg" = 150, "control.compensation" = true }}
"""


def write(tmp: Path, text: str, name: str = "spec.toml") -> Path:
    p = tmp / name
    p.write_text(textwrap.dedent(text))
    return p


def trials(out: Path) -> list[dict]:
    with (out / "trials.csv").open() as fh:
        return list(csv.DictReader(fh))


def test_the_optimiser_finds_the_known_minimum_of_a_stand_in(tmp_path):
    out = tmp_path / "out"
    s = run_optimize(write(tmp_path, SPEC), out=out, workers=1, evaluator=BOWL, progress=io.StringIO())
    assert s.trials == 60 and s.new_trials == 60
    assert s.best["control.compensation"] is False
    assert s.best["control.scurve_a"] == pytest.approx(BOWL_MIN["control.scurve_a"], abs=8)
    assert s.best["engine.ivc_deg"] == pytest.approx(BOWL_MIN["engine.ivc_deg"], abs=8)
    assert 10.0 <= s.best_values[0] < 10.8            # the minimum is 10 (worst point A)
    best = tomllib.loads((out / "best.toml").read_text())
    assert best["control"]["scurve_a"] == s.best["control.scurve_a"] and best["control"]["compensation"] is False
    with (out / "points.csv").open() as fh:
        pts = {r["point"]: r for r in csv.DictReader(fh)}
    assert set(pts) == {"A", "C", "worst"}
    assert float(pts["A"]["optimum j_max"]) == pytest.approx(s.best_values[0])
    assert float(pts["C"]["BC j_max"]) == pytest.approx(20.0)    # a = 100, IVC 50: 4 + 16
    for f in ("pareto.png", "report.md", "report.html", "results.csv", "optuna.db"):
        assert (out / f).is_file(), f
    # the bound: no feasible trial is slower than it, and the optimum is feasible
    assert all(float(t["t_start_worst"]) <= 0.5 for t in trials(out) if t["feasible"] == "True")


def test_pareto_mode_front_and_resume(tmp_path):
    spec = write(tmp_path, SPEC.replace('mode = "constrained"', 'mode = "pareto"').replace("trials = 60", "trials = 12"))
    out = tmp_path / "out"
    first = run_optimize(spec, out=out, workers=1, evaluator=BOWL, progress=io.StringIO())
    rows = trials(out)
    front = [(float(t["j_max_worst"]), float(t["t_start_worst"])) for t in rows if t["pareto"] == "True"]
    done = [(float(t["j_max_worst"]), float(t["t_start_worst"])) for t in rows if t["state"] == "COMPLETE"]
    assert front and all(not (j2 <= j and t2 <= t and (j2, t2) != (j, t)) for j, t in front for j2, t2 in done)
    # resume: 6 more trials, the 12 done stay (their runs are not simulated again)
    hashes = {r["scenario_hash"] for r in read_table(out / "results.csv")}
    again = run_optimize(spec, out=out, workers=1, evaluator=BOWL, resume=True, trials=18, progress=io.StringIO())
    assert again.trials == 18 and again.new_trials == 6
    # only the new trials' new settings ran (the comparisons and the earlier trials came from the table)
    assert 0 < again.executed <= 6 * 2
    assert len({r["scenario_hash"] for r in read_table(out / "results.csv")} - hashes) == again.executed
    assert [t["j_max_worst"] for t in trials(out)][:12] == [t["j_max_worst"] for t in rows]
    # without --resume the search starts again
    fresh = run_optimize(spec, out=out, workers=1, evaluator=BOWL, trials=6, progress=io.StringIO())
    assert fresh.trials == 6
    assert first.executed >= 12 * 2


def test_resume_proposes_an_interrupted_trial_again(tmp_path):
    import optuna
    spec = write(tmp_path, SPEC.replace("trials = 60", "trials = 4").replace("batch = 8", "batch = 4"))
    out = tmp_path / "out"
    run_optimize(spec, out=out, workers=1, evaluator=BOWL, progress=io.StringIO())
    study = optuna.load_study(study_name="spec", storage=f"sqlite:///{out / 'optuna.db'}")
    lost = study.ask({"control.scurve_a": optuna.distributions.FloatDistribution(5, 300),
                      "engine.ivc_deg": optuna.distributions.FloatDistribution(50, 150),
                      "control.compensation": optuna.distributions.CategoricalDistribution([False, True])})
    # (a process killed here leaves the trial RUNNING)
    again = run_optimize(spec, out=out, workers=1, evaluator=BOWL, resume=True, trials=5, progress=io.StringIO())
    rows = trials(out)
    assert [r["state"] for r in rows] == ["COMPLETE"] * 4 + ["FAIL", "COMPLETE"]
    assert "interrupted" in rows[4]["error"] and again.new_trials == 1
    assert json.loads(rows[5]["control.scurve_a"]) == lost.params["control.scurve_a"]


def test_robust_mode_takes_the_worst_case_over_the_draws(tmp_path):
    from twin.workflows.runs.standins import bowl
    spec_path = write(tmp_path, SPEC.replace("trials = 60", "trials = 8").replace("[compare]", """[uncertain]
        "engine.ivc_deg" = { offset = [-10, 10] }
        "control.scurve_a" = { offset = [-5, 5] }
        [robust]
        draws = 3
        [compare]"""))
    out = tmp_path / "out"
    s = run_optimize(spec_path, out=out, workers=1, evaluator=BOWL, progress=io.StringIO())
    spec = load_spec(spec_path)
    draws = spec.draw_values()
    assert len(draws) == 3 and spec.runs_per_trial == 2 * 3
    rows = read_table(out / "results.csv")
    assert len(rows) == (8 + 2 + 1) * 2 * 3          # trials, BC and synthesis, the optimum: points x draws
    t0 = trials(out)[0]
    a, ivc = json.loads(t0["control.scurve_a"]), json.loads(t0["engine.ivc_deg"])
    comp = json.loads(t0["control.compensation"])
    expect = max(bowl({"control": {"scurve_a": a + d["control.scurve_a"], "compensation": comp},
                       "engine": {"ivc_deg": ivc + d["engine.ivc_deg"]},
                       "operating_point": {"name": "A"}})["j_max"] for d in draws)
    assert float(t0["j_max_worst"]) == pytest.approx(expect)
    assert "× 3 draws" in (out / "report.md").read_text() and s.best is not None


def test_smoke_on_the_twin(tmp_path):
    spec = write(tmp_path, f"""
        base = {BASE}
        points = ["C", "E"]
        t_start_max = 1.0
        trials = 2
        batch = 2
        [fixed]
        "engine.model" = "mean"
        "simulation.end_time_s" = 1.0
        [variables]
        "control.scurve_b" = [300, 500]
        "control.ring_priority" = {{ values = [false, true] }}
        [compare]
        BC = {{}}
        """)
    out = tmp_path / "out"
    s = run_optimize(spec, out=out, workers=1, progress=io.StringIO())
    assert s.trials == 2 and s.executed <= 2 * 2 + 2 + 2
    for f in ("best.toml", "trials.csv", "points.csv", "pareto.png", "report.md", "results.csv"):
        assert (out / f).stat().st_size > 0, f
    report = (out / "report.md").read_text()
    assert "| C |" in report and "| worst |" in report


def test_the_known_settings_seed_the_search(tmp_path):
    """Each [compare] setting inside the variables' ranges is one of the first trials, the base's
    values filling what it leaves out; one outside a range is left out."""
    import optuna
    spec_path = write(tmp_path, f"""
        base = {BASE}
        points = ["C"]
        t_start_max = 1.0
        trials = 3
        batch = 3
        [fixed]
        "engine.model" = "mean"
        "simulation.end_time_s" = 1.0
        [variables]
        "control.scurve_b" = [300, 500]
        "control.compensation" = {{ values = [false, true] }}
        [compare]
        BC = {{}}
        comp = {{ "control.compensation" = true, "control.scurve_b" = 350 }}
        slow = {{ "control.scurve_b" = 50 }}
        """)
    spec = load_spec(spec_path)
    assert seed_params(spec) == {"BC": {"control.scurve_b": 400.0, "control.compensation": False},
                                 "comp": {"control.scurve_b": 350.0, "control.compensation": True}}
    out = tmp_path / "out"
    run_optimize(spec_path, out=out, workers=1, progress=io.StringIO())
    study = optuna.load_study(study_name="spec", storage=f"sqlite:///{out / 'optuna.db'}")
    first = [t.params for t in sorted(study.trials, key=lambda t: t.number)[:2]]
    assert first == list(seed_params(spec).values())
    assert "seeded with **BC**, **comp**" in (out / "report.md").read_text()


def test_a_comfort_index_as_the_objective(tmp_path):
    """objective = "vdv": the trials' worst case is the worst VDV of their runs, and the report says so."""
    spec = write(tmp_path, f"""
        base = {BASE}
        points = ["C"]
        objective = "vdv"
        t_start_max = 1.0
        trials = 2
        batch = 2
        [fixed]
        "engine.model" = "mean"
        "simulation.end_time_s" = 1.0
        [variables]
        "control.scurve_b" = [300, 500]
        """)
    out = tmp_path / "out"
    s = run_optimize(spec, out=out, workers=1, progress=io.StringIO())
    rows = list(csv.DictReader((out / "results.csv").open()))
    vdv = [float(r["vdv"]) for r in rows if r["study"] == "optimum"]
    assert vdv and s.best_values[0] == pytest.approx(max(vdv))
    report = (out / "report.md").read_text()
    assert "worst-case vdv" in report and "m/s^1.75" in report


@pytest.mark.parametrize("top, tables, field", [
    ('mode = "fastest"', "", "mode: expected one of"),
    ('mode = "constrained"', "", "t_start_max: the constrained mode needs"),
    ("t_start_max = -1", "", "t_start_max: expected a positive"),
    ('points = ["A", "Z"]', "", "points:"),
    ("trials = 0", "", "top level.trials"),
    ('objective = "t_start"', "", "objective: expected one of"),
    ('objective = "comfort"', "", "objective: expected one of"),
    ("", '[uncertain]\n"engine.ivc_deg" = [50, 60]', "uncertain.engine.ivc_deg: a decision variable"),
    ("", "[compare]\noptimum = {}", "compare.optimum"),
    ("", '[compare]\nBC = { "engine.ivc_deg" = 999 }', "compare.BC"),
])
def test_a_malformed_spec_names_the_field(tmp_path, top, tables, field):
    spec = write(tmp_path, f'base = {BASE}\n{top}\n[variables]\n"engine.ivc_deg" = [50, 150]\n{tables}\n')
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")):
        load_spec(spec)


def test_a_malformed_spec_is_one_line_exit_2(tmp_path, capsys):
    spec = write(tmp_path, f'base = {BASE}\n[variables]\n"control.scurve_a" = {{ range = [5, 300], log = "yes" }}\n')
    assert main(["optimize", str(spec), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "variables.control.scurve_a.log" in err
    assert not (tmp_path / "o").exists()


def test_a_folder_in_use_stops_both_commands(tmp_path):
    """The study lock guards the output folders of sensitivity and optimize too (host elsewhere: in use)."""
    from twin.errors import HevtwinError
    from twin.workflows.sensitivity.sensitivity import run_sensitivity
    out = tmp_path / "out"
    out.mkdir()
    (out / ".study.lock").write_text("1 some-other-host\n")
    with pytest.raises(HevtwinError, match="in use by another study"):
        run_optimize(write(tmp_path, SPEC), out=out, workers=1, evaluator=BOWL, progress=io.StringIO())
    sens = write(tmp_path, f'base = {BASE}\n[factors]\n"engine.ivc_deg" = [50, 150]\n"engine.coolant_temp_C" = [25, 85]\n',
                 "sens.toml")
    with pytest.raises(HevtwinError, match="in use by another study"):
        run_sensitivity(sens, out=out, workers=1, evaluator=BOWL, progress=io.StringIO())
    from twin.outdir import MANIFEST
    assert sorted(p.name for p in out.iterdir() if p.name != MANIFEST) == [".study.lock"]


def test_the_goal_against_the_synthesis_counts_points_and_dominance():
    from types import SimpleNamespace

    from twin.workflows.optimize import report as R
    spec = SimpleNamespace(objective="j_max", points=["A", "B", "C"], t_start_max=1.05)
    pp = {"optimum": {"A": (50.0, 1.0), "B": (40.0, 0.6), "C": (45.0, 0.7)},
          "synthesis": {"A": (30.0, 1.6), "B": (41.0, 0.5), "C": (60.0, 0.8)}}
    text = R.goal_sentence(spec, pp, {"optimum": (50.0, 1.0), "synthesis": (60.0, 1.6)})
    assert "no harsher in j_max at 2 of 3 points (not at A)" in text and "dominates it" in text
    assert "at 1;" in text and "1.600 s, beyond it" in text
    assert R._verdict((45.0, 0.7), (60.0, 0.8)).endswith("dominates")
    assert not R._verdict((40.0, 0.6), (41.0, 0.5)).endswith("dominates")     # smoother but slower


def test_the_fidelity_summary_of_two_rankings():
    import numpy as np

    from twin.workflows.optimize.fidelity import summary
    cyl = np.array([[10.0, 1.0], [20.0, 2.0], [30.0, 3.0], [40.0, 4.0], [50.0, 5.0], [60.0, 6.0], [70.0, 7.0],
                    [80.0, 8.0]])
    same = summary({"mean": cyl * 0.5, "cylinder": cyl})
    assert same["rho_j_max"] == pytest.approx(1.0) and same["best_quarter_kept"] == 1.0
    flipped = summary({"mean": cyl[::-1], "cylinder": cyl})
    assert flipped["rho_j_max"] == pytest.approx(-1.0) and flipped["best_quarter_kept"] == 0.0


def test_the_robustness_table_reruns_the_optimum_over_the_draws(tmp_path):
    """[robustness]: the bowl's optimum scattered by ±20 in S-curve a stays between the bowl's floor at
    its IVC and the bowl at the scatter's ends, and every setting runs at every point and draw."""
    spec = write(tmp_path, SPEC + textwrap.dedent("""
        [robustness]
        draws = 8
        "control.scurve_a" = { offset = [-20, 20] }
        "battery.temperature_C" = [0, 45]
        """))
    out = tmp_path / "out"
    s = run_optimize(spec, out=out, workers=1, evaluator=BOWL, progress=io.StringIO())
    rows = read_table(out / "robustness" / "results.csv")
    assert len(rows) == 3 * 2 * 8                       # BC, synthesis, optimum x points A, C x draws
    from twin.workflows.runs.standins import bowl
    floor = 10.0 + ((s.best["engine.ivc_deg"] - 90.0) / 10.0) ** 2
    worst = max(bowl({"control": {"scurve_a": s.best["control.scurve_a"] + d}, "engine": {"ivc_deg": s.best["engine.ivc_deg"]},
                      "operating_point": {"name": "A"}})["j_max"] for d in (-20.0, 20.0))
    opt = [r for r in rows if r["study"] == "optimum" and r["point"] == "A"]
    j_draws = [float(r["j_max"]) for r in opt]
    assert floor - 1e-9 <= min(j_draws) < max(j_draws) <= worst + 1e-9
    report = (out / "report.md").read_text()
    assert "## Robustness: what the ECU cannot know" in report and "8 Latin-hypercube draws" in report


def test_the_p90_statistic_is_no_larger_than_the_worst_case(tmp_path):
    text = SPEC.replace("trials = 60", "trials = 8") + textwrap.dedent("""
        [uncertain]
        "control.scurve_a" = { offset = [-40, 40] }
        [robust]
        draws = 10
        """)
    worst = run_optimize(write(tmp_path, text), out=tmp_path / "w", workers=1, evaluator=BOWL, progress=io.StringIO())
    p90 = run_optimize(write(tmp_path, text + 'statistic = "p90"\n', "p90.toml"), out=tmp_path / "p",
                       workers=1, evaluator=BOWL, progress=io.StringIO())
    tw, tp = trials(tmp_path / "w"), trials(tmp_path / "p")
    assert tw[0]["control.scurve_a"] == tp[0]["control.scurve_a"]          # the same seeded first trial
    assert float(tp[0]["j_max_worst"]) < float(tw[0]["j_max_worst"])
    assert worst.trials == p90.trials == 8


def test_nsga2_puts_the_seeded_trials_in_its_first_generation(tmp_path):
    """The enqueued [compare] settings are members of NSGA-II's generation 0 (so they can be
    parents), and generation 1 begins after one population."""
    import optuna
    text = SPEC.replace('mode = "constrained"', 'mode = "pareto"').replace("trials = 60", "trials = 16") \
        .replace("batch = 8", 'batch = 8\nsampler = "nsga2"')
    out = tmp_path / "out"
    run_optimize(write(tmp_path, text), out=out, workers=1, evaluator=BOWL, progress=io.StringIO())
    study = optuna.load_study(study_name="spec", storage=f"sqlite:///{out / 'optuna.db'}")
    key = next(k for t in study.trials for k in t.system_attrs if k.endswith(":generation"))
    gens = [t.system_attrs.get(key) for t in study.trials]
    assert gens[:2] == [0, 0] and "fixed_params" in study.trials[0].system_attrs      # the two seeds
    assert gens == [0] * 8 + [1] * 8


def test_resuming_a_finished_search_keeps_every_row_of_its_table(tmp_path):
    """--resume on a finished search simulates nothing and rewrites results.csv with the same rows
    (it used to keep only the comparison's)."""
    spec = write(tmp_path, SPEC.replace("trials = 60", "trials = 16"))
    out = tmp_path / "out"
    run_optimize(spec, out=out, workers=1, evaluator=BOWL, progress=io.StringIO())
    before = (out / "results.csv").read_text()
    again = run_optimize(spec, out=out, workers=1, evaluator=BOWL, resume=True, progress=io.StringIO())
    assert again.executed == 0 and again.new_trials == 0
    assert (out / "results.csv").read_text() == before
    assert len(read_table(out / "results.csv")) == 16 * 2 + 3 * 2      # trials x points + 3 compared settings


def test_a_scale_factor_scatters_about_the_value_the_runs_use(tmp_path):
    """{ scale = [0.9, 1.1] } on a data path multiplies the value a run would use (here the fitted
    damper stage-2 rate of scenarios/data/calibration.toml, a key that must stay > 0), so the
    spread follows a refit."""
    from twin import api
    key = "data.driveline.tds.stage2_stiffness_Nm_rad"
    nominal = api.load_scenario(ROOT / "scenarios" / "baseline.toml").nominal(key)
    spec = write(tmp_path, SPEC + textwrap.dedent(f"""
        [robustness]
        draws = 6
        "{key}" = {{ scale = [0.9, 1.1] }}
        """))
    out = tmp_path / "out"
    run_optimize(spec, out=out, workers=1, evaluator=BOWL, progress=io.StringIO())
    drawn = sorted({json.loads(r["overrides"])[key] for r in read_table(out / "robustness" / "results.csv")})
    assert len(drawn) == 6
    assert 0.9 * nominal <= drawn[0] < nominal < drawn[-1] <= 1.1 * nominal
    assert "× 0.9 … 1.1 of nominal" in (out / "report.md").read_text()


@pytest.mark.parametrize("entry, message", [
    ('"control.scurve_a" = { scale = [0.0, 1.1] }', "needs lo > 0"),
    ('"control.scurve_a" = { scale = [0.9, 1.1], offset = [-1, 1] }', "exactly one of"),
])
def test_a_bad_scale_factor_is_named(tmp_path, entry, message):
    spec = write(tmp_path, SPEC + f"\n[robustness]\n{entry}\n")
    with pytest.raises(ScenarioError, match=message):
        load_spec(spec)
