"""The compiled battery-limit search (controllers.power_limit_kernel) against its plain-Python
reference (controllers.power_limit._limit_motor_torques_py) on random in-range inputs."""
import numpy as np
import pytest

from bodies import datafile
from bodies.pmsm import PMSM
from controllers import power_limit, power_limit_kernel

I1, I2 = -3.179, 2.342


@pytest.mark.skipif(not power_limit_kernel.COMPILED, reason="numba not available (or HEVTWIN_PYTHON_ECU set)")
@pytest.mark.parametrize("rule", power_limit.RULES)
def test_compiled_limit_search_is_the_python_reference(rule):
    mg1, mg2 = PMSM(datafile.load("mg1")), PMSM(datafile.load("mg2"))
    rng = np.random.default_rng(11)
    seen = set()
    n_limited = 0
    for _ in range(1500):
        u = float(rng.uniform(200.0, 330.0))
        wR, wC = rng.uniform(-20.0, 120.0), rng.uniform(-30.0, 250.0)
        w1, w2 = I1 * wR + (1 - I1) * wC, I2 * wR + (1 - I2) * wC
        if not (mg1._ctx(w1, u).feasible and mg2._ctx(w2, u).feasible):
            continue
        T1, T2 = rng.uniform(-1.3, 1.3, size=2) * (mg1.max_torque_Nm(w1, u) + 5.0,
                                                 mg2.max_torque_Nm(w2, u) + 5.0)
        chg, dis = rng.uniform(0.0, 60e3), rng.uniform(0.0, 90e3)
        args = (float(T1), float(T2), float(w1), float(w2), mg1, mg2, u, float(chg), float(dis), I1, I2, 1.0, rule)
        a1, a2, got = power_limit._compiled(*args)
        b1, b2, want = power_limit._limit_motor_torques_py(*args)
        assert got.keys() == want.keys()
        for key in ("active", "constraints", "per_motor", "feasible"):
            assert got[key] == want[key], key
        assert got["evaluations"] == want["evaluations"]
        for g, r in ((a1, b1), (a2, b2)) + tuple((got[k], want[k]) for k in want
                                                  if isinstance(want[k], float)):
            assert g == pytest.approx(r, rel=1e-9, abs=1e-9)
        seen.update(want["constraints"])
        n_limited += want["active"] in ("charge_limit", "discharge_limit")
    assert n_limited > 100
    assert {"charge_limit", "discharge_limit", "mg1_envelope", "mg2_envelope"} <= seen
    if rule == "per_motor":
        assert any(c.startswith("mg1_") and c.endswith("_limit") for c in seen)


def test_the_public_function_takes_the_compiled_path_for_pmsms():
    mg1, mg2 = PMSM(datafile.load("mg1")), PMSM(datafile.load("mg2"))
    args = (60.0, 150.0, 300.0, 250.0, mg1, mg2, 280.0, 20e3, 30e3)
    T1, T2, info = power_limit.limit_motor_torques(*args)
    r1, r2, ref = power_limit._limit_motor_torques_py(*args, I1, I2, 1.0, "net")
    assert T1 == pytest.approx(r1, rel=1e-9) and T2 == pytest.approx(r2, rel=1e-9)
    assert info["active"] == ref["active"] == "discharge_limit"
