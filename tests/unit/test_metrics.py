"""Jerk processing against an analytic signal."""
from pathlib import Path

import numpy as np
import pytest

from twin import metrics

pytestmark = pytest.mark.reference     # also run under the interpreted switch (test_interpreted_path.py)


def test_jerk_of_slow_sine_is_its_derivative():
    t = np.arange(0, 2.0, 5e-4)
    f = 5.0                                      # Hz, well inside the 30 Hz pass band
    a = 0.3 * np.sin(2 * np.pi * f * t)
    j = metrics.jerk(t, a, 30.0)
    core = (t > 0.3) & (t < 1.7)
    exact = 0.3 * 2 * np.pi * f * np.cos(2 * np.pi * f * t)
    # 2nd-order Butterworth run twice: |H(5 Hz)|² = 1/(1 + (5/30)^4) ≈ 0.9992
    assert np.max(np.abs(j[core] - exact[core])) < 0.01 * np.max(np.abs(exact))


def test_mesh_vibration_is_filtered_out():
    t = np.arange(0, 1.0, 5e-4)
    a = 1.0 + 0.01 * np.sin(2 * np.pi * 700 * t)    # 700 Hz ripple: raw jerk ~44 m/s³
    j = metrics.jerk(t, a, 30.0)
    assert np.max(np.abs(j[100:-100])) < 0.05


def test_window_and_start_time():
    t = np.arange(0, 1.0, 5e-4)
    a = np.where(t > 0.8, 1.0, 0.0)                  # a step after the window closes
    m, _ = metrics.start_metrics(t, a, {1: 0.0, 2: 0.1, 3: 0.2, 4: 0.5}, 30.0, 0.1)
    assert m["t_start"] == pytest.approx(0.3)
    assert m["jerk_window_s"] == [0.1, 0.6]
    assert m["j_max"] < 1e-6                         # the step lies outside [0.1, 0.6]


@pytest.mark.parametrize("wn", [0.005, 0.0245, 0.1, 0.5, 0.95])
def test_jerk_filter_is_scipys_zero_phase_butterworth(wn):
    """twin/butterworth.py (no scipy.signal import in a run) is the filter scipy's
    sosfiltfilt(butter(2, wn, output="sos"), padtype="even") computes, to round-off."""
    from scipy.signal import butter, sosfiltfilt
    from twin import butterworth
    x = np.cumsum(np.random.default_rng(3).normal(size=1500)) + 2.0
    ref = sosfiltfilt(butter(2, wn, output="sos"), x, padtype="even")
    got = butterworth.filtfilt(butterworth.butter2(wn), x)
    assert np.max(np.abs(got - ref)) < 1e-11 * np.max(np.abs(ref))


def test_filter_rejects_what_it_cannot_filter():
    from twin import butterworth
    with pytest.raises(ValueError, match="Nyquist"):
        butterworth.butter2(1.0)
    with pytest.raises(ValueError, match="more than 9 samples"):
        butterworth.filtfilt(butterworth.butter2(0.1), np.ones(9))


def test_a_run_does_not_import_scipy_signal():
    """scipy.signal costs ~1 s of import in every fresh process (each study worker)."""
    import subprocess
    import sys
    code = ("import sys; from twin import api; api.run('scenarios/baseline.toml', "
            "{'engine.model': 'mean', 'simulation.end_time_s': 0.3}); print('scipy.signal' in sys.modules)")
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=root)
    assert out.stdout.strip().endswith("False")


def test_limits_binding_counts_every_limit_of_a_sample():
    bit = {name: 1 << k for k, name in enumerate(metrics.LIMITED_BY[1:])}
    mask = [0, bit["mg1_envelope"], bit["mg1_envelope"] | bit["mg2_envelope"], bit["mg2_envelope"],
            bit["mg1_envelope"] | bit["mg1_charge_limit"], 0]
    assert metrics.limits_binding_samples(np.array(mask, dtype=float)) == \
        {"mg1_envelope": 3, "mg2_envelope": 2, "mg1_charge_limit": 1}
    assert metrics.limits_binding_samples(np.zeros(4)) == {}


def test_limits_binding_spans_give_count_and_first_last_time():
    bit = {name: 1 << k for k, name in enumerate(metrics.LIMITED_BY[1:])}
    t = np.array([0.1, 0.2, 0.3, 0.4])
    mask = np.array([bit["mg2_envelope"], 0, bit["mg1_envelope"] | bit["mg2_envelope"], bit["mg1_envelope"]])
    assert metrics.limits_binding_spans(t, mask) == {"mg1_envelope": (2, 0.3, 0.4), "mg2_envelope": (2, 0.1, 0.3)}


def test_the_jerk_from_the_speed_is_its_second_derivative():
    from twin.metrics import jerk, jerk_from_speed
    t = np.arange(0.0, 2.0, 5e-4)
    w = 2 * np.pi * 3.0                                   # a 3 Hz shuffle, far below the 200 Hz filter
    v = 5.0 + 0.1 * np.sin(w * t)
    exact = -0.1 * w**2 * np.sin(w * t)                 # jerk = dv²/dt²
    inner = slice(400, -400)                              # away from the filter's ends
    assert np.allclose(jerk_from_speed(t, v, 200.0)[inner], exact[inner], rtol=0, atol=2e-3 * np.abs(exact).max())
    a = 0.1 * w * np.cos(w * t)
    assert np.allclose(jerk_from_speed(t, v, 200.0)[inner], jerk(t, a, 200.0)[inner], atol=2e-3 * np.abs(exact).max())
