"""Every value of the study's sweep ranges starts (docs/model.md §10): for each key a study file
sweeps, a run at both ends of its range and at its middle value, with the crank-angle engine (the
result hinges on the compression ripple against the damper), must reach the ignition speed."""
import tomllib
from pathlib import Path

import pytest

from twin import api

ROOT = Path(__file__).resolve().parents[2]
STUDIES = ROOT / "scenarios" / "studies"

#: starts the twin does not make yet, with the reason (docs/diagnosis.md, §4); strict:
#: the day one of them starts, the test says so
KNOWN_MISSES = {
    ("motors.mg1_torque_ratio", 0.5): "MG1 at 48 N·m: the crank bounces in the damper's end stop below "
                                      "700 rpm and never reaches the ignition speed",
}


def _cases():
    out = []
    for f in sorted(STUDIES.glob("*.toml")):
        sweep = tomllib.loads(f.read_text()).get("sweep", {})
        for key, values in sweep.items():
            nums = sorted(v for v in values if isinstance(v, (int, float)) and not isinstance(v, bool))
            if len(nums) < 2:
                continue
            for v in dict.fromkeys((nums[0], nums[len(nums) // 2], nums[-1])):
                marks = ()
                if (key, v) in KNOWN_MISSES:
                    marks = pytest.mark.xfail(strict=True, reason=KNOWN_MISSES[(key, v)])
                out.append(pytest.param(key, float(v), id=f"{key}={v:g}", marks=marks))
    return out


@pytest.mark.parametrize("key,value", _cases())
def test_the_start_happens(key, value):
    m = api.run(ROOT / "scenarios" / "baseline.toml", {key: value}).metrics
    assert m["status"] == "ok" and m["t_start"] is not None, (m["status"], m["t_start"])
    assert m["t_start"] < 2.8
