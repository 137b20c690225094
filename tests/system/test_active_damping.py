"""Anti-jerk damping (control.active_damping_Nm_s_rad) in full runs: it damps the drive shaft's
shuffle without slowing the start, and a motor held at its envelope cannot deliver it."""
import numpy as np
import pytest

from twin import api

pytestmark = pytest.mark.reference     # also run under the interpreted switch (test_interpreted_path.py)


def _run(gain, **kw):
    return api.run("scenarios/baseline.toml", {"control.active_damping_Nm_s_rad": gain, **kw})


def _crank_swing_Nm(res):
    """Peak-to-peak drive-shaft torque from the start of cranking to ignition [N·m]."""
    s, m = res.series, res.metrics
    w = (s["t_s"] >= m["t0"]) & (s["t_s"] <= m["tf"])
    return float(np.ptp(s["T_ti_shaft_Nm"][w]))


def test_active_damping_damps_the_shuffle_without_slowing_the_start():
    off, on = _run(0.0), _run(30.0)
    assert on.metrics["j_max"] < 0.8 * off.metrics["j_max"]
    assert _crank_swing_Nm(on) < 0.8 * _crank_swing_Nm(off)
    assert on.metrics["t_start"] == pytest.approx(off.metrics["t_start"], rel=0.05)


def test_a_motor_at_its_envelope_loses_the_damping():
    """MG2 cut to 0.4 of its envelope sits at it through much of the crank, so it cannot add the
    damping torque: with the damping on, that start is harsher than with the full MG2 (without
    the damping the cut changes little: BC's commands are feed-forward)."""
    full, cut = _run(30.0), _run(30.0, **{"motors.mg2_torque_ratio": 0.4})
    assert cut.metrics["j_max"] > 1.05 * full.metrics["j_max"]
