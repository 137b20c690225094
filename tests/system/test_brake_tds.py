"""Brake stick/slip and the TDS curve with hysteresis, in small Exudyn rigs."""
import math

import numpy as np
import pytest

from bodies import brake, datafile, tds
from tests.system.exudyn_rig import Rig

BRK = datafile.load("brake")
TDS = tds.params(datafile.load("driveline")["tds"])


def brake_rig(torque_Nm, pressure_Pa, t_end=0.3):
    rig = Rig([0.01])
    brake.add_to_exudyn(rig.mbs, rig.ground, rig.markers[0], BRK, pressure_Pa)
    rig.torque(0, lambda t: torque_Nm * min(t / 0.02, 1.0))   # 20 ms ramp to the torque
    return rig.run(t_end)


def test_brake_capacity_formula():
    slide, static = brake.capacities_Nm(1.0e6, BRK)
    f = (1.0e6 - BRK["return_spring_pressure_Pa"]) * BRK["piston_area_m2"] * BRK["mean_radius_m"] * BRK["friction_faces"]
    assert static == pytest.approx(BRK["mu_static"] * f)
    assert slide == pytest.approx(BRK["mu_sliding"] * f)
    assert brake.capacities_Nm(BRK["return_spring_pressure_Pa"] * 0.5, BRK) == (0.0, 0.0)


def test_brake_holds_below_capacity():
    _, static = brake.capacities_Nm(1.0e6, BRK)
    t, q, w = brake_rig(0.8 * static, 1.0e6)
    assert np.max(np.abs(w[t > 0.05, 0])) < 1e-3          # stuck (bristle creep only)
    assert abs(q[-1, 0]) < 0.8 * static / BRK["sticking_stiffness_Nm_rad"] * 1.5


def test_brake_slips_above_capacity_without_chatter():
    slide, static = brake.capacities_Nm(1.0e6, BRK)
    T = 1.3 * static
    t, q, w = brake_rig(T, 1.0e6)
    late = t > 0.1
    # sliding: the member accelerates at (T - T_slide)/J, and never reverses (no stick-slip chatter)
    alpha = np.polyfit(t[late], w[late, 0], 1)[0]
    assert alpha == pytest.approx((T - slide) / 0.01, rel=0.02)
    assert np.all(np.diff(w[late, 0]) > 0)


def test_open_brake_transmits_nothing():
    t, q, w = brake_rig(5.0, BRK["return_spring_pressure_Pa"] * 0.9, t_end=0.1)
    # free rotor: w = ∫ T dt / J with the 20 ms ramp
    expected = 5.0 / 0.01 * (0.1 - 0.01)
    assert w[-1, 0] == pytest.approx(expected, rel=1e-3)


def test_tds_curve_values():
    q1, qs = TDS["q1"], TDS["qs"]
    assert tds.elastic_torque_Nm(0.5 * q1, TDS) == pytest.approx(TDS["k1"] * 0.5 * q1)
    q = 0.5 * (q1 + qs)
    assert tds.elastic_torque_Nm(q, TDS) == pytest.approx(TDS["k1"] * q1 + TDS["k2"] * (q - q1))
    assert tds.elastic_torque_Nm(-q, TDS) == pytest.approx(-tds.elastic_torque_Nm(q, TDS))
    beyond = qs + 0.01
    slope = (tds.elastic_torque_Nm(beyond + 1e-4, TDS) - tds.elastic_torque_Nm(beyond, TDS)) / 1e-4
    assert slope == pytest.approx(TDS["k2"] + TDS["k_stop"], rel=1e-6)
    # energy is the integral of torque
    qq = np.linspace(0, qs + 0.02, 20001)
    assert tds.elastic_energy_J(qq[-1], TDS) == pytest.approx(np.trapezoid(tds.elastic_torque_Nm(qq, TDS), qq), rel=1e-6)


def test_twist_peak_and_stop_margin():
    qs = TDS["qs"]
    q = np.array([0.0, 0.5 * qs, -0.8 * qs, 0.3 * qs])
    peak, margin = tds.twist_peak_and_stop_margin_rad(q, TDS)
    assert peak == pytest.approx(0.8 * qs) and margin == pytest.approx(0.2 * qs)
    peak, margin = tds.twist_peak_and_stop_margin_rad(np.append(q, -1.1 * qs), TDS)
    assert margin == pytest.approx(-0.1 * qs)           # negative: into the end stop by 0.1 qs


def test_tds_exudyn_follows_curve_and_hysteresis():
    """Crank held by a stiff spring to ground; a slow torque cycle on the carrier side.
    Quasi-statically the applied torque equals the TDS torque: on loading it lies T_h above
    the elastic curve, on unloading T_h below it (a loop of width 2·T_h)."""
    from exudyn.itemInterface import CoordinateSpringDamper
    rig = Rig([0.18, 0.01])
    rig.mbs.AddObject(CoordinateSpringDamper(markerNumbers=[rig.ground, rig.markers[0]], stiffness=1e7, damping=1e3))
    tds.add_to_exudyn(rig.mbs, rig.markers[0], rig.markers[1], {**TDS, "c": 0.0})
    T_peak, period = 100.0, 2.0
    applied = lambda t: T_peak * math.sin(2 * math.pi * t / period)
    rig.torque(1, applied)
    t, q, w = rig.run(period, h=2e-4)
    twist = q[:, 1] - q[:, 0]
    T = np.array([applied(x) for x in t])
    rising = (t > 0.05 * period) & (t < 0.22 * period)      # loading branch, away from the reversal
    falling = (t > 0.30 * period) & (t < 0.45 * period)     # unloading branch
    # the loading branch sits T_h above the elastic curve, the unloading branch T_h below
    assert np.median(T[rising] - tds.elastic_torque_Nm(twist[rising], TDS)) == pytest.approx(TDS["T_h"], abs=0.5)
    assert np.median(T[falling] - tds.elastic_torque_Nm(twist[falling], TDS)) == pytest.approx(-TDS["T_h"], abs=0.5)
    # 100 N·m needs the stage-2 rate: twist beyond the stage-1 angle, short of the stop
    assert TDS["q1"] < twist.max() < TDS["qs"]
