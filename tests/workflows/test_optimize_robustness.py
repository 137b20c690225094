"""hevtwin optimize over plausible twins and conditions: posterior draws paired with the condition
draws, the probability that every start happens within the bound and the p90 of the worst-case jerk,
a start that did not happen shown as "no start" (never its censored end time) and named in the
"In short", and the counts the command prints (trials, runs, progress bars)."""
import csv
import dataclasses
import io
import json
import re
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from twin.calibrated import posterior_draws, spec as calibration_spec
from twin.errors import ScenarioError
from twin.workflows.cli import main
from twin.workflows.optimize import robustness as R
from twin.workflows.optimize.optimize import load_spec, run_optimize
from twin.workflows.runs.standins import bowl, value
from twin.workflows.runs.table import read_table

from synthetic_posterior import write as posterior_file

ROOT = Path(__file__).resolve().parents[2]
BASE = json.dumps(str(ROOT / "scenarios" / "baseline.toml"))
FLAKY = f"{__name__}:flaky"
COLD_C = 10.0            # flaky: point C does not start below this battery temperature
STOP_MAX = 33.0          # flaky: point A does not start with a damper stop angle above this


def flaky(tree: dict) -> dict:
    """The bowl stand-in whose start does not happen at C on a cold battery, at A with a wide damper
    stop (a posterior parameter), and at C with IVC above 145° (a compared setting)."""
    r = bowl(tree)
    point = value(tree, "operating_point.name")
    stop = value(tree, "data.driveline.tds.stop_angle_deg", None)
    if (point == "C" and (float(value(tree, "battery.temperature_C", 25.0)) < COLD_C
                          or float(value(tree, "engine.ivc_deg", 50.0)) > 145.0)) or (
            point == "A" and stop is not None and float(stop) > STOP_MAX):
        r.update(status="not_started", t_start=None)
    return r


SPEC = f"""
base = {BASE}
points = ["A", "C"]
mode = "constrained"
t_start_max = 0.5
trials = 8
batch = 4
seed = 1
[variables]
"control.scurve_a" = [5, 300]
"engine.ivc_deg" = [50, 150]
[compare]
BC = {{}}
synthesis = {{ "engine.ivc_deg" = 150 }}
"""


def condition_draws(spec) -> list[dict]:
    """The [robustness] table's condition draws, as the command draws them."""
    rs = spec.robustness
    return dataclasses.replace(spec, uncertain=rs.factors, draws=rs.draws, robust_seed=rs.seed,
                               twin_draws=[]).draw_values()


def write(tmp: Path, text: str, name: str = "spec.toml") -> Path:
    p = tmp / name
    p.write_text(textwrap.dedent(text))
    return p


def robustness_spec(tmp: Path, draws: int = 6) -> Path:
    posterior_file(tmp / "post.csv")
    return write(tmp, SPEC + textwrap.dedent(f"""
        [robustness]
        draws = {draws}
        posterior = {draws}
        posterior_file = "post.csv"
        "battery.temperature_C" = [0, 45]
        """))


def test_robustness_draw_k_is_posterior_draw_k_under_condition_draw_k(tmp_path):
    spec_path = robustness_spec(tmp_path)
    out = tmp_path / "out"
    run_optimize(spec_path, out=out, workers=1, evaluator=FLAKY, progress=io.StringIO())
    twins = posterior_draws(6, tmp_path / "post.csv")
    temps = [d["battery.temperature_C"] for d in condition_draws(load_spec(spec_path))]
    rows = [r for r in read_table(out / "robustness" / "results.csv") if r["study"] == "BC"]
    assert len(rows) == 2 * 6                                   # points x draws: paired, not crossed (36)
    for k, r in enumerate(rows[:6]):                            # point A, draws 0..5
        ov = json.loads(r["overrides"])
        assert ov["battery.temperature_C"] == temps[k]
        assert all(ov[key] == v for key, v in twins[k].items())
    assert "paired with posterior draw k" in (out / "report.md").read_text()


def _spread(statuses: list[list[str]], j: list[list[float]], t: list[list[float]]):
    """A SettingSpread from constructed rows: statuses[point][draw], j and t likewise."""
    n = len(statuses[0])
    rows = []
    for p in range(len(statuses)):
        for d in range(n):
            rows.append({"status": statuses[p][d], "j_max": repr(j[p][d]), "t0": "0.17",
                         "t_start": "" if statuses[p][d] != "ok" else repr(t[p][d]), "metrics_other": ""})
    return R.spread(SimpleNamespace(rows=rows), ["A", "C"], n, "j_max", 3.0, [{}] * n)


def test_the_probability_within_the_bound_and_the_p90_from_constructed_results():
    ok, no = "ok", "not_started"
    s = _spread([[ok, ok, ok, no, ok], [ok, no, ok, ok, ok]],
                j=[[10.0, 20.0, 30.0, 40.0, 50.0], [15.0, 5.0, 35.0, 1.0, 2.0]],
                t=[[0.4, 0.4, 0.6, 0.0, 0.4], [0.3, 0.0, 0.3, 0.3, 0.45]])
    # draw 0 ok; 1 no start at C; 2 started but 0.6 s > 0.5 s; 3 no start at A; 4 ok
    assert s.within(0.5) == 2 and s.p_within(0.5) == pytest.approx(0.4)
    assert s.within(None) == 3                          # without a bound: every start happened
    assert s.no_start_counts() == {"C": 1, "A": 1}
    assert s.draw_j == [15.0, 20.0, 35.0, 40.0, 50.0]   # per draw the worst over the points
    assert s.p90_j() == pytest.approx(np.percentile([15.0, 20.0, 35.0, 40.0, 50.0], 90))
    assert s.draw_t[3] == 0.3                           # the slowest start that happened, never 2.83
    text = R.risk_sentence("the optimum", s, 0.5, lambda v: f"{v:.1f}", "j_max", "m/s³")
    assert "in 2 of 5 (probability 0.40)" in text and "it does not start at C in 1 of 5 draws, at A in 1" in text
    assert "in 1 draw a start happens but later than the bound" in text and "46.0 m/s³" in text


def test_a_start_that_does_not_happen_is_named_never_its_censored_time(tmp_path):
    """The synthesis (IVC 150°) never starts at C and cold draws leave every setting without a start
    at C: the tables say "no start", the In short names the optimum's no-start draws and the
    probability, trials record their no-start points, and the censored 2.830 s appears nowhere."""
    spec_path = robustness_spec(tmp_path)
    out = tmp_path / "out"
    s = run_optimize(spec_path, out=out, workers=1, evaluator=FLAKY, progress=io.StringIO())
    conditions = condition_draws(load_spec(spec_path))
    twins = posterior_draws(6, tmp_path / "post.csv")
    cold = sum(d["battery.temperature_C"] < COLD_C for d in conditions)
    wide = sum(t["data.driveline.tds.stop_angle_deg"] > STOP_MAX for t in twins)
    both = sum(d["battery.temperature_C"] < COLD_C and t["data.driveline.tds.stop_angle_deg"] > STOP_MAX
               for d, t in zip(conditions, twins))
    assert cold and wide                               # the draws do test both failures
    report = (out / "report.md").read_text()
    short = report.split("**In short.**")[1].split("\n")[0]
    ok = 6 - (cold + wide - both)
    assert f"every start of the optimum happens within 0.5 s in {ok} of 6 (probability {ok / 6:.2f})" in short
    assert f"at C in {cold}" in short and f"at A in {wide}" in short
    assert "synthesis 0 of 6 (0.00)" in short and "(IVC" not in short
    # the nominal table and sentences: the synthesis does not start at C
    row_c = next(line for line in report.splitlines() if line.startswith("| C |"))
    assert row_c.split(" | ")[2] == "40.0 / no start"
    assert "synthesis cannot be chosen anyway: it does not start at C (no start within the run)" in report
    assert "50.0 / no start at C" in report and "(the synthesis: no start at C)" in report
    assert "2.830" not in report and "2.83" not in report
    # the trials record where a start did not happen
    import optuna
    study = optuna.load_study(study_name="spec", storage=f"sqlite:///{out / 'optuna.db'}")
    seeded = {t.number: t.user_attrs["result"]["no_start"] for t in study.trials if t.number < 2}
    assert seeded == {0: [], 1: ["C"]}                  # BC starts everywhere, the synthesis not at C
    rows = list(csv.DictReader((out / "trials.csv").open()))
    assert json.loads(rows[1]["no_start"]) == ["C"]
    pts = {r["point"]: r for r in csv.DictReader((out / "points.csv").open())}
    assert pts["C"]["synthesis not_started"] == "1" and pts["A"]["synthesis not_started"] == "0"
    assert s.spreads["optimum"].within(0.5) == ok


def test_the_pareto_figure_reads_the_recorded_no_start_and_falls_back_for_old_studies():
    from twin.workflows.optimize.report import trial_no_start
    t = lambda r: SimpleNamespace(user_attrs={"result": r})          # noqa: E731
    assert trial_no_start(t({"per_point": {"A": [10.0, 0.4]}, "no_start": ["A"]}), 3.0)
    assert not trial_no_start(t({"per_point": {"A": [10.0, 2.9]}, "no_start": []}), 3.0)    # the field wins
    assert trial_no_start(t({"per_point": {"A": [10.0, 2.83]}}), 3.0)                        # old: heuristic
    assert not trial_no_start(t({"per_point": {"A": [10.0, 0.4]}}), 3.0)


def test_the_summary_counts_every_run_and_the_bars_reach_their_totals(tmp_path):
    """--trials below the number of seeds: the count is the trials run, and the unreached seed is
    named; the runs include the robustness table's; each labelled bar ends at its total."""
    spec_path = write(tmp_path, SPEC.replace('synthesis = { "engine.ivc_deg" = 150 }',
                                             'synthesis = { "engine.ivc_deg" = 150 }\nlate = { "engine.ivc_deg" = 140 }')
                      + textwrap.dedent("""
        [robustness]
        draws = 4
        "battery.temperature_C" = [0, 45]
        """))
    log = io.StringIO()
    out = tmp_path / "out"
    s = run_optimize(spec_path, out=out, workers=1, evaluator=FLAKY, trials=2, progress=log)
    assert s.trials == 2 and s.new_trials == 2 and s.unreached == ["late"]
    assert s.text().startswith("2 trials (2 now; seeded late not reached")
    assert len(list(csv.DictReader((out / "trials.csv").open()))) == 2
    rob = {r["scenario_hash"] for r in read_table(out / "robustness" / "results.csv")}
    assert s.robustness_executed == len(rob) > 0
    assert f"{s.executed + s.robustness_executed} runs simulated" in s.text()
    assert f"{s.robustness_executed} robustness" in s.text()
    lines = log.getvalue().splitlines()
    for label, total in (("trials' runs", 2 * 2), ("compared settings' runs", 4 * 2), ("robustness runs", 4 * 2 * 4)):
        mine = [line for line in lines if f" {label} " in line]
        assert mine and re.search(rf"\] {total}/{total} {label} 100%", mine[-1]), (label, mine[-1:])
    assert "Not reached by the budget of 2 trials" in (out / "report.md").read_text()


def test_a_robust_search_over_posterior_draws_alone(tmp_path):
    posterior_file(tmp_path / "post.csv")
    spec_path = write(tmp_path, SPEC.replace("trials = 8", "trials = 4") + textwrap.dedent("""
        [robust]
        posterior = 3
        posterior_file = "post.csv"
        """))
    spec = load_spec(spec_path)
    assert spec.robust and spec.draws == 3 and spec.runs_per_trial == 2 * 3
    out = tmp_path / "out"
    run_optimize(spec_path, out=out, workers=1, evaluator=FLAKY, progress=io.StringIO())
    twins = posterior_draws(3, tmp_path / "post.csv")
    rows = [r for r in read_table(out / "results.csv") if r["study"] == "trial" and r["value"] == "0"]
    got = [json.loads(r["overrides"])["data.driveline.tds.stop_angle_deg"] for r in rows]
    assert got == [t["data.driveline.tds.stop_angle_deg"] for t in twins] * 2        # A's draws, then C's
    assert "× 3 posterior draws of the twin's calibrated parameters" in (out / "report.md").read_text()


@pytest.mark.parametrize("table, field", [
    ('[robustness]\nposterior = 4\nposterior_file = "none.csv"\n"battery.temperature_C" = [0, 45]',
     "robustness.posterior: no posterior file"),
    ('[robustness]\nposterior = 99\nposterior_file = "post.csv"', "robustness.posterior: need 1 to 8 draws"),
    ('[robustness]\ndraws = 4\nposterior = 3\nposterior_file = "post.csv"\n"battery.temperature_C" = [0, 45]',
     "so posterior must equal draws"),
    ('[robustness]\nposterior_file = "post.csv"\n"battery.temperature_C" = [0, 45]',
     "robustness.posterior_file: give robustness.posterior"),
    ('[robustness]\nposterior = 4\nposterior_file = "post.csv"\n'
     '"data.driveline.tds.stop_angle_deg" = { scale = [0.9, 1.1] }', "the posterior draws `data.driveline.tds"),
    ('[robust]\nposterior = 2\ndraws = 3\nposterior_file = "post.csv"', "robust.posterior: draw k of the conditions"),
])
def test_a_bad_posterior_option_is_one_line_before_any_run(tmp_path, capsys, table, field):
    posterior_file(tmp_path / "post.csv")
    spec_path = write(tmp_path, SPEC + "\n" + table + "\n")
    with pytest.raises(ScenarioError, match=re.escape(field)):
        load_spec(spec_path)
    assert main(["optimize", str(spec_path), "--out", str(tmp_path / "o"), "--evaluator", FLAKY]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err and not (tmp_path / "o").exists()


def test_the_map_over_the_robustness_draws(tmp_path):
    """--per-point with [robustness]: the map is run over the draws too, and per_point.md gives the
    map's probability within the bound and its no-start draws beside the other settings'."""
    spec_path = write(tmp_path, SPEC.replace("trials = 8", "trials = 8\nper_point_trials = 4") + textwrap.dedent("""
        [robustness]
        draws = 4
        "battery.temperature_C" = [0, 45]
        """))
    out = tmp_path / "out"
    s = run_optimize(spec_path, out=out, workers=1, evaluator=FLAKY, per_point=True, progress=io.StringIO())
    cold = sum(d["battery.temperature_C"] < COLD_C for d in condition_draws(load_spec(spec_path)))
    assert 0 < cold < 4
    rows = read_table(out / "per_point" / "robustness" / "results.csv")
    assert len(rows) == 2 * 4 and {r["study"] for r in rows} == {"ECU map"}
    md = (out / "per_point.md").read_text()
    first = md.split("\n\n")[1]
    assert (f"every start of the map happens within 0.5 s in {4 - cold} of 4 (probability {(4 - cold) / 4:.2f})"
            in first and f"it does not start at C in {cold} of 4 draws" in first)
    assert "single setting " + f"{4 - cold} of 4" in first and "synthesis 0 of 4 (0.00)" in first
    assert "| **ECU map** |" in md and "2.83" not in md
    assert s.per_point_executed > 0 and "per point" in s.text()
