"""Traction battery: internal-resistance model with SOC/temperature tables and
charge/discharge power limits.

No Exudyn. Data: ``scenarios/data/battery.toml``. The per-sample table point (E_b, R_b and the
map limits at one SOC/T) runs compiled (``bodies/battery_kernel.py``, numba); the pure functions
below are its reference (``HEVTWIN_PYTHON_ECU=1``).

Conventions
-----------
* Terminal power ``P_W > 0`` is discharging (the motors draw from the bus),
  ``P_W < 0`` charging. The current ``I`` has the same sign (``I > 0``
  discharging) and ``P = U·I``.
* ``U = E_b − I·R_b``: open-circuit voltage ``E_b(SOC, T)`` minus the drop on
  the internal resistance ``R_b(SOC, T)``; both bilinear in (SOC, T) tables,
  clamped at the table edges.
* ``dSOC/dt = −100·I/(3600·Q)`` [%/s], Q the capacity in Ah (coulombic
  efficiency 1). The temperature is a parameter (no thermal model); it may be
  changed between steps through ``temperature_C``.
* Power limits ``power_limits_W() -> (charge_max_W, discharge_max_W)`` are
  positive magnitudes. They come from the same R-model: the current is the
  smaller of a current limit (derated with temperature and SOC) and the
  current at which the terminal voltage reaches the pack's lower/upper bound,
  and the power is the terminal power at that current (see
  :func:`discharge_limit_W`, :func:`charge_limit_W`). The reference current
  limits are solved so that the study's anchor (52.3 kW charge / 78.8 kW
  discharge at 30 °C, 35 % SOC) is met exactly. A constructor override
  replaces the map's current limit, not the voltage bounds: the override is
  held to what the pack gives at U_min (charging: U_max).
* ``terminal`` is physics only (it does not enforce the ECU limits): it
  refuses only powers above the deliverable maximum ``E_b²/(4·R_b)``.
"""
from __future__ import annotations

import math

import numpy as np

from . import battery_kernel as _kernel
from . import checks

# --------------------------------------------------------------------------------------
# Pure functions
# --------------------------------------------------------------------------------------


# The table and limit laws live in bodies/battery_kernel.py (one source, compiled in place); these
# are thin views of their interpreted forms, on any sequences.
def bilinear(row_axis, col_axis, table, row_x, col_x) -> float:
    """Bilinear interpolation of table[row][col] at (row_x, col_x), clamped at the edges."""
    arr = np.asarray
    return float(_kernel.PY["bilinear"](arr(row_axis, float), arr(col_axis, float), arr(table, float), row_x, col_x))


def linear(axis, values, x) -> float:
    """Piecewise-linear interpolation, clamped at the ends."""
    return float(_kernel.PY["linear"](np.asarray(axis, float), np.asarray(values, float), x))


charge_limit_W, discharge_limit_W = _kernel.PY["charge_limit_W"], _kernel.PY["discharge_limit_W"]
_held_limits_W = _kernel.PY["held_limits_W"]


def terminal_current_A(P_W, E_V, R_ohm):
    """Current I [A] (> 0 discharging) that delivers terminal power P = (E − I·R)·I.

    The smaller root of R·I² − E·I + P = 0, written as 2P/(E + √(E² − 4RP)) so
    it is accurate for small P. Raises ValueError if P > E²/(4R), the most the
    source can deliver.
    """
    i = _kernel.current_A(P_W, E_V, R_ohm)
    if math.isnan(i):
        raise ValueError(_beyond_max_power(P_W, E_V, R_ohm))
    return i


def _beyond_max_power(P_W, E_V, R_ohm) -> str:
    return (f"battery cannot deliver {P_W / 1e3:.3f} kW: the maximum at E_b = {E_V:.2f} V, "
            f"R_b = {R_ohm * 1e3:.2f} mOhm is E_b^2/(4 R_b) = {E_V * E_V / (4.0 * R_ohm) / 1e3:.3f} kW")


def current_for_charge_power_A(P_W, E_V, R_ohm):
    """Charging current magnitude at which (E + I·R)·I = P (P > 0 magnitude)."""
    return 2.0 * P_W / (E_V + math.sqrt(E_V * E_V + 4.0 * R_ohm * P_W))


# --------------------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------------------

def _number(value, field: str, *, positive=False, lo=None, hi=None) -> float:
    return checks.number(value, f"battery: field '{field}'", lo=0.0 if positive else lo, hi=hi,
                         lo_open=positive)


def _get(d: dict, key: str, where: str):
    if not isinstance(d, dict) or key not in d:
        raise ValueError(f"battery: missing field '{where}{key}'")
    return d[key]


def _axis(values, field: str) -> list:
    ax = [_number(v, field) for v in values]
    if len(ax) < 2 or any(b <= a for a, b in zip(ax, ax[1:])):
        raise ValueError(f"battery: field '{field}' must be strictly increasing with >= 2 entries")
    return ax


def _table(rows, n_rows, n_cols, field: str, positive=True) -> list:
    if len(rows) != n_rows or any(len(r) != n_cols for r in rows):
        raise ValueError(f"battery: field '{field}' must be {n_rows} rows x {n_cols} columns")
    return [[_number(v, field, positive=positive) for v in r] for r in rows]


def _curve(axis_vals, values, axis_field, field) -> tuple:
    ax = _axis(axis_vals, axis_field)
    vals = [_number(v, field, lo=0.0, hi=1.0) for v in values]
    if len(vals) != len(ax):
        raise ValueError(f"battery: field '{field}' must have as many entries as '{axis_field}'")
    return ax, vals


GAS_CONSTANT_J_MOLK = 8.314462618


def plating_charge_derate(temperature_C: float, activation_energy_J_mol: float, knee_C: float,
                          knee_value: float, cutoff_C: float) -> float:
    """Charge-current factor below the knee temperature: the plating-limited current follows the
    anode's Arrhenius kinetics, knee_value·exp(−Ea/R·(1/T − 1/T_knee)) (T in K); 0 at or below
    cutoff_C, knee_value at and above knee_C."""
    if temperature_C <= cutoff_C:
        return 0.0
    if temperature_C >= knee_C:
        return knee_value
    inv = 1.0 / (temperature_C + 273.15) - 1.0 / (knee_C + 273.15)
    return knee_value * math.exp(-activation_energy_J_mol / GAS_CONSTANT_J_MOLK * inv)


def _charge_curve(lim: dict) -> tuple:
    """The charge derating over temperature as (axis, factors) for the tables' linear
    interpolation: the warm table from its knee up, and below it :func:`plating_charge_derate`
    sampled every 1 K from the cutoff (factor 0) to the knee."""
    ax, vals = _curve(_get(lim, "charge_derate_temperature_C", "limits."), _get(lim, "derate_charge", "limits."),
                      "limits.charge_derate_temperature_C", "limits.derate_charge")
    ea = 1e3 * _number(_get(lim, "charge_activation_energy_kJ_mol", "limits."),
                       "limits.charge_activation_energy_kJ_mol", lo=0.0, hi=200.0)
    cutoff = _number(_get(lim, "charge_cutoff_C", "limits."), "limits.charge_cutoff_C", lo=-60.0)
    knee = float(ax[0])
    if not cutoff < knee:
        raise ValueError("battery: field 'limits.charge_cutoff_C' must lie below the first "
                         "'limits.charge_derate_temperature_C'")
    cold = [float(t) for t in np.arange(cutoff, knee, 1.0)]
    return (np.concatenate([cold, np.asarray(ax, float)]),
            [plating_charge_derate(t, ea, knee, vals[0], cutoff) for t in cold] + list(vals))


# --------------------------------------------------------------------------------------
# Battery
# --------------------------------------------------------------------------------------

_ST = _kernel.STATE.index


def _state_value(i: int, doc: str):
    """An attribute of Battery that is the value at i of its state vector S."""
    return property(lambda self: float(self.S[i]), lambda self, v: self.S.__setitem__(i, v), doc=doc)


def _state_override(i: int, which: str):
    """A limit override [kW] in the state vector S (NaN there: None, the map's limit)."""
    def get(self):
        v = float(self.S[i])
        return None if math.isnan(v) else v

    def set(self, v):
        self.S[i] = math.nan if v is None else float(v)
    return property(get, set, doc=f"the {which} power limit's override [kW] (None: the map's)")


class Battery:
    """Internal-resistance battery with SOC bookkeeping and energy accumulators.

    ``Battery(data, soc_pct=35, temperature_C=30)`` with ``data`` from
    ``datafile.load("battery")``. Energies (J) accumulated by :meth:`step`:
    ``energy_chemical_J = ∫E_b·I dt``, ``energy_terminal_J = ∫U·I dt``,
    ``loss_J = ∫I²·R_b dt`` (so chemical = terminal + loss), and
    ``charge_C = ∫I dt``.
    """

    def __init__(self, data: dict, *, soc_pct: float, temperature_C: float,
                 charge_limit_kW: float | None = None, discharge_limit_kW: float | None = None):
        self.series_cells = _number(_get(data, "series_cells", ""), "series_cells", positive=True)
        self.capacity_Ah = _number(_get(data, "capacity_Ah", ""), "capacity_Ah", positive=True)
        self.connection_resistance_ohm = _number(_get(data, "connection_resistance_ohm", ""),
                                                 "connection_resistance_ohm", lo=0.0)
        tab = _get(data, "tables", "")
        self._soc_axis = _axis(_get(tab, "soc_pct", "tables."), "tables.soc_pct")
        self._temp_axis = _axis(_get(tab, "temperature_C", "tables."), "tables.temperature_C")
        nT, nS = len(self._temp_axis), len(self._soc_axis)
        self._ocv = _table(_get(tab, "ocv_cell_V", "tables."), nT, nS, "tables.ocv_cell_V")
        self._res = _table(_get(tab, "resistance_cell_mohm", "tables."), nT, nS, "tables.resistance_cell_mohm")
        arr = np.asarray
        self._soc_axis, self._temp_axis = arr(self._soc_axis, float), arr(self._temp_axis, float)
        self._ocv, self._res = arr(self._ocv, float), arr(self._res, float)

        lim = _get(data, "limits", "")
        n = self.series_cells
        self.U_min_V = n * _number(_get(lim, "cell_voltage_min_V", "limits."), "limits.cell_voltage_min_V", positive=True)
        self.U_max_V = n * _number(_get(lim, "cell_voltage_max_V", "limits."), "limits.cell_voltage_max_V", positive=True)
        if self.U_max_V <= self.U_min_V:
            raise ValueError("battery: field 'limits.cell_voltage_max_V' must exceed 'limits.cell_voltage_min_V'")
        self._derate_T_chg = _charge_curve(lim)
        self._derate_T_dis = _curve(lim["derate_temperature_C"], _get(lim, "derate_discharge", "limits."),
                                    "limits.derate_temperature_C", "limits.derate_discharge")
        self._derate_S_chg = _curve(_get(lim, "derate_soc_pct", "limits."), _get(lim, "derate_soc_charge", "limits."),
                                "limits.derate_soc_pct", "limits.derate_soc_charge")
        self._derate_S_dis = _curve(lim["derate_soc_pct"], _get(lim, "derate_soc_discharge", "limits."),
                                    "limits.derate_soc_pct", "limits.derate_soc_discharge")
        self._solve_reference_currents(lim)
        # arguments of the table point (bodies.battery_kernel.point) after (SOC, T): the DC bus's
        # parameters (bodies.dc_bus_kernel.pack), and this object's own lookups where compiled
        self._k_tables = (
            arr(self._temp_axis, float), arr(self._soc_axis, float), arr(self._ocv, float), arr(self._res, float),
            float(self.series_cells), float(self.connection_resistance_ohm),
            *(arr(v, float) for v in (*self._derate_T_chg, *self._derate_T_dis, *self._derate_S_chg,
                                      *self._derate_S_dis)),
            self.U_max_V, self.U_min_V, self.I_charge_ref_A, self.I_discharge_ref_A)
        self._k_point = self._k_tables if _kernel.COMPILED else None

        # the state lives in its vector (bodies.battery_kernel.STATE): the DC bus's law steps it in
        # place, and the attributes below are views of it
        self.S = _kernel.STATE.zeros()
        self.state = _kernel.STATE.view(self.S)
        self.charge_limit_kW = None if charge_limit_kW is None else _number(
            charge_limit_kW, "charge_limit_kW", lo=0.0)
        self.discharge_limit_kW = None if discharge_limit_kW is None else _number(
            discharge_limit_kW, "discharge_limit_kW", lo=0.0)
        self._soc = _number(soc_pct, "soc_pct", lo=0.0, hi=100.0)
        self._temp = _number(temperature_C, "temperature_C", lo=-60.0, hi=100.0)

    def share_state(self, vec) -> None:
        """Keep the state in ``vec`` from now on (a block of the DC bus's state vector, which the
        bus's law steps in place): the present state is copied into it once."""
        vec[:] = self.S
        self.S = vec
        self.state = _kernel.STATE.view(vec)

    # ------------------------------------------------------------- state (views of S)
    _soc = _state_value(_ST.soc_pct, "SOC [%]")
    _temp = _state_value(_ST.temperature_C, "temperature [°C]")
    current_A = _state_value(_ST.current_A, "the last step's current [A] (> 0 discharging)")
    energy_chemical_J = _state_value(_ST.energy_chemical_J, "∫E_b·I dt since the start [J]")
    energy_terminal_J = _state_value(_ST.energy_terminal_J, "∫U·I dt since the start [J]")
    loss_J = _state_value(_ST.loss_J, "∫I²·R_b dt since the start [J]")
    charge_C = _state_value(_ST.charge_C, "∫I dt since the start [C]")
    charge_limit_kW = _state_override(_ST.charge_limit_kW, "charge")
    discharge_limit_kW = _state_override(_ST.discharge_limit_kW, "discharge")

    @property
    def soc_pct(self) -> float:
        return self._soc

    @property
    def temperature_C(self) -> float:
        return self._temp

    @temperature_C.setter
    def temperature_C(self, value: float):
        self._temp = _number(value, "temperature_C", lo=-60.0, hi=100.0)

    @property
    def voltage_V(self) -> float:
        """Present terminal voltage [V]: E_b(SOC, T) − I·R_b with the last step's current."""
        e, r = self._e_r(self._soc, self._temp)
        return e - self.current_A * r

    # ------------------------------------------------------------- tables
    def _args(self, soc_pct, temperature_C):
        s = self._soc if soc_pct is None else _number(soc_pct, "soc_pct", lo=0.0, hi=100.0)
        t = self._temp if temperature_C is None else _number(temperature_C, "temperature_C")
        return s, t

    def _e_r(self, s: float, t: float) -> tuple[float, float]:
        """(E_b, R_b) at (SOC, T); the last lookup is cached (the ECU asks several times per sample)."""
        key = (s, t)
        if key != getattr(self, "_er_key", None):
            k = getattr(self, "_k_point", None)
            if k is not None:               # compiled: E_b, R_b and both map limits in one call
                e, r, c, d = _kernel.point(float(s), float(t), *k)
                self._er_key, self._er_val = key, (e, r)
                self._lim_key, self._lim_val = key, (c, d)
                return self._er_val
            e = self.series_cells * bilinear(self._temp_axis, self._soc_axis, self._ocv, t, s)
            r = self.series_cells * 1e-3 * bilinear(self._temp_axis, self._soc_axis, self._res, t, s) \
                + self.connection_resistance_ohm
            self._er_key, self._er_val = key, (e, r)
        return self._er_val

    def ocv_V(self, soc_pct: float | None = None, temperature_C: float | None = None) -> float:
        """Pack open-circuit voltage E_b [V] (present SOC/T unless given)."""
        return self._e_r(*self._args(soc_pct, temperature_C))[0]

    def resistance_ohm(self, soc_pct: float | None = None, temperature_C: float | None = None) -> float:
        """Pack internal resistance R_b [Ω] (present SOC/T unless given)."""
        return self._e_r(*self._args(soc_pct, temperature_C))[1]

    # ------------------------------------------------------------- limits
    def _derating(self, s, t):
        """(charge, discharge) current-limit factors from the temperature and SOC tables."""
        return (linear(*self._derate_T_chg, t) * linear(*self._derate_S_chg, s),
                linear(*self._derate_T_dis, t) * linear(*self._derate_S_dis, s))

    def current_limits_A(self, soc_pct=None, temperature_C=None):
        """(charge, discharge) current limits [A] after temperature and SOC derating."""
        fc, fd = self._derating(*self._args(soc_pct, temperature_C))
        return self.I_charge_ref_A * fc, self.I_discharge_ref_A * fd

    def map_power_limits_W(self, soc_pct=None, temperature_C=None):
        """(charge_max_W, discharge_max_W) from the map (ignores overrides); the last lookup is
        cached (asked twice per ECU sample at the same SOC/T)."""
        s, t = self._args(soc_pct, temperature_C)
        key = (s, t)
        if key != getattr(self, "_lim_key", None) and getattr(self, "_k_point", None) is not None:
            self._e_r(s, t)                 # the compiled point fills both caches
        if key != getattr(self, "_lim_key", None):
            self._lim_key, self._lim_val = key, self._map_power_limits_W(s, t)
        return self._lim_val

    def _map_power_limits_W(self, s, t):
        E, R = self.ocv_V(s, t), self.resistance_ohm(s, t)
        i_c, i_d = self.current_limits_A(s, t)
        return float(charge_limit_W(E, R, self.U_max_V, i_c)), float(discharge_limit_W(E, R, self.U_min_V, i_d))

    def power_limits_W(self):
        """(charge_max_W, discharge_max_W), positive magnitudes, at the present SOC/T;
        a constructor override replaces the corresponding map value within the pack's voltage
        bounds (``bodies.battery_kernel.held_limits_W``)."""
        key = (self._soc, self._temp)
        if key != getattr(self, "_lim_key", None) and getattr(self, "_k_point", None) is not None:
            self._e_r(*key)                 # the compiled point fills both caches
        if key == getattr(self, "_lim_key", None):              # the cache of map_power_limits_W
            c, d = self._lim_val
        else:
            c, d = self.map_power_limits_W()
        if self.charge_limit_kW is None and self.discharge_limit_kW is None:
            return c, d
        E, R = self._e_r(*key)
        nan = math.nan
        return _held_limits_W(c, d, nan if self.charge_limit_kW is None else float(self.charge_limit_kW),
                              nan if self.discharge_limit_kW is None else float(self.discharge_limit_kW),
                              E, R, self.U_max_V, self.U_min_V)

    def _solve_reference_currents(self, lim: dict):
        """Reference current limits such that the map meets the anchor exactly."""
        t0 = _number(_get(lim, "reference_temperature_C", "limits."), "limits.reference_temperature_C")
        s0 = _number(_get(lim, "reference_soc_pct", "limits."), "limits.reference_soc_pct", lo=0.0, hi=100.0)
        pc = 1e3 * _number(_get(lim, "reference_charge_kW", "limits."), "limits.reference_charge_kW", positive=True)
        pd = 1e3 * _number(_get(lim, "reference_discharge_kW", "limits."), "limits.reference_discharge_kW",
                           positive=True)
        E, R = self.ocv_V(s0, t0), self.resistance_ohm(s0, t0)
        fc, fd = self._derating(s0, t0)
        if fc <= 0.0 or fd <= 0.0:
            raise ValueError("battery: the derating tables must be > 0 at the reference point")
        i_c = current_for_charge_power_A(pc, E, R)
        try:
            i_d = terminal_current_A(pd, E, R)
        except ValueError:
            raise ValueError("battery: field 'limits.reference_discharge_kW' exceeds what the pack can deliver") from None
        # The anchor must be set by the current limit, not by a voltage bound.
        if E - i_d * R < self.U_min_V:
            raise ValueError("battery: field 'limits.reference_discharge_kW' would need U < U_min at the reference point")
        if E + i_c * R > self.U_max_V:
            raise ValueError("battery: field 'limits.reference_charge_kW' would need U > U_max at the reference point")
        self.I_charge_ref_A = i_c / fc
        self.I_discharge_ref_A = i_d / fd

    # ------------------------------------------------------------- electrics
    def max_power_W(self) -> float:
        """Most the pack can physically deliver now, E_b²/(4·R_b) [W] (at U = E_b/2)."""
        E, R = self.ocv_V(), self.resistance_ohm()
        return E * E / (4.0 * R)

    def terminal(self, P_W: float):
        """(U_V, I_A) at the terminals for power P_W drawn (> 0 discharging) at present SOC/T."""
        P = float(P_W)
        if not math.isfinite(P):
            raise ValueError(f"battery: P_W must be finite, got {P_W!r}")
        E, R = self.ocv_V(), self.resistance_ohm()
        i = terminal_current_A(P, E, R)
        return E - i * R, i

    def step(self, P_W: float, dt_s: float):
        """Hold terminal power P_W for dt_s: integrate SOC and the energy accumulators.

        E_b, R_b and I are evaluated at the state at the start of the step, so
        per step chemical = terminal + loss exactly. Returns (U_V, I_A).
        """
        err, soc_new, i, u, d_chem, d_term, d_loss, d_q = self._step_law(P_W, dt_s)
        self.energy_chemical_J += d_chem
        self.energy_terminal_J += d_term
        self.loss_J += d_loss
        self.charge_C += d_q
        self._soc = soc_new
        self.current_A = i
        return u, i

    def check_step(self, P_W: float, dt_s: float) -> None:
        """The ValueError :meth:`step` raises for holding P_W over dt_s, if any (nothing changes)."""
        self._step_law(P_W, dt_s)

    def _step_law(self, P_W: float, dt_s: float):
        """bodies.battery_kernel.step at the present state, its refusals as ValueErrors."""
        dt = float(dt_s)
        if not math.isfinite(dt) or dt < 0.0:
            raise ValueError(f"battery: dt_s must be finite and >= 0, got {dt_s!r}")
        P = float(P_W)
        if not math.isfinite(P):
            raise ValueError(f"battery: P_W must be finite, got {P_W!r}")
        E, R = self._e_r(self._soc, self._temp)
        err, soc_new, i, u, d_chem, d_term, d_loss, d_q = _kernel.step(self._soc, E, R, P, dt, self.capacity_Ah)
        if err == _kernel.STEP_BEYOND_MAX_POWER:
            raise ValueError(_beyond_max_power(P, E, R))
        if err == _kernel.STEP_SOC_OUT:
            raise ValueError(f"battery: soc_pct would leave [0, 100] (-> {soc_new:.4f} %)")
        return err, soc_new, i, u, d_chem, d_term, d_loss, d_q
