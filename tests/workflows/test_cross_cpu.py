"""The cross-machine promise (docs/run.md): the equivalence tests and the regression reference
hold with numba's generic CPU target as well as with the host's, so a CPU with other vector
units than this one gives results within the reference's tolerance. The suite runs once with
the default target; this test runs those two parts again, in a fresh process, with the other."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
OTHER = "host" if os.environ.get("NUMBA_CPU_NAME") == "generic" else "generic"


def test_equivalence_and_regression_hold_with_the_other_numba_cpu_target():
    env = dict(os.environ)
    if OTHER == "generic":
        env["NUMBA_CPU_NAME"] = "generic"
    else:
        env.pop("NUMBA_CPU_NAME", None)
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-x",
                        "tests/equivalence", "tests/workflows/test_regression.py"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=1800)
    tail = "\n".join((r.stdout + r.stderr).strip().splitlines()[-15:])
    assert r.returncode == 0, f"with numba's {OTHER} target:\n{tail}"
