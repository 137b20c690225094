"""The result of one run: metrics, time series, provenance; saving and plotting.

A result folder holds everything needed to rerun it exactly:
``scenario.toml`` (fully resolved), ``versions.json``, ``metrics.json``,
``timeseries.csv``, ``start.png`` and ``electrical.png``. All six are written beside
their names and renamed over them only when all are done (twin/outdir.py), so a failure
leaves the earlier results as they were, and no file hevtwin did not write is touched.
"""
from __future__ import annotations

import json
import math
import platform
import subprocess
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bodies.layout import INDEX

from .scenario import Scenario

PROJECT_ROOT = Path(__file__).resolve().parents[1]


def versions() -> dict:
    import exudyn
    import matplotlib
    import scipy
    from importlib import metadata
    try:
        hv = metadata.version("hevtwin")
    except metadata.PackageNotFoundError:
        hv = "source"
    v = {"hevtwin": hv, "python": platform.python_version(), "exudyn": exudyn.__version__,
         "numpy": np.__version__, "scipy": scipy.__version__, "matplotlib": matplotlib.__version__,
         "platform": platform.platform()}
    try:
        out = subprocess.run(["git", "-C", str(PROJECT_ROOT), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5)
        if out.returncode == 0:
            v["git_commit"] = out.stdout.strip()
            dirty = subprocess.run(["git", "-C", str(PROJECT_ROOT), "status", "--porcelain"],
                                   capture_output=True, text=True, timeout=5).stdout.strip()
            v["git_dirty"] = bool(dirty)
    except (OSError, subprocess.SubprocessError):
        pass
    return v


def _setting_event(m: dict) -> str:
    """', at t s in the <phase>: <cause>' of the phase whose peak is j_max (twin/jerk_events.py)."""
    top = next((p for p in m.get("jerk_phases") or () if p["phase"] == m.get("j_max_phase")), None)
    return "" if top is None else f"   at {top['t_s']:.3f} s, {top['phase']}: {top['event']}"


@dataclass
class Result:
    scenario: Scenario
    metrics: dict
    series: dict                 # name -> ndarray on the output grid (column name carries the unit)
    ecu_log: dict
    info: dict = field(default_factory=dict)

    # --- presentation ---
    def summary(self) -> str:
        m = self.metrics
        fmt = lambda v, spec: "—" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)
        lines = [
            f"status        {m['status']}{'  (' + m['message'] + ')' if m.get('message') else ''}",
            f"j_max         {fmt(m['j_max'], '.1f')} m/s³" + _setting_event(m),
            f"t_start       {fmt(m['t_start'], '.3f')} s   (t0 = {fmt(m['t0'], '.3f')} s, tf = {fmt(m['tf'], '.3f')} s)",
            f"comfort       W_d r.m.s. {fmt(m.get('a_w_rms'), '.3f')} m/s², VDV {fmt(m.get('vdv'), '.3f')} m/s^1.75, "
            f"MTVV {fmt(m.get('mtvv'), '.3f')} m/s², peak-to-peak {fmt(m.get('a_pp'), '.2f')} m/s² (ISO 2631-1)",
            f"sim / wall    {m['sim_time_s']:.3f} s / {m['wall_s']:.3f} s   (real-time factor {m['real_time_factor']:.1f})",
        ]
        if m.get("jerk_phases"):
            lines.insert(2, "jerk phases   " + " · ".join(f"{p['phase']} {p['j_max']:.1f}" for p in m["jerk_phases"])
                         + " m/s³ (largest |jerk| of each)")
        if m.get("posterior"):
            from .bands import summary_line
            lines.insert(3, "posterior     " + summary_line(m["posterior"]))
        if m.get("tds_twist_peak_deg") is not None:
            margin = m["tds_stop_margin_deg"]
            where = f"{margin:.1f}° short of its end stop" if margin > 0 else f"{-margin:.1f}° into its end stop"
            lines.append(f"damper        twist peak {m['tds_twist_peak_deg']:.1f}° ({where})")
        log = self.ecu_log
        if log and "limits_mask" in log:
            from .metrics import limits_binding_spans
            spans = limits_binding_spans(log["t"], log["limits_mask"])
            total = len(log["t"])                        # the counts are over the whole run's samples
            cut = ", ".join(f"{k.replace('_', ' ')} {n} of {total} samples ({a:.2f}–{b:.2f} s)"
                            for k, (n, a, b) in spans.items())
            lines.append(f"limits        {cut or 'none cut a motor command'}")
        if m.get("solver_retry"):
            fix = ", ".join(f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {str(v).lower()}"
                            for k, v in m["solver_retry"]["with"].items())
            lines.append(f"note          the default solve failed ({m['solver_retry']['after'].split(' (')[0]}); "
                         f"rerun with {fix}")
        if self.info.get("ignored_keys"):
            lines.append("note          the models of this run ignore " + ", ".join(self.info["ignored_keys"]))
        return "\n".join(lines)

    def envelopes(self) -> dict:
        """Torque envelopes of both motors at the run's highest and lowest bus voltage, over the
        speed range the run used: {motor: {label: (speeds rad/s, max torques N·m)}} (for plots;
        computed on demand, not by every run)."""
        from .assembly import make_motors
        u = np.asarray(self.ecu_log["u_dc_V"])
        out = {}
        for name, motor in zip(("mg1", "mg2"), make_motors(self.scenario)):
            w_run = np.abs(self.series[f"w_{name}_rad_s"])
            w_top = max(1.3 * float(w_run.max()), 1.2 * motor.base_speed_rad_s(float(u.max())))
            w = np.linspace(-w_top, w_top, 161)
            out[name] = {f"max {u.max():.0f} V": (w.tolist(), [motor.max_torque_Nm(x, float(u.max())) for x in w]),
                         f"min {u.min():.0f} V": (w.tolist(), [motor.max_torque_Nm(x, float(u.min())) for x in w])}
        return out

    def plot(self, path: str | Path | None = None):
        from .plotting import plot_start
        return plot_start(self, path)

    def plot_electrical(self, path: str | Path | None = None):
        from .plotting import plot_electrical
        return plot_electrical(self, path)

    # --- persistence ---
    #: the files a results folder holds (save writes exactly these)
    FILES = ("scenario.toml", "versions.json", "metrics.json", "timeseries.csv", "start.png", "electrical.png")

    def save(self, out_dir: str | Path, force: bool = False, figures=None) -> Path:
        """Write the results folder (checked as twin.outdir.claim checks it: a folder holding files
        hevtwin did not write is refused unless ``force``). Each file is written beside its name
        and renamed over it; no other file is touched. ``figures``: a twin.figure_workers.
        FigureWorkers to draw the PNGs in (made before the run, its workers import matplotlib
        meanwhile); by default one is made here."""
        from . import outdir
        from .figure_workers import FigureWorkers
        folder = outdir.claim(out_dir, force=force, names=self.FILES)
        own = figures is None
        figures = FigureWorkers() if own else figures
        try:
            # every file is staged beside its name first; only when all six are written are they
            # renamed into place, one after the other (a failure replaces none of them)
            with ExitStack() as stage:
                tmp = {name: stage.enter_context(outdir.replacing(folder / name)) for name in self.FILES}
                figures_done = figures.start([("plot_electrical", self, tmp["electrical.png"],  # the slower first
                                               {"envelopes": self.envelopes()}),
                                              ("plot_start", self, tmp["start.png"], {})])
                names = list(self.series)
                data = np.column_stack([self.series[n] for n in names])
                tmp["scenario.toml"].write_text(self.scenario.to_toml(), encoding="utf-8")
                tmp["versions.json"].write_text(json.dumps(versions(), indent=2) + "\n", encoding="utf-8")
                tmp["metrics.json"].write_text(json.dumps(_jsonable(self.metrics), indent=2) + "\n", encoding="utf-8")
                np.savetxt(tmp["timeseries.csv"], data, delimiter=",", header=",".join(names), comments="", fmt="%.9g")
                figures_done()
        finally:
            if own:
                figures.close()
        return folder


def jsonable(obj):
    """Plain JSON types for metrics and reports: numpy scalars unwrapped, non-finite floats as
    null, dataclasses as dicts."""
    import dataclasses
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return jsonable(dataclasses.asdict(obj))
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (np.floating, float)):
        return None if not math.isfinite(float(obj)) else float(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


_jsonable = jsonable


def build_series(raw, p, jerk_trace: np.ndarray) -> dict:
    """Named, unit-suffixed time series on the output grid."""
    s = raw.series
    t = s["t"]
    r_over_i0 = p.vehicle["wheel_radius_m"] / p.i0
    log = raw.ecu_log
    # ECU-rate signals, held between samples (zero-order hold), onto the output grid
    k = np.clip(np.searchsorted(log["t"], t, side="right") - 1, 0, max(len(log["t"]) - 1, 0))
    out = {"t_s": t}
    for name in ("engine", "carrier", "sun1", "mg1", "sun2", "mg2", "ring"):
        out[f"w_{name}_rad_s"] = s[f"w_{name}"]
    out["v_vehicle_m_s"] = s["w_vehicle"] * r_over_i0
    out["a_vehicle_m_s2"] = s["a_vehicle"] * r_over_i0
    out["jerk_m_s3"] = jerk_trace
    out["T_mg1_Nm"] = s["T_mg1"]
    out["T_mg2_Nm"] = s["T_mg2"]
    out["T_engine_Nm"] = s["T_engine"]
    out["T_mg1_cmd_Nm"] = log["t_mg1_cmd"][k]
    out["T_mg2_cmd_Nm"] = log["t_mg2_cmd"][k]
    out["T_brake_b1_Nm"] = log["t_brake"][k]
    out["p_b1_Pa"] = log["b1_pressure_Pa"][k]
    out["tds_twist_rad"] = s["q_carrier"] - s["q_engine"]
    ti = next(sp for sp in p.springs if (sp.i, sp.j) == (INDEX["ring"], INDEX["vehicle"]))
    out["T_ti_shaft_Nm"] = ti.k * (s["q_ring"] - s["q_vehicle"]) + ti.c * (s["w_ring"] - s["w_vehicle"])
    for col in ("P_bus_W", "P_mg1_W", "P_mg2_W", "P_charge_limit_W", "P_discharge_limit_W", "u_dc_V",
                "i_batt_A", "soc_pct"):
        out[col] = log[col][k]
    out["stage"] = log["stage"][k]
    return out
