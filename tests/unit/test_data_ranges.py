"""The component data's ranges (twin/data_schema.py): every data number declared with a range,
every shipped value and file within them, and every bad [data.*] value refused with one line
naming the key, exit 2, before any run."""
from __future__ import annotations

import json
import math
import time
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bodies import datafile
from twin import api
from twin.calibrated import spec as calibration_spec
from twin.data_schema import CONSTRAINTS, FIELDS, Order, value
from twin.errors import ScenarioError
from twin.scenario import Scenario, _flatten, validate_key
from twin.workflows.cli import main

ROOT = Path(__file__).resolve().parents[2]
BASELINE = str(ROOT / "scenarios" / "baseline.toml")
COMPONENTS = sorted(p.stem for p in (ROOT / "scenarios" / "data").glob("*.toml") if p.stem != "calibration")
KEYS = [(comp, path) for comp in sorted(FIELDS) for path in FIELDS[comp]]


@pytest.fixture(autouse=True)
def _root(monkeypatch):
    monkeypatch.chdir(ROOT)


def nominal(comp: str, path: str):
    """The value a baseline run uses (data file, then the calibration)."""
    return value(Scenario.from_dict({}).component(comp), path)


# --- declarations and shipped values ----------------------------------------------------------
def test_every_data_key_of_every_component_file_has_a_declared_range():
    assert sorted(FIELDS) == COMPONENTS
    for comp in COMPONENTS:
        keys = set(_flatten(datafile.load(comp)))
        assert keys - set(FIELDS[comp]) == set(), f"{comp}: data keys without a range in twin/data_schema.py"
        assert set(FIELDS[comp]) - keys == set(), f"{comp}: ranges of keys the data file does not have"


def test_every_numeric_range_is_closed_and_every_constraint_names_declared_keys():
    for comp, path in KEYS:
        f = FIELDS[comp][path]
        if f.kind is str:
            continue
        assert f.lo is not None and f.hi is not None and f.lo <= f.hi, (comp, path)
        assert all(a in FIELDS[comp] for a in f.size_of), (comp, path)
    for comp, constraints in CONSTRAINTS.items():
        for c in constraints:
            assert c.keys and all(k in FIELDS[comp] for k in c.keys), (comp, c)


def test_every_shipped_and_calibrated_data_value_lies_within_its_range():
    for comp in COMPONENTS:
        for path, v in _flatten(datafile.load(comp)).items():
            validate_key(f"data.{comp}.{path}", v)               # raises a ScenarioError naming it
    Scenario.from_dict({})                                       # the merged components, constraints included


def test_the_calibration_bounds_lie_within_the_ranges():
    """Each calibrated data parameter's lo, hi and fitted value pass, each alone with the others
    at their fitted values (constraints included)."""
    base = api.load_scenario(BASELINE)
    data_params = {k: p for k, p in calibration_spec()["parameters"].items() if k.startswith("data.")}
    assert data_params
    for key, p in data_params.items():
        for end in ("lo", "hi", "value"):
            if end in p:
                base.with_overrides({key: p[end]})


def test_a_bad_calibrated_value_is_refused_naming_the_key(monkeypatch):
    import twin.calibrated as calibrated
    good = calibrated.calibrated_values()
    monkeypatch.setattr(calibrated, "calibrated_values",
                        lambda path=None: {**good, "data.driveline.tds.stop_angle_deg": 2.0})
    with pytest.raises(ScenarioError, match=r"data\.driveline\.tds\.stage1_angle_deg = 3 must be below "
                                            r"data\.driveline\.tds\.stop_angle_deg = 2"):
        api.load_scenario(BASELINE)


def test_constraints_are_checked_on_the_merged_component_whatever_the_order_of_the_overrides(tmp_path):
    """Keys set together are checked together: a stop angle below the shipped first stage is fine
    with a first stage below it, in a scenario file's [data.*] table or as overrides in any order."""
    pair = {"data.driveline.tds.stop_angle_deg": 2.5, "data.driveline.tds.stage1_angle_deg": 1.0}
    for ov in (pair, dict(reversed(list(pair.items())))):
        sc = api.load_scenario(BASELINE, ov)
        assert sc.component("driveline")["tds"]["stop_angle_deg"] == 2.5
    path = tmp_path / "s.toml"
    path.write_text('[data.driveline.tds]\nstop_angle_deg = 2.5\nstage1_angle_deg = 1.0\n')
    assert Scenario.from_file(path).nominal("data.driveline.tds.stage1_angle_deg") == 1.0
    path.write_text('[data.driveline.tds]\nstop_angle_deg = 2.5\n')
    with pytest.raises(ScenarioError, match=r"stage1_angle_deg = 3 must be below .*stop_angle_deg = 2\.5"):
        Scenario.from_file(path)


def _spec_loaders():
    from twin.workflows.optimize.optimize import load_spec as optimize_spec
    from twin.workflows.sensitivity.sensitivity import load_spec as sensitivity_spec
    from twin.workflows.calibrate.cv import load_variants
    from twin.workflows.study.study import load_study
    return {"scenarios": Scenario.from_file, "studies": load_study, "sensitivity": sensitivity_spec,
            "optimize": optimize_spec, "calibration": load_variants}


def test_every_shipped_scenario_study_and_spec_loads_with_its_data_factors_at_their_ends():
    """Every TOML under scenarios/ but the component data that is a scenario, a study, a
    sensitivity or optimize spec, or carries data keys; a data key a spec varies is loaded at both
    ends of what it draws."""
    loaders = _spec_loaders()
    files = sorted(p for p in (ROOT / "scenarios").rglob("*.toml") if p.parent.name != "data")
    assert {p.parent.name for p in files} >= set(loaders)
    for path in files:
        if path.parent.name not in loaders:
            tree = tomllib.loads(path.read_text())
            assert "data" not in tree and not any(("." + k).count(".data.") for k in _flatten(tree)), \
                f"{path} carries data keys: which loader reads it?"
            continue
        loaded = loaders[path.parent.name](path)
        if not hasattr(loaded, "base"):
            continue
        robust = getattr(loaded, "robustness", None)
        factors = [*getattr(loaded, "factors", []), *getattr(loaded, "variables", []),
                   *getattr(loaded, "uncertain", []), *(robust.factors if robust else [])]
        for f in factors:
            if not f.key.startswith("data."):
                continue
            ends = f.values or ((f.lo * loaded.base.nominal(f.key), f.hi * loaded.base.nominal(f.key))
                                if f.scale else (f.lo, f.hi))
            for v in ends:
                loaded.base.with_overrides({f.key: v})


# --- refusals through the CLI -----------------------------------------------------------------
def run_cli(sets: list[str], tmp_path: Path, capsys) -> tuple[int, str]:
    out = tmp_path / "x"
    argv = ["run", BASELINE]
    for s in sets:
        argv += ["--set", s]
    rc = main(argv + ["--out", str(out)])
    err = capsys.readouterr().err
    assert not out.exists() or not any(out.rglob("*")), "a refused run wrote a file"
    return rc, err


@pytest.fixture
def no_run(monkeypatch):
    """Fails the test if a simulation starts: every refusal comes before any work."""
    def refuse(*a, **k):
        raise AssertionError("api.run reached: the bad value was not refused before the run")
    monkeypatch.setattr(api, "run", refuse)


@pytest.mark.parametrize("sets, needles", [
    (["data.driveline.tds.stop_angle_deg=0"], ["data.driveline.tds.stop_angle_deg = 0", "(0, 90] deg"]),
    (["data.driveline.tds.hysteresis_torque_Nm=-10"], ["data.driveline.tds.hysteresis_torque_Nm = -10", "[0, 100]"]),
    (["data.driveline.tds.stop_angle_deg=2.5"], ["stage1_angle_deg = 3", "stop_angle_deg = 2.5"]),
    (["data.driveline.tds.stage1_stiffness_Nm_rad=2000"],
     ["stage1_stiffness_Nm_rad = 2000", "stage2_stiffness_Nm_rad"]),
    (["data.brake.mu_sliding=0.2"], ["data.brake.mu_sliding = 0.2", "data.brake.mu_static = 0.14"]),
    (["data.mg2.Ld_H=0.002"], ["data.mg2.Ld_H = 0.002", "data.mg2.Lq_H"]),
    (["data.engine.ignition.warm_temp_C=20"], ["data.engine.ignition.cold_temp_C = 25", "warm_temp_C = 20"]),
    (["data.battery.tables.soc_pct=[0, 50, 40]"], ["data.battery.tables.soc_pct", "increase"]),
    (["data.battery.tables.soc_pct=[0, 50, 100]"], ["data.battery.tables.ocv_cell_V is 10 x 13", "10 x 3"]),
    (["data.battery.limits.derate_discharge=[1.0, 1.0]"], ["data.battery.limits.derate_discharge has 2 entries"]),
    (["data.battery.limits.cell_voltage_min_V=4.2"], ["cell_voltage_min_V = 4.2", "cell_voltage_max_V = 4.15"]),
    (["data.battery.series_cells=20"], ["data.battery.limits.reference_discharge_kW", "series_cells = 20"]),
    (["data.battery.series_cells=84.5"], ["data.battery.series_cells: expected a whole number"]),
    (["data.gearset.teeth.sun1=95"], ["data.gearset.teeth.sun1 = 95", "data.gearset.teeth.ring = 89"]),
    (["data.gearset.teeth={ring = 89}"], ["data.gearset.teeth is a table"]),
    (["data.engine.geometry.bore_m=0.09"], ["data.engine.displacement_m3", "bore_m = 0.09"]),
    (["data.condition_points.speed_scale=4"], ["data.condition_points.speed_scale = 4", "150 km/h"]),
    (["data.vehicle.mass_kg=nan"], ["data.vehicle.mass_kg", "finite"]),
    (["data.vehicle.mass_kg=heavy"], ["data.vehicle.mass_kg", "expected a number"]),
])
def test_a_bad_data_value_is_one_line_naming_the_key_exit_2_and_nothing_written(sets, needles, tmp_path,
                                                                                 capsys, no_run):
    rc, err = run_cli(sets, tmp_path, capsys)
    assert rc == 2, err
    assert err.count("\n") == 1 and "internal error" not in err and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, err


# --- property-based: any bad value of any data key is refused before the run ---------------------
def toml_text(v) -> str:
    """A value as the TOML text of --set."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_text(x)}" for k, x in v.items()) + "}"
    return "[" + ", ".join(toml_text(x) for x in v) + "]"


NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])
WRONG_TYPE = st.sampled_from([True, "abc", {"a": 1.0}])


def out_of_range(f) -> st.SearchStrategy:
    span = max(abs(f.lo), abs(f.hi), 1.0)
    below = st.just(float(f.lo)) if f.lo_open else st.floats(f.lo - 10 * span, f.lo - 1e-3 * span)
    above = st.floats(f.hi + 1e-3 * span, f.hi + 10 * span)
    return st.one_of(below, above, NON_FINITE)


def bad_number(f) -> st.SearchStrategy:
    if f.kind is str:
        return st.one_of(st.just(1.0), st.just([1.0]), *([st.just("Z")] if f.choices else []))
    bad = [out_of_range(f), WRONG_TYPE, st.just([f.lo])]
    if f.kind is int:
        bad.append(st.just(f.lo + 0.5))
    return st.one_of(*bad)


AXES = {comp: {a for f in fields.values() for a in f.size_of} for comp, fields in FIELDS.items()}


def bad_list(comp: str, path: str, current: list) -> st.SearchStrategy:
    """A list key's bad values: wrong type, too short, a bad entry, out of order, the wrong length."""
    f = FIELDS[comp][path]
    def with_entry(bad):
        return st.tuples(st.integers(0, len(current) - 1), bad).map(
            lambda ib: [ib[1] if i == ib[0] else x for i, x in enumerate(current)])
    entry = out_of_range(f) if f.items == 1 else out_of_range(f).map(lambda b: [b] * len(current[0]))
    bad = [WRONG_TYPE, st.just(1.0), st.just([]), with_entry(entry)]
    if f.increasing:
        bad.append(st.just(current[::-1]))
    if f.size_of or path in AXES[comp]:
        bad.append(st.just(current[:-1]))
    if f.items == 2:
        bad.append(st.just([current[0][:-1]] + current[1:]))           # a ragged table
    return st.one_of(*bad)


def constraint_pair(comp: str, c: Order) -> st.SearchStrategy:
    """Overrides breaking an order constraint with both values within their own ranges."""
    a, b = FIELDS[comp][c.below], FIELDS[comp][c.above]
    lo, hi = max(a.lo, b.lo), min(a.hi, b.hi)
    x = st.integers(int(lo) + 1, int(hi)) if a.kind is int else st.floats(lo, hi, exclude_min=True)
    return x.map(lambda v: {f"data.{comp}.{c.below}": v,
                            f"data.{comp}.{c.above}": v if c.strict else (v - 1 if a.kind is int else v * 0.999)})


ORDERS = [(comp, c) for comp, cs in sorted(CONSTRAINTS.items()) for c in cs if isinstance(c, Order)]


@st.composite
def bad_overrides(draw) -> dict:
    if draw(st.integers(0, 4)) == 0:                          # a pair breaking a constraint
        comp, c = draw(st.sampled_from(ORDERS))
        return draw(constraint_pair(comp, c))
    comp, path = draw(st.sampled_from(KEYS))
    f = FIELDS[comp][path]
    v = draw(bad_list(comp, path, nominal(comp, path)) if f.items else bad_number(f))
    return {f"data.{comp}.{path}": v}


def fast(n: int):
    return settings(max_examples=n, deadline=None, database=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@fast(120)
@given(ov=bad_overrides())
def test_any_bad_data_value_is_refused_in_one_line_before_the_run(ov, tmp_path, capsys, no_run):
    t0 = time.perf_counter()
    rc, err = run_cli([f"{k}={toml_text(v)}" for k, v in ov.items()], tmp_path, capsys)
    assert time.perf_counter() - t0 < 1.0
    assert rc == 2, (ov, err)
    assert err.count("\n") == 1 and "internal error" not in err and "Traceback" not in err, (ov, err)
    assert any(k in err for k in ov), (ov, err)


# --- property-based: in-range values are accepted (or refused only by a constraint they take part in)
def good_number(f) -> st.SearchStrategy:
    if f.kind is str:
        return st.sampled_from(f.choices) if f.choices else st.text(min_size=1, max_size=8)
    if f.kind is int:
        return st.integers(int(f.lo), int(f.hi))
    return st.floats(f.lo, f.hi, exclude_min=f.lo_open, allow_nan=False, allow_infinity=False)


def good_value(f, current) -> st.SearchStrategy:
    if not f.items:
        return good_number(f)
    if f.items == 2:
        row = st.lists(good_number(f), min_size=len(current[0]), max_size=len(current[0]))
        return st.lists(row, min_size=len(current), max_size=len(current))
    return st.lists(good_number(f), min_size=len(current), max_size=len(current),
                    unique=f.increasing).map(sorted if f.increasing else list)


@st.composite
def good_override(draw) -> tuple[str, str, object]:
    comp, path = draw(st.sampled_from(KEYS))
    return comp, path, draw(good_value(FIELDS[comp][path], nominal(comp, path)))


@fast(60)
@given(item=good_override())
def test_an_in_range_data_value_is_accepted_unless_a_constraint_of_its_key_refuses_it(item):
    comp, path, v = item
    key = f"data.{comp}.{path}"
    try:
        sc = api.load_scenario(BASELINE, {key: v})
    except ScenarioError as exc:
        msg = str(exc)
        assert "\n" not in msg and f"data.{comp}." in msg, msg
        assert any(path in c.keys for c in CONSTRAINTS.get(comp, ())), f"{key} = {v!r} refused: {msg}"
        return
    assert sc.nominal(key) == v


def test_a_scale_factor_on_a_data_key_whose_range_excludes_one_loads(tmp_path):
    """A spec's { scale = [...] } factor names a key, not a value: a key whose range excludes 1.0
    (a vehicle mass in kg) loads, and the scaled values are checked when the runs are made."""
    from twin.workflows.optimize.optimize import load_spec
    spec = tmp_path / "opt.toml"
    spec.write_text(f'base = "{(ROOT / "scenarios" / "baseline.toml").as_posix()}"\npoints = ["C"]\n'
                    'trials = 2\nbatch = 2\n[variables]\n"control.scurve_a" = [5, 300]\n'
                    '[robustness]\ndraws = 2\n"data.vehicle.mass_kg" = { scale = [0.9, 1.1] }\n')
    assert load_spec(spec).robustness is not None
