"""PMSM motor-generator physics: envelope, current choice, voltage limit, losses."""
import math

import numpy as np
import pytest

from bodies import datafile
from bodies.pmsm import PMSM

pytestmark = pytest.mark.reference     # also run under the interpreted switch (test_interpreted_path.py)

# the study's Table 1 (docs/model.md §2): maximum torques at low speed.
PEAK = {"mg1": 96.0, "mg2": 246.0}


@pytest.fixture(params=["mg1", "mg2"])
def motor(request):
    return request.param, PMSM(datafile.load(request.param))


def u_max(m, u_dc):
    return m.modulation_max * u_dc / math.sqrt(3.0)


def brute_envelope(m, omega, u_dc, n=200001, full_voltage=False):
    """Max motoring torque over the feasible current set by dense scans of its boundary
    (torque has no interior maximum in the i_d <= 0, i_q >= 0 quadrant): the current
    circle |i| = i_max and the voltage boundary, each kept where the other limit holds.
    Voltage limit: the model's flux limit |psi| <= psi_max, or (full_voltage) the
    steady-state equations |u| <= u_max."""
    we = m.p * omega
    umax = u_max(m, u_dc)

    def feasible_v(i_d, i_q):
        if full_voltage:
            u_d, u_q = m.Rs * i_d - we * m.Lq * i_q, m.Rs * i_q + we * (m.Ld * i_d + m.lam)
            return u_d ** 2 + u_q ** 2 <= umax ** 2 * (1 + 1e-12)
        return (m.Ld * i_d + m.lam) ** 2 + (m.Lq * i_q) ** 2 <= m.psi_max_Wb(omega, u_dc) ** 2 * (1 + 1e-12)

    th = np.linspace(np.pi / 2, np.pi, n)
    cands = []
    i_d, i_q = m.i_max * np.cos(th), m.i_max * np.sin(th)              # current circle
    cands.append(np.where(feasible_v(i_d, i_q), m.torque_from_currents(i_d, i_q), 0.0))
    # voltage boundary: for each i_d solve |u|² = u_max² (quadratic in i_q), i_q >= 0
    i_d = np.linspace(-2.0 * m.i_max, 0.0, n)
    if full_voltage:
        a = m.Rs ** 2 + (we * m.Lq) ** 2
        b = 2.0 * m.Rs * we * (m.lam + (m.Ld - m.Lq) * i_d)
        c = m.Rs ** 2 * i_d ** 2 + (we * (m.Ld * i_d + m.lam)) ** 2 - umax ** 2
    else:
        a, b = m.Lq ** 2 + 0.0 * i_d, 0.0 * i_d
        c = (m.Ld * i_d + m.lam) ** 2 - m.psi_max_Wb(omega, u_dc) ** 2
    disc = b * b - 4 * a * c
    i_q = (-b + np.sqrt(np.maximum(disc, 0.0))) / (2 * a)
    ok = (disc >= 0) & (i_q >= 0) & (i_d ** 2 + i_q ** 2 <= m.i_max ** 2)
    cands.append(np.where(ok, m.torque_from_currents(i_d, i_q), 0.0))
    return float(max(np.max(c) for c in cands))


def test_low_speed_max_torque_is_table1_value(motor):
    name, m = motor
    wb = m.base_speed_rad_s(300.0)
    for w in (0.0, 10.0, 0.5 * wb, -0.9 * wb):
        assert m.max_torque_Nm(w, 300.0) == pytest.approx(PEAK[name], rel=1e-5)


@pytest.mark.parametrize("ratio", [0.4, 0.5, 1.4])
def test_torque_ratio_scales_low_speed_envelope(motor, ratio):
    name, m0 = motor
    m = PMSM(datafile.load(name), torque_ratio=ratio)
    assert m.max_torque_Nm(20.0, 300.0) == pytest.approx(ratio * PEAK[name], rel=1e-5)
    for k in (0.5, 2.0, 3.0, 5.0):
        w = k * m0.base_speed_rad_s()
        if ratio < 1.0:         # a derate: the whole curve times the ratio, the same motor's currents
            assert m.max_torque_Nm(w, 300.0) == pytest.approx(ratio * m0.max_torque_Nm(w, 300.0), rel=1e-12)
            assert m.currents(0.5 * m.max_torque_Nm(w, 300.0), w, 300.0) == \
                m0.currents(0.5 * m.max_torque_Nm(w, 300.0), w, 300.0)
        else:                   # more current: the envelope widens, not a plain curve scaling
            assert m.max_torque_Nm(w, 300.0) > m0.max_torque_Nm(w, 300.0)


def test_constant_power_region_matches_rated_power(motor):
    name, m = motor
    wb = m.base_speed_rad_s(m.u_dc_nominal_V)
    for k in (2.5, 3.0, 4.0, 5.0):
        w = k * wb
        assert m.max_torque_Nm(w, m.u_dc_nominal_V) * w == pytest.approx(m.rated_power_W, rel=0.02)
    # below base speed the envelope is torque-limited, so its power grows with speed
    assert m.max_torque_Nm(0.5 * wb, 300.0) * 0.5 * wb < 0.6 * m.rated_power_W
    # brief: MG1 ~ 42 kW, MG2 ~ 60 kW class
    assert m.rated_power_W == pytest.approx({"mg1": 42e3, "mg2": 60e3}[name], rel=0.05)


@pytest.mark.parametrize("u_dc", [300.0, 220.0])
@pytest.mark.parametrize("ratio", [1.0, 1.4])
def test_envelope_is_maximum_of_feasible_current_set(motor, u_dc, ratio):
    name, _ = motor
    m = PMSM(datafile.load(name), torque_ratio=ratio)     # 1.4: L_d·i_max > λ, MTPV region
    wb = m.base_speed_rad_s(u_dc)
    for k in (0.5, 1.2, 2.0, 4.0, 8.0):
        w = k * wb
        env = m.max_torque_Nm(w, u_dc)
        brute = brute_envelope(m, w, u_dc)
        assert brute <= env * (1 + 1e-9)          # nothing feasible beats the envelope
        assert brute >= env * (1 - 1e-5)          # and the envelope is achieved (scan resolution)
        # against the full steady-state voltage equations (a superset): conservative by < 4 %
        full = brute_envelope(m, w, u_dc, full_voltage=True)
        assert 0.96 * full <= env <= full * (1 + 1e-9)


@pytest.mark.parametrize("ratio", [1.0, 0.5, 1.4])
def test_currents_give_torque_and_respect_limits(motor, ratio):
    name, _ = motor
    m = PMSM(datafile.load(name), torque_ratio=ratio)
    rng = np.random.default_rng(1)
    for _ in range(300):
        u_dc = rng.uniform(200.0, 330.0)
        w_top = min(8.0 * m.base_speed_rad_s(u_dc), 0.999 * m.max_speed_rad_s(u_dc))
        w = rng.uniform(-1.0, 1.0) * w_top
        T = rng.uniform(-1.0, 1.0) * m.max_torque_Nm(w, u_dc)
        i_d, i_q = m.currents(T, w, u_dc)
        assert m.torque_from_currents(i_d, i_q) == pytest.approx(T, rel=1e-6, abs=1e-9)
        assert math.hypot(i_d, i_q) <= m.i_max * (1 + 1e-9)
        u_d, u_q = m.voltages(i_d, i_q, w)
        assert math.hypot(u_d, u_q) <= u_max(m, u_dc) * (1 + 1e-9)
        assert i_d <= 0.0


def test_mtpa_below_base_speed_is_minimum_current(motor):
    _, m = motor
    w = 0.3 * m.base_speed_rad_s()
    for frac in (0.1, 0.5, 0.9, 1.0):
        T = frac * m.max_torque_Nm(w, 300.0)
        i_d, i_q = m.currents(T, w, 300.0)
        # scan the torque hyperbola i_q = T/(1.5p(λ + (Ld − Lq) i_d))
        ids = np.linspace(-m.i_max, 0.0, 200001)
        iqs = T / (1.5 * m.p * (m.lam + (m.Ld - m.Lq) * ids))
        assert math.hypot(i_d, i_q) <= np.min(np.hypot(ids, iqs)) * (1 + 1e-9)


def test_field_weakening_sits_on_the_voltage_limit(motor):
    _, m = motor
    w = 3.0 * m.base_speed_rad_s()
    for frac in (0.2, 0.6, 1.0):
        T = frac * m.max_torque_Nm(w, 300.0)
        i_d, i_q = m.currents(T, w, 300.0)
        psi = math.hypot(m.Ld * i_d + m.lam, m.Lq * i_q)
        assert psi == pytest.approx(m.psi_max_Wb(w, 300.0), rel=1e-8)
        u = math.hypot(*m.voltages(i_d, i_q, w))
        assert u_max(m, 300.0) - 2 * m.Rs * m.i_max <= u <= u_max(m, 300.0)


def test_lower_bus_voltage_shrinks_high_speed_envelope(motor):
    _, m = motor
    wb = m.base_speed_rad_s(300.0)
    high = [m.max_torque_Nm(2.0 * wb, u) for u in (320.0, 300.0, 270.0, 240.0)]
    assert all(a > b for a, b in zip(high, high[1:]))
    assert high[3] < 0.85 * high[1]
    assert m.base_speed_rad_s(240.0) < m.base_speed_rad_s(300.0)
    # the current-limited low-speed region is untouched
    assert m.max_torque_Nm(0.3 * wb, 240.0) == pytest.approx(m.max_torque_Nm(0.3 * wb, 300.0), rel=1e-12)


def test_electrical_power_is_winding_power_plus_iron_and_inverter(motor):
    _, m = motor
    rng = np.random.default_rng(2)
    for _ in range(100):
        w = rng.uniform(-6.0, 6.0) * m.base_speed_rad_s()
        T = rng.uniform(-1.0, 1.0) * m.max_torque_Nm(w, 290.0)
        i_d, i_q = m.currents(T, w, 290.0)
        u_d, u_q = m.voltages(i_d, i_q, w)
        loss = m.losses_W(T, w, 290.0)
        p_winding = 1.5 * (u_d * i_d + u_q * i_q)       # dq power balance, independent of losses_W
        pe = m.electrical_power_W(T, w, 290.0)
        assert pe == pytest.approx(p_winding + loss["iron"] + loss["inverter"], rel=1e-9, abs=1e-6)
        assert pe == pytest.approx(T * w + loss["total"], rel=1e-12, abs=1e-9)
        assert loss["copper"] == pytest.approx(1.5 * m.Rs * (i_d ** 2 + i_q ** 2), rel=1e-12, abs=1e-12)
        assert min(loss.values()) >= 0.0


def test_generating_returns_less_than_mechanical_power(motor):
    _, m = motor
    w = 1.5 * m.base_speed_rad_s()
    T = -0.7 * m.max_torque_Nm(w, 300.0)
    pe = m.electrical_power_W(T, w, 300.0)
    assert T * w < pe < 0.0
    assert m.electrical_power_W(-T, w, 300.0) > -T * w > 0.0
    # symmetry (omega, T) -> (−omega, −T)
    assert m.electrical_power_W(-T, -w, 300.0) == pytest.approx(pe, rel=1e-12)


def test_iron_loss_grows_with_speed_and_falls_with_field_weakening(motor):
    _, m = motor
    wb = m.base_speed_rad_s()
    fe = [m.losses_W(0.0, k * wb, 300.0)["iron"] for k in (0.2, 0.5, 1.0)]
    assert fe[0] < fe[1] < fe[2]
    # deep field weakening: flux |psi| ~ u_max/omega_e, so iron loss grows slower than omega^2
    fe3, fe6 = (m.losses_W(0.0, k * wb, 300.0)["iron"] for k in (3.0, 6.0))
    assert fe6 < 4.0 * fe3


def test_efficiency_map_plausible(motor):
    _, m = motor
    wb = m.base_speed_rad_s()
    torques = np.linspace(5.0, m.peak_torque_Nm, 10)
    speeds = np.linspace(0.1 * wb, 6.0 * wb, 12)
    eta = m.efficiency_map(torques, speeds, 300.0)
    assert 0.92 < np.nanmax(eta) < 0.98
    assert np.nanmin(eta) > 0.4
    assert np.isnan(eta[-1, -1])          # peak torque at 6x base speed is outside the envelope


def test_beyond_envelope_and_speed_limit_raise(motor):
    _, m = motor
    w = 2.0 * m.base_speed_rad_s()
    tm = m.max_torque_Nm(w, 300.0)
    with pytest.raises(ValueError, match="envelope"):
        m.currents(1.01 * tm, w, 300.0)
    i_d, i_q = m.currents(tm * (1 + 1e-8), w, 300.0)          # within the clip tolerance
    assert m.torque_from_currents(i_d, i_q) == pytest.approx(tm, rel=1e-12)
    assert m.saturate(-5 * tm, w, 300.0) == -tm
    w_far = 1.01 * m.max_speed_rad_s(300.0)
    assert m.max_torque_Nm(w_far, 300.0) == 0.0
    with pytest.raises(ValueError, match="field-weakening"):
        m.electrical_power_W(0.0, w_far, 300.0)
    with pytest.raises(ValueError, match="torque_Nm"):
        m.currents(float("nan"), 10.0, 300.0)
    with pytest.raises(ValueError, match="u_dc_V"):
        m.max_torque_Nm(10.0, -1.0)


@pytest.mark.parametrize("field, value, match", [
    ("Rs_ohm", -0.1, "Rs_ohm"),
    ("Lq_H", 1e-5, "Lq_H"),
    ("current_max_A", float("nan"), "current_max_A"),
    ("modulation_max", 1.2, "modulation_max"),
    ("torque_lag_s", 0.0, "torque_lag_s"),
])
def test_bad_data_names_the_field(field, value, match):
    d = datafile.load("mg1")
    d[field] = value
    with pytest.raises(ValueError, match=match):
        PMSM(d)


def test_bad_torque_ratio_and_missing_tables():
    with pytest.raises(ValueError, match="torque_ratio"):
        PMSM(datafile.load("mg2"), torque_ratio=0.0)
    d = datafile.load("mg2")
    del d["iron"]
    with pytest.raises(ValueError, match="iron"):
        PMSM(d)


def test_torque_lag_is_a_few_ms(motor):
    _, m = motor
    assert 0.5e-3 <= m.torque_lag_s <= 10e-3
