"""The FMU's slave class (pythonfmu): one ``twin.simulate.Simulation`` advanced per ``do_step``.

The FMU carries the resolved scenario as ``resources/scenario.toml``; its parameters start at
that scenario's values and override its keys when changed before initialisation. The
Simulation is built once, at fmi2ExitInitializationMode, with ``auto_start=False``: the car
drives electrically until the ``engine_start_request`` input turns true, then the built-in
start sequence runs from that communication point. Each ``do_step`` solves the Exudyn steps of
one communication step (a whole multiple of ``solver.step_s``) on the same assembled system.

Run length: the parameter ``simulation.end_time_s`` (pythonfmu does not pass the importer's stop
time on); ``simulation.after_ignition_s`` is raised to it, so the run does not end by itself after
the start. A do_step beyond it is refused.

Jerk output (causal, real-time): the backward difference of the vehicle acceleration at the
communication rate, through a first-order low-pass at ``metrics.jerk_filter_Hz``
(tau = 1/(2 pi f_c), discretised exactly: j += (1 - exp(-dt/tau)) (dj - j)). It lags the
offline zero-phase jerk of ``hevtwin run`` (``metrics.jerk``) by about tau.

Bad calls and bad values (docs/fmu.md#inputs-statuses-and-messages): a value out of its range, a
late parameter, a bad ``do_step`` are refused with one log line at Error status naming what was
wrong, and the instance carries on where it was. Only a model failure in a step (divergence, a
component refusing its inputs) leaves it failed, until a setFMUstate. No Python exception ever
reaches pythonfmu's wrapper (native.py says why).

The importer needs Python with hevtwin (and pythonfmu) importable: this module is imported from
the installed package by the FMU's script.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

from twin.errors import HevtwinError, ScenarioError
from twin.operating_point import condition_point
from twin.scenario import SCHEMA, Scenario, validate_key

from . import native
from .native import hold_module_dict  # noqa: F401  (the FMU's script imports it from here)

SCENARIO_RESOURCE = "scenario.toml"
DESCRIPTION = ("hevtwin: engine start (EV -> ECVT) of a compound power-split hybrid, Exudyn multibody "
               "model, FMI 2.0 co-simulation. Needs the importing process to run Python with hevtwin "
               "installed (pip install 'hevtwin[fmu]'); the resolved scenario is resources/scenario.toml.")

#: scenario keys exposed as parameters (fixed at instantiation)
PARAMETER_KEYS = (
    "operating_point.name", "operating_point.speed_km_h", "operating_point.ring_torque_Nm",
    "vehicle.grade_deg",
    "engine.model", "engine.coolant_temp_C", "engine.ert_ratio", "engine.initial_crank_angle_deg",
    "engine.manifold_pressure_kPa", "engine.ivc_deg", "engine.ecvt_torque_Nm",
    "control.scurve_a", "control.scurve_b", "control.scurve_c", "control.compensation",
    "control.ring_priority", "control.torque_rate_limit_Nm_s", "control.ecvt_engine_speed_rpm",
    "control.active_damping_Nm_s_rad",
    "battery.soc_pct", "battery.temperature_C", "battery.limit_rule",
    "battery.charge_limit_kW", "battery.discharge_limit_kW",
    "motors.mg1_torque_ratio", "motors.mg2_torque_ratio",
    "solver.step_s", "solver.integrator", "simulation.end_time_s", "metrics.jerk_filter_Hz",
)
#: optional keys with no natural value: 0 means absent (the battery map, no rate limit)
ZERO_IS_ABSENT = ("battery.charge_limit_kW", "battery.discharge_limit_kW", "control.torque_rate_limit_Nm_s")
#: optional operating-point keys: start at the point's resolved value, override when changed
RESOLVED_START = ("operating_point.speed_km_h", "operating_point.ring_torque_Nm")
#: real inputs -> the schema key whose range they keep (a limit of 0 also: the parameter or the map)
INPUT_RANGE = {"ring_demand": "operating_point.ring_torque_Nm",
               "charge_limit": "battery.charge_limit_kW", "discharge_limit": "battery.discharge_limit_kW"}

#: outputs: name -> (unit, description, key of Simulation.outputs() or a callable of it)
OUTPUTS = {
    "w_engine": ("rad/s", "engine (crankshaft) speed", "w_engine_rad_s"),
    "w_mg1": ("rad/s", "MG1 speed", "w_mg1_rad_s"),
    "w_mg2": ("rad/s", "MG2 speed", "w_mg2_rad_s"),
    "w_ring": ("rad/s", "ring gear speed", "w_ring_rad_s"),
    "v_vehicle": ("m/s", "vehicle speed", "v_vehicle_m_s"),
    "T_engine": ("N.m", "engine torque on the crankshaft", "T_engine_Nm"),
    "T_mg1": ("N.m", "MG1 torque (actual)", "T_mg1_Nm"),
    "T_mg2": ("N.m", "MG2 torque (actual)", "T_mg2_Nm"),
    "a_vehicle": ("m/s2", "vehicle acceleration", "a_vehicle_m_s2"),
    "P_battery": ("W", "battery (DC bus) power, > 0 discharging, last ECU sample", "P_bus_W"),
    "soc": ("%", "battery state of charge", "soc_pct"),
    "u_dc": ("V", "DC bus voltage", "u_dc_V"),
}
UNIT = {"°C": "degC", "N·m": "N.m", "rad/s²": "rad/s2", "N·m/s": "N.m/s"}


def fmi_unit(unit: str) -> str:
    return UNIT.get(unit, unit)


def input_range(name: str) -> tuple[float, float, str]:
    f = SCHEMA[INPUT_RANGE[name]]
    return f.lo, f.hi, f.unit


def one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def _text(v) -> str:
    return f"{v:g}" if isinstance(v, float) else repr(v)


class UnitReal(Real):
    """pythonfmu's Real with a ``unit`` attribute (pythonfmu 0.7 has none)."""

    def __init__(self, name: str, unit: str = "", **kwargs):
        super().__init__(name, **kwargs)
        self.unit = unit

    def to_xml(self) -> Element:
        node = super().to_xml()
        if self.unit:
            node.find("Real").set("unit", self.unit)
        return node


class Fmi2Types:
    """The FMI 2.0 variable kinds and statuses (pythonfmu) the slave works with."""
    IN, OUT, PARAM = Fmi2Causality.input, Fmi2Causality.output, Fmi2Causality.parameter
    DISCRETE, FIXED = Fmi2Variability.discrete, Fmi2Variability.fixed
    OK, DISCARD, ERROR = Fmi2Status.ok, Fmi2Status.discard, Fmi2Status.error
    DefaultExperiment = DefaultExperiment
    #: the calls pythonfmu 0.7's wrapper makes -> what each returns if it fails (native.guard)
    GETTERS = {"get_real": math.nan, "get_integer": 0, "get_boolean": False, "get_string": ""}
    SETTERS = ("set_real", "set_integer", "set_boolean", "set_string")

    @staticmethod
    def real(name, unit="", **kw):
        return UnitReal(name, unit=unit, **kw)

    boolean, integer, string = staticmethod(Boolean), staticmethod(Integer), staticmethod(String)

    @staticmethod
    def step_result(status):
        """do_step's answer: pythonfmu 0.7 takes a bool (False is fmi2Discard, whatever the status)."""
        return status == Fmi2Status.ok


class HevTwinCore:
    """hevtwin as a co-simulation slave, whatever the FMI version: the parameters, inputs and
    outputs (registered with ``self.T``'s variable kinds), the run and its state. Mixed into the
    FMI 2.0 slave below and the FMI 3.0 one (slave3.py)."""

    author = "hevtwin"
    description = DESCRIPTION
    T: type                     # the FMI version's variable kinds (Fmi2Types, slave3.Fmi3Types)

    def __init__(self, **kwargs):
        native.keep_thread_state()
        super().__init__(**kwargs)
        self.modelName = "HevTwin"
        resources = Path(kwargs.get("resources") or ".")
        native.release_at_exit(resources)
        self.base = Scenario.from_file(resources / SCENARIO_RESOURCE)
        self.sim = None
        self.initialised = False
        self.failed: str | None = None
        self.t_offset = 0.0
        self.y: dict = {}
        self.jerk = 0.0
        self._a_prev: float | None = None
        self.stage = 0
        self.default_experiment = self.T.DefaultExperiment(
            start_time=0.0, stop_time=self.base["simulation.end_time_s"],
            step_size=self.base["output.sample_time_s"])
        self.params = self._start_parameters()
        self.params_start = dict(self.params)
        for key in PARAMETER_KEYS:
            self._register_parameter(key)
        v0, ring0 = condition_point(self.base)
        self.inputs = {"ring_demand": ring0, "engine_start_request": False,
                       "charge_limit": 0.0, "discharge_limit": 0.0}
        self._applied = dict(self.inputs)
        T = self.T
        lo, hi, _ = input_range("ring_demand")
        self._register_input(T.real("ring_demand", unit="N.m", start=ring0, causality=T.IN, description=(
            f"ring drive torque demand (> 0 drives), from the next ECU sample; {lo:g} to {hi:g} N.m")))
        self._register_input(T.boolean("engine_start_request", start=False, causality=T.IN, variability=T.DISCRETE,
                                       description="true: start the engine (the built-in sequence runs from then)"))
        for side in ("charge", "discharge"):
            lo, hi, _ = input_range(f"{side}_limit")
            self._register_input(T.real(f"{side}_limit", unit="kW", start=0.0, causality=T.IN, description=(
                f"battery {side} power limit, up to {hi:g} kW (0: the parameter / battery map)")))
        for name, (unit, doc, key) in OUTPUTS.items():
            self._register_output(T.real(name, unit=unit, description=doc, causality=T.OUT), key)
        self._register_output(T.real("jerk", unit="m/s3", causality=T.OUT, description=(
            "causal jerk estimate: backward difference of a_vehicle at the communication step, "
            "first-order low-pass at metrics.jerk_filter_Hz")), lambda: self.jerk)
        self._register_output(T.integer("stage", causality=T.OUT, variability=T.DISCRETE,
                                        description="1 EV, 2 B1 release, 3 cranking, 4 ECVT"),
                              lambda: self.stage)

    # --- interface set-up ------------------------------------------------------------------------
    def _start_parameters(self) -> dict:
        v_m_s, ring = condition_point(self.base)
        out = {}
        for key in PARAMETER_KEYS:
            v = self.base[key]
            if key == "operating_point.speed_km_h":
                v = v_m_s * 3.6 if v is None else v
            elif key == "operating_point.ring_torque_Nm":
                v = ring if v is None else v
            elif v is None and key in ZERO_IS_ABSENT:
                v = 0.0
            out[key] = v
        return out

    def _register_parameter(self, key: str) -> None:
        f = SCHEMA[key]
        doc = f.doc
        if key in ZERO_IS_ABSENT:
            doc = f"{doc} (0: absent)".strip()
        T = self.T
        kw = dict(causality=T.PARAM, variability=T.FIXED,
                  description=doc or None, getter=lambda: self.params[key], setter=lambda v: self._set_param(key, v))
        if f.kind is float:
            var = T.real(key, unit=fmi_unit(f.unit), **kw)
        elif f.kind is bool:
            var = T.boolean(key, **kw)
        else:
            var = T.string(key, **kw)
        self.register_variable(var, nested=False)

    def _set_param(self, key: str, value) -> None:
        """A parameter, checked against the schema now; a bad or late one is refused (Error line)."""
        keeps = f"{key} keeps {_text(self.params[key])}"
        if self.initialised:
            return self._error(f"{key} = {_text(value)} refused: a parameter is fixed after initialisation "
                               f"(set it before ExitInitializationMode); {keeps}")
        try:
            validate_key(key, "none" if key in ZERO_IS_ABSENT and value == 0 else value)
        except ScenarioError as exc:
            return self._error(f"{one_line(exc)}: refused, {keeps}")
        self.params[key] = value

    def _register_input(self, var) -> None:
        name = var.name
        var.getter = lambda: self.inputs[name]
        var.setter = lambda v: self._set_input(name, v)
        self.register_variable(var, nested=False)

    def _set_input(self, name: str, value) -> None:
        """An input, checked against its range; a bad one is refused (Error line), the old one kept."""
        if name in INPUT_RANGE:
            lo, hi, unit = input_range(name)
            if not (isinstance(value, (int, float)) and lo <= value <= hi):      # NaN fails too
                return self._error(f"{name} = {_text(value)} refused: not within [{lo:g}, {hi:g}] {unit}; "
                                   f"it keeps {_text(self.inputs[name])}")
        self.inputs[name] = value

    def _register_output(self, var, key) -> None:
        var.getter = key if callable(key) else (lambda: float(self.y.get(key, 0.0)))
        self.register_variable(var, nested=False)

    # --- FMI calls -------------------------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self.t_offset = float(start_time or 0.0)

    def exit_initialization_mode(self):
        """Build the run. A failure here (a combination of parameters the scenario refuses) can
        only be logged - pythonfmu's wrapper returns OK or Fatal from this call - so it leaves the
        instance failed, and every do_step says why."""
        self.initialised = True
        try:
            self._build()
        except Exception as exc:        # noqa: BLE001 - nothing may reach the wrapper (native.py)
            kind = "" if isinstance(exc, HevtwinError) else f"internal error: {type(exc).__name__}: "
            self.failed = f"the FMU did not initialise: {kind}{one_line(exc)}"
            self._error(self.failed)

    def _build(self) -> None:
        from twin.simulate import Simulation
        overrides = {}
        for key, value in self.params.items():
            if value == self.params_start[key] and (key in RESOLVED_START or key in ZERO_IS_ABSENT
                                                    or value == self.base[key]):
                continue
            if key in ZERO_IS_ABSENT and value == 0:
                value = "none"
            overrides[key] = value
        sc = self.base.with_overrides(overrides)
        sc = sc.with_overrides({"simulation.after_ignition_s": sc["simulation.end_time_s"]})
        self.sc = sc
        self.tau = 1.0 / (2.0 * math.pi * sc["metrics.jerk_filter_Hz"])
        self.sim = Simulation(sc, auto_start=False)
        self.sim.initialize()
        self.sim.start_solver()        # so the t = 0 outputs hold the initial acceleration
        v0, ring = condition_point(sc)
        self.inputs["ring_demand"] = self._applied["ring_demand"] = ring
        self._read()

    def do_step(self, current_time, step_size):
        return self.T.step_result(self._do_step(current_time, step_size))

    def _do_step(self, current_time: float, dt: float):
        """One communication step -> its status. A refused step changes nothing."""
        T = self.T
        if self.failed:
            return self._refuse(T.ERROR, f"doStep at t = {current_time:g} s refused: {self.failed}")
        refused = self._check_step(current_time, dt)
        if refused:
            return self._refuse(*refused)
        sim = self.sim
        try:
            self._apply_inputs()
            sim.advance_to(sim.time_s + round(dt / sim.h) * sim.h)
            self._read(dt)
            return T.OK
        except Exception as exc:        # noqa: BLE001 - a model failure, or a bug: one line, not a crash
            kind = "" if isinstance(exc, HevtwinError) else f"internal error: {type(exc).__name__}: "
            self.failed = (f"the model failed in the step from t = {current_time:g} s: {kind}{one_line(exc)} "
                           "(a setFMUstate to an earlier state continues)")
        sim.close()
        return self._refuse(T.ERROR, self.failed)

    def _check_step(self, current_time: float, dt: float):
        """(status, message) when do_step(current_time, dt) cannot be taken, else None."""
        T, sim = self.T, self.sim
        if sim is None:
            return T.ERROR, "doStep before ExitInitializationMode"
        if not (math.isfinite(current_time) and math.isfinite(dt)):
            return T.ERROR, f"doStep(t = {current_time:g} s, step {dt:g} s): not a finite number"
        if dt < 0:
            return T.ERROR, f"communication step {dt:g} s is negative"
        if dt == 0:
            return T.ERROR, "communication step is zero (it must be a whole multiple of solver.step_s)"
        h, now = sim.h, self.t_offset + sim.time_s
        if abs(current_time - now) > 0.5 * h:
            return T.ERROR, (f"doStep at t = {current_time:g} s, but the FMU is at t = {now:g} s "
                             "(the end of its last step)")
        n = dt / h
        if n < 1 - 1e-9 or abs(n - round(n)) > 1e-6 * n:
            return T.DISCARD, f"communication step {dt:g} s is not a whole multiple of solver.step_s = {h:g} s"
        if sim.time_s + round(n) * h > sim.end_cap + 0.5 * h:
            return T.DISCARD, (f"doStep to t = {current_time + dt:g} s is beyond the FMU's horizon, "
                               f"simulation.end_time_s = {self.t_offset + sim.end_cap:g} s")
        return None

    def _refuse(self, status, message: str):
        self.log(message, status)
        return status

    def _apply_inputs(self) -> None:
        sim, u, done = self.sim, self.inputs, self._applied
        if u["ring_demand"] != done["ring_demand"]:
            sim.set_ring_demand(u["ring_demand"])
        if u["engine_start_request"] and not done["engine_start_request"]:
            sim.request_engine_start()
        if (u["charge_limit"], u["discharge_limit"]) != (done["charge_limit"], done["discharge_limit"]):
            sc = self.sc
            sim.set_battery_limits(charge_kW=u["charge_limit"] or sc["battery.charge_limit_kW"],
                                   discharge_kW=u["discharge_limit"] or sc["battery.discharge_limit_kW"])
        self._applied = dict(u)

    def _read(self, dt: float | None = None) -> None:
        y = self.y = self.sim.outputs()
        self.stage = int(y["stage"])
        a = y["a_vehicle_m_s2"]
        if dt is not None and self._a_prev is not None:
            self.jerk += (1.0 - math.exp(-dt / self.tau)) * ((a - self._a_prev) / dt - self.jerk)
        self._a_prev = a

    # --- FMU state (fmi2GetFMUstate / SetFMUstate / serialisation): a checkpoint of the run -----
    def _get_fmu_state(self) -> dict:
        """The slave's state as JSON-able data: its inputs and filters, and the run's checkpoint
        (twin/checkpoint.py: the scenario, the inputs at their steps, the step reached)."""
        sim = self.sim
        return {"inputs": dict(self.inputs), "applied": dict(self._applied), "jerk": self.jerk,
                "a_prev": self._a_prev, "failed": self.failed, "params": dict(self.params),
                "checkpoint": (sim.checkpoint().to_bytes().decode()
                               if sim is not None and sim.initialized and not sim.finished else None)}

    def _set_fmu_state(self, state: dict) -> None:
        """Back to a state of _get_fmu_state: the run rebuilt and replayed to its step."""
        from twin.checkpoint import Checkpoint
        from twin.simulate import Simulation
        if "invalid" in state:
            return self._error(f"setFMUstate refused: {state['invalid']}")
        cp = state.get("checkpoint")
        if cp is not None:
            cp = Checkpoint.from_bytes(cp.encode())
            if self.sim is None or self.sim.sc.hash() != cp.scenario_hash:
                if self.sim is not None:
                    self.sim.close()
                self.sc = Scenario.from_dict(cp.scenario)
                self.tau = 1.0 / (2.0 * math.pi * self.sc["metrics.jerk_filter_Hz"])
                self.sim = Simulation(self.sc, auto_start=False)
            self.sim.restore(cp)
            self.y = self.sim.outputs()
            self.stage = int(self.y["stage"])
        self.inputs, self._applied = dict(state["inputs"]), dict(state["applied"])
        self.jerk, self._a_prev, self.failed = state["jerk"], state["a_prev"], state["failed"]
        self.params = dict(state["params"])

    @staticmethod
    @native.guard_static(lambda state: b'{"invalid": "the state could not be serialised"}')
    def _fmu_state_to_bytes(state: dict) -> bytes:
        return json.dumps(state).encode()

    @staticmethod
    @native.guard_static(lambda blob: {"invalid": "the serialised state is not one of this FMU's"})
    def _fmu_state_from_bytes(blob: bytes) -> dict:
        state = json.loads(bytes(blob).decode())
        if not isinstance(state, dict) or not {"inputs", "applied", "params"} <= set(state):
            raise ScenarioError("not a state of this FMU")
        return state

    def terminate(self):
        if self.sim is not None:
            self.sim.close()

    def _error(self, message: str) -> None:
        self.log(message, self.T.ERROR)


def guard_calls(cls):
    """Guard every method of ``cls`` that pythonfmu's wrapper calls (native.guard): a failure
    logs one Error line and answers harmlessly."""
    T = cls.T
    nothing = lambda self, *args: None                                                    # noqa: E731
    calls = {name: nothing for name in ("setup_experiment", "enter_initialization_mode",
                                         "exit_initialization_mode", "terminate") + T.SETTERS}
    calls.update({name: (lambda value: lambda self, vrs: [value] * len(vrs))(value)
                  for name, value in T.GETTERS.items()})
    calls["do_step"] = lambda self, *args: T.step_result(T.ERROR)
    calls["_get_fmu_state"] = lambda self: {"invalid": "getFMUstate failed"}
    calls["_set_fmu_state"] = nothing
    for name, default in calls.items():
        setattr(cls, name, native.guard(default)(getattr(cls, name)))
    return cls


@guard_calls
class HevTwinSlave(HevTwinCore, Fmi2Slave):
    """hevtwin as an FMI 2.0 co-simulation slave (subclassed, empty, in the FMU's script)."""

    T = Fmi2Types

    def to_xml(self, model_options=None):
        root = super().to_xml(model_options or {})
        units = sorted({v.unit for v in self.vars.values() if getattr(v, "unit", "")})
        node = Element("UnitDefinitions")
        for u in units:
            SubElement(node, "Unit", {"name": u})
        root.insert(list(root).index(root.find("CoSimulation")) + 1, node)
        outputs = root.find("ModelStructure/Outputs")
        if outputs is not None:        # outputs are calculated at initialisation (FMI 2.0 §2.2.8)
            initial = SubElement(root.find("ModelStructure"), "InitialUnknowns")
            for unknown in outputs:
                SubElement(initial, "Unknown", {"index": unknown.get("index")})
        return root
