"""Speed benchmark of issue 10 (not a test: nothing here asserts a time).

    python benchmarks/run.py [--repeat 5] [--no-study] [--workers 2]

Prints, in one run on this machine:
  * the real-time factor (RTF = simulated time / wall time of the whole ``api.run`` call) of the
    baseline with each engine model, median and min-max of ``--repeat`` calls in this process
    after one warm-up call; the same on CPU time (``time.process_time``), which other jobs on
    the machine disturb less than wall time;
  * the accuracy of each setting against the fine reference of ``hevtwin tune`` (generalized-
    alpha, h = 2e-5) with the tune tolerances, and whether it qualifies;
  * the wall time of ``hevtwin study scenarios/studies/all.toml`` on ``--workers`` processes;
each at the present defaults (issue 10n: solver.step_s per engine model, 5e-4 crank-angle and
2.5e-4 mean-value; Newton relative tolerance 1e-6 with the Jacobian renewed when an iteration
contracts by less than 0.1) and, for context, at the previous defaults (issue 10s: h = 2.5e-4 for
both, relative tolerance 1e-5, the first Jacobian kept for the whole run), and the crank-angle
engine at h = 1e-3 (output every 1 ms: qualifies, but halves the output grid). The reference is
the tune reference: generalized-alpha at 2e-5 with the tight Newton solve (REFERENCE_NEWTON).
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from twin import api  # noqa: E402
from twin.workflows.tune.ladder import base_setting, reference_setting  # noqa: E402
from twin.workflows.tune.measures import compare  # noqa: E402
from twin.workflows.tune.recommend import Tolerances, within  # noqa: E402
from twin.workflows.tune.session import run_once  # noqa: E402

BASELINE = ROOT / "scenarios" / "baseline.toml"
STUDY = ROOT / "scenarios" / "studies" / "all.toml"
PREVIOUS = {"solver.step_s": 2.5e-4, "solver.newton_relative_tolerance": 1e-5,   # issue 10s defaults
            "solver.newton_contractivity": 0.5}
COARSE = {"solver.step_s": 1e-3, "output.sample_time_s": 1e-3}   # context: crank-angle engine at 1 ms
CASES = [  # (label, overrides)
    ("cylinder, default", {}),
    ("cylinder, previous (10s)", PREVIOUS),
    ("cylinder, h=1e-3 out=1e-3", COARSE),
    ("mean, default", {"engine.model": "mean"}),
    ("mean, previous (10s)", {"engine.model": "mean", **PREVIOUS}),
]


def rtf(sc, repeat: int) -> dict:
    api.run(sc)                                        # warm-up (imports, numba, maps)
    wall, cpu = [], []
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        res = api.run(sc)
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    t = res.metrics["sim_time_s"]
    r, rc = [t / w for w in wall], [t / c for c in cpu]
    return {"sim_s": t, "rtf": statistics.median(r), "rtf_min": min(r), "rtf_max": max(r),
            "rtf_cpu": statistics.median(rc), "j_max": res.metrics["j_max"], "t_start": res.metrics["t_start"]}


def accuracy(sc, ref_cache: dict) -> dict:
    base = base_setting(sc)
    ref_s = reference_setting(base)
    key = (sc["engine.model"], ref_s.key())
    if key not in ref_cache:
        ref_cache[key] = run_once(sc, ref_s)
    errs, _ = compare(ref_cache[key], run_once(sc, base))
    tol = Tolerances(t_start=sc["control.sample_time_s"]).checked()
    errs["qualifies"] = all(within(errs[c], v) for c, v in tol.items())
    return errs


def study_wall(overrides: dict, workers: int) -> float:
    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, "-m", "twin.workflows.cli", "study", str(STUDY), "--out", out,
               "--workers", str(workers)]
        for k, v in overrides.items():
            cmd += ["--set", f"{k}={v}"]
        t0 = time.perf_counter()
        subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                       env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})
        return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-study", action="store_true", help="skip the study set's wall time")
    a = ap.parse_args(argv)
    refs: dict = {}
    print(f"{'case':26s} {'h [s]':>8s} {'RTF med':>8s} {'min-max':>13s} {'RTF cpu':>8s} {'j_max':>8s} "
          f"{'t_start':>8s} {'e_jmax':>7s} {'e_jerk':>7s} {'e_w_e':>7s} {'e_tst':>7s}  qualifies")
    for label, ov in CASES:
        sc = api.load_scenario(BASELINE, ov)
        r = rtf(sc, a.repeat)
        e = accuracy(sc, refs)
        print(f"{label:26s} {sc['solver.step_s']:8.2g} {r['rtf']:8.1f} {r['rtf_min']:6.1f}-{r['rtf_max']:<6.1f} "
              f"{r['rtf_cpu']:8.1f} {r['j_max']:8.2f} {r['t_start']:8.3f} {100 * e['j_max']:6.2f}% "
              f"{100 * e['jerk']:6.2f}% {100 * e['speed']:6.2f}% {1e3 * e['t_start']:5.2f}ms  "
              f"{'yes' if e['qualifies'] else 'NO'}", flush=True)
    if not a.no_study:
        for label, ov in (("default", {}), ("previous", PREVIOUS)):
            print(f"study all.toml, {label:8s} ({a.workers} workers): {study_wall(ov, a.workers):6.1f} s wall",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
