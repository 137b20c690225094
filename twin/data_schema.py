"""The ranges of the component data: every number of ``scenarios/data/<component>.toml`` with its
type, unit and physical range, and the constraints between a component's numbers.

What a real part could have, wide enough for studies: a range is refused only where the number
stops being physical or the model stops being defined (a reason is given where that is not
obvious). twin.scenario checks each ``[data.<component>]`` override against :data:`FIELDS` when it
is set, and each whole component (data file, then scenarios/data/calibration.toml, then the
scenario's overrides) against :data:`FIELDS` and :data:`CONSTRAINTS` whenever a scenario is built,
so a bad value is one line naming the key before any run. A data file's number without a range
here is a test failure (tests/unit/test_data_ranges.py).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np


@dataclass(frozen=True)
class DataField:
    """One data key: read by twin.scenario's checks like a schema Field (kind, lo, hi, lo_open, unit)."""
    kind: type                      # float, int or str
    lo: float | None = None
    hi: float | None = None
    unit: str = ""
    doc: str = ""                   # why the range is what it is, where that is not obvious
    lo_open: bool = False
    choices: tuple | None = None
    items: int = 0                  # 0: one value; 1: a list of numbers; 2: a table (a list of equal rows)
    min_len: int = 1                # a list's fewest entries
    increasing: bool = False        # a list's entries strictly increasing (a map axis)
    size_of: tuple[str, ...] = ()   # a list: as many entries as this key's list; a table: rows, columns of these axes


def num(lo: float, hi: float, unit: str = "", doc: str = "", lo_open: bool = False, **kw) -> DataField:
    return DataField(float, lo, hi, unit, doc, lo_open, **kw)


def whole(lo: int, hi: int, unit: str = "", doc: str = "") -> DataField:
    return DataField(int, lo, hi, unit, doc)


def value(data: dict, path: str) -> Any:
    """The value at a dotted path of a component's data; KeyError when it is missing."""
    node: Any = data
    for part in path.split("."):
        if not isinstance(node, dict):
            raise KeyError(path)
        node = node[part]
    return node


# --- constraints between a component's keys --------------------------------------------------
@dataclass(frozen=True)
class Order:
    """below < above (or below <= above when not strict): two keys of one component."""
    below: str
    above: str
    why: str
    strict: bool = True

    @property
    def keys(self) -> tuple[str, ...]:
        return self.below, self.above

    def violation(self, data: dict, prefix: str) -> str | None:
        a, b = value(data, self.below), value(data, self.above)
        if a < b or (a == b and not self.strict):
            return None
        rel = "below" if self.strict else "at most"
        return f"{prefix}{self.below} = {a:g} must be {rel} {prefix}{self.above} = {b:g}: {self.why}"


@dataclass(frozen=True)
class Rule:
    """A constraint over several keys: ``test(data, prefix)`` is the message, or None when it holds."""
    keys: tuple[str, ...]
    test: Callable[[dict, str], str | None]

    def violation(self, data: dict, prefix: str) -> str | None:
        return self.test(data, prefix)


# --- battery ---------------------------------------------------------------------------------
BATTERY = {
    # 48 V mild hybrids have 12-14 Li-ion cells in series, 800 V packs ~200 (NiMH: ~240 for 288 V)
    "series_cells": whole(10, 400, doc="cells in series"),
    # HEV cells 4-8 Ah, plug-in hybrid cells 25-60 Ah, the largest traction cells ~300 Ah
    "capacity_Ah": num(0.5, 300.0, "Ah"),
    "connection_resistance_ohm": num(0.0, 0.5, "Ω", "bus bars, cables, contactors (a pack has ~10 mΩ)"),
    "tables.soc_pct": num(0.0, 100.0, "%", items=1, min_len=2, increasing=True),
    # what a traction cell's temperature can be while the car drives (the tables clamp beyond)
    "tables.temperature_C": num(-60.0, 100.0, "°C", items=1, min_len=2, increasing=True),
    # per cell: NiMH ~1.2-1.4 V, LTO 1.5-2.8 V, LFP 2.5-3.65 V, NMC 3.0-4.2 V
    "tables.ocv_cell_V": num(0.5, 5.0, "V", items=2, size_of=("tables.temperature_C", "tables.soc_pct")),
    # per cell: ~0.3 mΩ for a large warm cell, ~100 mΩ for a small one deep in the cold
    "tables.resistance_cell_mohm": num(0.0, 1000.0, "mΩ", lo_open=True, items=2,
                                       size_of=("tables.temperature_C", "tables.soc_pct")),
    "limits.reference_temperature_C": num(-40.0, 70.0, "°C", "as battery.temperature_C"),
    "limits.reference_soc_pct": num(0.0, 100.0, "%"),
    "limits.reference_charge_kW": num(0.0, 500.0, "kW", "as battery.charge_limit_kW", lo_open=True),
    "limits.reference_discharge_kW": num(0.0, 500.0, "kW", "as battery.discharge_limit_kW", lo_open=True),
    "limits.cell_voltage_min_V": num(0.5, 5.0, "V", "as the OCV table"),
    "limits.cell_voltage_max_V": num(0.5, 5.0, "V", "as the OCV table"),
    "limits.derate_temperature_C": num(-60.0, 100.0, "°C", items=1, min_len=2, increasing=True),
    "limits.derate_discharge": num(0.0, 1.0, items=1, size_of=("limits.derate_temperature_C",)),
    "limits.charge_derate_temperature_C": num(-60.0, 100.0, "°C", items=1, min_len=2, increasing=True),
    "limits.derate_charge": num(0.0, 1.0, items=1, size_of=("limits.charge_derate_temperature_C",)),
    "limits.charge_cutoff_C": num(-60.0, 100.0, "°C", "no charging at or below it (the model takes -60 °C and up)"),
    # 20-60 kJ/mol reported for graphite charge transfer and SEI transport; 0: no plating derate
    "limits.charge_activation_energy_kJ_mol": num(0.0, 150.0, "kJ/mol"),
    "limits.derate_soc_pct": num(0.0, 100.0, "%", items=1, min_len=2, increasing=True),
    "limits.derate_soc_charge": num(0.0, 1.0, items=1, size_of=("limits.derate_soc_pct",)),
    "limits.derate_soc_discharge": num(0.0, 1.0, items=1, size_of=("limits.derate_soc_pct",)),
}


def _table_at(data: dict, table: str, soc_pct: float, temperature_C: float) -> float:
    """The bilinear table value at (SOC, T), clamped at the edges, as bodies/battery_kernel.py."""
    t = data["tables"]
    row = [np.interp(soc_pct, t["soc_pct"], r) for r in t[table]]
    return float(np.interp(temperature_C, t["temperature_C"], row))


def _battery_anchor(data: dict, p: str) -> str | None:
    """The study's anchor (reference charge and discharge power at the reference SOC and
    temperature) must be met by the derated current limit within the pack's voltage bounds
    (bodies/battery.py, Battery._solve_reference_currents)."""
    lim = data["limits"]
    t0, s0 = lim["reference_temperature_C"], lim["reference_soc_pct"]
    ref = f"{p}limits.reference_temperature_C = {t0:g}, {p}limits.reference_soc_pct = {s0:g}"
    if t0 <= lim["charge_cutoff_C"]:
        f_chg_T = 0.0
    elif t0 < lim["charge_derate_temperature_C"][0]:       # Arrhenius below the knee: the knee's sign
        f_chg_T = lim["derate_charge"][0]
    else:
        f_chg_T = np.interp(t0, lim["charge_derate_temperature_C"], lim["derate_charge"])
    f_chg = f_chg_T * np.interp(s0, lim["derate_soc_pct"], lim["derate_soc_charge"])
    f_dis = (np.interp(t0, lim["derate_temperature_C"], lim["derate_discharge"])
             * np.interp(s0, lim["derate_soc_pct"], lim["derate_soc_discharge"]))
    for what, f, tables in (("charge", f_chg, "derate_charge x derate_soc_charge"),
                            ("discharge", f_dis, "derate_discharge x derate_soc_discharge")):
        if not f > 0.0:
            return (f"{p}limits: the {what} derating ({tables}) is {f:g} at the reference point ({ref}); "
                    "the anchor needs it > 0")
    n = data["series_cells"]
    E = n * _table_at(data, "ocv_cell_V", s0, t0)
    R = n * 1e-3 * _table_at(data, "resistance_cell_mohm", s0, t0) + data["connection_resistance_ohm"]
    u_min, u_max = n * lim["cell_voltage_min_V"], n * lim["cell_voltage_max_V"]
    pack = f"the pack ({p}series_cells = {n:g}; E_b = {E:.4g} V, R_b = {1e3 * R:.4g} mΩ at {ref})"
    i_dis = min((E - u_min) / R, 0.5 * E / R)                 # the most current down to U_min
    p_dis = max((E - i_dis * R) * i_dis, 0.0) / 1e3
    if lim["reference_discharge_kW"] > p_dis:
        return (f"{p}limits.reference_discharge_kW = {lim['reference_discharge_kW']:g} exceeds the {p_dis:.3g} kW "
                f"{pack} gives down to its lower voltage bound")
    i_chg = (u_max - E) / R                                   # the most current up to U_max
    p_chg = max((E + i_chg * R) * i_chg, 0.0) / 1e3
    if lim["reference_charge_kW"] > p_chg:
        return (f"{p}limits.reference_charge_kW = {lim['reference_charge_kW']:g} exceeds the {p_chg:.3g} kW "
                f"{pack} takes up to its upper voltage bound")
    return None


def _ocv_rises_with_soc(data: dict, p: str) -> str | None:
    t = data["tables"]
    for i, row in enumerate(t["ocv_cell_V"]):
        for j in range(1, len(row)):
            if row[j] < row[j - 1]:
                return (f"{p}tables.ocv_cell_V[{i}][{j}] = {row[j]:g} is below [{i}][{j - 1}] = {row[j - 1]:g}: "
                        "a cell's open-circuit voltage does not fall as it charges (columns: SOC)")
    return None


def _charge_cutoff_below_knee(data: dict, p: str) -> str | None:
    lim = data["limits"]
    knee = lim["charge_derate_temperature_C"][0]
    if lim["charge_cutoff_C"] < knee:
        return None
    return (f"{p}limits.charge_cutoff_C = {lim['charge_cutoff_C']:g} must be below {p}limits."
            f"charge_derate_temperature_C[0] = {knee:g}: no charging at the cutoff, the table from its knee up")


_ANCHOR_KEYS = (("series_cells", "connection_resistance_ohm", "tables.soc_pct", "tables.temperature_C",
                 "tables.ocv_cell_V", "tables.resistance_cell_mohm")
                + tuple(k for k in BATTERY if k.startswith("limits.")))
BATTERY_CONSTRAINTS = [
    Order("limits.cell_voltage_min_V", "limits.cell_voltage_max_V", "the pack's voltage window"),
    Rule(("limits.charge_cutoff_C", "limits.charge_derate_temperature_C"), _charge_cutoff_below_knee),
    Rule(("tables.ocv_cell_V",), _ocv_rises_with_soc),
    Rule(_ANCHOR_KEYS, _battery_anchor),
]

# --- brake -----------------------------------------------------------------------------------
BRAKE = {
    "mean_radius_m": num(0.02, 0.3, "m", "transaxle clutch and brake packs: 0.04-0.15 m"),
    "piston_area_m2": num(1e-4, 0.1, "m²"),
    "friction_faces": whole(1, 30, doc="a multi-plate pack has 2-16 faces"),
    "mu_static": num(0.02, 0.6, doc="wet packs 0.08-0.16, dry linings up to ~0.5"),
    "mu_sliding": num(0.02, 0.6, doc="as mu_static"),
    "return_spring_pressure_Pa": num(0.0, 1e6, "Pa"),
    "apply_pressure_Pa": num(0.0, 5e6, "Pa", "automatic-transmission line pressure: up to ~2-3 MPa", lo_open=True),
    "pressure_lag_s": num(0.0, 1.0, "s", lo_open=True),
    # a numerical stand-in for the stuck pack's spline play (~1 mrad at 100 N·m is 1e5)
    "sticking_stiffness_Nm_rad": num(1e3, 1e8, "N·m/rad"),
    "sticking_damping_Nm_s_rad": num(0.0, 1e4, "N·m·s/rad"),
    "stick_speed_rad_s": num(0.0, 1.0, "rad/s", lo_open=True),
}
BRAKE_CONSTRAINTS = [
    Order("mu_sliding", "mu_static", "a pack does not slide with more friction than it holds with", strict=False),
    Order("return_spring_pressure_Pa", "apply_pressure_Pa", "the applied pack must overcome its return spring"),
]

# --- condition points ------------------------------------------------------------------------
POINTS = tuple("ABCDEFGHI")
MAX_POINT_SPEED_KM_H = 150.0   # as operating_point.speed_km_h: MG1 at its rotor's top speed in EV drive
CONDITION_POINTS = {
    "reference_point": DataField(str, choices=POINTS, doc="the point whose listed speed the others are spaced about"),
    "speed_scale": num(0.0, 5.0, lo_open=True, doc="multiplies the reference point's speed"),
    "speed_spread": num(0.0, 2.0, doc="0: all points at the reference speed; 1: the listed ratios"),
    "ring_torque_scale": num(0.0, 3.0, doc="multiplies every listed ring torque"),
    "boundary_tilt": num(-3.0, 3.0, doc="exponent of the torques' tilt about the reference speed"),
    **{f"{pt}.speed_km_h": num(0.0, MAX_POINT_SPEED_KM_H, "km/h", lo_open=True,
                               doc="> 0: the others are spaced by the ratio to the reference point's")
       for pt in POINTS},
    **{f"{pt}.ring_torque_Nm": num(-500.0, 500.0, "N·m", "as operating_point.ring_torque_Nm") for pt in POINTS},
}


def _points_within_speed(data: dict, p: str) -> str | None:
    """Every point on the boundary (twin.operating_point.boundary_speed_km_h: the reference speed
    times speed_scale, the others spaced by (v/v_ref)^speed_spread) within the EV top speed."""
    v_ref = data[data["reference_point"]]["speed_km_h"]
    for pt in POINTS:
        v = v_ref * data["speed_scale"] * (data[pt]["speed_km_h"] / v_ref) ** data["speed_spread"]
        if v > MAX_POINT_SPEED_KM_H:
            return (f"{p}speed_scale = {data['speed_scale']:g} with {p}speed_spread = {data['speed_spread']:g} "
                    f"puts condition point {pt} at {v:.4g} km/h, beyond the {MAX_POINT_SPEED_KM_H:g} km/h of EV drive")
    return None


CONDITION_POINTS_CONSTRAINTS = [
    Rule(("reference_point", "speed_scale", "speed_spread") + tuple(f"{pt}.speed_km_h" for pt in POINTS),
         _points_within_speed),
]

# --- driveline -------------------------------------------------------------------------------
DRIVELINE = {
    "motor_shafts.mg1_rotor_kgm2": num(1e-4, 1.0, "kg·m²", "traction rotors: 0.01-0.1 kg·m²"),
    "motor_shafts.sun1_kgm2": num(1e-5, 0.1, "kg·m²"),
    "motor_shafts.mg2_rotor_kgm2": num(1e-4, 1.0, "kg·m²", "traction rotors: 0.01-0.1 kg·m²"),
    "motor_shafts.sun2_kgm2": num(1e-5, 0.1, "kg·m²"),
    "motor_shafts.mg1_shaft_stiffness_Nm_rad": num(1e3, 1e6, "N·m/rad", "short hollow quill shafts: ~1e4-1e5"),
    "motor_shafts.mg2_shaft_stiffness_Nm_rad": num(1e3, 1e6, "N·m/rad", "short hollow quill shafts: ~1e4-1e5"),
    "motor_shafts.shaft_damping_ratio": num(0.0, 1.0),
    "ti_shaft.stiffness_Nm_rad": num(100.0, 1e5, "N·m/rad", "half-shafts and tyres referred to the ring: ~1e3-1e4"),
    "ti_shaft.damping_Nm_s_rad": num(0.0, 1000.0, "N·m·s/rad"),
    # clutch and hybrid dampers: ~0.1-50 N·m/deg (6-3000 N·m/rad) from pre-damper to main stage
    "tds.stage1_stiffness_Nm_rad": num(1.0, 1e4, "N·m/rad"),
    "tds.stage1_angle_deg": num(0.0, 30.0, "deg", lo_open=True),
    "tds.stage2_stiffness_Nm_rad": num(1.0, 1e4, "N·m/rad"),
    # clutch dampers stop at 8-16°, long-travel hybrid dampers at 20° and beyond, arc springs at 40-60°
    "tds.stop_angle_deg": num(0.0, 90.0, "deg", lo_open=True),
    "tds.stop_stiffness_Nm_rad": num(1e3, 1e7, "N·m/rad", "coils going solid: ~30-100x the stage-2 rate"),
    "tds.stop_damping_Nm_s_rad": num(0.0, 1000.0, "N·m·s/rad"),
    "tds.viscous_damping_Nm_s_rad": num(0.0, 100.0, "N·m·s/rad"),
    # a few N·m in clutch dampers, tens of N·m in the deliberately lossy engine-generator dampers of hybrids
    "tds.hysteresis_torque_Nm": num(0.0, 100.0, "N·m", "half-width of the washers' friction loop"),
    "tds.sticking_stiffness_Nm_rad": num(100.0, 1e7, "N·m/rad", "the washers' stuck (bristle) stiffness"),
    "tds.sticking_damping_Nm_s_rad": num(0.0, 1000.0, "N·m·s/rad"),
    "final_drive.ratio": num(1.0, 10.0, doc="passenger cars: ~2.5-5"),
    "dynamometer.inertia_kgm2": num(1.0, 1e6, "kg·m²", "ring-referred; the vehicle is ~9 kg·m²"),
    "dynamometer.coupling_stiffness_Nm_rad": num(100.0, 1e7, "N·m/rad"),
    "dynamometer.coupling_damping_Nm_s_rad": num(0.0, 1e4, "N·m·s/rad"),
}
DRIVELINE_CONSTRAINTS = [
    Order("tds.stage1_angle_deg", "tds.stop_angle_deg", "the first stage ends before the end stop"),
    Order("tds.stage1_stiffness_Nm_rad", "tds.stage2_stiffness_Nm_rad",
          "a two-stage damper stiffens in its second stage", strict=False),
    Order("tds.stage2_stiffness_Nm_rad", "tds.stop_stiffness_Nm_rad",
          "the end stop is stiffer than the springs it stops", strict=False),
]

# --- engine ----------------------------------------------------------------------------------
N_CYLINDERS = 4                # bodies/cylinder/kinematics.py, N_CYL
ENGINE = {
    "inertia_kgm2": num(0.01, 2.0, "kg·m²", "crank and flywheel of car engines: ~0.05-0.4 kg·m²"),
    "max_torque_Nm": num(0.0, 1000.0, "N·m", lo_open=True),
    "displacement_m3": num(1e-4, 1e-2, "m³", "0.1-10 L"),
    # fmep = (c0 + c1·N + c2·N²)·f_visc, N in 1000 rpm: ~100-300 kPa for warm car engines
    "friction.c0_kPa": num(0.0, 300.0, "kPa"),
    "friction.c1_kPa_per_krpm": num(0.0, 100.0, "kPa/krpm"),
    "friction.c2_kPa_per_krpm2": num(0.0, 50.0, "kPa/krpm²"),
    # Vogel law mu = A·exp(B/(T + C)) of engine oils
    "friction.vogel_A_mPas": num(0.0, 10.0, "mPa·s", lo_open=True),
    "friction.vogel_B_C": num(100.0, 5000.0, "°C"),
    "friction.vogel_C_C": num(50.0, 300.0, "°C", "T + C stays > 0 down to the coolant's -40 °C"),
    "friction.viscosity_exponent": num(0.0, 1.0, doc="the hydrodynamic share of the friction"),
    "friction.reference_temp_C": num(-40.0, 130.0, "°C", "as engine.coolant_temp_C"),
    "friction.zero_speed_band_rad_s": num(0.0, 50.0, "rad/s", lo_open=True),
    "pumping.exhaust_pressure_kPa": num(50.0, 200.0, "kPa", "ambient at altitude to a restricted exhaust"),
    "pumping.valve_loss_kPa_per_krpm2": num(0.0, 50.0, "kPa/krpm²"),
    "pumping.compression_loss_fraction": num(0.0, 1.0),
    "ignition.cold_temp_C": num(-40.0, 130.0, "°C", "as engine.coolant_temp_C"),
    "ignition.cold_speed_rpm": num(300.0, 3000.0, "rpm"),
    "ignition.warm_temp_C": num(-40.0, 130.0, "°C", "as engine.coolant_temp_C"),
    "ignition.warm_speed_rpm": num(300.0, 3000.0, "rpm"),
    "ignition.max_speed_rpm": num(300.0, 6000.0, "rpm"),
    "mean.torque_lag_s": num(0.0, 2.0, "s", lo_open=True),
    "geometry.bore_m": num(0.03, 0.2, "m"),
    "geometry.stroke_m": num(0.03, 0.25, "m"),
    "geometry.compression_ratio": num(4.0, 25.0, doc="SI engines 8-14, diesels 14-22"),
    "geometry.conrod_m": num(0.05, 0.5, "m"),
    "geometry.reciprocating_mass_kg": num(0.0, 5.0, "kg", "per cylinder"),
    "geometry.head_area_factor": num(0.5, 3.0, doc="head + crown area over twice the bore area"),
    "geometry.crankcase_pressure_kPa": num(50.0, 200.0, "kPa"),
    # before TDC is negative; <= 60° after it keeps the intake event > 90° whatever engine.ivc_deg
    "valves.intake_open_deg": num(-90.0, 60.0, "deg"),
    "valves.intake_count": whole(1, 3, doc="valves per cylinder"),
    "valves.intake_diameter_m": num(0.01, 0.08, "m"),
    "valves.intake_max_lift_m": num(0.001, 0.02, "m"),
    "valves.exhaust_open_deg": num(360.0, 720.0, "deg", "in the expansion or exhaust stroke"),
    "valves.exhaust_close_deg": num(540.0, 900.0, "deg", "in the exhaust stroke or the next intake"),
    "valves.exhaust_count": whole(1, 3, doc="valves per cylinder"),
    "valves.exhaust_diameter_m": num(0.01, 0.08, "m"),
    "valves.exhaust_max_lift_m": num(0.001, 0.02, "m"),
    "valves.discharge_coefficient": num(0.0, 1.0, lo_open=True),
    "valves.port_to_valve_diameter": num(0.5, 1.2),
    "valves.exhaust_port_volume_m3": num(1e-6, 5e-3, "m³"),
    "valves.exhaust_port_time_constant_s": num(0.0, 10.0, "s", lo_open=True),
    "heat_transfer.hohenberg_C": num(0.0, 1000.0, doc="Hohenberg's constant is 130"),
    "heat_transfer.hohenberg_velocity_offset_m_s": num(0.0, 10.0, "m/s"),
    "heat_transfer.wall_temp_offset_K": num(0.0, 200.0, "K"),
    "gas.gamma": num(1.0, 1.67, lo_open=True, doc="ratio of specific heats: 1.67 for a monatomic gas"),
    "gas.gas_constant_J_kgK": num(200.0, 400.0, "J/(kg·K)", "air 287; burned gas ~285-290"),
    "gas.ambient_pressure_kPa": num(50.0, 120.0, "kPa", "sea level to ~5000 m"),
    "gas.ambient_temp_C": num(-40.0, 60.0, "°C"),
    # Cd·A of the ring pack: 0.05-0.15 mm² healthy, a few mm² for a failed ring
    "gas.blowby_area_m2": num(0.0, 5e-6, "m²"),
    # cycle angle 360 is firing TDC: sparks from ~60° before to ~60° after it
    "combustion.start_deg": num(300.0, 420.0, "deg"),
    "combustion.duration_deg": num(10.0, 150.0, "deg"),
    "combustion.wiebe_a": num(1.0, 15.0),
    "combustion.wiebe_m": num(0.0, 6.0),
    "combustion.fuel_lhv_J_kg": num(1.5e7, 1.25e8, "J/kg", "methanol 20 MJ/kg to hydrogen 120 MJ/kg"),
    "combustion.stoich_afr": num(5.0, 40.0, doc="methanol 6.4, gasoline 14.7, hydrogen 34"),
    "combustion.combustion_efficiency": num(0.0, 1.0, lo_open=True),
    "combustion.efficiency_map_speeds_rpm": num(0.0, 10000.0, "rpm", lo_open=True, items=1, increasing=True),
    # heat per cylinder and cycle: a stoichiometric 0.5 L cylinder at full load releases ~1.7 kJ
    "combustion.efficiency_map_heat_J": num(0.0, 5000.0, "J", lo_open=True, items=1, increasing=True),
    "cylinder_model.motoring_map_speeds_rpm": num(0.0, 10000.0, "rpm", lo_open=True, items=1, increasing=True),
    "cylinder_model.map_step_deg": num(0.0, 10.0, "deg", lo_open=True),
    "cylinder_model.map_warmup_cycles": whole(1, 20),
}


def _displacement_matches_bore_and_stroke(data: dict, p: str) -> str | None:
    """The cylinder engine's swept volume from bore and stroke within 2 % of displacement_m3
    (bodies/cylinder/data.py)."""
    g = data["geometry"]
    swept = N_CYLINDERS * 0.25 * np.pi * g["bore_m"] ** 2 * g["stroke_m"]
    if abs(swept / data["displacement_m3"] - 1.0) <= 0.02:
        return None
    return (f"{p}geometry.bore_m = {g['bore_m']:g} and {p}geometry.stroke_m = {g['stroke_m']:g} sweep "
            f"{swept:.4g} m³ in {N_CYLINDERS} cylinders: {p}displacement_m3 = {data['displacement_m3']:g} must match "
            "within 2 %")


def _conrod_longer_than_crank(data: dict, p: str) -> str | None:
    g = data["geometry"]
    if g["conrod_m"] > 0.5 * g["stroke_m"]:
        return None
    return (f"{p}geometry.conrod_m = {g['conrod_m']:g} must exceed half of {p}geometry.stroke_m = "
            f"{g['stroke_m']:g}, the crank radius")


ENGINE_CONSTRAINTS = [
    Order("ignition.cold_temp_C", "ignition.warm_temp_C", "the firing speed is interpolated between them"),
    Order("ignition.cold_speed_rpm", "ignition.max_speed_rpm", "the cap bounds the firing speed", strict=False),
    Order("ignition.warm_speed_rpm", "ignition.max_speed_rpm", "the cap bounds the firing speed", strict=False),
    Order("valves.exhaust_open_deg", "valves.exhaust_close_deg", "the exhaust valve closes after it opens"),
    Rule(("geometry.conrod_m", "geometry.stroke_m"), _conrod_longer_than_crank),
    Rule(("geometry.bore_m", "geometry.stroke_m", "displacement_m3"), _displacement_matches_bore_and_stroke),
]

# --- gear set --------------------------------------------------------------------------------
GEARSET = {
    "teeth.ring": whole(40, 200),
    "teeth.sun1": whole(10, 100),
    "teeth.sun2": whole(10, 100),
    "teeth.long_planet": whole(10, 100),
    "teeth.short_planet": whole(10, 100),
    "geometry.module_mm": num(0.5, 5.0, "mm", "passenger-car planetary sets: 1.5-2.0 mm"),
    "geometry.pressure_angle_deg": num(14.5, 30.0, "deg"),
    "geometry.planets_per_set": whole(3, 3, doc="the model has three planet pairs (bodies/layout.py)"),
    "geometry.face_width_long_mm": num(5.0, 100.0, "mm"),
    "geometry.face_width_short_mm": num(5.0, 100.0, "mm"),
    "geometry.steel_density_kg_m3": num(4000.0, 9000.0, "kg/m³", "titanium 4500 to steel 7850"),
    "inertia.carrier_kgm2": num(1e-4, 0.1, "kg·m²"),
    "inertia.ring_kgm2": num(1e-4, 0.1, "kg·m²"),
    "mesh.stiffness_N_m": num(1e7, 1e10, "N/m", "lumped mesh stiffness: order 1e8-5e8 N/m"),
    "mesh.damping_ratio": num(0.0, 0.3, doc="0.02-0.07 measured"),
}
GEARSET_CONSTRAINTS = [
    Order("teeth.sun1", "teeth.ring", "a sun is smaller than its ring: |i1| > 1"),
    Order("teeth.sun2", "teeth.ring", "a sun is smaller than its ring: i2 > 1"),
]

# --- motor-generators (mg1, mg2: the same kind of machine) -------------------------------------
MOTOR = {
    "name": DataField(str, doc="the machine's name in messages"),
    "pole_pairs": whole(1, 12),
    "flux_linkage_Wb": num(0.005, 0.5, "Wb"),
    "Ld_H": num(1e-5, 1e-2, "H"),
    "Lq_H": num(1e-5, 2e-2, "H"),
    "Rs_ohm": num(1e-4, 0.5, "Ω"),
    "current_max_A": num(10.0, 2000.0, "A"),
    "modulation_max": num(0.0, 1.0, lo_open=True, doc="fraction of the SVPWM linear limit u_dc/√3"),
    "u_dc_nominal_V": num(50.0, 1000.0, "V"),
    "rated_power_kW": num(0.0, 500.0, "kW", lo_open=True),
    "torque_lag_s": num(1e-4, 0.1, "s", "current loop and command path: a few ms"),
    "iron.k_h_W_per_rad_s": num(0.0, 10.0, "W/(rad/s)", lo_open=True),
    "iron.k_e_W_per_rad2_s2": num(0.0, 0.01, "W/(rad/s)²", lo_open=True),
    "inverter.V0_V": num(0.0, 5.0, "V", lo_open=True),
    "inverter.r_on_ohm": num(0.0, 0.1, "Ω", lo_open=True),
    "inverter.E_sw_ref_J": num(0.0, 1.0, "J", lo_open=True),
    "inverter.I_ref_A": num(0.0, 3000.0, "A", lo_open=True),
    "inverter.U_ref_V": num(0.0, 1500.0, "V", lo_open=True),
    "inverter.f_sw_Hz": num(1e3, 1e5, "Hz"),
}
MOTOR_CONSTRAINTS = [
    Order("Ld_H", "Lq_H", "an interior-PM machine has saliency L_q/L_d > 1"),
]

# --- vehicle ---------------------------------------------------------------------------------
VEHICLE = {
    "mass_kg": num(500.0, 5000.0, "kg"),
    "wheel_radius_m": num(0.2, 0.6, "m"),
    "frontal_area_m2": num(1.0, 10.0, "m²"),
    "drag_coefficient": num(0.15, 1.2),
    "rolling_resistance": num(0.0, 0.05),
    "air_density_kg_m3": num(0.5, 1.6, "kg/m³"),
    "gravity_m_s2": num(9.7, 9.9, "m/s²", "on Earth: 9.78-9.83"),
    "zero_speed_band_m_s": num(0.0, 1.0, "m/s", lo_open=True),
}

#: {component: {dotted key within its data file: DataField}}
FIELDS: dict[str, dict[str, DataField]] = {
    "battery": BATTERY, "brake": BRAKE, "condition_points": CONDITION_POINTS, "driveline": DRIVELINE,
    "engine": ENGINE, "gearset": GEARSET, "mg1": MOTOR, "mg2": MOTOR, "vehicle": VEHICLE,
}
#: {component: constraints between its keys, checked on the whole component}
CONSTRAINTS: dict[str, list[Order | Rule]] = {
    "battery": BATTERY_CONSTRAINTS, "brake": BRAKE_CONSTRAINTS, "condition_points": CONDITION_POINTS_CONSTRAINTS,
    "driveline": DRIVELINE_CONSTRAINTS, "engine": ENGINE_CONSTRAINTS, "gearset": GEARSET_CONSTRAINTS,
    "mg1": MOTOR_CONSTRAINTS, "mg2": MOTOR_CONSTRAINTS,
}
