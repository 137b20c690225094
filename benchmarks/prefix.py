"""What a shared EV-drive prefix would save: the wall time of one run split into building the run,
the EV drive up to the B1 release (the prefix every variant of a study repeats), and the rest.

    python benchmarks/prefix.py [--repeat 7]

Prints, per engine model, the medians (after two warm-up runs) and the prefix's share: the most that
branching every variant from one checkpoint at the release could save (docs/performance.md).
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

BASELINE = Path(__file__).resolve().parents[1] / "scenarios" / "baseline.toml"


def split(model: str) -> dict[str, float]:
    from twin import api
    from twin.scenario import Scenario
    from twin.simulate import Simulation
    sc = Scenario.from_file(BASELINE).with_overrides({"engine.model": model})
    t0 = time.perf_counter()
    sim = Simulation(sc)
    sim.initialize()
    t1 = time.perf_counter()
    sim.advance_to(sc["control.release_time_s"])
    t2 = time.perf_counter()
    sim.advance_to(sc["simulation.end_time_s"])
    sim.finish()
    sim.close()
    t3 = time.perf_counter()
    api.run(sc)
    t4 = time.perf_counter()
    return {"build": t1 - t0, "prefix": t2 - t1, "rest": t3 - t2, "api.run": t4 - t3}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args(argv)
    for model in ("cylinder", "mean"):
        rows = [split(model) for _ in range(args.repeat + 2)][2:]
        med = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
        print(f"{model:8s} " + "  ".join(f"{k} {1e3 * v:.1f} ms" for k, v in med.items())
              + f"  prefix share of api.run {100 * med['prefix'] / med['api.run']:.1f} %")


if __name__ == "__main__":
    main()
