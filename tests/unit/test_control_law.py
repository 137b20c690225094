"""BC law and engine-torque estimator against an independent rigid gear-set model."""
import numpy as np
import pytest

from controllers import basic_control as bc
from twin import parameters
from twin.scenario import Scenario

pytestmark = pytest.mark.reference     # also run under the interpreted switch (test_interpreted_path.py)

LV = parameters.build(Scenario.from_dict({})).lever


def rigid_accelerations(t1, t2, t_eng, t_ring, lv, j_ring=0.0):
    """Rigid Ravigneaux set with generalised coordinates (theta_R, theta_C): solve
    M·[aR, aC] = Q from the kinematic Jacobian (virtual power), independently of bc."""
    i1, i2 = lv.i1, lv.i2
    # member speeds as rows over (w_R, w_C): S1, S2, carrier+engine, ring
    Jk = np.array([[i1, 1 - i1], [i2, 1 - i2], [0.0, 1.0], [1.0, 0.0]])
    inert = np.diag([lv.j_mg1, lv.j_mg2, lv.j_engine_carrier, j_ring])
    M = Jk.T @ inert @ Jk
    Q = Jk.T @ np.array([t1, t2, t_eng, t_ring])
    a_r, a_c = np.linalg.solve(M, Q)
    a_s1, a_s2 = Jk[:2] @ [a_r, a_c]
    return a_r, a_c, a_s1, a_s2


def test_sign_check_engine_stopped_no_inertia():
    """docs/model.md §7: T_MG1 ≈ 0.243·D, T_MG2 ≈ 0.757·D; i1·T_MG1 + i2·T_MG2 = D; carrier sees nothing."""
    lv0 = bc.Lever(LV.i1, LV.i2, LV.i0, 0.0, 0.0, 0.0)
    D = 100.0
    t1, t2 = bc.bc_torques(-D, 0.0, 0.0, 0.0, lv0)
    assert t1 / D == pytest.approx(0.243, abs=5e-4)
    assert t2 / D == pytest.approx(0.757, abs=5e-4)
    assert LV.i1 * t1 + LV.i2 * t2 == pytest.approx(D, rel=1e-12)
    assert (1 - LV.i1) * t1 + (1 - LV.i2) * t2 == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("alpha_des,t_eng,D,a_wh", [(0.0, 0.0, 140.0, 0.0), (350.0, -30.0, 140.0, 3.0),
                                                    (120.0, 40.0, 60.0, -1.5)])
def test_bc_achieves_demanded_engine_acceleration(alpha_des, t_eng, D, a_wh):
    """Applying the BC torques to the rigid set gives alpha_C = alpha_E,des, when the ring
    torque is what the BC assumed (ring side prescribed through T_r and alpha_WH)."""
    t1, t2 = bc.bc_torques(-D, t_eng, alpha_des, a_wh, LV)
    # Ring load chosen so that the ring follows alpha_WH: use a huge ring inertia carrying it.
    a_r_target = LV.i0 * a_wh
    j_big = 1e6
    t_ring = -D + j_big * a_r_target
    a_r, a_c, _, _ = rigid_accelerations(t1, t2, t_eng, t_ring, LV, j_ring=j_big)
    assert a_c == pytest.approx(alpha_des, abs=1e-3 + 1e-6 * abs(alpha_des))
    assert a_r == pytest.approx(a_r_target, abs=1e-4)


def test_estimator_is_exact_on_rigid_set():
    rng = np.random.default_rng(1)
    for _ in range(20):
        t1, t2, t_eng, t_ring = rng.uniform(-150, 150, 4)
        _, _, a1, a2 = rigid_accelerations(t1, t2, t_eng, t_ring, LV)
        est = bc.estimate_engine_torque(a1, a2, t1, t2, LV)
        assert est == pytest.approx(t_eng, rel=1e-9, abs=1e-9)


def test_scurve_shape():
    a, b, c = 100.0, 400.0, 0.193
    assert bc.scurve_alpha(c, a, b, c) == pytest.approx(b / 2)
    assert bc.scurve_alpha(0.0, a, b, c) == pytest.approx(b / (1 + np.exp(a * c)))
    assert bc.scurve_alpha(10.0, a, b, c) == pytest.approx(b)
    assert bc.scurve_alpha(-100.0, a, b, c) == 0.0


def test_ring_priority_keeps_the_ring_torque_and_frees_cranking_torque():
    t1, t2 = bc.bc_torques(-140.0, -30.0, 400.0, 2.0, LV)
    assert t1 > 96.0                                           # MG1 cannot deliver this
    s1, s2 = bc.keep_ring_torque(t1, t2, 96.0, LV)
    assert s1 == 96.0
    assert LV.i1 * s1 + LV.i2 * s2 == pytest.approx(LV.i1 * t1 + LV.i2 * t2, rel=1e-12)
    # compared with clipping MG1 alone, the carrier gets more cranking torque
    carrier = lambda a, b: (1 - LV.i1) * a + (1 - LV.i2) * b
    assert carrier(s1, s2) > carrier(96.0, t2)
    assert bc.keep_ring_torque(50.0, 60.0, 96.0, LV) == (50.0, 60.0)   # inside the envelope: unchanged


def test_scurve_speed_is_the_integral_of_the_demand():
    a, b, c = 100.0, 400.0, 0.193
    x = np.linspace(0.0, 0.6, 60001)
    alpha = np.array([bc.scurve_alpha(float(v), a, b, c) for v in x])
    integral = np.concatenate(([0.0], np.cumsum(0.5 * (alpha[1:] + alpha[:-1]) * np.diff(x))))
    for i in (0, 15000, 19300, 30000, 60000):
        assert bc.scurve_speed(float(x[i]), a, b, c) == pytest.approx(integral[i], abs=1e-4)
    assert bc.scurve_speed(0.0, a, b, c) == 0.0
    assert bc.scurve_speed(10.0, a, b, c) == pytest.approx(b * (10.0 - c), rel=1e-9)   # far past c: b·(x − c)


def test_crank_speed_feedback_raises_the_demand_only_up_to_mg1s_envelope():
    ff = 200.0
    # lagging by 10 rad/s with gain 10: +100 rad/s², inside the cap
    assert bc.crank_speed_feedback(ff, 50.0, 40.0, 10.0, 1000.0) == pytest.approx(300.0)
    # a cap below the corrected demand holds it there (anti-windup) ...
    assert bc.crank_speed_feedback(ff, 50.0, 0.0, 10.0, 260.0) == 260.0
    # ... but never below the feed-forward (MG1 already at its envelope: the correction adds nothing)
    assert bc.crank_speed_feedback(ff, 50.0, 0.0, 10.0, 150.0) == ff
    # a crank ahead of its target keeps the feed-forward
    assert bc.crank_speed_feedback(ff, 50.0, 70.0, 10.0, 1000.0) == ff
    assert bc.crank_speed_feedback(ff, 50.0, 40.0, 0.0, 1000.0) == ff


def test_the_demand_at_mg1s_envelope_is_where_bc_asks_for_it():
    for t_mg1 in (-50.0, 0.0, 96.0):
        alpha = bc.alpha_at_mg1_torque(t_mg1, -140.0, -30.0, 2.0, LV)
        assert bc.bc_torques(-140.0, -30.0, alpha, 2.0, LV)[0] == pytest.approx(t_mg1, abs=1e-9)


def test_ring_speed_inverts_the_lever_relations():
    for w_r, w_c in ((120.0, 0.0), (80.0, 95.0), (-30.0, 40.0)):
        w1 = LV.i1 * w_r + (1 - LV.i1) * w_c
        w2 = LV.i2 * w_r + (1 - LV.i2) * w_c
        assert bc.ring_speed(w1, w2, LV) == pytest.approx(w_r, rel=1e-12, abs=1e-12)


def test_active_damping_opposes_the_drive_shafts_twist_rate():
    """No correction while ring and wheels turn together; a ring running ahead of the wheels eases
    the drive (the load torque on the ring, negative for drive, rises), one lagging raises it; the
    correction is linear in the twist rate and goes through BC without touching the carrier."""
    w_r, w_c = 117.0, 40.0
    w1 = LV.i1 * w_r + (1 - LV.i1) * w_c
    w2 = LV.i2 * w_r + (1 - LV.i2) * w_c
    assert bc.active_damping_Nm(w1, w2, w_r / LV.i0, 30.0, LV) == pytest.approx(0.0, abs=1e-9)
    ahead = bc.active_damping_Nm(w1, w2, (w_r - 2.0) / LV.i0, 30.0, LV)
    lagging = bc.active_damping_Nm(w1, w2, (w_r + 1.0) / LV.i0, 30.0, LV)
    assert ahead == pytest.approx(60.0, rel=1e-9) and lagging == pytest.approx(-30.0, rel=1e-9)
    lv0 = bc.Lever(LV.i1, LV.i2, LV.i0, 0.0, 0.0, 0.0)
    d1, d2 = np.subtract(bc.bc_torques(-100.0 + ahead, 0.0, 0.0, 0.0, lv0), bc.bc_torques(-100.0, 0.0, 0.0, 0.0, lv0))
    assert LV.i1 * d1 + LV.i2 * d2 == pytest.approx(-ahead, rel=1e-9)      # the drive eased by it
    assert (1 - LV.i1) * d1 + (1 - LV.i2) * d2 == pytest.approx(0.0, abs=1e-9)
