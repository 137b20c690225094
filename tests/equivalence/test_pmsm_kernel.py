"""The compiled PMSM operating point (bodies.pmsm_kernel) against the same functions interpreted."""
import math

import numpy as np
import pytest

from bodies import pmsm_kernel
from bodies.pmsm import PMSM
from twin import api


@pytest.mark.skipif(not pmsm_kernel.COMPILED, reason="numba not available (or HEVTWIN_PYTHON_PMSM set)")
@pytest.mark.parametrize("ratio", [0.8, 1.0, 1.3])
def test_compiled_operating_point_is_the_python_reference(ratio):
    sc = api.load_scenario("scenarios/baseline.toml", {})
    rng = np.random.default_rng(7)
    worst = 0.0
    n_fw = 0
    for name in ("mg1", "mg2"):
        m = PMSM(sc.component(name), torque_ratio=ratio)
        w_max = min(m.max_speed_rad_s(150.0), 1.5e3) if math.isfinite(m.max_speed_rad_s(150.0)) else 1.5e3
        for _ in range(1500):
            w = float(rng.uniform(-1.2, 1.2) * w_max)
            u = float(rng.uniform(150.0, 1.1 * m.u_dc_nominal_V))
            c = m._ctx_uncached(w, u)
            ref = pmsm_kernel.ctx.py_func(w, u, *m._k_ctx)
            assert (c.we, c.psi2, c.t_max, c.id_env, c.feasible) == ref     # same arithmetic: bit-identical
            if not c.feasible:
                continue
            T = float(rng.uniform(-1.0, 1.0) * c.t_max)
            got = m._losses_ctx(T, c)
            want = pmsm_kernel.losses.py_func(T, c.we, c.u_dc, c.psi2, c.id_env, *m._k_loss)
            # currents: numba's hypot/sqrt may round the last bit otherwise than CPython's
            assert m._currents_ctx(T, c) == pytest.approx(pmsm_kernel.currents.py_func(T, c.psi2, c.id_env, *m._k_cur),
                                                          rel=1e-12, abs=1e-9)
            n_fw += abs(w) > m.base_speed_rad_s(u)
            for g, r in zip(got, want):
                worst = max(worst, abs(g - r) / max(abs(r), 1.0))
            assert m._power_ctx(T, c) == pytest.approx(T * w + sum(want), rel=1e-9, abs=1e-9)
    assert n_fw > 100                                # the field-weakening branch was exercised
    assert worst <= 1e-9
