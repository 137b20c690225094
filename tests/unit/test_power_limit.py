"""Torque limitation by envelopes and battery power: the coupling rule of controllers/power_limit.py."""
import time

import numpy as np
import pytest

from bodies import datafile
from bodies.pmsm import PMSM
from controllers.power_limit import (carrier_speed_rad_s, carrier_torque_Nm, limit_motor_torques,
                                     ring_torque_Nm, split_for)

pytestmark = pytest.mark.reference     # also run under the interpreted switch (test_interpreted_path.py)

I1, I2 = -3.179, 2.342
U_DC = 295.0


@pytest.fixture(scope="module")
def motors():
    return PMSM(datafile.load("mg1")), PMSM(datafile.load("mg2"))


def sun_speeds(w_ring, w_carrier):
    return I1 * w_ring + (1 - I1) * w_carrier, I2 * w_ring + (1 - I2) * w_carrier


def total_power(mg1, mg2, T1, T2, w1, w2, u=U_DC):
    return mg1.electrical_power_W(T1, w1, u) + mg2.electrical_power_W(T2, w2, u)


def test_engine_stopped_split_model_check():
    """docs/model.md §7: with the engine stopped T_MG1 ≈ 0.243·D, T_MG2 ≈ 0.757·D,
    i1·T1 + i2·T2 = D and the carrier sees no torque."""
    D = 100.0
    T1, T2 = split_for(D, 0.0)
    assert T1 == pytest.approx(0.243 * D, abs=1e-3 * D)
    assert T2 == pytest.approx(0.757 * D, abs=1e-3 * D)
    assert ring_torque_Nm(T1, T2) == pytest.approx(D, rel=1e-12)
    assert carrier_torque_Nm(T1, T2) == pytest.approx(0.0, abs=1e-12)


def test_power_identity_of_the_lever():
    rng = np.random.default_rng(4)
    for _ in range(50):
        T1, T2, wR, wC = rng.normal(size=4) * (50, 100, 150, 80)
        w1, w2 = sun_speeds(wR, wC)
        assert T1 * w1 + T2 * w2 == pytest.approx(
            ring_torque_Nm(T1, T2) * wR + carrier_torque_Nm(T1, T2) * wC, rel=1e-10, abs=1e-9)
        assert carrier_speed_rad_s(w1, w2) == pytest.approx(wC, rel=1e-10, abs=1e-9)
        assert split_for(ring_torque_Nm(T1, T2), carrier_torque_Nm(T1, T2)) == pytest.approx((T1, T2))


def test_nothing_active_passes_commands_through(motors):
    mg1, mg2 = motors
    w1, w2 = sun_speeds(60.0, 40.0)
    T1, T2, info = limit_motor_torques(40.0, 80.0, w1, w2, mg1, mg2, U_DC, 52.3e3, 78.8e3)
    assert (T1, T2) == (40.0, 80.0)
    assert info["active"] is None and info["constraints"] == ()
    assert info["P_W"] == pytest.approx(total_power(mg1, mg2, 40.0, 80.0, w1, w2), rel=1e-12)


def test_envelope_saturation_comes_first(motors):
    mg1, mg2 = motors
    w1, w2 = sun_speeds(30.0, 50.0)
    T1, T2, info = limit_motor_torques(150.0, -400.0, w1, w2, mg1, mg2, U_DC, 1e6, 1e6)
    assert T1 == pytest.approx(mg1.max_torque_Nm(w1, U_DC), rel=1e-12)
    assert T2 == pytest.approx(-mg2.max_torque_Nm(w2, U_DC), rel=1e-12)
    assert info["active"] == "mg1_envelope"
    assert info["constraints"] == ("mg1_envelope", "mg2_envelope")


def cases(rng, n):
    """Random operating points across the start: EV, held engine, cranking, after ignition, regen."""
    for _ in range(n):
        wR = rng.uniform(5.0, 250.0)
        wC = rng.choice([0.0, rng.uniform(0.0, 110.0), rng.uniform(100.0, 250.0)])
        D = rng.uniform(-150.0, 350.0)
        C = rng.choice([0.0, rng.uniform(0.0, 200.0), rng.uniform(-150.0, 0.0)])
        T1, T2 = split_for(D, C)
        yield T1, T2, *sun_speeds(wR, wC)


@pytest.mark.parametrize("charge_W, discharge_W", [(15e3, 78.8e3), (52.3e3, 25e3), (15e3, 10e3)])
def test_battery_limits_are_never_exceeded_and_ring_torque_is_protected(motors, charge_W, discharge_W):
    mg1, mg2 = motors
    rng = np.random.default_rng(5)
    n_shift = n_scale = 0
    for T1c, T2c, w1, w2 in cases(rng, 300):
        T1, T2, info = limit_motor_torques(T1c, T2c, w1, w2, mg1, mg2, U_DC, charge_W, discharge_W)
        P = total_power(mg1, mg2, T1, T2, w1, w2)            # independent re-evaluation
        assert P == pytest.approx(info["P_W"], rel=1e-9, abs=1e-6)
        assert -charge_W <= P <= discharge_W
        assert abs(T1) <= mg1.max_torque_Nm(w1, U_DC) and abs(T2) <= mg2.max_torque_Nm(w2, U_DC)
        if info["active"] not in ("charge_limit", "discharge_limit"):
            continue
        limit = discharge_W if info["active"] == "discharge_limit" else -charge_W
        assert P == pytest.approx(limit, abs=1.0)                  # not limited more than needed
        # commanded pair after the envelope clip
        T1e = min(max(T1c, -mg1.max_torque_Nm(w1, U_DC)), mg1.max_torque_Nm(w1, U_DC))
        T2e = min(max(T2c, -mg2.max_torque_Nm(w2, U_DC)), mg2.max_torque_Nm(w2, U_DC))
        D0, C0 = ring_torque_Nm(T1e, T2e), carrier_torque_Nm(T1e, T2e)
        C = carrier_torque_Nm(T1, T2)
        assert abs(C) <= abs(C0) + 1e-9 and C * C0 >= -1e-9      # cranking torque reduced, never reversed
        # Can the rule keep the ring torque? Give up all of C (within the envelopes) and look.
        T1z, T2z = split_for(D0, 0.0)
        fits = abs(T1z) <= mg1.max_torque_Nm(w1, U_DC) and abs(T2z) <= mg2.max_torque_Nm(w2, U_DC)
        if fits and -charge_W <= total_power(mg1, mg2, T1z, T2z, w1, w2) <= discharge_W:
            assert ring_torque_Nm(T1, T2) == pytest.approx(D0, rel=1e-9, abs=1e-9)
            n_shift += 1
        else:
            assert abs(ring_torque_Nm(T1, T2)) <= abs(D0) + 1e-9
            n_scale += info["scale"] < 1.0
    assert n_shift > 5 and n_scale > 5                              # both branches exercised


def test_cranking_torque_is_sacrificed_before_ring_torque(motors):
    """Stage 3 at point-E-like speeds: a low discharge limit slows the start, keeps D."""
    mg1, mg2 = motors
    w1, w2 = sun_speeds(100.0, 60.0)
    D, C = 80.0, 180.0
    T1c, T2c = split_for(D, C)
    P_cmd = total_power(mg1, mg2, T1c, T2c, w1, w2)
    T1, T2, info = limit_motor_torques(T1c, T2c, w1, w2, mg1, mg2, U_DC, 52.3e3, 0.5 * P_cmd)
    assert info["active"] == "discharge_limit" and info["scale"] == 1.0
    assert ring_torque_Nm(T1, T2) == pytest.approx(D, rel=1e-12)
    assert 0.0 < carrier_torque_Nm(T1, T2) < C
    assert info["shift"] == pytest.approx(1.0 - carrier_torque_Nm(T1, T2) / C, rel=1e-9)


def test_shift_that_would_worsen_the_violation_is_skipped(motors):
    """Regenerative braking while cranking under a charge limit: giving up C would
    only raise the charging power, so both torques are scaled (C/D kept)."""
    mg1, mg2 = motors
    w1, w2 = sun_speeds(150.0, 60.0)
    D, C = -200.0, 100.0
    T1c, T2c = split_for(D, C)
    assert total_power(mg1, mg2, *split_for(D, 0.0), w1, w2) < total_power(mg1, mg2, T1c, T2c, w1, w2) < -15e3
    T1, T2, info = limit_motor_torques(T1c, T2c, w1, w2, mg1, mg2, U_DC, 15e3, 78.8e3)
    assert info["active"] == "charge_limit" and info["shift"] == 0.0 and 0.0 < info["scale"] < 1.0
    assert (T1, T2) == pytest.approx((info["scale"] * T1c, info["scale"] * T2c), rel=1e-12)
    assert info["P_W"] == pytest.approx(-15e3, abs=1.0)


def test_infeasible_discharge_limit_gives_zero_torque(motors):
    mg1, mg2 = motors
    w1, w2 = sun_speeds(200.0, 0.0)                  # MG1 deep in field weakening: idle losses
    T1, T2, info = limit_motor_torques(30.0, 90.0, w1, w2, mg1, mg2, U_DC, 52.3e3, 0.0)
    assert (T1, T2) == (0.0, 0.0) and info["feasible"] is False
    assert info["P_W"] > 0.0


def test_a_motor_that_is_not_a_pmsm_is_refused(motors):
    with pytest.raises(ValueError, match="mg2 must be a bodies.pmsm.PMSM"):
        limit_motor_torques(0.0, 0.0, 10.0, 10.0, motors[0], object(), U_DC, 1e4, 1e4)


def test_bad_input_is_refused(motors):
    mg1, mg2 = motors
    with pytest.raises(ValueError, match="T1_cmd"):
        limit_motor_torques(float("nan"), 0.0, 10.0, 10.0, mg1, mg2, U_DC, 1e4, 1e4)
    with pytest.raises(ValueError, match="magnitudes"):
        limit_motor_torques(0.0, 0.0, 10.0, 10.0, mg1, mg2, U_DC, -1e4, 1e4)


def test_cost_per_ecu_sample(motors):
    """limit_motor_torques + two electrical_power_W calls, as the ECU does each 1 ms."""
    mg1, mg2 = motors
    w1, w2 = sun_speeds(100.0, 60.0)
    T1c, T2c = split_for(80.0, 180.0)
    out = {}
    for label, dis in (("inactive", 78.8e3), ("discharge_limit", 10e3)):
        n = 300
        t0 = time.perf_counter()
        for _ in range(n):
            T1, T2, _ = limit_motor_torques(T1c, T2c, w1, w2, mg1, mg2, U_DC, 52.3e3, dis)
            mg1.electrical_power_W(T1, w1, U_DC)
            mg2.electrical_power_W(T2, w2, U_DC)
        out[label] = (time.perf_counter() - t0) / n * 1e6
    print("µs per ECU sample:", {k: round(v, 1) for k, v in out.items()})
    assert max(out.values()) < 1000.0            # generous bound for slow CI machines


def test_per_motor_rule_holds_each_motor_within_the_limits(motors):
    """The ring turns MG1 backwards while it cranks: MG1 generates ~20 kW while MG2 draws more,
    so the net bus power discharges and a 15 kW charge limit on the net power is idle. The
    per-motor rule caps MG1's own generating power at 15 kW (MG1's torque scaled down, MG2's
    untouched) and names the constraint."""
    mg1, mg2 = motors
    w1, w2 = sun_speeds(95.0, 5.0)                  # ~27 km/h ring speed, crank just turning
    T1c, T2c = 90.0, 120.0
    assert mg1.electrical_power_W(T1c, w1, U_DC) < -15e3 < 0 < total_power(mg1, mg2, T1c, T2c, w1, w2)
    T1, T2, info = limit_motor_torques(T1c, T2c, w1, w2, mg1, mg2, U_DC, 15e3, 78.8e3)
    assert (T1, T2) == (T1c, T2c) and info["active"] is None
    T1, T2, info = limit_motor_torques(T1c, T2c, w1, w2, mg1, mg2, U_DC, 15e3, 78.8e3, rule="per_motor")
    assert info["active"] == "mg1_charge_limit" and info["per_motor"] == ("mg1_charge_limit",)
    assert T2 == T2c and 0.0 < T1 < T1c
    assert -15e3 - 1.0 <= mg1.electrical_power_W(T1, w1, U_DC) <= -15e3 + 1.0
    assert info["P1_W"] == pytest.approx(mg1.electrical_power_W(T1, w1, U_DC), rel=1e-12)


@pytest.mark.parametrize("charge_W, discharge_W", [(5e3, 78.8e3), (52.3e3, 8e3), (3e3, 4e3)])
def test_per_motor_rule_never_exceeds_either_limit(motors, charge_W, discharge_W):
    mg1, mg2 = motors
    rng = np.random.default_rng(11)
    for _ in range(40):
        wR, wC = rng.uniform(-50, 200), rng.uniform(-20, 150)
        w1, w2 = sun_speeds(wR, wC)
        T1, T2, info = limit_motor_torques(*rng.uniform(-120, 120, 2) * (1, 2.5), w1, w2, mg1, mg2, U_DC,
                                           charge_W, discharge_W, rule="per_motor")
        for P in (info["P1_W"], info["P2_W"], info["P_W"]):
            assert -charge_W - 1.0 <= P <= discharge_W + 1.0


def test_unknown_rule_is_refused(motors):
    with pytest.raises(ValueError, match="rule"):
        limit_motor_torques(0.0, 0.0, 10.0, 10.0, *motors, U_DC, 1e4, 1e4, rule="sum")
