"""ISO 2631-1 frequency weighting and the comfort indexes (twin/comfort.py)."""
import math

import numpy as np
import pytest
from scipy.signal import sosfreqz

from twin import comfort as c

pytestmark = pytest.mark.reference

INF = math.inf
W = c.Weighting
# ISO 8041 (human vibration instrumentation) parameters of the other weightings, to check the
# filter structure on each of its sections (a-v transition, upward step, gain, absent sections)
OTHERS = {"W_b": W("W_b", 0.4, 100.0, 16.0, 16.0, 0.55, 2.5, 0.9, 4.0, 0.95, 1.024),
          "W_c": W("W_c", 0.4, 100.0, 8.0, 8.0, 0.63),
          "W_e": W("W_e", 0.4, 100.0, 1.0, 1.0, 0.63),
          "W_j": W("W_j", 0.4, 100.0, INF, INF, 1.0, 3.75, 0.91, 5.32, 0.91)}
# ISO 8041's reference values: the weighting's modulus at the reference frequency 100 rad/s
# (15.915 Hz), as tabulated there (4 significant digits)
REFERENCE_100_RAD_S = {"W_b": 0.8126, "W_c": 0.5145, "W_d": 0.1261, "W_e": 0.06287, "W_j": 1.019}
# ISO 2631-1:1997 Table 3, principal weightings (factor x 1000, three significant digits)
TABLE3 = {"W_d": {0.5: 853, 1.0: 1011, 2.0: 890, 4.0: 512, 8.0: 253, 16.0: 125, 31.5: 63.2, 63.0: 29.5, 80.0: 21.1},
          "W_k": {0.5: 418, 1.0: 482, 4.0: 967, 5.0: 1039, 8.0: 1036, 16.0: 768, 31.5: 405}}


@pytest.mark.parametrize("name", sorted(REFERENCE_100_RAD_S))
def test_the_weighting_at_iso_8041s_reference_frequency(name):
    w = c.W_D if name == "W_d" else OTHERS[name]
    got = abs(c.response([100.0 / (2.0 * math.pi)], w))[0]
    assert got == pytest.approx(REFERENCE_100_RAD_S[name], rel=6e-4)      # half a unit in the 4th digit


@pytest.mark.parametrize("name", sorted(TABLE3))
def test_the_principal_weightings_give_iso_2631s_table(name):
    w = c.W_D if name == "W_d" else c.W_K
    for f, factor in TABLE3[name].items():
        got = 1000.0 * abs(c.response([f], w))[0]
        assert got == pytest.approx(factor, rel=6e-3), f       # the table's rounding: 3 digits


@pytest.mark.parametrize("fs, tol_dB", [(1000.0, 0.15), (2000.0, 0.05), (20000.0, 0.01)])
def test_the_digital_filter_follows_the_analogue_one(fs, tol_dB):
    """From 0.5 Hz to 80 Hz: within 0.05 dB at the default output rate (0.5 ms), 0.15 dB at 1 ms
    (the bilinear transform's error grows towards Nyquist)."""
    f = np.geomspace(0.5, 80.0, 40)
    for w in (c.W_D, c.W_K):
        sos = np.array([[b0, b1, b2, 1.0, a1, a2] for b0, b1, b2, a1, a2 in c.digital_sections(fs, w)])
        _, h = sosfreqz(sos, worN=f, fs=fs)
        ratio_dB = 20.0 * np.log10(np.abs(h) / np.abs(c.response(f, w)))
        assert np.max(np.abs(ratio_dB)) < tol_dB


def test_a_too_slow_sample_rate_is_refused():
    with pytest.raises(ValueError, match="sample rate"):
        c.digital_sections(150.0)


def test_the_time_domain_filter_is_scipys_sosfilt_from_the_steady_state():
    from scipy.signal import sosfilt, sosfilt_zi
    rng = np.random.default_rng(3)
    a = 0.5 + np.cumsum(rng.normal(0.0, 0.05, 3000))
    sos = np.array([[b0, b1, b2, 1.0, a1, a2] for b0, b1, b2, a1, a2 in c.digital_sections(2000.0)])
    want = sosfilt(sos, a, zi=sosfilt_zi(sos) * a[0])[0]
    np.testing.assert_allclose(c.weighted(a, 5e-4), want, rtol=1e-9, atol=1e-9)     # |a| ~ 1


def test_a_record_too_coarse_for_the_weighting_gives_nan():
    t = np.arange(0.0, 2.0, 0.01)
    m = c.comfort_metrics(t, np.sin(t), (0.5, 1.5), np.sin(t))
    assert all(math.isnan(v) for v in m.values())


def test_a_steady_acceleration_weighs_to_nothing():
    """The car accelerating steadily before the start: no start-up transient of the high-pass."""
    a_w = c.weighted(np.full(4000, 1.3), 5e-4)
    assert np.max(np.abs(a_w)) < 1e-9


def test_indexes_of_a_sine_are_the_analytic_ones():
    """a = A·sin(2π·f·t): a_w,rms = |W_d(f)|·A/√2; MTVV of a stationary sine is its r.m.s.; VDV =
    (3T/8)^(1/4)·|W_d|·A over whole periods; crest factor √2."""
    dt, f, amp = 5e-4, 2.0, 0.7
    t = np.arange(0.0, 12.0, dt)
    a = amp * np.sin(2 * math.pi * f * t)
    lo, hi = 6.0, 11.0 - dt                 # after the filter has settled, whole periods
    m = c.comfort_metrics(t, a, (lo, hi), a)
    g = abs(c.response([f])[0])
    assert m["a_w_rms"] == pytest.approx(g * amp / math.sqrt(2.0), rel=1e-3)
    assert m["mtvv"] == pytest.approx(m["a_w_rms"], rel=2e-3)
    assert m["vdv"] == pytest.approx((3.0 * (hi - lo + dt) / 8.0) ** 0.25 * g * amp, rel=2e-3)
    assert m["crest_factor"] == pytest.approx(math.sqrt(2.0), rel=2e-3)
    assert m["a_pp"] == pytest.approx(2.0 * amp, rel=1e-4)


def test_running_rms_of_a_constant_and_a_burst():
    dt = 1e-3
    x = np.zeros(5000)
    x[1000:1500] = 2.0                       # a 0.5 s burst of 2 m/s²
    r = c.running_rms(x, dt)
    assert r[999] == 0.0
    assert np.max(r) == pytest.approx(2.0 * math.sqrt(0.5), rel=1e-3)     # 1 s window, half filled
    assert r[-1] == 0.0
