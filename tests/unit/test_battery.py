"""Battery physics: R-model terminal behaviour, SOC and energy bookkeeping, power limits."""
import math

import numpy as np
import pytest
from scipy.integrate import quad

from bodies import datafile
from bodies.battery import Battery, bilinear, plating_charge_derate
from bodies.pmsm import PMSM

pytestmark = pytest.mark.reference     # also run under the interpreted switch (test_interpreted_path.py)

# docs/model.md §6 / Table 2 anchor: 52.3 kW charge, 78.8 kW discharge at 30 °C, 35 % SOC.
ANCHOR = (52.3e3, 78.8e3)


def make(**kw):
    kw.setdefault("soc_pct", 35.0)
    kw.setdefault("temperature_C", 30.0)
    return Battery(datafile.load("battery"), **kw)


def test_anchor_limits_are_exact():
    c, d = make().power_limits_W()
    assert abs(c - ANCHOR[0]) <= 1e-6 * ANCHOR[0]
    assert abs(d - ANCHOR[1]) <= 1e-6 * ANCHOR[1]


@pytest.mark.parametrize("soc, temp", [(35.0, -10.0), (35.0, 0.0), (35.0, 55.0), (10.0, 30.0), (90.0, 30.0)])
def test_limits_fall_off_at_cold_hot_and_soc_extremes(soc, temp):
    c, d = make(soc_pct=soc, temperature_C=temp).power_limits_W()
    # weakest fall-off: charge at 10 % SOC (-3 %, lower OCV at the current limit)
    assert c < 0.98 * ANCHOR[0]
    assert d < 0.98 * ANCHOR[1]


def test_cold_limits_come_from_resistance_and_plating_derate():
    b = make(temperature_C=-10.0)
    assert b.resistance_ohm() > 3.0 * make().resistance_ohm()          # Arrhenius rise
    c, d = b.power_limits_W()
    # discharge at -10 °C is voltage-bound: the terminal sits at U_min at the limit
    U, I = b.terminal(d)
    assert U == pytest.approx(b.U_min_V, rel=1e-9)
    assert c < 0.5 * ANCHOR[0]                                         # plating protection


def test_plating_derate_is_arrhenius_below_the_knee():
    """The charge-current factor below the knee: ratio between two cold temperatures is the
    Arrhenius factor, continuous at the knee, zero at the cutoff, falling with colder cells."""
    ea, R = 27e3, 8.314462618
    f = [plating_charge_derate(t, ea, 20.0, 1.0, -30.0) for t in (-10.0, 0.0)]
    assert f[0] / f[1] == pytest.approx(math.exp(-ea / R * (1 / 263.15 - 1 / 273.15)), rel=1e-12)
    assert plating_charge_derate(20.0 - 1e-9, ea, 20.0, 1.0, -30.0) == pytest.approx(1.0, abs=1e-9)
    assert plating_charge_derate(-30.0, ea, 20.0, 1.0, -30.0) == 0.0
    grid = [plating_charge_derate(t, ea, 20.0, 1.0, -30.0) for t in np.arange(-29.0, 20.0, 1.0)]
    assert all(b > a for a, b in zip(grid, grid[1:]))


def test_cold_charge_limit_falls_with_the_activation_energy():
    """The battery's charge limit at -10 °C follows the data's activation energy (its current is
    the plating-limited one): higher Ea, lower limit; the warm side (>= the knee) is untouched."""
    def limits(ea, temp):
        d = datafile.load("battery")
        d["limits"]["charge_activation_energy_kJ_mol"] = ea
        return Battery(d, soc_pct=35.0, temperature_C=temp).current_limits_A()[0]
    i20, i30 = limits(20.0, -10.0), limits(30.0, -10.0)
    assert i30 / i20 == pytest.approx(math.exp(-10e3 / 8.314462618 * (1 / 263.15 - 1 / 293.15)), rel=1e-3)
    assert limits(20.0, 30.0) == limits(60.0, 30.0)


def test_limits_respect_voltage_and_current_bounds():
    rng = np.random.default_rng(3)
    for _ in range(200):
        b = make(soc_pct=rng.uniform(1.0, 99.0), temperature_C=rng.uniform(-25.0, 60.0))
        c, d = b.power_limits_W()
        i_c, i_d = b.current_limits_A()
        if d > 0.0:
            U, I = b.terminal(d)
            assert U >= b.U_min_V * (1 - 1e-12) and I <= i_d * (1 + 1e-12)
            # at the limit one of the two bounds is active
            assert min(U - b.U_min_V, i_d - I) == pytest.approx(0.0, abs=1e-6 * b.U_max_V)
        if c > 0.0:
            U, I = b.terminal(-c)
            assert U <= b.U_max_V * (1 + 1e-12) and -I <= i_c * (1 + 1e-12)


def test_overrides_replace_the_map():
    b = make(charge_limit_kW=15.0)
    assert b.power_limits_W() == pytest.approx((15e3, ANCHOR[1]), rel=1e-9)
    b = make(discharge_limit_kW=80.0, temperature_C=10.0)
    assert b.power_limits_W()[1] == 80e3


def test_overrides_are_held_to_the_voltage_bounds():
    """An override replaces the derated current limit, not the cell voltage window: asked for
    more than the pack gives at U_min (U_max), it is held there -- below E_b²/(4·R_b)."""
    b = make(discharge_limit_kW=200.0, soc_pct=10.0, temperature_C=-10.0)
    d = b.power_limits_W()[1]
    U, _ = b.terminal(d)
    assert U == pytest.approx(b.U_min_V, rel=1e-9)
    assert d < 200e3 and d < b.max_power_W()
    b = make(charge_limit_kW=200.0, soc_pct=90.0, temperature_C=30.0)
    c = b.power_limits_W()[0]
    U, _ = b.terminal(-c)
    assert U == pytest.approx(b.U_max_V, rel=1e-9) and c < 200e3
    # an override inside the window stays as set; one limit's override leaves the other alone
    b = make(discharge_limit_kW=20.0, soc_pct=10.0, temperature_C=-10.0)
    assert b.power_limits_W() == (make(soc_pct=10.0, temperature_C=-10.0).power_limits_W()[0], 20e3)


def test_terminal_follows_r_model():
    b = make()
    E, R = b.ocv_V(), b.resistance_ohm()
    for P in (50e3, 1.0, 0.0, -30e3):
        U, I = b.terminal(P)
        assert U == pytest.approx(E - I * R, rel=1e-12)
        assert U * I == pytest.approx(P, rel=1e-10, abs=1e-9)
    U, I = b.terminal(-30e3)
    assert I < 0 and U > E                       # charging raises the terminal voltage
    with pytest.raises(ValueError, match="cannot deliver"):
        b.terminal(1.01 * E * E / (4 * R))
    assert b.voltage_V == E                      # no current drawn yet


def test_soc_bookkeeping_and_energy_split():
    b = make(soc_pct=50.0)
    soc0 = b.soc_pct
    dt = 1e-3
    amp_s = 0.0
    chem = 0.0
    for k in range(2000):
        P = 60e3 * math.sin(2 * math.pi * 1.3 * k * dt) + 10e3
        E = b.ocv_V()
        U, I = b.step(P, dt)
        amp_s += I * dt
        chem += E * I * dt
    assert b.soc_pct - soc0 == pytest.approx(-100.0 * amp_s / (3600.0 * b.capacity_Ah), rel=1e-12)
    assert b.charge_C == pytest.approx(amp_s, rel=1e-12)
    assert b.energy_chemical_J == pytest.approx(chem, rel=1e-12)
    assert b.energy_chemical_J == pytest.approx(b.energy_terminal_J + b.loss_J, rel=1e-12)
    assert b.loss_J > 0.0
    # the bus voltage reflects the last current
    assert b.voltage_V == pytest.approx(b.ocv_V() - b.current_A * b.resistance_ohm(), rel=1e-12)


def test_energy_balance_with_both_motors():
    """1 s of torque/speed profiles at 1 kHz: chemical energy = mechanical work
    + motor/inverter losses + I²R losses (docs/model.md §6 power coupling)."""
    mg1, mg2 = PMSM(datafile.load("mg1")), PMSM(datafile.load("mg2"))
    b = make()

    def w1(t): return -300.0 + 700.0 * t                  # MG1 from generating to motoring
    def T1(t): return 60.0 + 30.0 * math.sin(2 * math.pi * 3 * t)
    def w2(t): return 150.0 + 80.0 * t
    def T2(t): return 150.0 - 60.0 * t + 30.0 * math.sin(2 * math.pi * t)

    dt, n = 1e-3, 1000
    motor_loss = 0.0
    for k in range(n):
        t = (k + 0.5) * dt
        u = b.voltage_V
        P = mg1.electrical_power_W(T1(t), w1(t), u) + mg2.electrical_power_W(T2(t), w2(t), u)
        motor_loss += (mg1.losses_W(T1(t), w1(t), u)["total"] + mg2.losses_W(T2(t), w2(t), u)["total"]) * dt
        b.step(P, dt)
    work = quad(lambda t: T1(t) * w1(t) + T2(t) * w2(t), 0.0, 1.0, limit=200)[0]
    assert b.energy_chemical_J == pytest.approx(work + motor_loss + b.loss_J, rel=1e-3)
    assert motor_loss > 0.02 * work and b.loss_J > 0.0


def test_bilinear_interpolation_is_exact_at_nodes_and_clamped():
    d = datafile.load("battery")["tables"]
    tab, Ts, Ss = d["ocv_cell_V"], d["temperature_C"], d["soc_pct"]
    assert bilinear(Ts, Ss, tab, Ts[2], Ss[3]) == tab[2][3]
    mid = bilinear(Ts, Ss, tab, 0.5 * (Ts[2] + Ts[3]), 0.5 * (Ss[3] + Ss[4]))
    assert mid == pytest.approx(0.25 * (tab[2][3] + tab[2][4] + tab[3][3] + tab[3][4]), rel=1e-12)
    assert bilinear(Ts, Ss, tab, -99.0, 200.0) == tab[0][-1]
    b = make()
    assert b.ocv_V(35.0, 30.0) == pytest.approx(84 * 0.5 * (tab[6][4] + tab[6][5]), rel=1e-12)


@pytest.mark.parametrize("kw, field", [
    ({"soc_pct": 101.0}, "soc_pct"),
    ({"soc_pct": -0.1}, "soc_pct"),
    ({"soc_pct": float("nan")}, "soc_pct"),
    ({"temperature_C": float("nan")}, "temperature_C"),
    ({"charge_limit_kW": -5.0}, "charge_limit_kW"),
])
def test_bad_state_names_the_field(kw, field):
    with pytest.raises(ValueError, match=field):
        make(**kw)


@pytest.mark.parametrize("path, value, field", [
    (("capacity_Ah",), -6.5, "capacity_Ah"),
    (("capacity_Ah",), float("nan"), "capacity_Ah"),
    (("series_cells",), 0, "series_cells"),
    (("tables", "soc_pct"), [0, 50, 40, 100, 5, 10, 20, 30, 60, 70, 80, 90, 95], "tables.soc_pct"),
    (("tables", "ocv_cell_V"), [[3.6] * 13] * 9, "tables.ocv_cell_V"),
    (("limits", "derate_charge"), [1.0] * 3, "limits.derate_charge"),
    (("limits", "reference_discharge_kW"), 1e6, "limits.reference_discharge_kW"),
    (("limits", "charge_cutoff_C"), 25.0, "limits.charge_cutoff_C"),
    (("limits", "charge_activation_energy_kJ_mol"), float("nan"), "limits.charge_activation_energy_kJ_mol"),
])
def test_bad_data_names_the_field(path, value, field):
    d = datafile.load("battery")
    node = d
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        Battery(d, soc_pct=35.0, temperature_C=30.0)


def test_step_refuses_to_leave_soc_range():
    b = make(soc_pct=0.001)
    with pytest.raises(ValueError, match="soc_pct"):
        b.step(50e3, 10.0)
