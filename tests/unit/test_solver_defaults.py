"""Issue 10n: the per-engine default step, the default Newton settings against a tight Newton
solve, and the tune reference's tight Newton."""
import pytest

from twin import api
from twin.scenario import Scenario
from twin.workflows.tune.ladder import REFERENCE_NEWTON, Setting, base_setting, reference_setting
from twin.workflows.tune.measures import compare
from twin.workflows.tune.session import run_once

BASE = "scenarios/baseline.toml"


def test_default_step_and_an_explicit_step():
    sc = api.load_scenario(BASE)
    assert sc["solver.step_s"] == 5e-4
    assert sc.with_overrides({"engine.model": "mean"})["solver.step_s"] == 5e-4
    # the written (fully resolved) scenario shows the concrete value, and reruns with it
    assert "step_s = 0.0005" in sc.to_toml()
    again = Scenario.from_dict(api.load_scenario(BASE).to_tree())
    assert again["solver.step_s"] == 5e-4 and again.hash() == sc.hash()
    assert api.load_scenario(BASE, {"solver.step_s": 1e-4})["solver.step_s"] == 1e-4


def test_tune_reference_solves_newton_tightly():
    base = base_setting(api.load_scenario(BASE))
    ref = reference_setting(base, "generalized_alpha", 2e-5)
    assert ref.tight_newton and "tight Newton" in ref.label()
    assert all(ref.overrides()[k] == v for k, v in REFERENCE_NEWTON.items())
    default = reference_setting(base)
    assert default.integrator == "rk44" and not default.tight_newton      # explicit: no Newton
    assert not base.tight_newton and "solver.newton_relative_tolerance" not in base.overrides()


def _run(sc, **over):
    s = base_setting(sc)
    out = run_once(sc.with_overrides(over), s) if over else run_once(sc, s)
    return out


@pytest.mark.parametrize("model", ["mean", "cylinder"])
def test_default_settings_qualify_against_the_fine_reference(model):
    """The default step and Newton settings (tolerance 1e-6, Jacobian renewed at contractivity
    0.1) qualify against tune's fine reference (RK44 at 1e-5) with tune's tolerances: j_max 1 %,
    jerk trace 5 %, engine speed 1 %, t_start one ECU sample (measured on the ninth-pass fit:
    crank-angle 0.20 / 1.47 / 0.32 % / 0, mean 0.03 / 0.23 / 0.01 % / 0)."""
    sc = api.load_scenario(BASE, {"engine.model": model})
    base = base_setting(sc)
    e, _ = compare(run_once(sc, reference_setting(base)), run_once(sc, base))
    assert e["j_max"] < 0.01 and e["jerk"] < 0.05 and e["speed"] < 0.01, e
    assert e["t_start"] <= sc["control.sample_time_s"] + 1e-9, e


def _through_ignition(run: dict) -> dict:
    """The run's traces from the start to its ignition (metrics kept)."""
    t = run["series"]["t_s"]
    keep = t <= run["metrics"]["tf"]
    return {**run, "series": {k: v[keep] for k, v in run["series"].items()}}


def test_mean_engine_converges_under_step_refinement():
    """Mean engine at the default step against a 4x finer one (same Newton settings): the indexes
    over the whole run, the traces through the start (B1 release to ignition). After ignition the
    damper's washers stick once more (the twist turns at ~0.88 s); where Exudyn's bristle friction
    catches them moves with the step and does not converge (the jerk trace there differs by ~20 %
    between 6.25e-5 and 1.25e-4 s, docs/performance.md), so the traces stop at ignition."""
    sc = api.load_scenario(BASE, {"engine.model": "mean"})
    coarse = _run(sc)
    fine = run_once(sc, Setting("generalized_alpha", 1.25e-4, sc["solver.spectral_radius"],
                                sc["control.sample_time_s"], sc["output.sample_time_s"]))
    e, _ = compare(_through_ignition(fine), _through_ignition(coarse))
    assert compare(fine, coarse)[0]["j_max"] < 2e-3
    assert e["j_max"] < 2e-3 and e["jerk"] < 0.01 and e["speed"] < 1e-3 and e["t_start"] < 1e-9, e
