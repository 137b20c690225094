"""The compiled battery table point (bodies.battery_kernel) against the plain-Python functions of
bodies.battery, on random states inside and beyond the table edges."""
import numpy as np
import pytest

from bodies import battery, battery_kernel, datafile


@pytest.mark.skipif(not battery_kernel.COMPILED, reason="numba not available (or HEVTWIN_PYTHON_ECU set)")
def test_compiled_table_point_is_the_python_reference():
    b = battery.Battery(datafile.load("battery"), soc_pct=35.0, temperature_C=30.0)
    assert b._k_point is not None
    rng = np.random.default_rng(3)
    lo_s, hi_s = b._soc_axis[0], b._soc_axis[-1]
    lo_t, hi_t = b._temp_axis[0], b._temp_axis[-1]
    for _ in range(3000):
        s = float(rng.uniform(max(lo_s - 10.0, 0.0), min(hi_s + 10.0, 100.0)))
        t = float(rng.uniform(lo_t - 15.0, hi_t + 15.0))
        got = battery_kernel.point(s, t, *b._k_point)
        E = b.series_cells * battery.bilinear(b._temp_axis, b._soc_axis, b._ocv, t, s)
        R = b.series_cells * 1e-3 * battery.bilinear(b._temp_axis, b._soc_axis, b._res, t, s) \
            + b.connection_resistance_ohm
        fc, fd = b._derating(s, t)
        want = (E, R, battery.charge_limit_W(E, R, b.U_max_V, b.I_charge_ref_A * fc),
                battery.discharge_limit_W(E, R, b.U_min_V, b.I_discharge_ref_A * fd))
        assert got == pytest.approx(want, rel=1e-12, abs=1e-9)
        b2 = battery.Battery(datafile.load("battery"), soc_pct=s, temperature_C=t) if _ < 20 else None
        if b2 is not None:              # through the class: the same caches either way
            assert (b2.ocv_V(), b2.resistance_ohm(), *b2.map_power_limits_W()) == pytest.approx(want, rel=1e-12)
