"""The shipped regression reference (scenarios/reference/regression.csv: the baseline and the study
set, 187 rows) holds on this machine within the cross-machine tolerance that docs/run.md states
(j_max 2 %, t_start 2 ms; measured across two CPUs: 0.03 % and 0 ms). On the machine that wrote
the reference the rows agree to the bit; on another CPU the last bits differ (numba compiles for
the host, glibc's libm and BLAS pick their kernels by CPU), which the tolerance covers."""
from __future__ import annotations

from twin.workflows.validate import validate


def test_the_study_set_matches_the_shipped_reference(tmp_path):
    checks = validate._regression(tmp_path, quick=False, update=False)
    assert checks and all(c.passed for c in checks), [(c.name, c.value) for c in checks]
