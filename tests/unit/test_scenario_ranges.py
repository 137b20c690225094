"""Schema vs model: every numeric key at both ends of its declared range, and random overrides
within the ranges (Hypothesis), end as a result or a one-line ScenarioError / SimulationError."""
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from twin import api
from twin.errors import ScenarioError, SimulationError
from twin.scenario import OPTIONAL, SCHEMA

FAST = {"engine.model": "mean", "simulation.end_time_s": 0.2}
NUMERIC = [k for k, f in SCHEMA.items() if f.kind is float]


@pytest.fixture(autouse=True)
def _root(monkeypatch):
    monkeypatch.chdir(__import__("pathlib").Path(__file__).resolve().parents[2])


def ends(key):
    """Both ends of the declared range; an open lower end is approached from inside."""
    f = SCHEMA[key]
    lo = f.lo + 1e-9 * (f.hi - f.lo) if f.lo_open else f.lo
    return [lo, f.hi]


OUTCOMES = ("result", "ScenarioError", "SimulationError")


def outcome(overrides: dict) -> str:
    """'result', or the error's type; any other exception fails the test. Errors are one line;
    a ScenarioError names a scenario key."""
    try:
        api.run(api.load_scenario("scenarios/baseline.toml", overrides))
        return "result"
    except (ScenarioError, SimulationError) as exc:
        msg = str(exc)
        assert msg and "\n" not in msg, repr(msg)
        if isinstance(exc, ScenarioError):
            assert any(k in msg for k in SCHEMA), msg
        return type(exc).__name__


@pytest.mark.parametrize("key", NUMERIC)
def test_each_numeric_key_at_both_ends_of_its_declared_range(key):
    for v in ends(key):
        assert outcome({**FAST, key: v}) in OUTCOMES


def test_initial_crank_angle_over_the_whole_cycle_with_the_cylinder_engine():
    for ica in (0.0, 540.0, 720.0):
        assert outcome({"simulation.end_time_s": 0.12, "engine.initial_crank_angle_deg": ica}) == "result"


# --- property-based: any override within the declared ranges ------------------------------------
DRAWN = [k for k in SCHEMA if k not in FAST]      # the engine model and the end time stay fast


def value_of(key):
    f = SCHEMA[key]
    if f.kind is bool:
        s = st.booleans()
    elif f.kind is str:                   # a key with choices, or a path (control.map): any text
        s = st.sampled_from(f.choices) if f.choices else st.text(max_size=12)
    else:
        s = st.floats(f.lo, f.hi, exclude_min=f.lo_open, allow_nan=False, allow_infinity=False)
    return st.one_of(s, st.just("none")) if f.default is OPTIONAL else s


overrides = st.lists(st.sampled_from(DRAWN), min_size=1, max_size=4, unique=True).flatmap(
    lambda keys: st.fixed_dictionaries({k: value_of(k) for k in keys}))
end_times = st.floats(0.01, 0.3)


def check(ov: dict, end_time_s: float) -> str:
    assert all(not isinstance(v, float) or math.isfinite(v) for v in ov.values())
    return outcome({**FAST, "simulation.end_time_s": end_time_s, **ov})


@settings(max_examples=8, deadline=None, database=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(ov=overrides, end_time_s=end_times)
def test_any_override_in_range_ends_as_result_or_hevtwin_error(ov, end_time_s):
    assert check(ov, end_time_s) in OUTCOMES


@pytest.mark.slow
@settings(max_examples=300, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(ov=overrides, end_time_s=end_times)
def test_many_overrides_in_range_end_as_result_or_hevtwin_error(ov, end_time_s):
    assert check(ov, end_time_s) in OUTCOMES
