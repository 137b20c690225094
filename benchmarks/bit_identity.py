"""Bit-identity record of the twin's results (not a test: a tool for refactoring the hot path).

    python benchmarks/bit_identity.py --out /tmp/before.json            # record
    python benchmarks/bit_identity.py --out /tmp/after.json --check /tmp/before.json
    HEVTWIN_PYTHON_ECU=1 HEVTWIN_PYTHON_PMSM=1 HEVTWIN_PYTHON_METRICS=1 python benchmarks/bit_identity.py ...

Runs the shipped scenarios and the overrides the equivalence tests use (``CASES``) through
``twin.api.run``, and step-wise runs advanced in irregular chunks with inputs changed between
them (``STEPWISE``), and hashes (sha256 of the float64 bytes) every series, every column of the
ECU log, the metrics (their ``repr``, without the wall-clock ones) and, for the step-wise runs,
the outputs after every chunk. ``--check`` compares with an earlier record and exits 1 on any
difference, naming it. The record says which kernels were compiled (the interpreted path gives
the same hashes).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from twin import api  # noqa: E402
from twin.simulate import Simulation  # noqa: E402

BASE = ROOT / "scenarios" / "baseline.toml"
LIMITS = {"battery.charge_limit_kW": 15.0, "battery.discharge_limit_kW": 12.0}
CASES = {  # name -> (scenario file, overrides)
    "baseline": (BASE, {}),
    "hot_start": (ROOT / "scenarios" / "hot_start.toml", {}),
    "bench": (ROOT / "scenarios" / "bench.toml", {}),
    "point A": (BASE, {"operating_point.name": "A"}),
    "compensation": (BASE, {"control.compensation": True}),
    "mean engine": (BASE, {"engine.model": "mean"}),
    "charge limit 15 kW": (BASE, {"battery.charge_limit_kW": 15.0}),
    # tests/equivalence/test_sample_kernel.py's RUN_CASES beyond these
    "rate limit, mean": (BASE, {"engine.model": "mean", "control.torque_rate_limit_Nm_s": 2000.0}),
    "limits per_motor": (BASE, {**LIMITS, "battery.limit_rule": "per_motor"}),
    "limits net, mean": (BASE, {**LIMITS, "battery.limit_rule": "net", "engine.model": "mean"}),
    "ring priority, mean": (BASE, {"engine.model": "mean", "control.ring_priority": True}),
    "active damping": (BASE, {"control.active_damping_Nm_s_rad": 30.0}),
}
STEPWISE = {
    "stepwise mean": {"engine.model": "mean", "simulation.end_time_s": 0.7},
    "stepwise cylinder": {"simulation.end_time_s": 0.7},
}
DROP = ("wall_s", "real_time_factor")


def digest(a) -> str:
    return hashlib.sha256(np.ascontiguousarray(np.asarray(a, dtype=np.float64)).tobytes()).hexdigest()[:32]


def _plain(x):
    """Numbers as Python floats (a numpy scalar's repr names its type), containers element-wise."""
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (bool, np.bool_)) or x is None or isinstance(x, str):
        return x if not isinstance(x, np.bool_) else bool(x)
    try:
        return float(x).hex()
    except (TypeError, ValueError):
        return repr(x)


def text_digest(x) -> str:
    return hashlib.sha256(repr(_plain(x)).encode()).hexdigest()[:32]


def record_result(res) -> dict:
    out = {f"series/{k}": digest(v) for k, v in res.series.items()}
    out.update({f"ecu_log/{k}": digest(v) for k, v in res.ecu_log.items()})
    out["metrics"] = text_digest(sorted((k, v) for k, v in res.metrics.items() if k not in DROP))
    return out


def stepwise(over: dict) -> dict:
    """Chunks of 1, 7, 3, 50 and 13 steps; ring demand, start request and battery limits changed
    between chunks (as tests/equivalence/test_sample_kernel.py's step-wise run)."""
    sc = api.load_scenario(BASE, over)
    sim = Simulation(sc, auto_start=False)
    sim.initialize()
    pattern, k, outs = (1, 7, 3, 50, 13), 0, []
    n_steps = sim.ss.timeIntegration.numberOfSteps
    while not sim.done and sim.time_s < sc["simulation.end_time_s"] - 1e-9:
        k += 1
        if k == 20:
            sim.set_ring_demand(150.0)
        if k == 40:
            assert sim.request_engine_start()
        if k == 90:
            sim.set_battery_limits(charge_kW=20.0, discharge_kW=14.0)
        if k == 150:
            sim.set_battery_limits()
        sim.advance_to(min(round(sim.time_s / sim.h) + pattern[k % len(pattern)], n_steps) * sim.h)
        outs.append(sorted(sim.outputs().items()))
    raw = sim.finish()
    out = {f"series/{k}": digest(v) for k, v in raw.series.items()}
    out.update({f"ecu_log/{k}": digest(v) for k, v in raw.ecu_log.items()})
    out["outputs"] = text_digest(outs)
    out["stage_start_s"] = text_digest(sorted(raw.stage_start_s.items()))
    out["electrical"] = text_digest(sorted(raw.electrical.items()))
    return out


def compiled_flags() -> dict:
    import bodies.battery_kernel as b
    import bodies.dc_bus_kernel as c
    import bodies.pmsm_kernel as a
    import controllers.ecu_kernel as e
    import twin.butterworth as g
    import twin.sample_kernel as f
    return {m.__name__: bool(m.COMPILED) for m in (a, b, c, e, f, g)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="JSON file to write the record to")
    ap.add_argument("--check", type=Path, help="an earlier record to compare with (exit 1 on a difference)")
    args = ap.parse_args(argv)
    runs, t0 = {}, time.process_time()
    for name, (path, over) in CASES.items():
        runs[name] = record_result(api.run(api.load_scenario(path, over)))
    for name, over in STEPWISE.items():
        runs[name] = stepwise(over)
    rec = {"compiled": compiled_flags(), "cpu_s": round(time.process_time() - t0, 2), "runs": runs}
    args.out.write_text(json.dumps(rec, indent=1, sort_keys=True))
    n = sum(len(v) for v in runs.values())
    print(f"{len(runs)} runs, {n} hashes -> {args.out} ({rec['cpu_s']} s CPU; compiled: {rec['compiled']})")
    if args.check is None:
        return 0
    old = json.loads(args.check.read_text())["runs"]
    bad = [f"{r}: {k}" for r in sorted(set(old) | set(runs))
           for k in sorted(set(old.get(r, {})) | set(runs.get(r, {})))
           if old.get(r, {}).get(k) != runs.get(r, {}).get(k)]
    if bad:
        print(f"DIFFERENT from {args.check} ({len(bad)}):\n  " + "\n  ".join(bad[:40]))
        return 1
    print(f"all {n} hashes identical to {args.check}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
