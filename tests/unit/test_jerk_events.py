"""The phases of the start and their peaks (twin/jerk_events.py), on synthetic traces."""
import math

import numpy as np
import pytest

from twin import jerk_events as E


def test_compression_tdcs_come_every_half_turn_from_the_rest_position():
    assert E.first_tdc_deg(95.0) == pytest.approx(85.0)
    assert E.first_tdc_deg(160.0) == pytest.approx(20.0)
    assert E.first_tdc_deg(180.0) == pytest.approx(0.0)
    # the compression is the one whose TDC lies within +-90 deg
    assert [E.compression_index(a, 95.0) for a in (-10, 0, 84, 174, 176, 265, 354, 356)] == [0, 1, 1, 1, 2, 2, 2, 3]


def test_crank_travel_integrates_the_speed():
    t = np.linspace(0.0, 1.0, 1001)
    w = np.full_like(t, math.pi)                       # half a turn per second
    tr = E.crank_travel_deg(t, w, 0.5)
    assert tr[500] == pytest.approx(0.0) and tr[-1] == pytest.approx(90.0) and tr[0] == pytest.approx(-90.0)
    assert E.time_at_travel(t, tr, 45.0, 0.0) == pytest.approx(0.75, abs=1.5e-3)
    assert E.time_at_travel(t, tr, 500.0, 0.0) is None


def _trace():
    """A crank at rest until t0 = 0.2 s, then 2 pi rad/s^2 (a turn in 1 s), ignition at 1.2 s."""
    t = np.arange(0.0, 1.6, 1e-3)
    w = np.where(t < 0.2, 0.0, 2 * math.pi * (t - 0.2))
    return t, w


def test_phases_tile_the_window_and_their_peaks_make_j_max():
    t, w = _trace()
    rng = np.random.default_rng(1)
    j = rng.normal(size=t.size)
    phases = E.jerk_phases(t, j, w, t_release=0.1, t0=0.2, tf=1.2, t_end=1.5, ica_deg=95.0)
    assert [p["phase"] for p in phases] == list(E.PHASES)
    assert phases[0]["from_s"] == 0.1 and phases[-1]["to_s"] == 1.5
    for a, b in zip(phases, phases[1:]):
        assert a["to_s"] == b["from_s"]
    # compression 1's span ends halfway to compression 2: travel 85 + 90 deg, pi t^2 = 175 deg
    assert phases[1]["to_s"] == pytest.approx(0.2 + math.sqrt(math.radians(175.0) / math.pi), abs=2e-3)
    w_all = (t >= 0.1) & (t <= 1.5)
    assert max(p["j_max"] for p in phases) == pytest.approx(np.max(np.abs(j[w_all])))
    for p in phases:
        inside = (t >= p["from_s"]) & (t <= p["to_s"])
        assert p["from_s"] <= p["t_s"] <= p["to_s"] and p["j_max"] == pytest.approx(np.max(np.abs(j[inside])))


def test_a_start_that_never_fires_has_no_ignition_phase():
    t, w = _trace()
    phases = E.jerk_phases(t, np.sin(t), w, t_release=0.1, t0=0.2, tf=None, t_end=1.6, ica_deg=95.0)
    assert [p["phase"] for p in phases] == list(E.PHASES[:3])
    assert E.jerk_phases(t, np.sin(t), w, t_release=0.1, t0=None, tf=None, t_end=1.6, ica_deg=95.0)[0]["phase"] \
        == "release"


def test_the_cause_names_the_compression_the_stop_the_order_and_the_limit():
    t, w = _trace()
    twist = np.where(np.abs(t - 0.9) < 0.01, math.radians(30.2), 0.0)
    mask = np.where(t >= 0.88, 1, 0)                  # bit 0: the first limit of LIMITED_BY after "none"
    from controllers.ecu_kernel import LIMITED_BY
    n_rpm = 2 * math.pi * 0.7 * 30 / math.pi          # 42 rpm at 0.9 s
    modes = [(2 * n_rpm / 60.0, "mode (test)")]        # order 2 exactly on it
    text = E.explain(E.PHASES[2], 0.9, t=t, w_engine=w, twist_rad=twist, stop_rad=math.radians(30.0), t0=0.2,
                     tf=1.2, ica_deg=95.0, modes=modes, log_t=t, limits_mask=mask)
    travel = math.degrees(math.pi * 0.7 ** 2)          # 88 deg: compression 1
    assert f"compression 1 ({travel - 85:+.0f}°" in text
    assert "damper in its end stop" in text and "order 2 at 42 rpm" in text
    assert f"{LIMITED_BY[1].replace('_', ' ')} cutting in" in text
    assert E.explain(E.PHASES[0], 0.15, t=t, w_engine=w, twist_rad=None, stop_rad=None, t0=0.2, tf=1.2,
                     ica_deg=95.0, modes=()) == "B1 release"
