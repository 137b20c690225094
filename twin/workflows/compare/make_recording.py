"""A SYNTHETIC engine-start recording: the twin at hidden data values, logged as a real car's
logger would, as CSV and ASAM MDF 4 (with the channel map that reads both).

    python -m twin.workflows.compare.make_recording [--out scenarios/traces] [--seed 37]
        [--scenario scenarios/baseline.toml] [--set KEY=VALUE]... [--hide KEY=VALUE]... [--force]

What a real file has, each made here on purpose (docs/trace.md):
- channels at different rates in different MDF groups: the vehicle acceleration at 10 kHz (an
  IMU; linearly interpolated from the twin's 2 kHz output), the three machine speeds at 1 kHz,
  the CAN signals (MG1 torque, vehicle speed, B1 pressure) at 100 Hz; in the CSV all on a 1 kHz
  time column (the 10 kHz channel as 1 ms means, the 100 Hz ones in every tenth row, empty cells
  between);
- speeds in rpm, the vehicle speed in km/h, the pressure in bar; MG1's speed with the other sign;
- quantisation (each channel's LSB) and white sensor noise (a seeded generator);
- a time offset: the logger's clock reads ``OFFSET_S`` at the twin's t = 0;
- a missing channel: MG2's torque was not logged (the map lists it as optional);
- a gap: the 1 kHz group drops 60 ms during cranking (a missing time span in the MF4, empty cells
  in the CSV), and the engine speed has a 6 ms run of NaNs (short: interpolated).

The same seed gives the same samples. Nothing here is measured.
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .recording import unit_factor

ROOT = Path(__file__).resolve().parents[3]
#: the hidden values of the shipped recording (the twin's priors are calibration.toml's)
HIDDEN = {"data.driveline.tds.hysteresis_torque_Nm": 9.0,
          "data.engine.ignition.cold_speed_rpm": 1040.0,
          "data.driveline.tds.stop_angle_deg": 28.0}
#: the logger's clock at the twin's t = 0 [s]
OFFSET_S = 1.2345
#: the 1 kHz group's dropout (twin time) and the engine speed's short NaN run [s]
DROPOUT_S = (0.40, 0.46)
NAN_RUN_S = (0.600, 0.606)


@dataclass(frozen=True)
class Logged:
    """One logged channel: its name, the twin signal it measures, unit, sign, rate, noise and
    LSB (in its own unit), and its MDF group."""
    name: str
    signal: str
    unit: str
    rate_Hz: float
    noise: float
    lsb: float
    group: int
    sign: float = 1.0
    comment: str = ""


CHANNELS = (
    Logged("AccelX", "a_vehicle_m_s2", "m/s^2", 10000.0, 0.03, 0.002, 0, comment="longitudinal acceleration, IMU"),
    Logged("EngSpd", "w_engine_rad_s", "rpm", 1000.0, 2.0, 0.5, 1, comment="engine speed, crank sensor"),
    Logged("MG1Spd", "w_mg1_rad_s", "rpm", 1000.0, 3.0, 1.0, 1, sign=-1.0, comment="MG1 speed, resolver (inverter sign)"),
    Logged("MG2Spd", "w_mg2_rad_s", "rpm", 1000.0, 3.0, 1.0, 1, comment="MG2 speed, resolver"),
    Logged("MG1Trq", "T_mg1_Nm", "N.m", 100.0, 0.3, 0.5, 2, comment="MG1 torque, inverter estimate (CAN)"),
    Logged("VehSpd", "v_vehicle_m_s", "km/h", 100.0, 0.02, 0.01, 2, comment="vehicle speed (CAN)"),
    Logged("B1Press", "p_b1_Pa", "bar", 100.0, 0.02, 0.01, 2, comment="B1 line pressure (CAN)"),
)
#: listed in the map, not in the recording
MISSING = (Logged("MG2Trq", "T_mg2_Nm", "N.m", 100.0, 0.3, 0.5, 2, comment="MG2 torque (not logged)"),)
GROUP_NAMES = {0: "IMU 10 kHz", 1: "speeds 1 kHz", 2: "CAN 100 Hz"}


def twin_run(scenario: str | Path, overrides: dict, hidden: dict, t_end_after_ignition: float = 0.45):
    """The twin at the hidden values (the run the recording is made from)."""
    from twin import api
    sc = api.load_scenario(scenario, {**overrides, **hidden,
                                      "simulation.after_ignition_s": t_end_after_ignition})
    return api.run(sc)


def synthesise(res, seed: int = 37, channels=CHANNELS, offset_s: float = OFFSET_S, dropout=DROPOUT_S,
               nan_run=NAN_RUN_S, rates: dict | None = None) -> dict:
    """{group: (recording time, {channel name: values in its unit})} from a run (module docstring).
    ``rates``: {channel name: Hz} to log some channel at another rate."""
    rng = np.random.default_rng(seed)
    s = res.series
    t_tw = s["t_s"]
    t_end = float(t_tw[-1])
    groups: dict[int, tuple[np.ndarray, dict]] = {}
    for ch in channels:
        rate = (rates or {}).get(ch.name, ch.rate_Hz)
        key = ch.group if not rates or ch.name not in rates else 100 + len(groups)
        if key not in groups:
            n = int(math.floor(t_end * rate + 1e-9)) + 1
            groups[key] = (np.arange(n) / rate, {})
        t_g = groups[key][0]
        fac = unit_factor(ch.unit)[1]
        x = ch.sign * np.interp(t_g, t_tw, s[ch.signal]) / fac
        x = x + ch.noise * rng.standard_normal(len(x))
        x = np.round(x / ch.lsb) * ch.lsb
        if ch.name == "EngSpd" and nan_run:
            x[(t_g >= nan_run[0]) & (t_g < nan_run[1])] = np.nan
        groups[key][1][ch.name] = x
    out = {}
    for g, (t_g, chans) in groups.items():
        keep = np.ones(len(t_g), bool)
        if dropout and g == 1:                   # the 1 kHz group drops out
            keep = ~((t_g >= dropout[0]) & (t_g < dropout[1]))
        out[g] = (t_g[keep] + offset_s, {k: v[keep] for k, v in chans.items()})
    return out


def label(hidden: dict, seed: int, scenario: str) -> str:
    vals = ", ".join(f"{k} = {v:g}" for k, v in hidden.items())
    return (f"SYNTHETIC recording (not measured): the hevtwin twin of {scenario} at hidden values {vals}; "
            f"logger effects (rates, units, sign, quantisation, noise, offset {OFFSET_S:g} s, a missing channel, "
            f"a gap) added with seed {seed} by python -m twin.workflows.compare.make_recording")


def write_mdf(path: Path, groups: dict, comment: str, channels=CHANNELS) -> None:
    """The groups as an MDF 4.10 file (one data group per rate), through asammdf."""
    import datetime as dt
    from asammdf import MDF, Signal
    info = {c.name: c for c in channels}
    mdf = MDF(version="4.10")
    mdf.header.start_time = dt.datetime(2026, 1, 1, tzinfo=dt.timezone.utc)
    for g in sorted(groups):
        t, chans = groups[g]
        sigs = []
        for name, x in chans.items():
            c = info[name]
            if c.rate_Hz >= 5000:      # the IMU channel as int16 raw counts of one LSB, a linear conversion
                raw = np.round(x / c.lsb).astype(np.int16)
                sigs.append(Signal(raw, t, name=name, unit=c.unit, comment=c.comment,
                                   conversion={"a": c.lsb, "b": 0.0}))
            else:
                sigs.append(Signal(x.astype(np.float32), t, name=name, unit=c.unit, comment=c.comment))
        mdf.append(sigs, comment=GROUP_NAMES.get(g, f"{1 / np.median(np.diff(t)):.0f} Hz"))
    mdf.header.comment = comment
    # the file history block (MDF 4 wants one) at a fixed time, so the same seed gives the same bytes
    from asammdf.blocks.v4_blocks import FileHistory
    fh = FileHistory()
    fh.abs_time = int(mdf.header.start_time.timestamp() * 1e9)
    fh.comment = ("<FHcomment>\n<TX>SYNTHETIC recording written by hevtwin (make_recording)</TX>\n"
                  "<tool_id>hevtwin</tool_id>\n<tool_vendor>hevtwin</tool_vendor>\n<tool_version>1</tool_version>\n"
                  "</FHcomment>")
    mdf.file_history.append(fh)
    mdf.save(str(path), overwrite=True, add_history_block=False)
    mdf.close()


def write_csv(path: Path, groups: dict, comment: str, step_s: float = 1e-3, channels=CHANNELS,
              unit_in_name: bool = True) -> None:
    """The groups on one time column of ``step_s`` (faster channels as cell means, slower ones
    in their rows only, empty cells elsewhere and in gaps)."""
    t0 = min(float(t[0]) for t, _ in groups.values())
    t1 = max(float(t[-1]) for t, _ in groups.values())
    n = int(math.floor((t1 - t0) / step_s + 1e-9)) + 1
    rows_t = t0 + step_s * np.arange(n)
    info = {c.name: c for c in channels}
    cols, names = [], []
    for g in sorted(groups):
        t, chans = groups[g]
        idx = np.round((t - t0) / step_s).astype(int)
        for name, x in chans.items():
            col = np.full(n, np.nan)
            ok = (idx >= 0) & (idx < n)
            fast = np.median(np.diff(t)) < 0.5 * step_s
            if fast:              # cell means of the faster channel
                s = np.bincount(idx[ok], weights=np.nan_to_num(x[ok]), minlength=n)
                c = np.bincount(idx[ok], weights=np.isfinite(x[ok]).astype(float), minlength=n)
                with np.errstate(invalid="ignore", divide="ignore"):
                    col = np.where(c > 0, s / np.maximum(c, 1), np.nan)
            else:
                col[idx[ok]] = x[ok]
            cols.append(col)
            names.append(f"{name} [{info[name].unit}]" if unit_in_name else name)
    lines = [f"# {ln}" for ln in comment.split("; ")]
    lines.append(",".join(["time [s]"] + names))
    for i in range(n):
        cells = [f"{rows_t[i]:.4f}"] + ["" if not np.isfinite(c[i]) else f"{c[i]:.6g}" for c in cols]
        lines.append(",".join(cells))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def channel_map_text(channels=CHANNELS, missing=MISSING) -> str:
    """The channel map TOML of the logged channels (and the optional missing one)."""
    out = ["# Channel map of the SYNTHETIC recordings engine_start.csv / engine_start.mf4 (docs/trace.md):",
           "# recording channel -> the twin's signal (a column of timeseries.csv), with unit and sign.",
           "# The CSV's columns carry the unit in their names (\"EngSpd [rpm]\"); a name here matches",
           "# them by the part before the unit. x_twin = sign * scale * unit factor * x + offset.", ""]
    for c in list(channels) + list(missing):
        out.append(f"[channels.{c.name}]   # {c.comment}")
        out.append(f'signal = "{c.signal}"')
        out.append(f'unit = "{c.unit}"')
        if c.sign != 1.0:
            out.append("sign = -1              # the inverter counts MG1's speed the other way round")
        if c in missing:
            out.append("optional = true        # not logged in this recording: used without it")
        out.append("")
    return "\n".join(out)


def twin_csv(res, path: Path, step_s: float = 0.002, noise_fraction: float = 0.005, seed: int = 1,
             columns: list[str] | None = None) -> None:
    """A CSV of the twin's own timeseries.csv columns, every ``step_s``, with white noise of
    ``noise_fraction`` of each column's range (the stage and time exact): needs no channel map."""
    rng = np.random.default_rng(seed)
    s = res.series
    t = s["t_s"]
    k = max(1, int(round(step_s / float(np.median(np.diff(t))))))
    cols = columns or list(s)
    if "t_s" not in cols:
        cols = ["t_s"] + cols
    data = []
    for c in cols:
        x = np.asarray(s[c], float)[::k]
        if c not in ("t_s", "stage"):
            x = x + noise_fraction * float(np.ptp(x)) * rng.standard_normal(len(x))
        data.append(x)
    header = "# SYNTHETIC: the twin's own timeseries.csv columns, subsampled, with noise (seed %d)\n" % seed
    body = "\n".join(",".join(f"{v:.9g}" for v in row) for row in np.column_stack(data))
    path.write_text(header + ",".join(cols) + "\n" + body + "\n", encoding="utf-8")


FILES = ("engine_start.csv", "engine_start.mf4", "channels.toml")


def main(argv: list[str] | None = None) -> int:
    from twin.errors import HevtwinError
    from twin.scenario import parse_override
    ap = argparse.ArgumentParser(prog="python -m twin.workflows.compare.make_recording",
                                 description="write a SYNTHETIC engine-start recording (CSV, MF4, channel map)")
    ap.add_argument("--out", default=str(ROOT / "scenarios" / "traces"), metavar="DIR")
    ap.add_argument("--seed", type=int, default=37)
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "baseline.toml"))
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="scenario override of the run")
    ap.add_argument("--hide", action="append", metavar="KEY=VALUE",
                    help="a hidden value (default: the shipped recording's, HIDDEN)")
    ap.add_argument("--force", action="store_true")
    args = ap.parse_args(argv)
    try:
        from twin import outdir
        folder = outdir.claim(args.out, force=args.force, names=FILES, create=False)
        overrides = dict(parse_override(s) for s in args.set or [])
        hidden = dict(parse_override(s) for s in args.hide) if args.hide else dict(HIDDEN)
        res = twin_run(args.scenario, overrides, hidden)
        groups = synthesise(res, args.seed)
        scen = Path(args.scenario).name + "".join(f" --set {k}={v}" for k, v in overrides.items())
        text = label(hidden, args.seed, scen)
        folder = outdir.claim(args.out, force=args.force, names=FILES)
        with outdir.replacing(folder / "engine_start.csv") as tmp:
            write_csv(tmp, groups, text)
        with outdir.replacing(folder / "engine_start.mf4") as tmp:
            write_mdf(tmp, groups, text)
        outdir.write_text(folder / "channels.toml", channel_map_text())
    except HevtwinError as exc:
        print(f"make_recording: error: {exc}", file=sys.stderr)
        return 2
    for f in FILES:
        p = folder / f
        print(f"{p}  ({p.stat().st_size / 1e3:.0f} kB)")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
