"""hevtwin sensitivity: known indices of a stand-in (Ishigami), Morris screening, a smoke run on the
twin, --resume, malformed specs."""
import csv
import io
import json
import math
import textwrap
from pathlib import Path

import pytest

from twin.errors import ScenarioError
from twin.workflows.cli import main
from twin.workflows.sensitivity.sensitivity import load_spec, run_sensitivity
from twin.workflows.runs.standins import ISHIGAMI_KEYS, ishigami_indices
from twin.workflows.runs.table import read_table

ROOT = Path(__file__).resolve().parents[2]
BASE = json.dumps(str(ROOT / "scenarios" / "baseline.toml"))
ISHIGAMI = "twin.workflows.runs.standins:ishigami"
DEAD = "engine.manifold_pressure_kPa"
PI = math.pi

STANDIN = f"""
base = {BASE}
methods = ["sobol", "morris"]
[sobol]
n = 256
[morris]
trajectories = 30
[factors]
"{ISHIGAMI_KEYS[0]}" = [{-PI!r}, {PI!r}]
"{ISHIGAMI_KEYS[1]}" = [{-PI!r}, {PI!r}]
"{ISHIGAMI_KEYS[2]}" = [{-PI!r}, {PI!r}]
"{DEAD}" = [50, 101]
"""


def write(tmp: Path, text: str, name: str = "spec.toml") -> Path:
    p = tmp / name
    p.write_text(textwrap.dedent(text))
    return p


def indices(out: Path) -> dict:
    with (out / "indices.csv").open() as fh:
        return {(r["method"], r["output"], r["factor"]): r for r in csv.DictReader(fh)}


@pytest.fixture(scope="module")
def standin(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ishigami")
    out = tmp / "out"
    summary = run_sensitivity(write(tmp, STANDIN), out=out, workers=1, evaluator=ISHIGAMI, progress=io.StringIO())
    return summary, out, tmp


def test_sobol_recovers_the_ishigami_indices_within_their_cis(standin):
    _, out, _ = standin
    ix = indices(out)
    for key, (s1, st) in ishigami_indices().items():
        r = ix[("sobol", "j_max", key)]
        assert abs(float(r["S1"]) - s1) <= float(r["S1_conf"]), (key, r["S1"], s1, r["S1_conf"])
        assert abs(float(r["ST"]) - st) <= float(r["ST_conf"]), (key, r["ST"], st, r["ST_conf"])
        assert float(r["ST_conf"]) < 0.2                   # the CIs are not uselessly wide
    dead = ix[("sobol", "j_max", DEAD)]
    assert abs(float(dead["ST"])) < 1e-9
    # x3 acts only with x1: the report names it as interacting
    report = (out / "report.md").read_text()
    sobol_j = report.split("**j_max, Sobol'.**")[1].split("Negligible")[0]
    interacting = sobol_j.split("Interacting")[1]
    assert f"`{ISHIGAMI_KEYS[2]}` (0.2" in interacting and ISHIGAMI_KEYS[1] not in interacting


def test_morris_ranks_the_dead_factor_last(standin):
    _, out, _ = standin
    ix = indices(out)
    for output in ("j_max", "t_start"):
        ranks = {k: int(r["rank"]) for (m, o, k), r in ix.items() if m == "morris" and o == output}
        assert ranks[DEAD] == len(ranks) if output == "j_max" else ranks[DEAD] >= 3
        assert float(ix[("morris", output, DEAD)]["mu_star"]) == 0.0
    # t_start = x1 + 2 x2: mu* = 2 pi and 4 pi exactly (the whole range per elementary step of the grid)
    assert float(ix[("morris", "t_start", ISHIGAMI_KEYS[1])]["mu_star"]) == pytest.approx(4 * PI)
    assert int(ix[("morris", "j_max", ISHIGAMI_KEYS[1])]["rank_half"]) <= 2


def test_every_file_and_the_half_size_stability(standin):
    summary, out, _ = standin
    for f in ("sample.csv", "results.csv", "indices.csv", "report.md", "report.html",
              "figures/morris_j_max.png", "figures/sobol_t_start.png"):
        assert (out / f).is_file(), f
    assert summary.runs == 256 * 6 + 30 * 5 and summary.errors == 0
    assert "Ranking stability" in (out / "report.md").read_text()


def test_resume_reruns_only_the_missing_samples(tmp_path):
    spec = write(tmp_path, STANDIN.replace("n = 256", "n = 16").replace("trajectories = 30", "trajectories = 4"))
    out = tmp_path / "out"
    first = run_sensitivity(spec, out=out, workers=1, evaluator=ISHIGAMI, progress=io.StringIO())
    table = out / "results.csv"
    rows = read_table(table)
    first_indices = (out / "indices.csv").read_text()
    lines = table.read_text().splitlines(keepends=True)
    table.write_text("".join(lines[:-7]) + lines[-7][:20])        # 7 rows lost, one of them half-written
    kept = {r["scenario_hash"] for r in rows[:-7]}
    missing = {r["scenario_hash"] for r in rows[-7:]} - kept
    assert first.runs == 16 * 6 + 4 * 5 and missing
    again = run_sensitivity(spec, out=out, workers=1, evaluator=ISHIGAMI, resume=True, progress=io.StringIO())
    assert again.executed == len(missing)
    assert again.reused == sum(1 for r in rows if r["scenario_hash"] in kept)
    assert [r["j_max"] for r in read_table(table)] == [r["j_max"] for r in rows]
    assert (out / "indices.csv").read_text() == first_indices       # the same indices as before


def test_smoke_on_the_twin_two_runs_per_factor(tmp_path):
    spec = write(tmp_path, f"""
        base = {BASE}
        [fixed]
        "engine.model" = "mean"
        "simulation.end_time_s" = 1.0
        [morris]
        trajectories = 2
        [sobol]
        n = 2
        bootstrap = 20
        [factors]
        "engine.coolant_temp_C" = [25, 85]
        "control.compensation" = {{ values = [false, true] }}
        """)
    out = tmp_path / "out"
    summary = run_sensitivity(spec, out=out, workers=1, progress=io.StringIO())
    assert summary.runs == 2 * 3 + 2 * 4 and summary.errors == 0
    for f in ("sample.csv", "results.csv", "indices.csv", "report.md", "report.html"):
        assert (out / f).stat().st_size > 0, f
    for m in ("morris", "sobol"):
        for o in ("j_max", "t_start"):
            assert (out / "figures" / f"{m}_{o}.png").stat().st_size > 0
    assert len(indices(out)) == 2 * 2 * 2


@pytest.mark.parametrize("edit, field", [
    ('"engine.ivc_deg" = [150, 50]', "factors.engine.ivc_deg.range"),
    ('"engine.ivc_deg" = { values = [] }', "factors.engine.ivc_deg.values"),
    ('"engine.ivc_deg" = { range = [50, 150], step = 5 }', "factors.engine.ivc_deg: unknown field 'step'"),
    ('"engine.no_such_key" = [0, 1]', "factors.engine.no_such_key"),
    ('"engine.ivc_deg" = [50, 900]', "factors.engine.ivc_deg"),
])
def test_a_malformed_factor_names_the_field(tmp_path, edit, field):
    spec = write(tmp_path, f"""
        base = {BASE}
        [factors]
        "engine.coolant_temp_C" = [25, 85]
        {edit}
        """)
    with pytest.raises(ScenarioError, match="^" + str(spec).replace(".", r"\.") + ": " + field.replace(".", r"\.")
                       .replace("[", r"\[").replace("(", r"\(")):
        load_spec(spec)


def test_the_comfort_indexes_are_outputs_and_a_misspelt_output_is_named(tmp_path):
    spec = write(tmp_path, f"""
        base = {BASE}
        outputs = ["a_w_rms", "vdv", "mtvv"]
        [factors]
        "engine.coolant_temp_C" = [25, 85]
        "engine.ivc_deg" = [50, 150]
        """)
    assert load_spec(spec).outputs == ["a_w_rms", "vdv", "mtvv"]
    bad = write(tmp_path, f"""
        base = {BASE}
        outputs = ["j_max", "a_wrms"]
        [factors]
        "engine.coolant_temp_C" = [25, 85]
        "engine.ivc_deg" = [50, 150]
        """)
    with pytest.raises(ScenarioError, match="outputs: unknown output 'a_wrms'"):
        load_spec(bad)


def test_a_malformed_spec_is_one_line_exit_2(tmp_path, capsys):
    spec = write(tmp_path, f"""
        base = {BASE}
        methods = ["morris"]
        [sobol]
        n = 48
        [factors]
        "engine.coolant_temp_C" = [25, 85]
        "engine.ivc_deg" = [50, 150]
        """)
    assert main(["sensitivity", str(spec), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "sobol.n: expected a power of 2" in err
    assert not (tmp_path / "o").exists()
    for bad, field in (("smaple = 3", "unknown spec key 'smaple'"), ('[morris]\ntrajectories = 0', "morris.trajectories")):
        p = write(tmp_path, f"base = {BASE}\n{bad}\n[factors]\n\"engine.ivc_deg\" = [50, 150]\n"
                            "\"engine.coolant_temp_C\" = [25, 85]\n", "bad.toml")
        assert main(["sensitivity", str(p)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and field in err, err


def test_the_pool_and_dask_give_the_serial_indices(tmp_path):
    """The stand-in travels to pool and Dask workers by name; the indices do not depend on the backend."""
    spec = write(tmp_path, STANDIN.replace("n = 256", "n = 8").replace("trajectories = 30", "trajectories = 4"))
    serial = run_sensitivity(spec, out=tmp_path / "s", workers=1, evaluator=ISHIGAMI, progress=io.StringIO())
    pool = run_sensitivity(spec, out=tmp_path / "p", workers=2, evaluator=ISHIGAMI, progress=io.StringIO())
    assert pool.executed == serial.executed and pool.errors == 0
    assert (tmp_path / "p" / "indices.csv").read_text() == (tmp_path / "s" / "indices.csv").read_text()
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        run_sensitivity(spec, out=tmp_path / "d", scheduler=cluster.scheduler_address, evaluator=ISHIGAMI,
                        progress=io.StringIO())
    assert (tmp_path / "d" / "indices.csv").read_text() == (tmp_path / "s" / "indices.csv").read_text()


# --- the report's lists follow their stated rule; Morris needs two trajectories ------------
#: j_max of the shipped study (docs/sensitivity/report.md): Morris μ* and Sobol' S_T per factor
SHIPPED_J_MAX = {
    "engine.ivc_deg": (94.0, 0.597), "engine.ert_ratio": (71.1, 0.335), "engine.manifold_pressure_kPa": (46.3, 0.179),
    "operating_point.name": (41.3, 0.210), "battery.discharge_limit_kW": (27.4, 0.051),
    "control.scurve_b": (26.2, 0.087), "control.compensation": (23.8, 0.086), "battery.charge_limit_kW": (22.9, 0.114),
    "control.torque_rate_limit_Nm_s": (22.0, 0.061), "motors.mg2_torque_ratio": (20.7, 0.068),
    "motors.mg1_torque_ratio": (19.4, 0.186), "battery.soc_pct": (19.2, 0.021), "battery.temperature_C": (11.4, 0.021),
    "engine.coolant_temp_C": (10.5, 0.008), "engine.initial_crank_angle_deg": (9.55, 0.043),
    "control.scurve_a": (3.28, 0.022), "control.scurve_c": (2.58, 0.002)}


def _outcomes(table: dict):
    """Morris and Sobol' outcomes of j_max with the given (μ*, S_T); every effect lowers j_max."""
    from twin.workflows.sensitivity.sensitivity import Outcome
    morris = {k: {"mu_star": m, "mu_star_conf": 0.1 * m, "sigma": 0.5 * m, "mu": -m} for k, (m, _) in table.items()}
    sobol = {k: {"S1": 0.5 * st, "S1_conf": 0.01, "ST": st, "ST_conf": 0.02} for k, (_, st) in table.items()}
    return [Outcome("morris", "j_max", morris, None, 10, 10, 0, 0), Outcome("sobol", "j_max", sobol, None, 10, 10, 0, 0)]


def _spec(keys):
    from types import SimpleNamespace

    from twin.workflows.runs.factors import Factor
    return SimpleNamespace(factors=[Factor(k, values=("A", "B", "C")) if k == "operating_point.name" else
                                    Factor(k, values=(500, "none")) if k.endswith("rate_limit_Nm_s") else
                                    Factor(k, values=(False, True)) if k == "control.compensation" else
                                    Factor(k, 0.0, 1.0) for k in keys], outputs=["j_max"])


def test_the_lists_hold_every_factor_by_morris_or_sobol_in_s_t_order():
    """On the shipped j_max indices: the settings list holds all seven settings with μ* ≥ 10 % of the
    largest or S_T ≥ 0.05 (MG1's torque ratio second: S_T 0.19, though its μ* is 11th), nothing
    truncated, and the text states the rule; the In short names the first two and counts the rest."""
    from twin.workflows.runs.doc import Doc
    from twin.workflows.sensitivity.report import choice_section, influential, short_paragraph
    spec = _spec(list(SHIPPED_J_MAX))
    outcomes = _outcomes(SHIPPED_J_MAX)
    ranked = influential(spec, outcomes)["j_max"]
    settings = [k for k in ranked if k.startswith(("control.", "motors.", "engine.ivc", "engine.initial"))]
    assert settings == ["engine.ivc_deg", "motors.mg1_torque_ratio", "control.scurve_b", "control.compensation",
                        "motors.mg2_torque_ratio", "control.torque_rate_limit_Nm_s", "engine.initial_crank_angle_deg"]
    assert "control.scurve_a" not in ranked and "engine.coolant_temp_C" in ranked     # μ* 10.5 ≥ 9.4
    assert "battery.soc_pct" in ranked                  # μ* 19.2: listed by Morris though S_T is 0.02
    doc = Doc()
    choice_section(doc, spec, outcomes)
    md = doc.markdown()
    block = md.split("**j_max, settings:**")[1].split("**j_max, conditions:**")[0]
    bullets = [line for line in block.splitlines() if line.startswith("- ")]
    assert len(bullets) == 7 and "`motors.mg1_torque_ratio`" in bullets[1] and "S_T = 0.19" in bullets[1]
    assert "μ* at least 10 % of the largest (Morris) or S_T at least 0.05 (Sobol')" in md
    short = short_paragraph(spec, outcomes)
    assert "the settings `engine.ivc_deg` (higher lowers it), `motors.mg1_torque_ratio` (higher lowers it) and " \
           "5 more" in short and "μ* ≥ 10 % of the largest or S_T ≥ 0.05" in short


def test_either_method_lists_a_factor_and_morris_alone_orders_by_mu_star():
    from twin.workflows.sensitivity.report import influential
    table = {"engine.ivc_deg": (100.0, 0.8), "control.scurve_b": (20.0, 0.01), "control.scurve_c": (1.0, 0.3),
             "control.scurve_a": (5.0, 0.02)}
    spec, outcomes = _spec(list(table)), _outcomes(table)
    assert influential(spec, outcomes)["j_max"] == ["engine.ivc_deg", "control.scurve_c", "control.scurve_b"]
    assert influential(spec, outcomes[:1])["j_max"] == ["engine.ivc_deg", "control.scurve_b"]     # Morris only


@pytest.mark.parametrize("argv, spec_text, message", [
    (["--trajectories", "1"], "", "--trajectories 1: Morris needs at least 2 trajectories"),
    ([], "[morris]\ntrajectories = 1\n", "morris.trajectories = 1: Morris needs at least 2 trajectories"),
])
def test_morris_with_one_trajectory_is_refused_before_any_run(tmp_path, capsys, argv, spec_text, message):
    spec = write(tmp_path, f'base = {BASE}\n{spec_text}[factors]\n"engine.ivc_deg" = [50, 150]\n'
                           '"engine.coolant_temp_C" = [25, 85]\n')
    assert main(["sensitivity", str(spec), "--out", str(tmp_path / "o"), "--evaluator", ISHIGAMI, *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and not (tmp_path / "o").exists()
    # Sobol' alone does not need Morris's trajectories
    assert load_spec(spec, methods=["sobol"], trajectories=1).methods == ["sobol"]
