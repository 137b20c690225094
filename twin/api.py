"""Public Python API for scripted runs (the CLI uses exactly this).

    from twin import api
    sc = api.load_scenario("scenarios/baseline.toml", {"engine.coolant_temp_C": 85})
    res = api.run(sc)
    print(res.metrics["j_max"], res.metrics["t_start"])
    res.plot("start.png"); res.save("results/hot")
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

from . import metrics, parameters
from .result import Result, build_series
from .scenario import Scenario


def load_scenario(path: str | Path | dict, overrides: dict[str, Any] | None = None) -> Scenario:
    """A validated scenario from a TOML file (or a nested dict), with dotted-key overrides."""
    sc = Scenario.from_dict(path) if isinstance(path, dict) else Scenario.from_file(path)
    return sc.with_overrides(overrides or {})


def run(scenario: Scenario | str | Path, overrides: dict[str, Any] | None = None,
        progress: Callable[[float, float], None] | None = None) -> Result:
    """Simulate one engine start; returns a Result (metrics, series, plot(), save())."""
    from .simulate import simulate
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if overrides:
        sc = sc.with_overrides(overrides)
    raw = simulate(sc, progress=progress)
    requested_hash = sc.hash()                  # what studies key their rows by (--resume)
    sc = raw.scenario or sc                     # a retry ran other solver settings: record those
    p = parameters.build(sc)
    t = raw.series["t"]
    a_v = raw.series["a_vehicle"] * p.vehicle["wheel_radius_m"] / p.i0
    v = raw.series["w_vehicle"] * p.vehicle["wheel_radius_m"] / p.i0 if sc["metrics.jerk_from"] == "speed" else None
    m, j = metrics.start_metrics(t, a_v, raw.stage_start_s, sc["metrics.jerk_filter_Hz"],
                                 sc["metrics.window_after_ignition_s"], v)
    m.update(status=raw.status, message=raw.message, sim_time_s=raw.sim_time_s, wall_s=raw.wall_s,
             real_time_factor=raw.sim_time_s / raw.wall_s if raw.wall_s > 0 else float("inf"),
             scenario_hash=requested_hash, models=raw.models, ignored_keys=raw.ignored_keys)
    m["engine_accel_at_ignition_rad_s2"] = metrics.accel_before(t, raw.series["w_engine"], m["tf"], 0.02)
    m["electrical"] = raw.electrical
    m["engine"] = raw.engine
    m["limits_active_samples"] = raw.models.pop("limited_samples", {})
    m["limits_binding_samples"] = metrics.limits_binding_samples(raw.ecu_log["limits_mask"])
    m["solver_retry"] = raw.retry and {**raw.retry, "scenario_hash": sc.hash()}
    info = {"stage_start_s": raw.stage_start_s, "ignored_keys": raw.ignored_keys}
    series = build_series(raw, p, j)
    m.update(metrics.driveline_metrics(series, m["jerk_window_s"], p.tds))
    m.update(metrics.jerk_events(series, m, p, sc["engine.initial_crank_angle_deg"], raw.ecu_log))
    return Result(scenario=sc, metrics=m, series=series, ecu_log=raw.ecu_log, info=info)
