"""Measured recordings: CSV and ASAM MDF 4 files, the channel map, units and signs.

A recording is a set of channels, each with its own time base (MDF groups log at different
rates; a CSV has one time column, and a slower channel leaves cells empty). Each channel used is
converted into one of the twin's signals — the column names of a run's ``timeseries.csv`` — in
the twin's unit and sign convention:

    x_twin = sign · scale · unit_factor · x_recorded + offset

``unit_factor`` comes from the channel's unit (the map's ``unit``, else the MDF channel's unit,
else the unit in the CSV column name: ``w_engine [rpm]``, ``T_engine (N.m)``, ``w_engine_rpm``),
which must measure what the twin's signal measures (a speed in rpm or rad/s, not a torque).

The channel map (``--channels MAP``, TOML) names, per recording channel, the twin signal it is::

    time = "Time [s]"             # CSV only: the time column (default t_s, t, time, ...)

    [channels."EngSpd"]
    signal = "w_engine_rad_s"     # a column of the twin's timeseries.csv
    unit = "rpm"                  # the recorded unit (default: the file's)
    sign = 1                      # -1: the recording counts the other way round
    scale = 1.0                   # optional factor after the unit conversion
    offset = 0.0                  # optional, in the twin's unit, added last
    weight = 1.0                  # weight of its residual in a fit (0: read, not fitted)
    optional = false              # true: a recording without it is used without it
    group = 2                     # MDF: the data group, when the name occurs in several
    codes = {"3" = 2, "4" = 3}    # stage only: recorded value -> twin stage (1 EV ... 4 ECVT)

A CSV whose columns carry the twin's own names (``t_s``, ``w_engine_rad_s``, …) or the twin's
base names with another unit (``w_engine [rpm]``) needs no map. Every problem is one line naming
the file and the channel (:class:`TraceError`, exit 2).
"""
from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from twin.errors import ScenarioError


class TraceError(ScenarioError):
    """A recording or channel map the twin cannot use: the message names the file and the channel."""


# --- the twin's signals ---------------------------------------------------------------------------
#: the columns of a run's timeseries.csv (twin.result.build_series), time first; a test checks it
TWIN_COLUMNS = ("t_s", "w_engine_rad_s", "w_carrier_rad_s", "w_sun1_rad_s", "w_mg1_rad_s", "w_sun2_rad_s",
                "w_mg2_rad_s", "w_ring_rad_s", "v_vehicle_m_s", "a_vehicle_m_s2", "jerk_m_s3", "T_mg1_Nm",
                "T_mg2_Nm", "T_engine_Nm", "T_mg1_cmd_Nm", "T_mg2_cmd_Nm", "T_brake_b1_Nm", "p_b1_Pa",
                "tds_twist_rad", "T_ti_shaft_Nm", "P_bus_W", "P_mg1_W", "P_mg2_W", "P_charge_limit_W",
                "P_discharge_limit_W", "u_dc_V", "i_batt_A", "soc_pct", "stage")
TWIN_SIGNALS = TWIN_COLUMNS[1:]
#: the stage channel (1 EV, 2 B1 release, 3 cranking, 4 ECVT): aligns and times, never fitted
STAGE = "stage"

#: the twin's unit suffixes, longest first: suffix -> (dimension, unit text)
_TWIN_SUFFIX = (("_rad_s", "angular speed", "rad/s"), ("_m_s3", "jerk", "m/s³"), ("_m_s2", "acceleration", "m/s²"),
                ("_m_s", "speed", "m/s"), ("_pct", "percent", "%"), ("_rad", "angle", "rad"),
                ("_Nm", "torque", "N·m"), ("_Pa", "pressure", "Pa"), ("_W", "power", "W"), ("_V", "voltage", "V"),
                ("_A", "current", "A"), ("_s", "time", "s"))


def twin_dimension(signal: str) -> tuple[str, str, str]:
    """(base name, dimension, unit text) of a twin column: ``w_engine_rad_s`` -> (w_engine, angular speed, rad/s)."""
    if signal == STAGE:
        return STAGE, "dimensionless", "-"
    for suffix, dim, unit in _TWIN_SUFFIX:
        if signal.endswith(suffix):
            return signal[: -len(suffix)], dim, unit
    raise KeyError(signal)


# --- units ----------------------------------------------------------------------------------------
#: unit text (as written, then lower-cased) -> (dimension, factor to the twin's unit)
_UNITS: dict[str, tuple[str, float]] = {}


def _add(dim: str, factor: float, *names: str) -> None:
    for n in names:
        _UNITS[n] = (dim, factor)


_add("angular speed", 1.0, "rad/s", "rad_s", "rad s-1", "rad.s-1", "rad*s^-1", "rad s^-1")
_add("angular speed", 2.0 * math.pi / 60.0, "rpm", "1/min", "min-1", "min^-1", "u/min", "r/min", "rev/min", "U/min")
_add("angular speed", math.pi / 180.0, "deg/s", "°/s", "deg_s")
_add("speed", 1.0, "m/s", "m_s", "m s-1", "m.s-1")
_add("speed", 1.0 / 3.6, "km/h", "km_h", "kmh", "kph", "km/hr")
_add("speed", 0.44704, "mph")
_add("acceleration", 1.0, "m/s2", "m/s^2", "m/s²", "m_s2", "m s-2", "m.s-2", "m*s^-2")
_add("acceleration", 9.80665, "g", "g0")
_add("jerk", 1.0, "m/s3", "m/s^3", "m/s³", "m_s3", "m s-3")
_add("torque", 1.0, "N.m", "Nm", "N*m", "N m", "N·m", "N-m", "n.m", "nm", "n*m", "n m", "n·m", "Nm", "N_m")
_add("torque", 1000.0, "kN.m", "kNm", "kN*m", "kN·m")
_add("pressure", 1.0, "Pa", "pa", "N/m2", "N/m^2")
_add("pressure", 1e3, "kPa", "kpa")
_add("pressure", 1e6, "MPa")
_add("pressure", 1e5, "bar")
_add("pressure", 1e2, "mbar", "hPa", "hpa")
_add("pressure", 6894.757293168, "psi")
_add("angle", 1.0, "rad")
_add("angle", math.pi / 180.0, "deg", "°", "degree", "degrees")
_add("power", 1.0, "W", "w")
_add("power", 1e3, "kW", "kw")
_add("voltage", 1.0, "V", "v")
_add("current", 1.0, "A", "a")
_add("percent", 1.0, "%", "pct", "percent")
_add("time", 1.0, "s", "sec")
_add("time", 1e-3, "ms", "msec")
_add("time", 1e-6, "us", "µs", "μs")
_add("dimensionless", 1.0, "", "-", "1", "[]")


def unit_factor(unit: str) -> tuple[str, float] | None:
    """(dimension, factor to the twin's unit) of a unit text, or None if unknown."""
    u = " ".join(str(unit).strip().split())
    if u in _UNITS:
        return _UNITS[u]
    low = {k.lower(): v for k, v in _UNITS.items() if k.lower() not in ("mpa",)}    # MPa vs mPa: as written only
    return low.get(u.lower())


#: twin-style unit suffixes of a column name (``w_engine_rpm``), longest first
_NAME_SUFFIX = sorted({"_rpm": "rpm", "_rad_s": "rad/s", "_deg_s": "deg/s", "_km_h": "km/h", "_kmh": "km/h",
                       "_m_s": "m/s", "_m_s2": "m/s2", "_m_s3": "m/s3", "_Nm": "N.m", "_kNm": "kN.m", "_Pa": "Pa",
                       "_kPa": "kPa", "_bar": "bar", "_MPa": "MPa", "_rad": "rad", "_deg": "deg", "_W": "W",
                       "_kW": "kW", "_V": "V", "_A": "A", "_pct": "%", "_s": "s", "_ms": "ms"}.items(),
                      key=lambda kv: -len(kv[0]))


def split_name(name: str) -> tuple[str, str | None]:
    """(base name, unit text or None) of a column name: ``w_engine [rpm]``, ``T_engine (N.m)``,
    ``w_engine_rpm``, ``w_engine_rad_s`` -> w_engine and the unit."""
    n = name.strip()
    m = re.match(r"^(.*?)\s*[\[(]([^\[\]()]*)[\])]\s*$", n)
    if m and m.group(1):
        return m.group(1).strip(), m.group(2).strip()
    if n == STAGE:
        return STAGE, "-"
    for suffix, unit in _NAME_SUFFIX:
        if n.endswith(suffix) and len(n) > len(suffix):
            return n[: -len(suffix)], unit
    return n, None


# --- raw channels ---------------------------------------------------------------------------------
@dataclass
class RawChannel:
    """One channel as the file holds it: its own time base [s] and values (NaN: no value)."""
    name: str
    t: np.ndarray
    x: np.ndarray
    unit: str | None          # the file's unit (MDF) or the one in the column name (CSV), None if none
    group: str                # "csv" or "group N" (MDF)
    group_index: int = -1


def _clean_time(t: np.ndarray, x: np.ndarray, where: str) -> tuple[np.ndarray, np.ndarray]:
    """Time strictly increasing: a time that goes back is refused; repeated stamps are merged (mean)."""
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if not np.all(np.isfinite(t)):
        k = int(np.flatnonzero(~np.isfinite(t))[0])
        raise TraceError(f"{where}: time is not a number at sample {k}")
    d = np.diff(t)
    if np.any(d < 0):
        k = int(np.flatnonzero(d < 0)[0])
        raise TraceError(f"{where}: time goes back at sample {k + 1} ({t[k]:.6g} s -> {t[k + 1]:.6g} s); "
                         "a recording's time must not decrease")
    if np.any(d == 0):
        tu, inv = np.unique(t, return_inverse=True)
        ok = np.isfinite(x)
        s = np.bincount(inv, weights=np.where(ok, x, 0.0), minlength=len(tu))
        n = np.bincount(inv, weights=ok.astype(float), minlength=len(tu))
        with np.errstate(invalid="ignore", divide="ignore"):
            x = np.where(n > 0, s / np.maximum(n, 1), np.nan)
        t = tu
    return t, x


_TIME_NAMES = ("t_s", "t", "time", "timestamp", "zeit", "time_s", "t [s]", "time [s]")


def read_csv(path: Path, time_column: str | None = None, time_unit: str | None = None) -> tuple[list[RawChannel], str]:
    """The channels of a CSV file (one header row; lines starting with # are comments) and its comments.

    Comma, semicolon or tab separated; empty cells and ``nan`` are missing values."""
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise TraceError(f"{path}: not a text file (byte {exc.start} is not UTF-8)") from None
    except OSError as exc:
        raise TraceError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    lines = text.splitlines()
    comments = [ln.lstrip("#").strip() for ln in lines if ln.startswith("#")]
    body = [(i + 1, ln) for i, ln in enumerate(lines) if ln.strip() and not ln.startswith("#")]
    if len(body) < 2:
        raise TraceError(f"{path}: no header row and data rows")
    head = body[0][1]
    delim = max((",", ";", "\t"), key=head.count)
    header = [h.strip() for h in next(csv.reader([head], delimiter=delim))]
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise TraceError(f"{path}: column {dup!r} appears twice")
    rows = list(csv.reader([ln for _, ln in body[1:]], delimiter=delim))
    data = np.full((len(rows), len(header)), np.nan)
    for r, (row, (lineno, _)) in enumerate(zip(rows, body[1:])):
        if len(row) > len(header):
            raise TraceError(f"{path}: line {lineno} has {len(row)} cells, the header {len(header)}")
        for c, cell in enumerate(row):
            cell = cell.strip()
            if cell == "" or cell.lower() in ("nan", "na", "null"):
                continue
            try:
                data[r, c] = float(cell)
            except ValueError:
                raise TraceError(f"{path}: column {header[c]!r}, line {lineno}: {cell!r} is not a number") from None
    # the time column
    if time_column is not None:
        if time_column not in header:
            raise TraceError(f"{path}: the channel map's time column {time_column!r} is not a column "
                             f"(columns: {', '.join(header[:8])}{', ...' if len(header) > 8 else ''})")
        kt = header.index(time_column)
    else:
        cand = [i for i, h in enumerate(header) if h.lower() in _TIME_NAMES
                or split_name(h)[0].lower() in ("t", "time", "timestamp", "zeit")]
        if not cand:
            raise TraceError(f"{path}: no time column (name one t_s, t, time or 'time [s]', or give "
                             "time = \"COLUMN\" in the channel map)")
        kt = cand[0]
    tname = header[kt]
    tu = time_unit if time_unit is not None else (split_name(tname)[1] if tname != "t_s" else "s")
    tu = "s" if tu is None else tu
    f = unit_factor(tu)
    if f is None or f[0] != "time":
        raise TraceError(f"{path}: time column {tname!r}: unit {tu!r} is not a time unit (s, ms, us)")
    t = data[:, kt]
    if np.any(~np.isfinite(t)):
        k = int(np.flatnonzero(~np.isfinite(t))[0])
        raise TraceError(f"{path}: time column {tname!r} is empty or not a number on line {body[1 + k][0]}")
    t = t * f[1]
    d = np.diff(t)
    if np.any(d < 0):
        k = int(np.flatnonzero(d < 0)[0])
        raise TraceError(f"{path}: time column {tname!r} goes back on line {body[2 + k][0]} "
                         f"({t[k]:.6g} s -> {t[k + 1]:.6g} s); a recording's time must not decrease")
    out = []
    for c, name in enumerate(header):
        if c == kt or name == "":
            continue
        unit = split_name(name)[1]
        if name in TWIN_SIGNALS:
            unit = twin_dimension(name)[2]
        out.append(RawChannel(name, t, data[:, c], unit, "csv"))
    return out, "\n".join(comments)


def read_mdf(path: Path) -> tuple[list[RawChannel], str]:
    """The numeric channels of an ASAM MDF file (asammdf), each with its group's time base and
    its physical values (the file's conversion applied)."""
    try:
        from asammdf import MDF
    except ImportError:
        raise TraceError(f"{path}: reading MDF files needs asammdf: pip install \"hevtwin[trace]\" "
                         "(or pip install asammdf)") from None
    try:
        mdf = MDF(str(path))
    except Exception as exc:     # asammdf raises many kinds on a damaged or foreign file
        raise TraceError(f"{path}: not a readable MDF file ({type(exc).__name__}: {' '.join(str(exc).split())[:120]})") \
            from None
    try:
        comment = _mdf_comment(getattr(mdf.header, "comment", "") or "")
        out = []
        for name, occurrences in mdf.channels_db.items():
            for g, i in occurrences:
                if mdf.masters_db.get(g) == i:          # the group's time channel
                    continue
                sig = mdf.get(name, group=g, index=i)
                x = np.asarray(sig.samples)
                if x.dtype.kind not in "fiub" or x.ndim != 1:
                    continue                            # strings, arrays, structures: not a signal
                out.append(RawChannel(name, np.asarray(sig.timestamps, dtype=float), x.astype(float),
                                      (sig.unit or None) if isinstance(sig.unit, str) else None, f"group {g}", g))
    finally:
        mdf.close()
    return out, comment


def _mdf_comment(text: str) -> str:
    m = re.search(r"<TX>(.*?)</TX>", text, re.S)
    return (m.group(1) if m else text).strip()


def read_raw(path: str | Path, time_column: str | None = None, time_unit: str | None = None):
    """(raw channels, file comment, format) of a recording: .csv (.txt) or .mf4/.mdf/.dat."""
    p = Path(path)
    if p.is_dir():
        raise TraceError(f"recording {p}: is a folder, not a file")
    if not p.is_file():
        raise TraceError(f"recording not found: {p}")
    suffix = p.suffix.lower()
    if suffix in (".csv", ".txt"):
        ch, comment = read_csv(p, time_column, time_unit)
        return ch, comment, "csv"
    if suffix in (".mf4", ".mdf", ".dat"):
        ch, comment = read_mdf(p)
        return ch, comment, "mdf"
    raise TraceError(f"recording {p}: unknown format {suffix or '(no suffix)'}: give a .csv or an ASAM MDF .mf4 file")


# --- the channel map ------------------------------------------------------------------------------
@dataclass
class MapEntry:
    source: str
    signal: str
    unit: str | None = None
    sign: float = 1.0
    scale: float = 1.0
    offset: float = 0.0
    weight: float = 1.0
    optional: bool = False
    group: int | None = None
    codes: dict | None = None


@dataclass
class ChannelMap:
    entries: list[MapEntry]
    time: str | None = None
    time_unit: str | None = None
    path: Path | None = None


_ENTRY_KEYS = {"signal", "unit", "sign", "scale", "offset", "weight", "optional", "group", "codes"}


def load_map(path: str | Path) -> ChannelMap:
    """The channel map TOML, every field checked (one line naming the channel and the field)."""
    from twin.scenario import read_toml
    p = Path(path)
    tree = read_toml(p, "channel map")
    unknown = set(tree) - {"time", "time_unit", "channels"}
    if unknown:
        raise TraceError(f"channel map {p}: unknown key {sorted(unknown)[0]!r} (known: time, time_unit, [channels.NAME])")
    chans = tree.get("channels")
    if not isinstance(chans, dict) or not chans:
        raise TraceError(f"channel map {p}: no [channels.\"NAME\"] tables")
    entries, seen = [], {}
    for source, spec in chans.items():
        where = f"channel map {p}: [channels.{_q(source)}]"
        if not isinstance(spec, dict):
            raise TraceError(f"{where}: must be a table with signal = \"...\"")
        bad = set(spec) - _ENTRY_KEYS
        if bad:
            raise TraceError(f"{where}: unknown key {sorted(bad)[0]!r} (known: {', '.join(sorted(_ENTRY_KEYS))})")
        sig = spec.get("signal")
        if sig not in TWIN_SIGNALS:
            hint = _near(str(sig))
            raise TraceError(f"{where}: signal = {sig!r} is not a column of the twin's timeseries.csv{hint}")
        if sig in seen:
            raise TraceError(f"{where}: signal {sig} is already mapped from {seen[sig]!r}")
        seen[sig] = source
        e = MapEntry(source, sig)
        if "unit" in spec:
            if not isinstance(spec["unit"], str):
                raise TraceError(f"{where}: unit must be a string, got {spec['unit']!r}")
            e.unit = spec["unit"]
            _check_unit(e.unit, sig, where)
        for k in ("sign", "scale", "offset", "weight"):
            if k in spec:
                v = spec[k]
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise TraceError(f"{where}: {k} must be a finite number, got {v!r}")
                setattr(e, k, float(v))
        if e.sign not in (1.0, -1.0):
            raise TraceError(f"{where}: sign must be 1 or -1, got {e.sign:g}")
        if e.scale == 0.0:
            raise TraceError(f"{where}: scale must not be 0")
        if e.weight < 0.0:
            raise TraceError(f"{where}: weight must be >= 0, got {e.weight:g}")
        if "optional" in spec:
            if not isinstance(spec["optional"], bool):
                raise TraceError(f"{where}: optional must be true or false")
            e.optional = spec["optional"]
        if "group" in spec:
            if isinstance(spec["group"], bool) or not isinstance(spec["group"], int) or spec["group"] < 0:
                raise TraceError(f"{where}: group must be a data group number >= 0")
            e.group = spec["group"]
        if "codes" in spec:
            if sig != STAGE:
                raise TraceError(f"{where}: codes only apply to the stage signal")
            codes = spec["codes"]
            try:
                e.codes = {float(k): int(v) for k, v in codes.items()}
            except (AttributeError, TypeError, ValueError):
                raise TraceError(f"{where}: codes must be a table of recorded value = stage (1-4)") from None
            if any(v not in (1, 2, 3, 4) or isinstance(v, bool) for v in codes.values()):
                raise TraceError(f"{where}: codes map to the twin's stages 1 (EV), 2 (B1 release), 3 (cranking), 4 (ECVT)")
        entries.append(e)
    for k in ("time", "time_unit"):
        if k in tree and not isinstance(tree[k], str):
            raise TraceError(f"channel map {p}: {k} must be a string")
    if "time_unit" in tree:
        f = unit_factor(tree["time_unit"])
        if f is None or f[0] != "time":
            raise TraceError(f"channel map {p}: time_unit = {tree['time_unit']!r} is not a time unit (s, ms, us)")
    return ChannelMap(entries, tree.get("time"), tree.get("time_unit"), p)


def _q(name: str) -> str:
    return name if re.fullmatch(r"[A-Za-z0-9_-]+", name) else f'"{name}"'


def _near(name: str) -> str:
    import difflib
    near = difflib.get_close_matches(name, TWIN_SIGNALS, n=3)
    return f" (did you mean {', '.join(near)}?)" if near else f" (e.g. {', '.join(TWIN_SIGNALS[:4])}, ...)"


def _check_unit(unit: str, signal: str, where: str) -> float:
    """The factor of ``unit`` to the twin signal's unit; refuses an unknown unit or another dimension."""
    _, dim, tunit = twin_dimension(signal)
    f = unit_factor(unit)
    if f is None:
        raise TraceError(f"{where}: unknown unit {unit!r} (for {signal}, in {tunit}: e.g. "
                         f"{', '.join(_examples(dim))})")
    if f[0] != dim:
        raise TraceError(f"{where}: unit {unit!r} is a {f[0]} unit, but {signal} is a {dim} ({tunit})")
    return f[1]


def _examples(dim: str) -> list[str]:
    seen, out = set(), []
    for k, (d, fac) in _UNITS.items():
        if d == dim and fac not in seen:
            seen.add(fac)
            out.append(k)
    return out[:4]


# --- the recording in the twin's terms ------------------------------------------------------------
@dataclass
class Channel:
    """One recorded channel as a twin signal: in the twin's unit and sign (NaN: no value)."""
    signal: str
    source: str
    t: np.ndarray
    x: np.ndarray
    unit: str
    weight: float = 1.0
    group: str = ""

    @property
    def step_s(self) -> float:
        ok = np.isfinite(self.x)
        d = np.diff(self.t[ok]) if ok.sum() > 1 else np.diff(self.t)
        return float(np.median(d)) if len(d) else math.nan

    @property
    def rate_Hz(self) -> float:
        return 1.0 / self.step_s if self.step_s > 0 else math.nan

    def label(self) -> str:
        return self.signal if self.source == self.signal else f"{self.signal} <- {self.source} [{self.unit}]"


@dataclass
class Recording:
    path: Path
    format: str
    channels: dict[str, Channel]
    comment: str = ""
    notes: list[str] = field(default_factory=list)

    @property
    def span_s(self) -> tuple[float, float]:
        return (min(float(c.t[0]) for c in self.channels.values()),
                max(float(c.t[-1]) for c in self.channels.values()))

    @property
    def fitted(self) -> list[str]:
        """The signals a fit uses (weight > 0, not the stage)."""
        return [s for s, c in self.channels.items() if s != STAGE and c.weight > 0]


def load_recording(path: str | Path, channel_map: str | Path | ChannelMap | None = None) -> Recording:
    """The recording's channels as twin signals, by the channel map or (without one) by the
    columns' names."""
    cmap = load_map(channel_map) if isinstance(channel_map, (str, Path)) else channel_map
    raw, comment, fmt = read_raw(path, cmap.time if cmap else None, cmap.time_unit if cmap else None)
    p = Path(path)
    if cmap is None:
        return _auto(p, raw, comment, fmt)
    if cmap.time is not None and fmt != "csv":
        raise TraceError(f"channel map {cmap.path}: time = {cmap.time!r} applies to CSV files only "
                         "(an MDF file's groups carry their own time)")
    by_name: dict[str, list[RawChannel]] = {}
    for r in raw:
        by_name.setdefault(r.name, []).append(r)
    aliases: dict[str, list[RawChannel]] = {}
    for r in raw:                  # a CSV column "EngSpd [rpm]" also answers to "EngSpd"
        base = split_name(r.name)[0]
        if base != r.name:
            aliases.setdefault(base, []).append(r)
    for base, rs in aliases.items():
        by_name.setdefault(base, rs)
    used_raw: set[int] = set()
    chans, notes = {}, []
    for e in cmap.entries:
        where = f"{p}: channel {e.source!r} ({e.signal})"
        cands = by_name.get(e.source, [])
        if e.group is not None:
            cands = [r for r in cands if r.group_index == e.group]
        if not cands:
            if e.optional:
                notes.append(f"channel {e.source!r} ({e.signal}) is not in the recording: used without it (optional)")
                continue
            names = sorted(by_name)
            raise TraceError(f"{where}: not in the recording{' group ' + str(e.group) if e.group is not None else ''} "
                             f"(its channels: {', '.join(names[:8])}{', ...' if len(names) > 8 else ''})")
        if len(cands) > 1:
            raise TraceError(f"{where}: occurs in {', '.join(r.group for r in cands)}; give group = N in the map")
        r = cands[0]
        used_raw.add(id(r))
        unit = e.unit if e.unit is not None else r.unit
        if unit is None and e.signal == STAGE:
            unit = "-"
        if unit is None:
            raise TraceError(f"{where}: the file gives no unit; give unit = \"...\" in the channel map")
        fac = _check_unit(unit, e.signal, where)
        if e.unit is not None and r.unit not in (None, "") and unit_factor(r.unit) is not None \
                and not math.isclose(unit_factor(r.unit)[1], fac) and not _is_stage(e):
            raise TraceError(f"{where}: the map says unit {e.unit!r}, the file says {r.unit!r}")
        t, x = _clean_time(r.t, r.x, where)
        if e.codes is not None:
            x = _decode(x, e.codes, where)
            chans[e.signal] = Channel(e.signal, e.source, t, x, unit, 0.0, r.group)
            continue
        x = e.sign * e.scale * fac * x + e.offset
        chans[e.signal] = Channel(e.signal, e.source, t, x, unit, e.weight if e.signal != STAGE else 0.0, r.group)
        if not np.any(np.isfinite(x)):
            raise TraceError(f"{where}: has no values")
    if not chans:
        raise TraceError(f"{p}: none of the channel map's channels is in the recording")
    skipped = sorted({r.name for r in raw if id(r) not in used_raw})
    if skipped:
        notes.append(f"not in the channel map, not used: {', '.join(skipped[:10])}{', ...' if len(skipped) > 10 else ''}")
    return Recording(p, fmt, chans, comment, notes)


def _is_stage(e: MapEntry) -> bool:
    return e.signal == STAGE


def _decode(x: np.ndarray, codes: dict, where: str) -> np.ndarray:
    out = np.full_like(x, np.nan)
    ok = np.isfinite(x)
    for code, stage in codes.items():
        out[ok & np.isclose(x, code)] = stage
    unknown = ok & ~np.isfinite(out)
    if unknown.any():
        v = x[unknown][0]
        raise TraceError(f"{where}: recorded value {v:g} is not in codes (give it a stage 1-4)")
    return out


def _auto(p: Path, raw: list[RawChannel], comment: str, fmt: str) -> Recording:
    """Without a map: a channel is the twin signal of its name (``w_engine_rad_s``) or of its base
    name with a unit of the same kind (``w_engine [rpm]``); others are left out (noted)."""
    bases = {twin_dimension(s)[0]: s for s in TWIN_SIGNALS}
    chans, notes, ignored = {}, [], []
    for r in raw:
        where = f"{p}: channel {r.name!r}"
        if r.name in TWIN_SIGNALS:
            sig, unit = r.name, twin_dimension(r.name)[2]
        else:
            base, unit = split_name(r.name)
            sig = bases.get(base)
            if sig is None:
                ignored.append(r.name)
                continue
            if unit is None:
                unit = r.unit
            if unit is None:
                raise TraceError(f"{where}: no unit in its name or the file (e.g. '{base} [{twin_dimension(sig)[2]}]'); "
                                 "or give a channel map")
        fac = _check_unit(unit, sig, where)
        if sig in chans:
            raise TraceError(f"{where}: is {sig}, which {chans[sig].source!r} already is")
        t, x = _clean_time(r.t, r.x, where)
        if not np.any(np.isfinite(x)):
            raise TraceError(f"{where}: has no values")
        chans[sig] = Channel(sig, r.name, t, fac * x, unit, 0.0 if sig == STAGE else 1.0, r.group)
    if not chans:
        raise TraceError(f"{p}: no channel is named like a twin signal (e.g. w_engine_rad_s, 'w_engine [rpm]'); "
                         "give --channels MAP")
    if ignored:
        notes.append(f"not a twin signal, not used: {', '.join(ignored[:10])}{', ...' if len(ignored) > 10 else ''}")
    return Recording(p, fmt, chans, comment, notes)
