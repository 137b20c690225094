"""Factor spaces of the sensitivity and optimize specs: ranges, value lists, and the spec file's frame.

A factor is written under a table of its spec (keys quoted, they hold dots)::

    "engine.ivc_deg" = [50, 150]                                  # a range (uniform)
    "control.scurve_a" = { range = [5, 300], log = true }         # a range, log-uniform
    "control.compensation" = { values = [false, true] }           # a discrete factor
    "engine.initial_crank_angle_deg" = { offset = [-15, 15] }     # (uncertain factors) added to the setting
    "data.driveline.tds.stop_angle_deg" = { scale = [0.9, 1.1] }  # (uncertain factors) times the nominal value

A unit coordinate u in [0, 1] maps to a value: lo + u (hi - lo) (log: geometric), or the
value list's entry floor(u k) (u = 1 is the last one).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from twin.errors import ScenarioError
from twin.scenario import Scenario, _flatten, read_toml, validate_key

FACTOR_FIELDS = ("range", "log", "values", "offset", "scale")


@dataclass(frozen=True)
class Factor:
    key: str
    lo: float | None = None
    hi: float | None = None
    log: bool = False
    values: tuple | None = None
    offset: bool = False          # lo..hi is added to another value (an uncertain scatter)
    scale: bool = False           # lo..hi multiplies the key's nominal value (Scenario.nominal)

    @property
    def discrete(self) -> bool:
        return self.values is not None

    def value(self, u: float) -> Any:
        """The factor's value at the unit coordinate u."""
        u = min(max(float(u), 0.0), 1.0)
        if self.values is not None:
            return self.values[min(int(u * len(self.values)), len(self.values) - 1)]
        if self.log:
            return float(math.exp(math.log(self.lo) + u * (math.log(self.hi) - math.log(self.lo))))
        return float(self.lo + u * (self.hi - self.lo))

    def describe(self) -> str:
        if self.values is not None:
            return "{" + ", ".join(_fmt(v) for v in self.values) + "}"
        text = f"{self.lo:g} … {self.hi:g}" + (" (log)" if self.log else "")
        if self.scale:
            return f"× {text} of nominal"
        return f"± offset {text}" if self.offset else text

    def applied(self, draw: float, nominal: Any) -> Any:
        """The value a drawn ``draw`` gives: added to the nominal value (offset), multiplying it
        (scale), or the value itself."""
        if self.offset:
            return float(nominal) + draw
        if self.scale:
            return float(nominal) * draw
        return draw


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "on" if v else "off"
    return f"{v:g}" if isinstance(v, (int, float)) else str(v)


def check_top_keys(path: Path, tree: dict, known: tuple[str, ...], what: str = "study") -> None:
    """No unknown top-level key; name, title, description and base are strings."""
    unknown = [k for k in tree if k not in known]
    if unknown:
        fail(path, f"unknown {what} key '{unknown[0]}' (known: {', '.join(known)})")
    for k in ("name", "title", "description", "base"):
        if k in tree and not isinstance(tree[k], str):
            fail(path, f"'{k}' must be a string")


def fail(path: Path, msg: str):
    raise ScenarioError(f"{path}: {msg}")


def read_spec(path: str | Path, known: tuple[str, ...], what: str) -> tuple[Path, dict]:
    """The spec file's TOML tree; an unknown top-level key is an error naming it."""
    path = Path(path)
    tree = read_toml(path, what)
    check_top_keys(path, tree, known, "spec")
    return path, tree


def base_scenario(path: Path, tree: dict, overrides: dict[str, Any] | None) -> tuple[Scenario, dict[str, Any]]:
    """The spec's base scenario (relative to the spec) with its [fixed] table and ``overrides`` applied."""
    if "base" not in tree:
        fail(path, "missing 'base' (the base scenario file, relative to the spec file)")
    base_path = Path(os.path.normpath(path.parent / tree["base"]))
    if not base_path.is_file():
        fail(path, f"base: scenario not found: {base_path}")
    fixed = tree.get("fixed", {})
    if not isinstance(fixed, dict):
        fail(path, "'fixed' must be a table of scenario keys")
    fixed = {**_flatten(fixed), **(overrides or {})}
    try:
        return Scenario.from_file(base_path).with_overrides(fixed), fixed
    except ScenarioError as exc:
        fail(path, f"fixed: {exc}")


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def parse_factor(path: Path, where: str, key: str, v: Any, allow_offset: bool = False) -> Factor:
    name = f"{where}.{key}"
    if isinstance(v, list):
        v = {"range": v}
    if not isinstance(v, dict):
        fail(path, f"{name}: expected [lo, hi], {{ range = [lo, hi] }} or {{ values = [...] }}, got {v!r}")
    bad = [k for k in v if k not in FACTOR_FIELDS]
    if bad:
        fail(path, f"{name}: unknown field '{bad[0]}' (known: {', '.join(FACTOR_FIELDS)}; "
                   "factor keys are quoted, e.g. \"engine.ivc_deg\" = [50, 150])")
    kinds = [k for k in ("range", "values", "offset", "scale") if k in v]
    if len(kinds) != 1:
        fail(path, f"{name}: give exactly one of range, values" + (", offset, scale" if allow_offset else ""))
    kind = kinds[0]
    if kind in ("offset", "scale") and not allow_offset:
        fail(path, f"{name}: '{kind}' is only for uncertain factors")
    log = v.get("log", False)
    if not isinstance(log, bool):
        fail(path, f"{name}.log: expected true or false")
    if kind == "values":
        vals = v["values"]
        if not isinstance(vals, list) or not vals:
            fail(path, f"{name}.values: expected a non-empty list")
        for x in vals:
            _check(path, name, key, x)
        return Factor(key, values=tuple(vals))
    lohi = v[kind]
    if not (isinstance(lohi, list) and len(lohi) == 2 and all(_number(x) for x in lohi) and lohi[0] < lohi[1]):
        fail(path, f"{name}.{kind}: expected [lo, hi], two numbers with lo < hi, got {lohi!r}")
    lo, hi = float(lohi[0]), float(lohi[1])
    if (log or kind == "scale") and lo <= 0:
        fail(path, f"{name}.{'log' if log else kind}: needs lo > 0")
    if kind == "range":
        _check(path, name, key, lo)
        _check(path, name, key, hi)
    else:
        _check(path, name, key, None)
    return Factor(key, lo, hi, log, offset=kind == "offset", scale=kind == "scale")


def _check(path: Path, name: str, key: str, value: Any) -> None:
    """The key must be a scenario key and (if given) the value one it accepts."""
    try:
        if value is None:                       # only that the key exists (a scale or offset factor)
            from twin.scenario import SCHEMA, data_field
            if key.startswith("data."):
                data_field(key)
            elif key not in SCHEMA:
                validate_key(key, 1.0)          # an unknown key: the schema's error with its near misses
        else:
            validate_key(key, value)
    except ScenarioError as exc:
        fail(path, f"{name}: {exc}")


def parse_factors(path: Path, tree: dict, where: str, required: bool = True,
                  allow_offset: bool = False) -> list[Factor]:
    table = tree.get(where, {})
    if not isinstance(table, dict):
        fail(path, f"[{where}] must be a table of factors")
    if required and not table:
        fail(path, f"[{where}] is missing or empty")
    return [parse_factor(path, where, k, v, allow_offset) for k, v in table.items()]


def positive_int(path: Path, section: dict, where: str, key: str, default: int, minimum: int = 1) -> int:
    v = section.get(key, default)
    if not (isinstance(v, int) and not isinstance(v, bool)) or v < minimum:
        fail(path, f"{where}.{key}: expected an integer >= {minimum}, got {v!r}")
    return v


def option_int(option: str, value: int | None, minimum: int = 1) -> int | None:
    """A command-line count (``--trials N``): None passes, anything below ``minimum`` is a one-line error."""
    if value is not None and value < minimum:
        raise ScenarioError(f"{option} must be at least {minimum}, got {value}")
    return value


def section(path: Path, tree: dict, name: str, known: tuple[str, ...]) -> dict:
    s = tree.get(name, {})
    if not isinstance(s, dict):
        fail(path, f"[{name}] must be a table")
    bad = [k for k in s if k not in known]
    if bad:
        fail(path, f"{name}.{bad[0]}: unknown field (known: {', '.join(known)})")
    return s


def string_list(path: Path, tree: dict, key: str, default: list[str], allowed: tuple[str, ...] | None = None
                ) -> list[str]:
    v = tree.get(key, default)
    if not isinstance(v, list) or not v or not all(isinstance(x, str) for x in v):
        fail(path, f"'{key}' must be a non-empty list of strings")
    if allowed is not None:
        bad = [x for x in v if x not in allowed]
        if bad:
            fail(path, f"{key}: unknown entry '{bad[0]}' (known: {', '.join(allowed)})")
    return list(v)
