"""Battery and motors inside full runs: energy, SOC bookkeeping, power limits."""
import math

import numpy as np
import pytest

from twin import api

pytestmark = pytest.mark.reference     # also run under the interpreted switch (test_interpreted_path.py)


@pytest.fixture(scope="module")
def fine_run():
    return api.run("scenarios/baseline.toml", {"output.sample_time_s": 2.5e-4, "solver.step_s": 2.5e-4})  # every step


def test_battery_energy_closes(fine_run):
    """Chemical energy drawn = mechanical work (from the plant's recorded torques and speeds)
    + motor/inverter losses + I²R losses, within 1e-3."""
    s, e = fine_run.series, fine_run.metrics["electrical"]
    w_mech = np.trapezoid(s["T_mg1_Nm"] * s["w_mg1_rad_s"] + s["T_mg2_Nm"] * s["w_mg2_rad_s"], s["t_s"])
    rhs = w_mech + e["motor_loss_J"] + e["battery_loss_J"]
    assert e["battery_chemical_J"] == pytest.approx(rhs, rel=1e-3)
    assert e["motor_loss_J"] > 0 and e["battery_loss_J"] > 0


def test_soc_bookkeeping(fine_run):
    e = fine_run.metrics["electrical"]
    d_soc = 35.0 - e["soc_end_pct"]
    assert d_soc == pytest.approx(100.0 * e["charge_C"] / (3600.0 * e["capacity_Ah"]), rel=1e-9)
    assert d_soc > 0


def test_baseline_limits_come_from_the_map(fine_run):
    s = fine_run.series
    assert s["P_discharge_limit_W"][0] == pytest.approx(78.8e3, rel=1e-3)
    assert s["P_charge_limit_W"][0] == pytest.approx(-52.3e3, rel=1e-3)


def test_charge_limit_holds_in_a_run():
    """A run that charges hard (light load, high engine torque after ignition) with the charge
    limit at 15 kW: the bus power, sampled at the ECU rate, stays above -15 kW (to 0.2 %: the
    limiter predicts the next sample's speeds by extrapolating the filtered accelerations). Mean-value engine: with the
    crank-angle engine a compression pulse can jolt the motor speeds within one sample, which
    no sampled limiter foresees (a few % for a few ms; see the README)."""
    res = api.run("scenarios/baseline.toml", {"battery.charge_limit_kW": 15.0, "engine.ecvt_torque_Nm": 120.0,
                                               "operating_point.name": "I", "engine.model": "mean",
                                               "battery.limit_rule": "net"})
    p = res.series["P_bus_W"]
    assert p.min() >= -15e3 * (1 + 2e-3)
    assert p.min() < -14e3                                    # the limit did bind
    assert res.metrics["limits_active_samples"].get("charge_limit", 0) > 10


def test_cold_battery_shrinks_limits():
    res = api.run("scenarios/baseline.toml", {"battery.temperature_C": -10.0, "simulation.end_time_s": 0.3})
    s = res.series
    assert s["P_discharge_limit_W"][0] < 0.8 * 78.8e3
    assert -s["P_charge_limit_W"][0] < 0.5 * 52.3e3


def test_an_override_beyond_a_cold_empty_pack_is_held_to_its_voltage_floor():
    """A discharge-limit override of 43 kW on a pack at -10 C and 10 % SOC, which can give only
    ~24 kW at its lower voltage bound (E_b^2/(4 R_b) ~ 43 kW): the run starts the engine at the
    heavy point A instead of failing in the electrical system (a case of the sensitivity design),
    and from the ECU's first sample on the bus never draws more than the held limit (the EV state
    the run starts from carries the point's full ring demand)."""
    res = api.run("scenarios/baseline.toml", {
        "battery.temperature_C": -10.0, "battery.soc_pct": 10.0, "battery.discharge_limit_kW": 43.3,
        "operating_point.name": "A", "motors.mg2_torque_ratio": 1.4, "motors.mg1_torque_ratio": 1.1,
        "control.torque_rate_limit_Nm_s": 500, "control.scurve_b": 600.0})
    s = res.series
    held = s["P_discharge_limit_W"]
    assert held.max() < 0.7 * 43.3e3
    sampled = s["t_s"] >= 1e-3
    assert (s["P_bus_W"][sampled] <= held[sampled] * (1 + 2e-2)).all()
    assert math.isfinite(res.metrics["t_start"])


def _mean_run(**kw):
    return api.run("scenarios/baseline.toml", {"engine.model": "mean", "simulation.end_time_s": 2.5, **kw})


def test_per_motor_rule_lets_a_charge_limit_slow_the_crank():
    """Before ignition the net bus power discharges, so a 15 kW charge limit on the net power
    cannot bind; under the per-motor rule it caps MG1's own generating power (the ring drives
    MG1 backwards while it cranks): MG1 gives less torque, the start is slower, and MG1's
    electrical power never goes below -15 kW (to the sampled limiter's 0.5 %)."""
    net = _mean_run(**{"battery.charge_limit_kW": 15.0, "battery.limit_rule": "net"})
    per = _mean_run(**{"battery.charge_limit_kW": 15.0, "battery.limit_rule": "per_motor"})
    free = _mean_run(**{"battery.limit_rule": "per_motor"})
    assert "charge_limit" not in net.metrics["limits_active_samples"]
    assert per.metrics["limits_active_samples"].get("mg1_charge_limit", 0) > 20
    assert per.metrics["t_start"] > free.metrics["t_start"] + 0.005          # five ECU samples
    assert net.metrics["t_start"] == pytest.approx(free.metrics["t_start"], abs=2e-3)
    t0, tf = per.metrics["t0"], per.metrics["tf"]
    s = per.series
    w = (s["t_s"] >= t0) & (s["t_s"] <= tf)
    assert s["P_mg1_W"][w].min() >= -15e3 * 1.005


def test_a_derated_mg2_under_mg1s_envelope_is_counted_as_binding():
    """MG2 at 0.4 of its envelope (98 N·m at low speed, ~81 N·m at the 270 rad/s of the first
    cranking) cannot carry BC's share of the ring demand while MG1 sits at its envelope: the
    per-sample primary limit names MG1's envelope, and only the binding count shows how long
    MG2's envelope cut its command too. Every sample that names a primary limit also counts it
    as binding, and MG2's command sits at or below its nominal-derated envelope throughout."""
    res = _mean_run(**{"motors.mg2_torque_ratio": 0.4})
    active, binding = res.metrics["limits_active_samples"], res.metrics["limits_binding_samples"]
    assert all(binding.get(name, 0) >= n for name, n in active.items())
    assert binding["mg2_envelope"] > 5 * active.get("mg2_envelope", 0) + 50
    log = res.ecu_log
    cut = (log["limits_mask"].astype(int) >> 1 & 1).astype(bool)
    assert log["t_mg2_cmd"][cut].max() <= 0.4 * 246.0 + 1e-9
