"""Speed benchmark (not a test: nothing here asserts a time); docs/performance.md shows its output.

    python benchmarks/run.py [--repeat 5] [--no-study] [--workers 2]

Prints, in one run on this machine, at the present solver defaults:
  * the real-time factor (RTF = simulated time / wall time of the whole ``api.run`` call) of the
    baseline with each engine model, median and min-max of ``--repeat`` calls in this process
    after one warm-up call; the same on CPU time (``time.process_time``), which other jobs on
    the machine disturb less than wall time; and the crank-angle engine at h = 1e-3 s with a
    1 ms output grid, for context;
  * the accuracy of each setting against the fine reference of ``hevtwin tune`` with the tune
    tolerances, and whether it qualifies;
  * the wall time of the whole ``hevtwin run scenarios/baseline.toml`` command (a new process:
    imports, run, the results folder with both figures), median of ``--repeat``;
  * the wall time of ``hevtwin study scenarios/studies/all.toml`` on ``--workers`` processes.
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
COARSE = {"solver.step_s": 1e-3, "output.sample_time_s": 1e-3}   # context: crank-angle engine at 1 ms
CASES = [  # (label, overrides)
    ("cylinder, default", {}),
    ("cylinder, h=1e-3 out=1e-3", COARSE),
    ("mean, default", {"engine.model": "mean"}),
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


def run_command_wall(repeat: int) -> list[float]:
    """Wall times of the whole ``hevtwin run`` command of the baseline, each a new process."""
    walls = []
    with tempfile.TemporaryDirectory() as out:
        for _ in range(repeat + 1):                      # the first one warms the disk cache
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "twin.workflows.cli", "run", str(BASELINE), "--out",
                            f"{out}/r"], cwd=out, check=True, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL, env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})
            walls.append(time.perf_counter() - t0)
    return walls[1:]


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
    walls = run_command_wall(a.repeat)
    print(f"hevtwin run scenarios/baseline.toml (whole command): {statistics.median(walls):.2f} s wall "
          f"(min {min(walls):.2f}, max {max(walls):.2f})", flush=True)
    if not a.no_study:
        print(f"study all.toml ({a.workers} workers): {study_wall({}, a.workers):6.1f} s wall", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
