"""Scenarios: TOML files of dotted keys, validated against one schema.

A scenario is data: what is driven (operating point, control settings,
engine and battery state) and how it is solved. The schema below is the
public interface of scripts and studies; every key has a default, a type,
a range and a unit. ``[data.<component>]`` tables override numbers of the
component data files in ``scenarios/data`` (same names; their types, ranges and constraints
are twin/data_schema.py). The schema itself is twin/schema.py.
"""
from __future__ import annotations

import hashlib
import json
import math
import tomllib
from functools import lru_cache
from pathlib import Path
from typing import Any

from bodies import datafile

from . import data_schema, ecu_map
from .errors import ScenarioError
from .schema import OPTIONAL, SCHEMA, Field  # noqa: F401  (re-exported: the schema is the scenario's interface)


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


def data_field(key: str) -> data_schema.DataField:
    """The declared type and range of a data.<component>.<key> (twin/data_schema.py); a ScenarioError
    naming the key when there is none (no such component or key, or a whole table)."""
    _, comp, *rest = key.split(".")
    fields = data_schema.FIELDS.get(comp)
    if fields is None:
        raise ScenarioError(f"{key}: no component data file '{comp}'")
    path = ".".join(rest)
    if path not in fields:
        inner = [k[len(path) + 1:] for k in fields if k.startswith(path + ".")]
        if inner:
            raise ScenarioError(f"{key} is a table of scenarios/data/{comp}.toml: set its keys one by one "
                                f"({', '.join(inner)})")
        raise ScenarioError(f"{key}: unknown key in scenarios/data/{comp}.toml")
    return fields[path]


def _check_data_override(key: str, value: Any) -> Any:
    """One [data.<component>] value against its declared type and range (twin/data_schema.py)."""
    return _check_data_value(key, value, data_field(key))


def _check_data_number(key: str, value: Any, f: data_schema.DataField) -> Any:
    v = _check_value(key, value, f)         # a DataField reads like a schema Field: kind, lo, hi, unit
    if f.kind is int:
        if not v.is_integer():
            raise ScenarioError(f"{key}: expected a whole number, got {value!r}")
        return int(v)
    return v


def _check_data_value(key: str, value: Any, f: data_schema.DataField) -> Any:
    """A data value checked (lists entry by entry) and normalised (float, int or str)."""
    if not f.items:
        if isinstance(value, (list, dict)):
            raise ScenarioError(f"{key}: expected one value, got a {'list' if isinstance(value, list) else 'table'}")
        return _check_data_number(key, value, f)
    what = "a list of numbers" if f.items == 1 else "a table (a list of rows of numbers)"
    unit = f" in {f.unit}" if f.unit else ""
    if not isinstance(value, list) or (f.items == 2 and not all(isinstance(r, list) for r in value)):
        raise ScenarioError(f"{key}: expected {what}{unit}, got {value!r}")
    if len(value) < f.min_len:
        raise ScenarioError(f"{key}: expected at least {f.min_len} {'entry' if f.min_len == 1 else 'entries'}, "
                            f"got {len(value)}")
    if f.items == 2:
        if len({len(r) for r in value}) != 1 or not value[0]:
            raise ScenarioError(f"{key}: every row needs the same number (> 0) of entries, got "
                                f"{', '.join(str(len(r)) for r in value)}")
        return [[_check_data_number(f"{key}[{i}][{j}]", x, f) for j, x in enumerate(row)]
                for i, row in enumerate(value)]
    out = [_check_data_number(f"{key}[{i}]", x, f) for i, x in enumerate(value)]
    for i in range(1, len(out)):
        if f.increasing and not out[i] > out[i - 1]:
            raise ScenarioError(f"{key}: entries must increase, but [{i}] = {out[i]:g} follows "
                                f"[{i - 1}] = {out[i - 1]:g}")
    return out


def _check_sizes(key: str, comp: str, data: dict, f: data_schema.DataField) -> None:
    """A list with as many entries as its axis; a table with a row per entry of its first axis and
    a column per entry of its second."""
    got = data_schema.value(data, key)
    shape = [len(got)] + ([len(got[0])] if f.items == 2 else [])
    sizes = [len(data_schema.value(data, a)) for a in f.size_of]
    if shape == sizes:
        return
    axes = " x ".join(f"data.{comp}.{a}" for a in f.size_of)
    if f.items == 2:
        raise ScenarioError(f"data.{comp}.{key} is {shape[0]} x {shape[1]}, but {axes} is {sizes[0]} x {sizes[1]}: "
                            "a row per entry of the first axis, a column per entry of the second")
    raise ScenarioError(f"data.{comp}.{key} has {shape[0]} entries, but {axes} has {sizes[0]}: one per entry")


@lru_cache(maxsize=512)
def _check_component(comp: str, layers: str) -> None:
    """The whole component (data file, calibration, overrides as the JSON ``layers``): every key in
    its range, then the lengths of lists against their axes, then the constraints between keys."""
    data = Scenario({f"data.{comp}.{k}": v for k, v in json.loads(layers)["overrides"].items()}).component(comp)
    fields = data_schema.FIELDS[comp]
    for path, f in fields.items():
        try:
            v = data_schema.value(data, path)
        except KeyError:
            raise ScenarioError(f"data.{comp}.{path}: missing in scenarios/data/{comp}.toml") from None
        _check_data_value(f"data.{comp}.{path}", v, f)
    for path, f in fields.items():
        if f.size_of:
            _check_sizes(path, comp, data, f)
    for c in data_schema.CONSTRAINTS.get(comp, ()):
        msg = c.violation(data, f"data.{comp}.")
        if msg:
            raise ScenarioError(msg)


def check_data(values: dict[str, Any]) -> None:
    """Every component's data as a run of ``values`` uses it (data file, then the calibration, then
    the [data.*] overrides): a ScenarioError naming the key and the range or the constraint.
    Memoised on the component's calibrated and overridden values."""
    from .calibrated import calibrated_values
    calibrated = calibrated_values()
    for comp in data_schema.FIELDS:
        pre = f"data.{comp}."
        layers = {"calibration": {k: v for k, v in calibrated.items() if k.startswith(pre)},
                  "overrides": {k[len(pre):]: v for k, v in values.items() if k.startswith(pre)}}
        _check_component(comp, json.dumps(layers, sort_keys=True))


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
        values = ecu_map.apply(values, validate_key)
        check_data(values)
        return cls(values, source)

    @classmethod
    def from_file(cls, path: str | Path) -> "Scenario":
        path = Path(path)
        return cls.from_dict(read_toml(path, "scenario"), str(path))

    def with_overrides(self, overrides: dict[str, Any]) -> "Scenario":
        values = dict(self.values)
        for key, value in overrides.items():
            values[key] = validate_key(key, value)
        values = ecu_map.apply(values, validate_key)
        check_data(values)
        return Scenario(values, self.source, {**self.overrides, **{k: values[k] for k in overrides}})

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
