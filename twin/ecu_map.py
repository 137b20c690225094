"""The ECU's start-calibration map: control settings by start condition point.

A real ECU does not run one S-curve for every start: its start settings are tables over the
operating point. The map is a TOML file (``hevtwin optimize --per-point`` writes one)::

    keys = ["control.scurve_a", "control.scurve_b"]     # the settings it holds, the same at every point
    [points.A]
    "control.scurve_a" = 38.7
    "control.scurve_b" = 271.8
    [points.B]
    ...

A scenario points at it with ``control.map = "path/to/ecu_map.toml"`` (relative paths from the
working directory); the entries of the scenario's ``operating_point.name`` then replace the
scenario's values of those keys (the map wins: it is what the ECU reads). Only ``control.*``
keys may be mapped: the engine's hardware (IVC timing, stop position) is one setting for the car.
A point the map does not list is an error naming the point and the file.
"""
from __future__ import annotations

import hashlib
import json
import tomllib
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable

from .errors import ScenarioError

MAP_KEY = "control.map"
HEADER_KEYS = ("keys", "points", "title", "source")


#: checks one scenario key's value (twin.scenario.validate_key: one-line ScenarioError, unknown keys too)
Validate = Callable[[str, Any], Any]


@lru_cache(maxsize=32)
def _load(path: str, stamp: tuple[int, int], validate: Validate) -> tuple[tuple[str, ...], dict[str, dict[str, Any]]]:
    where = f"ECU map {path}"
    try:
        with open(path, "rb") as fh:
            tree = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{where}: not valid TOML ({exc})") from None
    unknown = sorted(set(tree) - set(HEADER_KEYS))
    if unknown:
        raise ScenarioError(f"{where}: unknown top-level key {unknown[0]!r} (expected {', '.join(HEADER_KEYS)})")
    keys = tree.get("keys")
    if not isinstance(keys, list) or not keys or not all(isinstance(k, str) for k in keys):
        raise ScenarioError(f"{where}: keys must be a non-empty list of scenario keys")
    for k in keys:
        if not k.startswith("control.") or k == MAP_KEY:
            raise ScenarioError(f"{where}: keys: {k!r} is not an ECU setting (only control.* keys can be mapped)")
    points = tree.get("points")
    if not isinstance(points, dict) or not points:
        raise ScenarioError(f"{where}: [points.<name>] tables are missing")
    out = {}
    for name, entries in points.items():
        if not isinstance(entries, dict):
            raise ScenarioError(f"{where}: points.{name} must be a table of settings")
        try:
            validate("operating_point.name", name)
            if set(entries) != set(keys):
                missing = sorted(set(keys) - set(entries)) or sorted(set(entries) - set(keys))
                raise ScenarioError(f"{missing[0]!r} is not in keys or not set at this point")
            out[name] = {k: validate(k, v) for k, v in entries.items()}
        except ScenarioError as exc:
            raise ScenarioError(f"{where}: points.{name}: {exc}") from None
    return tuple(keys), out


def load(path: str | Path, validate: Validate) -> tuple[tuple[str, ...], dict[str, dict[str, Any]]]:
    """(keys, {point: {key: value}}) of a map file, each value checked by ``validate``."""
    try:
        p = Path(path)
        ok = p.is_file()
    except (OSError, ValueError):
        ok = False
    if not ok:
        raise ScenarioError(f"{MAP_KEY}: no ECU map file {str(path)!r}")
    st = p.stat()
    return _load(str(p.resolve()), (st.st_mtime_ns, st.st_size), validate)


def settings(path: str | Path, point: str, validate: Validate) -> dict[str, Any]:
    """The map's control settings at ``point``."""
    _, points = load(path, validate)
    if point not in points:
        raise ScenarioError(f"{MAP_KEY}: the ECU map {str(path)!r} has no entry for point {point} "
                            f"(it lists {', '.join(sorted(points))})")
    return dict(points[point])


def digest(path: str | Path) -> str:
    """Hash of the map file's bytes (a scenario's hash includes it: the same path with other
    contents is another run)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def apply(values: dict[str, Any], validate: Validate) -> dict[str, Any]:
    """Scenario values with the map's settings at the values' point applied (unchanged without a map)."""
    path = values.get(MAP_KEY)
    if not isinstance(path, str):
        return values
    return {**values, **settings(path, values["operating_point.name"], validate)}


def dumps(keys: list[str], points: dict[str, dict[str, Any]], title: str, source: str) -> str:
    """A map file's text (every key at every point; an absent optional setting, None or any
    non-scalar marker, as "none")."""
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(float(v))
        return json.dumps(v if isinstance(v, str) else "none")
    lines = [f"# {title}", "# Read by a scenario with control.map = \"<this file>\" (twin/ecu_map.py).",
             f"source = {json.dumps(source)}", "keys = [" + ", ".join(json.dumps(k) for k in keys) + "]"]
    for name in sorted(points):
        lines += ["", f"[points.{name}]"]
        lines += [f"{json.dumps(k)} = {val(points[name][k])}" for k in keys]
    return "\n".join(lines) + "\n"
