"""Scenarios: TOML files of dotted keys, validated against one schema.

A scenario is data: what is driven (operating point, control settings,
engine and battery state) and how it is solved. The schema below is the
public interface of scripts and studies; every key has a default, a type,
a range and a unit. ``[data.<component>]`` tables override numbers of the
component data files in ``scenarios/data`` (same names, same types).
"""
from __future__ import annotations

import hashlib
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bodies import datafile

from . import ecu_map
from .errors import ScenarioError

class _Optional:
    """The default of a key that may be absent ("none"); compared by identity, and pickled as this
    module's OPTIONAL, so a Scenario sent to a worker process keeps its absent keys."""
    __reduce__ = __repr__ = lambda self: "OPTIONAL"


OPTIONAL = _Optional()


@dataclass(frozen=True)
class Field:
    default: Any
    kind: type
    lo: float | None = None
    hi: float | None = None
    choices: tuple | None = None
    unit: str = ""
    doc: str = ""
    lo_open: bool = False


F = Field
SCHEMA: dict[str, Field] = {
    "engine.model": F("cylinder", str, choices=("mean", "cylinder"), doc="engine model fidelity"),
    "engine.coolant_temp_C": F(25.0, float, -40, 130, unit="°C"),
    "engine.ert_ratio": F(1.0, float, 0.0, 3.0, doc="scale of the engine ripple torque"),
    "engine.initial_crank_angle_deg": F(95.0, float, 0.0, 720.0, unit="deg",
                                        doc="cylinder 1's crank position at rest from BDC at the start of its compression "
                                            "stroke, over the 4-stroke cycle (0-180 compression ... 540-720 intake)"),
    "engine.manifold_pressure_kPa": F(101.0, float, 10.0, 250.0, unit="kPa"),
    "engine.ivc_deg": F(50.0, float, 0.0, 180.0, unit="deg", doc="intake valve closing after BDC"),
    "engine.ecvt_torque_Nm": F(40.0, float, 0.0, 145.0, unit="N·m",
                               doc="engine torque demanded after ignition"),
    "control.compensation": F(False, bool, doc="torque-compensation control instead of the map"),
    "control.scurve_a": F(100.0, float, 0.0, 1e4, unit="1/s", lo_open=True),
    "control.scurve_b": F(400.0, float, 0.0, 1e4, unit="rad/s²", lo_open=True),
    "control.scurve_c": F(0.193, float, 0.0, 10.0, unit="s"),
    "control.torque_rate_limit_Nm_s": F(OPTIONAL, float, 0.0, 1e7, unit="N·m/s", lo_open=True,
                                        doc="motor torque change-rate limit (absent = none)"),
    "control.sample_time_s": F(1e-3, float, 0.0, 0.05, unit="s", lo_open=True),
    "control.release_time_s": F(0.1, float, 0.0, 10.0, unit="s", doc="start of the B1 release"),
    "control.ecvt_engine_speed_rpm": F(1200.0, float, 0.0, 6000.0, unit="rpm"),
    "control.ecvt_speed_gain_1_s": F(8.0, float, 0.0, 1000.0, unit="1/s"),
    "control.crank_speed_gain_1_s": F(10.0, float, 0.0, 200.0, unit="1/s",
                                      doc="speed feedback on the S-curve's target speed while cranking "
                                          "(anti-windup at MG1's envelope); 0: the S-curve open loop"),
    "control.active_damping_Nm_s_rad": F(0.0, float, 0.0, 1000.0, unit="N·m·s/rad",
                                         doc="anti-jerk damping: the ring demand eased by this gain times the "
                                             "drive shaft's twist rate (motor speeds against the wheel speed); "
                                             "0: the study's BC without it"),
    "control.ecvt_alpha_max_rad_s2": F(400.0, float, 0.0, 1e4, unit="rad/s²", lo_open=True),
    # first-order filter on the ECU's differentiated speeds (they feed the compensation
    # estimate): 0.3 ms, a ~500 Hz filter far above the ~20 Hz driveline content. Calibrated in
    # the 3rd fit, where it sat at this bound; frozen there in the 4th (docs/calibration.md): an
    # unfiltered difference makes the compensation commands jump at the B1 release, and Newton
    # then fails in ~1 % of a random sensitivity sample
    "control.derivative_filter_s": F(0.0003, float, 0.0, 1.0, unit="s"),
    "control.ring_priority": F(False, bool, doc="MG1 at its envelope: re-split MG2 so the ring torque is kept"),
    "control.map": F(OPTIONAL, str, doc="ECU map file: control settings by operating point, which replace "
                                        "these keys' values at the scenario's point (twin/ecu_map.py)"),
    "control.speed_filter_s": F(0.01, float, 0.0, 1.0, unit="s",
                                doc="low-pass of the crank speed used for the ignition decision"),
    "battery.temperature_C": F(30.0, float, -40.0, 70.0, unit="°C"),
    "battery.soc_pct": F(35.0, float, 0.0, 100.0, unit="%"),
    "battery.limit_rule": F("per_motor", str, choices=("per_motor", "net"),
                            doc="which power the limits hold: each motor's own (per_motor) or the net bus"),
    "battery.charge_limit_kW": F(OPTIONAL, float, 0.0, 500.0, unit="kW", lo_open=True),
    "battery.discharge_limit_kW": F(OPTIONAL, float, 0.0, 500.0, unit="kW", lo_open=True),
    # the ratio scales the current limit; a vanishing machine (< 5 %) leaves no envelope to solve
    "motors.mg1_torque_ratio": F(1.0, float, 0.05, 5.0),
    "motors.mg2_torque_ratio": F(1.0, float, 0.05, 5.0),
    "operating_point.name": F("C", str, choices=tuple("ABCDEFGHI"), doc="start condition point"),
    # EV drive with the engine at rest spins MG1 at i1·ω_ring: 150 km/h is ≈ 16,500 rpm, the top of
    # its rotor's range (beyond it the run diverges at once); ring_speed_rad_s = 500 is ≈ 138 km/h
    "operating_point.speed_km_h": F(OPTIONAL, float, 0.0, 150.0, unit="km/h",
                                    doc="overrides the point's vehicle speed"),
    "operating_point.ring_torque_Nm": F(OPTIONAL, float, -500.0, 500.0, unit="N·m",
                                        doc="overrides the point's ring demand torque"),
    "operating_point.ring_speed_rad_s": F(OPTIONAL, float, 0.0, 500.0, unit="rad/s",
                                          doc="overrides the point's speed, given as ring speed"),
    "vehicle.grade_deg": F(0.0, float, -30.0, 30.0, unit="deg"),
    "vehicle.dynamometer": F(False, bool, doc="bench test: a speed-holding dynamometer replaces the vehicle"),
    "solver.integrator": F("generalized_alpha", str,
                           choices=("generalized_alpha", "trapezoidal", "rk44")),
    # below 1e-5 s nothing changes but the cost (the tune reference is RK44 at 1e-5 s). 5e-4 s
    # qualifies in `hevtwin tune` for both engine models (issue 10: crank-angle j_max 0.20 %,
    # jerk trace 0.71 %, omega_e 0.31 %; mean 0.07 / 0.40 / 0.01 %; t_start exact)
    "solver.step_s": F(5e-4, float, 1e-5, 1e-2, unit="s"),
    "solver.spectral_radius": F(0.8, float, 0.0, 1.0, doc="generalized-alpha rho_inf"),
    "solver.fuse_meshes": F(True, bool, doc="the 12 mesh spring-dampers as one GenericODE2 (false: 12 items)"),
    "solver.newton_relative_tolerance": F(1e-6, float, 0.0, 1e-2, lo_open=True,
                                          doc="implicit solvers' Newton tolerance (relative residual)"),
    # modified Newton keeps its Jacobian while each iteration cuts the residual by at least this
    # factor and renews it otherwise (Exudyn's newton.modifiedNewtonContractivity; Exudyn's own
    # default 0.5 keeps the Jacobian of t = 0, B1 locked, for the whole run: ~4.6 iterations per step
    # and a Newton solve that stops short of the converged solution at the TDS stick-slip)
    "solver.newton_contractivity": F(0.1, float, 0.0, 1.0, lo_open=True,
                                     doc="modified Newton: renew the Jacobian when an iteration cuts "
                                         "the residual by less than this factor"),
    "solver.newton_jacobian_every_step": F(False, bool,
                                           doc="renew the Newton Jacobian at every step (the tune "
                                               "reference's tight solve; slower)"),
    # Exudyn's default of 25 is too few at a hard B1 release (7 of the 1,576 sensitivity runs at
    # the 4th fit; 60 were not always enough); a step that needs more is cut by Exudyn, which the
    # fixed-step model refuses (SimulationError). More allowed iterations cost nothing elsewhere.
    "solver.newton_max_iterations": F(200.0, float, 1.0, 1000.0,
                                      doc="implicit solvers' Newton iterations allowed per step"),
    "solver.newton_modified": F(True, bool,
                                doc="modified Newton (the Jacobian kept while it converges); false: a fresh "
                                    "Jacobian at every iteration (slower, more robust)"),
    # a step whose Newton solve fails stops the run (the fixed-step model cannot follow Exudyn's
    # step cut); with retry the start is run again with full Newton, then with half the step,
    # and the result records which setting it needed (metrics.solver_retry)
    "solver.retry": F(True, bool, doc="rerun a start whose Newton solve failed with full Newton, then "
                                      "with half the step"),
    "solver.engine_coupling": F("implicit", str, choices=("implicit", "explicit"),
                                doc="crank-angle engine torque: linearised in the crank's motion within the "
                                    "step (implicit) or its predicted end value held (explicit); mean engine: "
                                    "its torque evaluated by the solver at every Newton iterate (implicit) or "
                                    "set per step from the speed at the step's start (explicit)"),
    "solver.engine_substep_deg": F(1.0, float, 0.0, 10.0, unit="deg",
                                   doc="crank-angle engine: gas states advanced in sub-steps of at most this "
                                       "crank angle per solver step (0: one step per solver step)"),
    # at least one step of the coarsest solver.step_s (a shorter run has no step to take)
    "simulation.end_time_s": F(3.0, float, 0.01, 100.0, unit="s",
                               doc="hard cap of the simulated time"),
    "simulation.after_ignition_s": F(0.5, float, 0.0, 100.0, unit="s",
                                     doc="simulated time kept after ignition"),
    "output.sample_time_s": F(5e-4, float, 0.0, 0.1, unit="s", lo_open=True),
    # below 1 Hz the filter removes the driveline's first modes (a few Hz) the jerk is about, and the
    # zero-phase filter's start-up solve becomes singular
    "metrics.jerk_filter_Hz": F(30.0, float, 1.0, 1000.0, unit="Hz"),
    "metrics.window_after_ignition_s": F(0.3, float, 0.0, 100.0, unit="s"),
}

# data-file values whose names end like this are physical magnitudes that must be > 0
_POSITIVE_SUFFIXES = ("_kgm2", "_kg", "_m", "_mm", "_m2", "_m3", "_s", "_N_m", "_Nm_rad",
                      "_Nm_s_rad", "_W", "_kg_m3", "_m_s2")


def _check_value(key: str, value: Any, f: Field) -> Any:
    if f.kind is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{key}: expected true or false, got {value!r}")
        return value
    if f.kind is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{key}: expected a string, got {value!r}")
        if f.choices and value not in f.choices:
            raise ScenarioError(f"{key}: {value!r} is not one of {', '.join(map(str, f.choices))}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{key}: expected a number{f' in {f.unit}' if f.unit else ''}, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ScenarioError(f"{key}: value must be finite, got {value}")
    below = value <= f.lo if f.lo_open else value < f.lo
    if (f.lo is not None and below) or (f.hi is not None and value > f.hi):
        lb = "(" if f.lo_open else "["
        raise ScenarioError(f"{key} = {value:g} is out of range {lb}{f.lo:g}, {f.hi:g}] {f.unit}".rstrip())
    return value


def _flatten(tree: dict, prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in tree.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _check_data_override(key: str, value: Any) -> Any:
    _, comp, *rest = key.split(".")
    try:
        ref: Any = datafile.load(comp)
    except FileNotFoundError:
        raise ScenarioError(f"{key}: no component data file '{comp}'") from None
    for part in rest:
        if not isinstance(ref, dict) or part not in ref:
            raise ScenarioError(f"{key}: unknown key in scenarios/data/{comp}.toml")
        ref = ref[part]
    if isinstance(ref, bool) or isinstance(value, bool):
        if type(ref) is not type(value):
            raise ScenarioError(f"{key}: expected {type(ref).__name__}, got {value!r}")
        return value
    if isinstance(ref, (int, float)):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(f"{key}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ScenarioError(f"{key}: value must be finite, got {value}")
        if rest[-1].endswith(_POSITIVE_SUFFIXES) and value <= 0:
            raise ScenarioError(f"{key} = {value:g} must be > 0")
        return type(ref)(value) if isinstance(ref, int) and float(value).is_integer() else value
    if type(ref) is not type(value):
        raise ScenarioError(f"{key}: expected {type(ref).__name__}, got {value!r}")
    return value


class Scenario:
    """A validated, fully resolved scenario (every schema key present)."""

    def __init__(self, values: dict[str, Any], source: str = "<dict>", overrides: dict[str, Any] | None = None):
        self.source = source
        self.values = values
        #: the keys set on top of the source file (--set, a study's values): for titles, not the hash
        self.overrides = dict(overrides or {})

    # --- construction ---
    @classmethod
    def from_dict(cls, tree: dict, source: str = "<dict>") -> "Scenario":
        from .calibrated import calibrated_values
        flat = _flatten(tree)
        values = {k: f.default for k, f in SCHEMA.items()}
        values.update({k: v for k, v in calibrated_values().items() if k in SCHEMA})
        for key, value in flat.items():
            values[key] = validate_key(key, value)
        return cls(ecu_map.apply(values, validate_key), source)

    @classmethod
    def from_file(cls, path: str | Path) -> "Scenario":
        path = Path(path)
        return cls.from_dict(read_toml(path, "scenario"), str(path))

    def with_overrides(self, overrides: dict[str, Any]) -> "Scenario":
        values = dict(self.values)
        for key, value in overrides.items():
            values[key] = validate_key(key, value)
        return Scenario(ecu_map.apply(values, validate_key), self.source,
                        {**self.overrides, **{k: values[k] for k in overrides}})

    def label(self) -> str:
        """What ran, in one line: ``baseline + operating_point.name=A, control.compensation=true``."""
        name = Path(self.source).stem if self.source and not self.source.startswith("<") else self.source
        if not self.overrides:
            return name
        return name + " + " + ", ".join(f"{k}={_toml_value_text(v)}" for k, v in self.overrides.items())

    # --- access ---
    def __getitem__(self, key: str) -> Any:
        v = self.values[key]
        return None if v is OPTIONAL else v

    def data_overrides(self, component: str) -> dict[str, Any]:
        pre = f"data.{component}."
        return {k[len(pre):]: v for k, v in self.values.items() if k.startswith(pre)}

    def component(self, name: str) -> dict:
        """The component data file with the calibrated values (scenarios/data/calibration.toml)
        and then this scenario's [data.<name>] overrides applied."""
        from .calibrated import calibrated_values
        data = datafile.load(name)
        pre = f"data.{name}."
        layers = {k[len(pre):]: v for k, v in calibrated_values().items() if k.startswith(pre)}
        layers.update(self.data_overrides(name))
        for dotted, value in layers.items():
            node = data
            *path, last = dotted.split(".")
            for p in path:
                node = node[p]
            node[last] = value
        return data

    def nominal(self, key: str) -> Any:
        """The value a run of this scenario uses for ``key``: a scenario key's value, or a data
        path's (data.<component>.<key>) after the calibration and this scenario's overrides."""
        if not key.startswith("data."):
            return self[key]
        _, comp, *path = key.split(".")
        node: Any = self.component(comp)
        for part in path:
            node = node[part]
        return node

    def explicit(self) -> dict[str, Any]:
        """Resolved values (engine-model defaults made concrete), with absent optional keys left out."""
        return {k: self[k] for k, v in self.values.items() if v is not OPTIONAL}

    def to_tree(self) -> dict:
        tree: dict = {}
        for key, value in sorted(self.explicit().items()):
            node = tree
            *path, last = key.split(".")
            for p in path:
                node = node.setdefault(p, {})
            node[last] = value
        return tree

    def to_toml(self) -> str:
        """Every key with defaults filled in, plus the calibrated data values the run used as
        explicit [data.*] overrides, so the file reruns exactly even after a recalibration."""
        from .calibrated import calibrated_values
        absent = sorted(k for k, v in self.values.items() if v is OPTIONAL)
        head = "# Fully resolved scenario (every key, defaults filled in).\n"
        if absent:
            head += "# Absent (none): " + ", ".join(absent) + "\n"
        calibrated = {k: v for k, v in calibrated_values().items() if k.startswith("data.") and k not in self.values}
        if calibrated:
            head += "# [data.*] values from scenarios/data/calibration.toml: " + ", ".join(sorted(calibrated)) + "\n"
        tree = self.to_tree()
        for key, value in calibrated.items():
            node = tree
            *path, last = key.split(".")
            for part in path:
                node = node.setdefault(part, {})
            node[last] = value
        return head + dumps_toml(tree)

    def hash(self) -> str:
        """Hash of the resolved scenario and the calibrated data values it runs with."""
        from .calibrated import calibrated_values
        blob = json.dumps({"scenario": self.explicit(), "calibration": calibrated_values(),
                           **({"ecu_map": ecu_map.digest(self["control.map"])} if self["control.map"] else {})},
                          sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


def validate_key(key: str, value: Any) -> Any:
    if key.startswith("data."):
        if key.count(".") < 2:
            raise ScenarioError(f"{key}: data overrides are data.<component>.<key>")
        return _check_data_override(key, value)
    if key not in SCHEMA:
        section = key.split(".")[0]
        near = [k for k in SCHEMA if k.startswith(section + ".")]
        hint = f" (keys of [{section}]: {', '.join(k.split('.', 1)[1] for k in near)})" if near else ""
        raise ScenarioError(f"unknown key '{key}'{hint}")
    if isinstance(value, str) and value.lower() == "none" and SCHEMA[key].default is OPTIONAL:
        return OPTIONAL
    return _check_value(key, value, SCHEMA[key])


def _toml_value_text(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def read_toml(path: str | Path, what: str = "scenario") -> dict:
    """The TOML tree of a scenario or spec file; a one-line ScenarioError when it is missing, a
    folder, unreadable, not UTF-8 text, or not valid TOML."""
    path = Path(path)
    if path.is_dir():
        raise ScenarioError(f"{what} file {path}: is a folder, not a TOML file")
    if not path.is_file():
        raise ScenarioError(f"{what} file not found: {path}")
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ScenarioError(f"{what} file {path}: cannot read it ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{what} file {path}: not a text file (byte {exc.start} is not UTF-8)") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML ({' '.join(str(exc).split())})") from None


def parse_override(text: str) -> tuple[str, Any]:
    """'key=value' with value read as a TOML value (bare words are strings)."""
    if "=" not in text:
        raise ScenarioError(f"--set expects key=value, got {text!r}")
    key, raw = (s.strip() for s in text.split("=", 1))
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (int,)):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def dumps_toml(tree: dict, prefix: str = "") -> str:
    """Minimal TOML writer for nested tables of scalars and lists."""
    lines, subs = [], []
    for k, v in tree.items():
        (subs if isinstance(v, dict) else lines).append((k, v))
    out = ""
    if lines:
        if prefix:
            out += f"\n[{prefix}]\n"
        out += "".join(f"{k} = {_fmt(v)}\n" for k, v in lines)
    for k, v in subs:
        out += dumps_toml(v, f"{prefix}.{k}" if prefix else k)
    return out
