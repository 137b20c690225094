"""ECU building blocks: filtered differentiation, rate limit, envelope and the battery limit."""
import math

import numpy as np
import pytest

from bodies import datafile
from bodies.pmsm import PMSM
from controllers import basic_control as bc
from controllers import ecu_kernel
from controllers.ecu import ECU, EcuConfig

pytestmark = pytest.mark.reference     # also run under the interpreted switch (test_interpreted_path.py)

MG1, MG2 = PMSM(datafile.load("mg1")), PMSM(datafile.load("mg2"))
LV = bc.Lever(-3.1786, 2.3421, 4.044, 0.1888, 0.041, 0.0723)
U = 300.0


def make_ecu(rate=None, limits=(52.3e3, 78.8e3), mg2=MG2):
    cfg = EcuConfig(sample_time_s=1e-3, ring_demand_Nm=140.0, compensation=False, scurve_a_1_s=100.0,
                    scurve_b_rad_s2=400.0, scurve_c_s=0.193, torque_rate_limit_Nm_s=rate, release_time_s=0.0,
                    brake_apply_pressure_Pa=1e6, brake_open_pressure_Pa=1e5, ignition_speed_rad_s=105.0,
                    ecvt_engine_speed_rad_s=126.0, ecvt_speed_gain_1_s=8.0, ecvt_alpha_max_rad_s2=400.0,
                    engine_demand_Nm=40.0, engine_lag_s=0.08, derivative_filter_s=0.005)
    friction = {"kind": "polynomial", "coefficients": (20.0, 0.0, 0.0), "band_rad_s": 1.0}
    return ECU(cfg, LV, friction, MG1, mg2, lambda: limits)


def test_filtered_derivative_of_ramp_converges_to_slope():
    S, ts = ecu_kernel.FILTER.zeros(), 1e-3           # one filter's state, at offset 0
    for k in range(200):
        v = ecu_kernel.derivative(S, 0, 3.0 * k * ts, ts / (5e-3 + ts), ts)
    assert v == pytest.approx(3.0, rel=1e-6)


def test_voltage_that_is_not_positive_is_named():
    with pytest.raises(ValueError, match="bus voltage"):
        make_ecu().sample(0.0, 0.0, -230.0, 170.0, 18.0, 1e6, 0.0)


def test_rate_limit_bounds_every_sample():
    ecu = make_ecu(rate=500.0)
    prev = ecu.t_cmd
    for k in range(30):       # stage 2 from t = 0: BC asks for a torque step; 0.5 N·m per ms allowed
        out = ecu.sample(k * 1e-3, 0.0, -230.0, 170.0, 18.0, 1e6, U)
        assert abs(out["t_mg1_cmd"] - prev[0]) <= 0.5 + 1e-9
        assert abs(out["t_mg2_cmd"] - prev[1]) <= 0.5 + 1e-9
        prev = (out["t_mg1_cmd"], out["t_mg2_cmd"])


def test_commands_stay_in_envelope():
    ecu = make_ecu()
    out = None
    for k in range(400):      # B1 reported open at once: cranking starts, MG1 saturates
        out = ecu.sample(k * 1e-3, 0.0, -230.0, 170.0, 18.0, 0.0, U)
        assert abs(out["t_mg1_cmd"]) <= MG1.max_torque_Nm(-230.0, U) + 1e-9
    assert out["limited_by"] == "mg1_envelope"


def test_both_envelopes_cutting_are_both_named():
    """A derated MG2 (ratio 0.2: 49 N·m) cannot carry BC's 0.757 share of 140 N·m while MG1 is at
    its envelope too: the sample's mask names both, the primary limit stays MG1's envelope."""
    mg2 = PMSM(datafile.load("mg2"), torque_ratio=0.2)
    ecu = make_ecu(mg2=mg2)
    for k in range(400):
        out = ecu.sample(k * 1e-3, 0.0, -230.0, 170.0, 18.0, 0.0, U)
    assert out["t_mg1_cmd"] == pytest.approx(MG1.max_torque_Nm(-230.0, U), rel=1e-12)
    assert out["t_mg2_cmd"] == pytest.approx(mg2.max_torque_Nm(170.0, U), rel=1e-12)
    assert ecu_kernel.limit_names(out["limits_mask"]) == ("mg1_envelope", "mg2_envelope")
    assert out["limited_by"] == ecu.limited_by == "mg1_envelope"


def test_limit_mask_names_and_primary():
    bit = {name: 1 << k for k, name in enumerate(ecu_kernel.LIMITED_BY[1:])}
    assert ecu_kernel.limit_names(0) == () and ecu_kernel.primary_limit(0) is None
    assert ecu_kernel.primary_limit(bit["mg2_envelope"]) == "mg2_envelope"
    both = bit["mg1_envelope"] | bit["mg2_envelope"]
    assert ecu_kernel.primary_limit(both) == "mg1_envelope"
    for battery in ecu_kernel.LIMITED_BY[3:]:       # the battery's constraint outranks the envelopes
        assert ecu_kernel.primary_limit(both | bit[battery]) == battery
        assert ecu_kernel.limit_names(both | bit[battery]) == ("mg1_envelope", "mg2_envelope", battery)


def test_discharge_limit_on_predicted_power():
    """The limit is met by the power the lagged motors draw one sample later."""
    ecu = make_ecu(limits=(52.3e3, 10e3))
    t_act = list(ecu.t_est)
    for k in range(50):
        out = ecu.sample(k * 1e-3, 0.0, -230.0, 170.0, 18.0, 1e6, U)
        decay = [math.exp(-1e-3 / m.torque_lag_s) for m in (MG1, MG2)]
        t_act = [c + (a - c) * d for a, c, d in zip(t_act, (out["t_mg1_cmd"], out["t_mg2_cmd"]), decay)]
        p = MG1.electrical_power_W(MG1.saturate(t_act[0], -230.0, U), -230.0, U) \
            + MG2.electrical_power_W(MG2.saturate(t_act[1], 170.0, U), 170.0, U)
        assert p <= 10e3 * (1 + 1e-6)
    assert out["limited_by"] == "discharge_limit"


def test_far_inside_screen_is_conservative():
    def far_inside(p, t_next, w_next, t_now, w_now, each=False):
        return ecu_kernel.far_inside(p, *t_next, *w_next, *t_now, *w_now, 52.3e3, 78.8e3, each)
    # far from both limits, small change: skip the search
    assert far_inside(10e3, (50.0, 100.0), (200.0, 150.0), (49.0, 99.0), (199.0, 150.0))
    # near the discharge limit: search
    assert not far_inside(60e3, (50.0, 100.0), (200.0, 150.0), (49.0, 99.0), (199.0, 150.0))
    # a large torque step (+20 kW mechanical) from a moderate power: search
    assert not far_inside(30e3, (96.0, 200.0), (300.0, 100.0), (30.0, 100.0), (300.0, 100.0))
    # charging side
    assert not far_inside(-40e3, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    # no measured power: never skipped
    assert not far_inside(math.nan, (50.0, 100.0), (200.0, 150.0), (49.0, 99.0), (199.0, 150.0))


def _feedback_ecu(limits):
    cfg = EcuConfig(sample_time_s=1e-3, ring_demand_Nm=30.0, compensation=False, scurve_a_1_s=100.0,
                    scurve_b_rad_s2=400.0, scurve_c_s=0.193, torque_rate_limit_Nm_s=None, release_time_s=0.0,
                    brake_apply_pressure_Pa=1e6, brake_open_pressure_Pa=1e5, ignition_speed_rad_s=105.0,
                    ecvt_engine_speed_rad_s=126.0, ecvt_speed_gain_1_s=8.0, ecvt_alpha_max_rad_s2=400.0,
                    engine_demand_Nm=40.0, engine_lag_s=0.08, derivative_filter_s=0.005,
                    limit_rule="per_motor", crank_speed_gain_1_s=15.0)
    friction = {"kind": "polynomial", "coefficients": (20.0, 0.0, 0.0), "band_rad_s": 1.0}
    return ECU(cfg, LV, friction, MG1, MG2, lambda: limits)


def test_mg1_available_torque_is_what_the_charge_limit_leaves():
    """Per-motor rule: the torque MG1 may still give at its speed is where its own electrical
    power meets the charge limit; far from the limit (or under the net rule) it is the envelope."""
    w1 = -340.0
    m1 = MG1.max_torque_Nm(w1, U)
    P = _feedback_ecu((15e3, 78.8e3)).P

    def available(P, chg, dis):
        ctx = ecu_kernel._bus.motor_ctx(P, ecu_kernel._bus.MG1, w1, U)
        assert ctx[2] == m1                      # the context's envelope is the motor's
        return ecu_kernel._mg1_available(P, w1, ctx, U, chg, dis)
    avail = available(P, 15e3, 78.8e3)
    assert 0.0 < avail < m1
    assert MG1.electrical_power_W(avail, w1, U) == pytest.approx(-15e3, abs=2.0)
    assert available(P, 200e3, 200e3) == m1
    assert available(make_ecu().P, 15e3, 78.8e3) == m1     # net rule


def test_speed_feedback_does_not_wind_up_against_the_battery_limit():
    """A stalled crank (w_e = 0) with MG1 held by a 15 kW charge limit: the speed feedback may not
    raise the demanded acceleration past what the battery lets MG1 deliver; without a battery
    limit the same stall raises it up to MG1's envelope."""
    def demand(limits):
        ecu = _feedback_ecu(limits)
        out = None
        for k in range(200):       # B1 open at once: cranking from t = 0, the crank held at rest
            out = ecu.sample(k * 1e-3, 0.0, -340.0, 280.0, 18.0, 0.0, U)
        return out["alpha_e_des"]
    ff = bc.scurve_alpha(0.199, 100.0, 400.0, 0.193)
    free, held = demand((200e3, 200e3)), demand((15e3, 78.8e3))
    assert free > ff + 30.0                         # the feedback acts on a lagging crank
    assert held == pytest.approx(ff, rel=1e-12)     # ... and not while the battery holds MG1
