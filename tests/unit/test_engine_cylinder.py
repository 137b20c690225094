"""Physics checks of the crank-angle-resolved engine (bodies/engine_cylinder.py)."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from bodies import datafile
from bodies import engine_friction as ef
from bodies.engine_cylinder import (
    FIRING_ORDER, RPM, CylinderEngine, cylinder_volume_m3, inertia_torque_second_order_Nm,
    orifice_mass_flow_kg_s, piston_kinematics, wiebe_fraction)

DEG = math.pi / 180.0
BASE = dict(coolant_temp_C=25.0, manifold_pressure_kPa=101.0, ivc_deg=50.0,
            initial_crank_angle_deg=95.0, ert_ratio=1.0)


def engine_data():
    """The engine data file with the ring-pack leak area at the value the reference trajectories
    below were recorded with (the file now holds the calibrated value)."""
    data = datafile.load("engine")
    data["gas"]["blowby_area_m2"] = 0.08e-6
    return data


def make(**kw):
    flags = {k: kw.pop(k) for k in ("heat_transfer", "gas_exchange", "blowby") if k in kw}
    return CylinderEngine(engine_data(), **{**BASE, **kw}, **flags)


def steady_cycle(eng, rpm, step_deg=0.5, warmup=2):
    """Record one 720° cycle at constant speed after `warmup` cycles; also the bookkeeping before/after."""
    eng.run_constant_speed(rpm * RPM, warmup, step_deg * DEG)
    d0 = eng.diagnostics()
    mean, rec = eng.run_constant_speed(rpm * RPM, 1, step_deg * DEG, record=True)
    return mean, rec, d0, eng.diagnostics()


def cyclic_work_J(P, V):
    """∮P dV per cylinder (trapezoid over the closed, periodic sample loop)."""
    P2 = np.vstack([P, P[:1]])
    V2 = np.vstack([V, V[:1]])
    return np.sum(0.5 * (P2[1:] + P2[:-1]) * np.diff(V2, axis=0), axis=0)


# --- kinematics ------------------------------------------------------------
def test_volume_formula_and_kinematics_are_consistent():
    eng = make()
    phi = np.linspace(0.0, 4 * math.pi, 2001)
    V = cylinder_volume_m3(phi, eng.V_s_m3, eng.eps, eng.lambda_s)
    x, dx, d2x = piston_kinematics(phi, eng.r_m, eng.lambda_s)
    assert np.allclose(V, eng.V_c_m3 + eng.A_p_m2 * x, rtol=1e-12)
    assert V.max() / V.min() == pytest.approx(eng.eps, rel=1e-9)        # BDC / TDC = compression ratio
    h = phi[1] - phi[0]
    assert np.allclose(np.gradient(x, h)[1:-1], dx[1:-1], atol=1e-5 * eng.r_m)
    assert np.allclose(np.gradient(dx, h)[1:-1], d2x[1:-1], atol=1e-5 * eng.r_m)
    # 4 x swept volume = displacement of the data file
    assert 4 * eng.V_s_m3 == pytest.approx(datafile.load("engine")["displacement_m3"], rel=2e-3)


def test_closed_adiabatic_cylinder_follows_isentrope():
    """No heat transfer, valves and rings sealed: P V^gamma = const over compression-expansion, P_TDC/P_BDC = eps^gamma."""
    eng = make(heat_transfer=False, gas_exchange=False, blowby=False, initial_crank_angle_deg=0.0)
    # cylinder 1 starts at BDC (phi = 180°): one revolution at 300 rpm with the solver's step 1e-4 s,
    # uneven speed on purpose (the engine must follow the angle it is given)
    th, P, V = 0.0, [], []
    for i in range(4000):
        w = 300 * RPM * (1.0 + 0.5 * math.sin(i / 300.0))
        eng.step(th, w, 1e-4)
        th = eng.diagnostics()["theta_rad"]
        d = eng.diagnostics()
        P.append(d["pressure_Pa"][0])
        V.append(d["volume_m3"][0])
    P, V = np.array(P), np.array(V)
    assert th > 2 * math.pi                                     # through TDC and back towards BDC
    inv = P * V ** eng.gamma
    assert np.max(np.abs(inv / inv[0] - 1.0)) < 1e-3
    # peak at TDC of the isentrope from ambient at BDC
    assert P.max() / 101325.0 == pytest.approx(eng.eps ** eng.gamma, rel=1e-3)


# --- motored compression ---------------------------------------------------
def peak_pressure_steady(rpm, **kw):
    _, rec, _, _ = steady_cycle(make(**kw), rpm, step_deg=1.0)
    return rec["P"].max()


def test_motored_peak_pressure_and_its_dependence_on_ivc_and_manifold_pressure():
    """200 rpm (a starter-cranking speed), 25 °C: 101 kPa / IVC 50° peak 1-2.5 MPa; later IVC and 60 kPa lower it."""
    base = peak_pressure_steady(200.0)
    assert 1.0e6 < base < 2.5e6
    late = peak_pressure_steady(200.0, ivc_deg=100.0)
    throttled = peak_pressure_steady(200.0, manifold_pressure_kPa=60.0)
    assert late < 0.8 * base
    assert throttled < 0.8 * base
    # charge pressure scales the cycle nearly proportionally (same trapped volume, same heat-loss share)
    assert throttled / base == pytest.approx(60.0 / 101.0, rel=0.1)


def test_hot_walls_lose_less_heat_and_raise_the_compression_pressure():
    """Coolant temperature acts through the wall temperature, not only through friction."""
    res = {}
    for T_c in (25.0, 85.0):
        _, rec, d0, d1 = steady_cycle(make(coolant_temp_C=T_c), 200.0, step_deg=1.0)
        res[T_c] = (rec["P"].max(), sum(d1["wall_heat_J"]) - sum(d0["wall_heat_J"]))
    assert res[85.0][0] > 1.02 * res[25.0][0]
    assert 0.0 < res[85.0][1] < 0.9 * res[25.0][1]


@pytest.mark.parametrize("p_man_kPa", [60.0, 140.0])
def test_open_valve_relaxes_to_manifold_pressure_without_overshoot(p_man_kPa):
    """Crank at rest, cylinder 1 at 200° (intake open): P goes monotonically to the manifold pressure
    (outflow at 60 kPa, inflow at 140 kPa). Checks the flow limiter at a large step (1 ms)."""
    eng = make(manifold_pressure_kPa=p_man_kPa, initial_crank_angle_deg=20.0)
    assert eng.diagnostics()["intake_open"][0]
    P = []
    for _ in range(300):
        eng.step(0.0, 0.0, 1e-3)
        P.append(eng.diagnostics()["pressure_Pa"][0])
    P = np.array(P) / (1e3 * p_man_kPa)
    sign = 1.0 if p_man_kPa < 101.325 else -1.0          # 1: falling to the manifold pressure
    assert np.all(sign * (P - 1.0) >= -1e-9)              # never past the manifold pressure
    assert np.all(sign * np.diff(P) <= 1e-6)              # monotone
    assert P[-1] == pytest.approx(1.0, rel=1e-2)


def test_late_ivc_pushes_charge_back_into_the_manifold():
    """IVC 100°: the intake flow reverses after BDC (backflow), and less charge is inducted per cycle."""
    inducted = {}
    for ivc in (50.0, 100.0):
        eng = make(ivc_deg=ivc)
        eng.run_constant_speed(200 * RPM, 2, 1 * DEG)
        m_in = []
        for _ in range(720):
            eng.step(eng.diagnostics()["theta_rad"], 200 * RPM, 1 * DEG / (200 * RPM))
            m_in.append(eng.diagnostics()["mass_in_intake_kg"][0])      # cylinder 1, cumulative
        m_in = np.array(m_in) - m_in[0]
        inducted[ivc] = (m_in[-1], m_in.max() - m_in[-1])               # net per cycle, backflow
    assert inducted[100.0][1] > 0.2 * inducted[100.0][0]                # a large part goes back
    assert inducted[100.0][1] > 3.0 * inducted[50.0][1]
    assert inducted[100.0][0] < 0.85 * inducted[50.0][0]


# --- cycle means, periodicity -------------------------------------------------
def test_mean_gas_torque_is_cycle_work_and_ripple_repeats_every_180_degrees():
    eng = make()
    rpm = 600.0
    mean, rec, d0, d1 = steady_cycle(eng, rpm, step_deg=0.5)
    work = cyclic_work_J(rec["P"], rec["V"])                    # per cylinder, J
    mean_TP = rec["T_P"].mean()
    assert mean_TP == pytest.approx(work.sum() / (4 * math.pi), rel=1e-3)
    assert mean_TP < 0.0                                        # a motored engine absorbs work
    # the step's own work bookkeeping agrees with the sampled loop
    booked = np.array(d1["work_J"]) - np.array(d0["work_J"])
    assert booked.sum() == pytest.approx(work.sum(), rel=1e-3)
    # inertia torque averages out; friction is constant at constant speed
    assert abs(rec["T_I"].mean()) < 1e-6 * np.ptp(rec["T_I"])
    assert mean == pytest.approx(mean_TP + rec["T_I"].mean() + rec["T_F"][0], rel=1e-9)
    # four identical cylinders 180° apart: the ripple repeats every 180° (360 samples)
    T = rec["T_ERT"]
    n = len(T) // 4
    for j in range(1, 4):
        assert np.max(np.abs(T[j * n:(j + 1) * n] - T[:n])) < 1e-3 * np.ptp(T)


# --- inertia torque ------------------------------------------------------------
def test_inertia_torque_matches_second_order_formula_to_its_truncation_order():
    """Exact slider crank vs T_I = m r² w² (λ/4 sin φ - ½ sin 2φ - 3λ/4 sin 3φ - λ²/4 sin 4φ): error O(λ³)."""
    m, r, w = 0.45, 0.04415, 150.0
    phi = np.linspace(0.0, 2 * math.pi, 721)
    errs = []
    for lam in (0.30, 0.15):
        _, dx, d2x = piston_kinematics(phi, r, lam)
        exact = -m * d2x * dx * w**2
        approx = inertia_torque_second_order_Nm(phi, m, r, lam, w)
        err = np.max(np.abs(exact - approx)) / (m * r**2 * w**2)
        assert err < 0.6 * lam**3                                  # leading error term 0.5 λ³
        errs.append(err)
    assert 6.0 < errs[0] / errs[1] < 10.0                        # halving λ divides the error by ~2³
    # the engine's 4-cylinder inertia torque at constant speed: odd orders cancel, 2nd and 4th remain
    eng = make()
    _, rec = eng.run_constant_speed(w, 0.5, 1 * DEG, record=True)
    phi1 = eng.phi0_rad + rec["theta"]
    formula = sum(inertia_torque_second_order_Nm(phi1 - k * math.pi, eng.m_rec_kg, eng.r_m, eng.lambda_s, w)
                  for k in range(4))
    scale = eng.m_rec_kg * eng.r_m**2 * w**2
    assert np.allclose(formula, -4 * scale * (0.5 * np.sin(2 * phi1) + eng.lambda_s**2 / 4 * np.sin(4 * phi1)))
    assert np.max(np.abs(rec["T_I"] - formula)) < 4 * 0.6 * eng.lambda_s**3 * scale
    assert np.ptp(rec["T_I"]) > 3.5 * scale                              # ~4 m r² w² peak to peak


# --- energy ---------------------------------------------------------------------
@pytest.mark.parametrize("fired", [False, True])
def test_first_law_closes_over_a_cycle(fired):
    """Per cylinder over one cycle: ΔU + ∮P dV + Q_wall - Q_comb - H_in = 0 within 1e-4 of the gross work.

    ∮P dV is the trapezoid of the sampled step-end pressures (0.25° steps), independent of the
    step's internal work bookkeeping; the residual is its quadrature/splitting error (~5e-6)."""
    eng = make()
    if fired:
        eng.fire(60.0)
    rpm = 1000.0
    _, rec, d0, d1 = steady_cycle(eng, rpm, step_deg=0.25, warmup=3)
    work = cyclic_work_J(rec["P"], rec["V"])                 # firing-order index k
    to_k = [FIRING_ORDER[k] - 1 for k in range(4)]           # diagnostics are in cylinder order
    diff = {key: np.array(d1[key])[to_k] - np.array(d0[key])[to_k] for key in (
        "internal_energy_J", "wall_heat_J", "combustion_heat_J", "enthalpy_in_intake_J",
        "enthalpy_in_exhaust_J", "enthalpy_in_blowby_J", "mass_in_intake_kg", "mass_in_exhaust_kg",
        "mass_in_blowby_kg", "mass_kg")}
    gross = np.sum(np.abs(rec["P"][1:] - 101325.0) * np.abs(np.diff(rec["V"], axis=0)), axis=0)
    residual = (diff["internal_energy_J"] + work + diff["wall_heat_J"] - diff["combustion_heat_J"]
                - diff["enthalpy_in_intake_J"] - diff["enthalpy_in_exhaust_J"] - diff["enthalpy_in_blowby_J"])
    assert np.all(np.abs(residual) < 1e-4 * gross)
    mass = diff["mass_kg"] - diff["mass_in_intake_kg"] - diff["mass_in_exhaust_kg"] - diff["mass_in_blowby_kg"]
    assert np.all(np.abs(mass) < 1e-12)
    if fired:
        assert np.all(diff["combustion_heat_J"] > 100.0)
        assert np.all(work > 0.0)
    else:
        assert np.all(diff["combustion_heat_J"] == 0.0)
        assert np.all(work < 0.0)


# --- motoring map ---------------------------------------------------------------------
def test_mean_motoring_torque_map():
    cold, hot = make(coolant_temp_C=25.0), make(coolant_temp_C=85.0)
    t0 = time.perf_counter()
    cold.mean_motoring_torque_Nm(100.0)
    build_s = time.perf_counter() - t0
    assert build_s < 2.0                                    # measured ~0.2 s on the 2-core dev machine
    rpm = np.array([20, 50, 100, 150, 200, 300, 400, 600, 800, 1000, 1500, 2000, 2500])
    Tc = cold.mean_motoring_torque_Nm(rpm * RPM)
    Th = hot.mean_motoring_torque_Nm(rpm * RPM)
    assert Tc.shape == rpm.shape
    assert np.all(Tc < 0.0) and np.all(Th < 0.0)
    assert np.all(Tc < Th)                                   # colder: more friction, more heat loss
    # above the cranking range friction and valve flow losses grow with speed
    fast = rpm >= 800
    assert np.all(np.diff(Tc[fast]) < 0.0) and np.all(np.diff(Th[fast]) < 0.0)
    # the map is the model's own cycle mean: direct fine-step run at a speed between grid points
    direct, _, _, _ = steady_cycle(make(coolant_temp_C=25.0), 1000.0, step_deg=0.5)
    assert cold.mean_motoring_torque_Nm(1000 * RPM) == pytest.approx(direct, rel=0.03)
    # odd in speed, zero at rest, scalar in -> float out
    assert cold.mean_motoring_torque_Nm(-300 * RPM) == pytest.approx(-cold.mean_motoring_torque_Nm(300 * RPM))
    assert cold.mean_motoring_torque_Nm(0.0) == 0.0
    assert isinstance(cold.mean_motoring_torque_Nm(10.0), float)
    # lower manifold pressure: a different map, built for that instance
    assert make(manifold_pressure_kPa=60.0).mean_motoring_torque_Nm(1500 * RPM) != pytest.approx(
        cold.mean_motoring_torque_Nm(1500 * RPM), rel=1e-3)


def test_scalar_motoring_torque_is_the_vectorised_one_exactly():
    """The ECU's per-sample scalar path (Python floats) and the numpy path agree bit for bit."""
    eng = make(coolant_temp_C=25.0)
    rng = np.random.default_rng(5)
    w = np.concatenate([rng.uniform(-800.0, 800.0, 4000), rng.uniform(-3.0, 3.0, 1000),
                        [0.0, 1e-9, -1e-9, 2000.0, -2000.0]])
    vec = eng.mean_motoring_torque_Nm(w)
    assert all(eng.mean_motoring_torque_Nm(float(x)) == v for x, v in zip(w, vec))
    assert eng._friction_scalar(123.4) == float(eng._friction_direct(123.4))


def test_friction_comes_from_the_shared_helper():
    eng = make(coolant_temp_C=25.0)
    e = datafile.load("engine")
    band = e["friction"]["zero_speed_band_rad_s"]
    for w in (-300.0, -7.3, -0.4, 0.0, 0.013, 1.7, 5.0, 19.99, 20.01, 133.3, 999.0, 1200.0):
        ref = -float(ef.friction_torque_Nm(w, 25.0, e)) * float(ef.smooth_sign(w, band))
        assert eng.friction_torque_Nm(w) == pytest.approx(ref, abs=2e-4)


# --- torque evaluation, ratio, rest state ------------------------------------------------
def test_rest_state_and_torque_evaluation():
    eng = make(initial_crank_angle_deg=65.0)
    d = eng.diagnostics()
    assert d["pressure_Pa"] == [101325.0] * 4
    assert d["temperature_K"] == [pytest.approx(298.15)] * 4
    assert d["cycle_angle_deg"][0] == pytest.approx(245.0)     # cylinder 1: 180 + ICA
    assert d["cycle_angle_deg"][2] == pytest.approx(65.0)      # cylinder 3 lags by 180°
    assert eng.torque(0.0, 0.0) == pytest.approx(0.0, abs=1e-9)
    # torque() at the state's angle equals what step() returned; it changes nothing
    T = eng.step(0.0, 50.0, 1e-3)
    th = eng.diagnostics()["theta_rad"]
    before = eng.diagnostics()
    assert eng.torque(th, 50.0) == pytest.approx(T, rel=1e-12)
    eng.torque(th + 0.3, 80.0)
    assert eng.diagnostics() == before
    # moving the crank without time: a pure isentropic change
    assert eng.torque(th + 0.2, 50.0) != pytest.approx(T)


def test_ert_ratio_scales_gas_and_inertia_not_friction():
    a, b = make(ert_ratio=1.0), make(ert_ratio=0.6)
    for eng in (a, b):
        eng.run_constant_speed(400 * RPM, 1.3, 1 * DEG)
    w = 400 * RPM
    th = a.diagnostics()["theta_rad"]
    Ta, Tb, TF = a.torque(th, w), b.torque(th, w), a.friction_torque_Nm(w)
    assert Tb - TF == pytest.approx(0.6 * (Ta - TF), rel=1e-9)


def test_initial_crank_angle_sets_the_first_compressions():
    """ICA 65°: cylinder 1 compresses ambient gas from V(245°), after IVC (230°), a smaller charge than
    the IVC-trapped charge of cylinder 3, which is the first full compression when ICA = 160°."""
    peaks = {}
    for ica in (65.0, 160.0):
        eng = make(initial_crank_angle_deg=ica)
        th = 0.0
        for _ in range(int(0.15 / 1e-4)):                        # 0.15 s at 300 rpm = 270° of crank
            eng.step(th, 300 * RPM, 1e-4)
            th = eng.diagnostics()["theta_rad"]
        peaks[ica] = eng.diagnostics()["peak_pressure_max_Pa"]
    assert peaks[65.0] < 0.9 * peaks[160.0]


# --- firing ------------------------------------------------------------------------
def test_fired_engine_delivers_demand_and_fires_at_next_tdc():
    eng = make(coolant_temp_C=85.0)
    w = 1200 * RPM
    eng.run_constant_speed(w, 1, 1 * DEG)
    eng.fire(60.0)
    assert eng.fired
    # first combustion only once a cylinder reaches its start of combustion (345° cycle angle)
    fired_at = []
    th = eng.diagnostics()["theta_rad"]
    for _ in range(720):
        n = eng.n_combustions
        eng.step(th, w, 1 * DEG / w)
        th = eng.diagnostics()["theta_rad"]
        if eng.n_combustions > n:
            fired_at.append(eng.diagnostics()["cycle_angle_deg"])
    assert len(fired_at) == 4                                  # each cylinder once in the first cycle
    # in each of those steps (1°) one cylinder has just passed its start of combustion at 345°
    assert all(any(345.0 <= p <= 346.0 + 1e-9 for p in angles) for angles in fired_at)
    # heat release of cylinder 1 through its next window follows the Wiebe law of the data file
    comb = datafile.load("engine")["combustion"]
    while abs(eng.diagnostics()["cycle_angle_deg"][0] - 300.0) > 0.5:
        eng.step(th, w, 1 * DEG / w)
        th = eng.diagnostics()["theta_rad"]
    q0 = eng.diagnostics()["combustion_heat_J"][0]
    phis, released = [], []
    for _ in range(120):
        eng.step(th, w, 1 * DEG / w)
        th = eng.diagnostics()["theta_rad"]
        phis.append(eng.diagnostics()["cycle_angle_deg"][0])
        released.append(eng.diagnostics()["combustion_heat_J"][0] - q0)
    Q = eng.diagnostics()["heat_per_cycle_J"][0]
    expected = Q * wiebe_fraction((np.array(phis) - comb["start_deg"]) / comb["duration_deg"],
                                  comb["wiebe_a"], comb["wiebe_m"])
    assert Q > 100.0
    assert np.allclose(released, expected, atol=1e-9 * Q)
    mean = eng.run_constant_speed(w, 3, 1 * DEG)
    assert mean == pytest.approx(60.0, rel=0.05)
    eng.set_demand(110.0)
    assert eng.run_constant_speed(w, 3, 1 * DEG) == pytest.approx(110.0, rel=0.05)
    assert 4e6 < eng.diagnostics()["peak_pressure_max_Pa"] < 12e6
    assert type(eng._T[0]) is float                       # no numpy scalars leak into the hot loop


# --- robustness and cost of step() -------------------------------------------------
def test_step_is_robust_on_a_start_transient():
    """Solver-like use: h = 1e-4 s, crank accelerated 0 -> 1500 rpm, a brief reversal, firing at 1000 rpm."""
    eng = make(manifold_pressure_kPa=60.0, ivc_deg=150.0)
    th, w, h = 0.0, 0.0, 1e-4
    m0 = sum(eng.diagnostics()["mass_kg"])
    for i in range(12000):
        alpha = -300.0 if i < 300 else 1200.0 if w < 1500 * RPM else 0.0
        T = eng.step(th, w, h)
        assert math.isfinite(T)
        th += w * h
        w += alpha * h
        if w > 1000 * RPM and not eng.fired:
            eng.fire(40.0)
    d = eng.diagnostics()
    assert all(m > 0 for m in d["mass_kg"]) and all(200 < T < 4000 for T in d["temperature_K"])
    flows = sum(d["mass_in_intake_kg"]) + sum(d["mass_in_exhaust_kg"]) + sum(d["mass_in_blowby_kg"])
    assert sum(d["mass_kg"]) - m0 == pytest.approx(flows, abs=1e-12)
    # huge steps (20 deg) at low speed stay bounded and positive
    big = make()
    for i in range(200):
        T = big.step(i * 20 * DEG, 20 * RPM, 20 * DEG / (20 * RPM))
        assert math.isfinite(T)
    assert min(big.diagnostics()["mass_kg"]) > 0.0


def test_step_cost():
    eng = make()
    w, h, th = 1200 * RPM, 1e-4, 0.0
    n = 5000
    t0 = time.perf_counter()
    for _ in range(n):
        eng.step(th, w, h)
        th += w * h
    us = (time.perf_counter() - t0) / n * 1e6
    assert us < 60.0                     # ~12 us on the 2-core dev machine; loose bound against regressions


# --- input checking ---------------------------------------------------------------
@pytest.mark.parametrize("field, value", [
    ("manifold_pressure_kPa", -10.0), ("manifold_pressure_kPa", float("nan")),
    ("ivc_deg", -5.0), ("ivc_deg", float("nan")), ("ert_ratio", -0.1),
    ("initial_crank_angle_deg", -1.0), ("coolant_temp_C", float("inf"))])
def test_bad_arguments_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        make(**{field: value})


@pytest.mark.parametrize("section, key, value", [
    ("geometry", "bore_m", -0.08), ("geometry", "compression_ratio", float("nan")),
    ("gas", "gamma", 0.9), ("valves", "discharge_coefficient", -0.6),
    ("combustion", "duration_deg", 0.0), ("geometry", "stroke_m", 0.05)])
def test_bad_engine_data_raise_naming_the_field(section, key, value):
    e = datafile.load("engine")
    e[section][key] = value
    with pytest.raises(ValueError, match=key):
        CylinderEngine(e, **BASE)
    del e[section][key]
    with pytest.raises(ValueError, match=key):
        CylinderEngine(e, **BASE)


def test_bad_step_input_raises():
    eng = make()
    for args in ((0.0, float("nan"), 1e-4), (0.0, 10.0, -1e-4), (float("nan"), 10.0, 1e-4)):
        with pytest.raises(ValueError):
            eng.step(*args)
    with pytest.raises(ValueError, match="torque_demand_Nm"):
        eng.set_demand(float("nan"))


def test_orifice_flow_is_choked_and_zero_at_equal_pressure():
    g, R = 1.38, 287.0
    assert orifice_mass_flow_kg_s(1e-4, 2e5, 300.0, 2e5, g, R) == 0.0
    choked = orifice_mass_flow_kg_s(1e-4, 5e5, 300.0, 1e5, g, R)
    assert orifice_mass_flow_kg_s(1e-4, 5e5, 300.0, 0.5e5, g, R) == pytest.approx(choked)
    # subsonic, small dp: incompressible limit Cd A sqrt(2 rho dp)
    dp = 100.0
    rho = 1e5 / (R * 300.0)
    assert orifice_mass_flow_kg_s(1e-4, 1e5 + dp, 300.0, 1e5, g, R) == pytest.approx(
        1e-4 * math.sqrt(2 * rho * dp), rel=2e-3)


# --- implementation: compiled step, map cache (the physics above is unchanged) ---------------
from bodies import engine_cylinder as ec  # noqa: E402
from bodies.cylinder import kernel  # noqa: E402

# recorded with the interpreted step before it was compiled (commit 4fd77e5): the crank ramps
# 0 -> 1200 rpm in 0.3 s (alpha passed to step), h = 1e-4 s, fire(40) above 1000 rpm; T_ERT
# every 500 steps, then the state after 5000 steps (cylinder order 1..4)
REFERENCE_RUNS = [
    (dict(),
     dict(T=[-50.8203848663549, 20.7534228818071, 39.322562779585, 78.6949579848857, -83.6092470401254,
             6.16661774034292, 7.99186429564623, 7.57468763254949, 7.5767414447205, 7.56585684619536],
          pressure_Pa=[103955.069140641, 100391.566074202, 348491.119606683, 205780.97094108],
          temperature_K=[478.1910299564, 309.304937983439, 715.570416198689, 370.844541062017],
          mass_kg=[0.000210793287452758, 0.000355833113707762, 0.000533918935853113, 0.000538053984924215],
          combustion_heat_J=[1366.36611931873, 910.663514894134, 1366.09510275956, 910.663514894133],
          work_J=[605.275877085752, 389.39890318696, 576.131240633362, 384.552599077501],
          wall_heat_J=[429.468250155154, 305.740753518647, 428.99733008386, 308.948165872667],
          n_combustions=10)),
    (dict(coolant_temp_C=85.0, manifold_pressure_kPa=60.0, ivc_deg=150.0, initial_crank_angle_deg=20.0),
     dict(T=[-30.4514662731564, -22.7722681474064, -25.779022785543, -18.4183232158814, -43.0181224350503,
             152.684204963596, 154.874756601656, 150.409971084984, 150.268362857583, 149.70115434745],
          pressure_Pa=[103098.995528212, 53614.6060222756, 2021113.68549671, 60058.3150680848],
          temperature_K=[1005.0792958243, 531.995106874437, 3249.21597179802, 318.84139957837],
          mass_kg=[0.000170704595176389, 1.90833696900487e-05, 0.000117785477236107, 0.000313465350214086],
          combustion_heat_J=[1015.3764773655, 689.536014828436, 993.363300851283, 691.288194239313],
          work_J=[362.659138256584, 190.330725317505, 239.067713431605, 206.523118833445],
          wall_heat_J=[337.60749005928, 241.288346777993, 268.909873371891, 230.722676138494],
          n_combustions=10)),
]


def ramp_run(eng, n=5000, every=500):
    th, w, h = 0.0, 0.0, 1e-4
    alpha = 1200 * RPM / 0.3
    samples = []
    for i in range(n):
        T = eng.step(th, w, h, alpha if w < 1200 * RPM else 0.0)
        if (i + 1) % every == 0:
            samples.append(T)
        th += w * h
        w = min(w + alpha * h, 1200 * RPM)
        if w > 1000 * RPM and not eng.fired:
            eng.fire(40.0)
    return samples


@pytest.mark.parametrize("settings, ref", REFERENCE_RUNS)
def test_step_reproduces_the_reference_trajectory(settings, ref):
    """Restructured/compiled step = the original interpreted step to round-off (1e-9 relative)."""
    eng = make(**settings)
    T = ramp_run(eng)
    assert T == pytest.approx(ref["T"], rel=1e-9)
    d = eng.diagnostics()
    for key in ("pressure_Pa", "temperature_K", "mass_kg", "combustion_heat_J", "work_J", "wall_heat_J"):
        assert d[key] == pytest.approx(ref[key], rel=1e-9), key
    assert d["n_combustions"] == ref["n_combustions"]


_KERNEL_RUN = """
import json, sys
import numpy as np
sys.path.insert(0, "tests/unit")
from test_engine_cylinder import make, RPM
eng = make(manifold_pressure_kPa=80.0)
eng.build_maps()
th, w, out = 0.0, 900 * RPM, []
for i in range(1500):
    out.append(eng.step(th, w, 1e-4, 50.0))
    th += w * 1e-4
    if i == 200:
        eng.fire(70.0)
d = eng.diagnostics()
print(json.dumps([isinstance(eng._st, np.ndarray), [float(x).hex() for x in out],
                  [[float(x).hex() for x in d[k]] for k in ("pressure_Pa", "temperature_K", "mass_kg", "work_J",
                   "wall_heat_J", "enthalpy_in_exhaust_J", "mass_in_blowby_kg", "combustion_heat_J")]]))
"""


@pytest.mark.skipif(not ec._COMPILED, reason="numba not available (or HEVTWIN_PYTHON_CYLINDER set)")
def test_compiled_step_equals_the_interpreted_kernel():
    """The numba machine code and the same kernel run as Python (HEVTWIN_PYTHON_CYLINDER=1, a fresh
    interpreter: the state in lists, as without numba) give the same trajectory, bit for bit."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[2]
    runs = []
    for switch in ("0", "1"):
        proc = subprocess.run([sys.executable, "-c", _KERNEL_RUN], cwd=root, capture_output=True, text=True,
                              env={**os.environ, "HEVTWIN_PYTHON_CYLINDER": switch}, timeout=600)
        assert proc.returncode == 0, proc.stderr[-2000:]
        runs.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    (array_c, out_c, diag_c), (array_i, out_i, diag_i) = runs
    assert array_c and not array_i
    assert out_i == out_c
    assert diag_i == diag_c


def test_kernel_reads_its_constants_by_name():
    """The kernel reads the step constants by their declared names (state.KC), never by position;
    the engine builds the vector by the same names."""
    import inspect
    import re
    from bodies.cylinder import kernel
    src = inspect.getsource(kernel)
    assert re.findall(r"kc\[\d+\]", src) == []
    used = set(re.findall(r"kc\[K\.(\w+)\]", src))
    assert used <= set(ec._KC_NAMES)
    assert tuple(kernel.KC.names) == tuple(ec._KC_NAMES)


@pytest.mark.parametrize("ivc, ivo, evo, evc", [(0.0, -10.0, 490.0, 730.0), (50.0, -10.0, 490.0, 730.0),
                                                (180.0, 90.0, 360.0, 900.0), (100.0, -90.0, 700.0, 720.0)])
def test_skipped_valve_window_is_inside_both_closed_events(ivc, ivo, evo, evc):
    """The step skips the valve flows for phi in (closed_lo, closed_hi): there both valve tests say closed,
    and outside it one of them says open."""
    e = datafile.load("engine")
    e["valves"].update(intake_open_deg=ivo, exhaust_open_deg=evo, exhaust_close_deg=evc)
    eng = CylinderEngine(e, **{**BASE, "ivc_deg": ivc})
    kc = dict(zip(ec._KC_NAMES, eng._kc))
    phi = np.linspace(0.0, 4 * math.pi, 72001)
    closed = ((phi - kc["ivo"]) % (4 * math.pi) >= kc["i_dur"]) & ((phi - kc["evo"]) % (4 * math.pi) >= kc["e_dur"])
    skipped = (phi > kc["closed_lo"]) & (phi < kc["closed_hi"])
    assert np.all(closed[skipped])
    assert np.all(skipped[closed] | (np.abs(phi[closed] - kc["closed_lo"]) < 1e-3)
                  | (np.abs(phi[closed] - kc["closed_hi"]) < 1e-3))      # all of the closed interval


def test_compiled_constant_speed_loop_equals_stepping():
    """run_constant_speed's compiled loop (returning to Python at combustion starts) = step() calls."""
    for fired, w in ((False, 1200 * RPM), (True, 1200 * RPM), (True, 1100.0)):   # 1100 rad/s: beyond the
        a, b = make(), make()                                                   # friction table
        if fired:
            a.fire(60.0)
            b.fire(60.0)
        mean_a = a.run_constant_speed(w, 2.3, 1 * DEG)
        mean_b, _ = b.run_constant_speed(w, 2.3, 1 * DEG, record=True)     # step() by step()
        assert mean_a == mean_b
        assert a.diagnostics() == b.diagnostics()
        assert a.n_combustions == b.n_combustions == (9 if fired else 0)    # 2.3 cycles, 4 cylinders


def test_step_beyond_the_friction_table():
    eng = make()
    w = 1100.0                                             # rad/s, past the 1000 rad/s table
    T = eng.step(0.0, w, 1e-5)
    d = eng.diagnostics()
    assert d["T_F_Nm"] == pytest.approx(-float(eng._friction_direct(w)), rel=1e-12)
    assert T == pytest.approx(d["T_P_Nm"] + d["T_I_Nm"] + d["T_F_Nm"], rel=1e-12)
    assert eng.torque(d["theta_rad"], w) == pytest.approx(T, rel=1e-12)


def test_maps_are_cached_by_exact_parameters():
    ec.clear_map_cache()
    a = make()
    a.build_maps()
    assert len(ec._MAP_CACHE) == 17               # 9 motored speeds + 4 x 2 heat levels (motored runs shared)
    b = make()
    t0 = time.perf_counter()
    b.build_maps()
    assert time.perf_counter() - t0 < 0.01        # no runs: all from the cache
    assert len(ec._MAP_CACHE) == 17
    for x, y in zip(a._motoring_map + a._heat_map, b._motoring_map + b._heat_map):
        assert np.array_equal(x, y)
    c = make(coolant_temp_C=85.0)                 # another parameter set: its own runs
    c.build_maps()
    assert len(ec._MAP_CACHE) == 34
    assert not np.array_equal(a._motoring_map[1], c._motoring_map[1])
    e = datafile.load("engine")
    e["gas"]["blowby_area_m2"] *= 1.5             # any data-file change is another parameter set
    CylinderEngine(e, **BASE).build_maps()
    assert len(ec._MAP_CACHE) == 51
    # a cached map is the map a fresh build gives
    ec.clear_map_cache()
    fresh = make()
    fresh.build_maps()
    for x, y in zip(a._motoring_map + a._heat_map, fresh._motoring_map + fresh._heat_map):
        assert np.array_equal(x, y)


@pytest.mark.skipif(not ec._COMPILED, reason="numba not available")
def test_compiled_step_and_map_cost():
    eng = make()
    w, h, th = 1200 * RPM, 1e-4, 0.0
    n = 20000
    t0 = time.perf_counter()
    for _ in range(n):
        eng.step(th, w, h)
        th += w * h
    us = (time.perf_counter() - t0) / n * 1e6
    assert us < 10.0                     # ~1.5 us on the 2-core dev machine
    ec.clear_map_cache()
    t0 = time.perf_counter()
    make().build_maps()
    assert time.perf_counter() - t0 < 0.5    # ~0.03 s


def _crank(eng, seconds: float, rpm: float = 300.0):
    th, torques = 0.0, []
    for _ in range(int(seconds / 1e-4)):
        torques.append(eng.step(th, rpm * RPM, 1e-4))
        th = eng.diagnostics()["theta_rad"]
    return torques


def test_initial_crank_angle_covers_the_whole_four_stroke_cycle():
    """ICA is cylinder 1's position from BDC of its compression stroke over 0-720°: 720° is 0° again;
    ICA + 360° puts cylinder 1 in its exhaust stroke and cylinder 4 where cylinder 1 was (same total
    torque from the same ambient gas at rest, the other cylinder compresses first)."""
    assert _crank(make(initial_crank_angle_deg=0.0), 0.02) == _crank(make(initial_crank_angle_deg=720.0), 0.02)
    a, b = make(initial_crank_angle_deg=95.0), make(initial_crank_angle_deg=455.0)
    assert _crank(a, 0.05) == pytest.approx(_crank(b, 0.05), rel=1e-9, abs=1e-9)
    da, db = a.diagnostics(), b.diagnostics()
    assert da["cycle_angle_deg"][0] == pytest.approx(db["cycle_angle_deg"][3])      # cylinder 1 <-> cylinder 4
    assert da["peak_pressure_Pa"][0] == pytest.approx(db["peak_pressure_Pa"][3])
    assert da["peak_pressure_Pa"][0] > 1.5 * da["peak_pressure_Pa"][3]              # 1 compresses, 4 exhausts
    with pytest.raises(ValueError, match="initial_crank_angle_deg"):
        make(initial_crank_angle_deg=720.5)


def test_step_float_is_step_bit_for_bit():
    """The driveline's float fast path (step_float) takes the same steps as step, fired or not."""
    a, b, c = make(), make(), make()
    fast = c.float_stepper()
    th, w, h = 0.0, 30.0, 5e-5
    for i in range(6000):
        if i == 2000:
            a.fire(40.0)
            b.fire(40.0)
            c.fire(40.0)
        w += 0.05
        Ta, Tb, Tc = a.step(th, w, h), b.step_float(th, w, h), fast(th, w, h)
        assert (Ta == Tb == Tc) or (Ta != Ta and Tb != Tb and Tc != Tc)
        assert c._theta == a._theta and c._time == a._time
        th = a._theta
        assert b._theta == th and a._time == b._time
    assert a.n_combustions == b.n_combustions == c.n_combustions > 0
    assert np.array_equal(a._st, b._st, equal_nan=True) and np.array_equal(a._st, c._st, equal_nan=True)
    with pytest.raises(ValueError):
        b.step_float(0.0, 1e6, h)
    with pytest.raises(ValueError):
        fast(0.0, 1e6, h)
