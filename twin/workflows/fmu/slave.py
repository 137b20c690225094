"""The FMU's slave class (pythonfmu): one ``twin.simulate.Simulation`` advanced per ``do_step``.

The FMU carries the resolved scenario as ``resources/scenario.toml``; its parameters start at
that scenario's values and override its keys when changed before initialisation. The
Simulation is built once, at fmi2ExitInitializationMode, with ``auto_start=False``: the car
drives electrically until the ``engine_start_request`` input turns true, then the built-in
start sequence runs from that communication point. Each ``do_step`` solves the Exudyn steps of
one communication step (a whole multiple of ``solver.step_s``) on the same assembled system.

Run length: the parameter ``simulation.end_time_s`` (pythonfmu does not pass the importer's stop
time on); ``simulation.after_ignition_s`` is raised to it, so the run does not end by itself after
the start. A do_step beyond it fails.

Jerk output (causal, real-time): the backward difference of the vehicle acceleration at the
communication rate, through a first-order low-pass at ``metrics.jerk_filter_Hz``
(tau = 1/(2 pi f_c), discretised exactly: j += (1 - exp(-dt/tau)) (dj - j)). It lags the
offline zero-phase jerk of ``hevtwin run`` (``metrics.jerk``) by about tau.

Errors in the model (ScenarioError, SimulationError: divergence, a component refusing its
inputs; also a communication step that is not a whole multiple of ``solver.step_s``) make the
call fail with their one-line message in the FMU's log (status error), never a hang.

The importer needs Python with hevtwin (and pythonfmu) importable: this module is imported from
the installed package by the FMU's script.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

from twin.errors import HevtwinError, ScenarioError
from twin.operating_point import condition_point
from twin.scenario import SCHEMA, Scenario

SCENARIO_RESOURCE = "scenario.toml"
_HELD: list = []


def hold_module_dict(namespace: dict) -> None:
    """pythonfmu 0.7's findClass (the binary's instantiate) releases one reference to the script
    module's dict that it only borrowed, once per instantiation: without a spare reference the
    dict is freed at the first instance and the next instance in the same process fails ("module
    has no attribute 'HevTwin'") or worse. The script holds one at import, each instance one more
    for the next."""
    _HELD.append(namespace)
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
    """The FMI 2.0 variable kinds (pythonfmu) the slave registers its variables with."""
    IN, OUT, PARAM = Fmi2Causality.input, Fmi2Causality.output, Fmi2Causality.parameter
    DISCRETE, FIXED = Fmi2Variability.discrete, Fmi2Variability.fixed
    ERROR = Fmi2Status.error
    DefaultExperiment = DefaultExperiment

    @staticmethod
    def real(name, unit="", **kw):
        return UnitReal(name, unit=unit, **kw)

    boolean, integer, string = staticmethod(Boolean), staticmethod(Integer), staticmethod(String)


class HevTwinCore:
    """hevtwin as a co-simulation slave, whatever the FMI version: the parameters, inputs and
    outputs (registered with ``self.T``'s variable kinds), the run and its state. Mixed into the
    FMI 2.0 slave below and the FMI 3.0 one (slave3.py)."""

    author = "hevtwin"
    description = DESCRIPTION
    T: type                     # the FMI version's variable kinds (Fmi2Types, slave3.Fmi3Types)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.modelName = "HevTwin"
        resources = Path(kwargs.get("resources") or ".")
        self.base = Scenario.from_file(resources / SCENARIO_RESOURCE)
        self.sim = None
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
        self._register_input(T.real("ring_demand", unit="N.m", start=ring0, causality=T.IN,
                                      description="ring drive torque demand (> 0 drives), from the next ECU sample"))
        self._register_input(T.boolean("engine_start_request", start=False, causality=T.IN, variability=T.DISCRETE,
                                     description="true: start the engine (the built-in sequence runs from then)"))
        for side in ("charge", "discharge"):
            self._register_input(T.real(f"{side}_limit", unit="kW", start=0.0, causality=T.IN,
                                          description=f"battery {side} power limit (0: the parameter / battery map)"))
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
        if self.sim is not None:
            raise ScenarioError(f"{key}: a parameter, fixed after initialisation")
        self.params[key] = value

    def _register_input(self, var) -> None:
        name = var.name
        var.getter = lambda: self.inputs[name]
        var.setter = lambda v: self.inputs.__setitem__(name, v)
        self.register_variable(var, nested=False)

    def _register_output(self, var, key) -> None:
        var.getter = key if callable(key) else (lambda: float(self.y.get(key, 0.0)))
        self.register_variable(var, nested=False)

    # --- FMI calls -------------------------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self.t_offset = float(start_time or 0.0)

    def exit_initialization_mode(self):
        try:
            self._build()
        except HevtwinError as exc:
            self._error(str(exc))
            raise

    def _build(self) -> None:
        from twin.simulate import Simulation
        overrides = {}
        for key, value in self.params.items():
            if value == self.params_start[key] and (key in RESOLVED_START or key in ZERO_IS_ABSENT
                                                    or value == self.base[key]):
                continue
            if key in ZERO_IS_ABSENT and value == 0:
                value = None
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
        if self.failed:
            self._error(f"the model failed earlier: {self.failed}")
            return False
        try:
            self._step(current_time - self.t_offset, step_size)
            return True
        except HevtwinError as exc:
            self.failed = " ".join(str(exc).split())
        except Exception as exc:        # a bug: still a failed step with one line, not a crash
            self.failed = f"internal error: {type(exc).__name__}: {' '.join(str(exc).split())}"
        self._error(self.failed)
        if self.sim is not None:
            self.sim.close()
        return False

    def _step(self, t: float, dt: float) -> None:
        sim = self.sim
        if sim is None:
            raise ScenarioError("do_step before the FMU was initialised")
        h = sim.h
        n = dt / h
        if n < 1 - 1e-9 or abs(n - round(n)) > 1e-6 * n:
            raise ScenarioError(f"communication step {dt:g} s is not a whole multiple of solver.step_s = {h:g} s")
        if abs(t - sim.time_s) > 0.5 * h:
            raise ScenarioError(f"do_step at t = {t:g} s but the model is at {sim.time_s:g} s")
        self._apply_inputs()
        sim.advance_to(sim.time_s + round(n) * h)
        self._read(dt)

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

    def terminate(self):
        if self.sim is not None:
            self.sim.close()

    def _error(self, message: str) -> None:
        self.log(message, self.T.ERROR)


class HevTwinSlave(HevTwinCore, Fmi2Slave):
    """hevtwin as an FMI 2.0 co-simulation slave (subclassed, empty, in the FMU's script)."""

    T = Fmi2Types

    def __init__(self, **kwargs):
        hold_module_dict(vars(sys.modules[type(self).__module__]))     # for the next instance
        super().__init__(**kwargs)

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
