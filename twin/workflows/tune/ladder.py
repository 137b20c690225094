"""Solver tuning: run a scenario over a ladder of solver settings against a fine reference.

    hevtwin tune SCENARIO [--tol-jerk 0.01] [--tol-jerk-trace 0.05] [--tol-tstart S]
                 [--tol-speed 0.01] [--tol-accel X] [--ladder default|quick]
                 [--write-back FILE] [--out DIR] [--serve [--port N]]

A *setting* is (integrator, step h, generalized-alpha rho_inf, ECU sample time,
output sample time). The default ladder varies the integrator and step, and around
three steps the spectral radius, the ECU sample time and the output sample time, one
at a time. Each setting is run (wall time = min over a few repeats, the machine is
noisy) and compared with a *reference* run: generalized-alpha at h = 2e-5 s with the
scenario's rho_inf, ECU and output sample times.

Why h = 2e-5 for the reference: it is converged to well below the tolerances (j_max moves
< 0.1 % to 1e-5) at a quarter of the cost. ECU samples are taken at the first solver step
within half a step of their due time; ``ecu_slips`` still counts any sample that comes a
step late (flagged ``ecu-slip``), as a guard on the clock.

Errors (``trace_error``). The common grid is the reference's output times from the
reference's B1 release to the end of the shorter run; the candidate is linearly
interpolated onto it. Trace errors are max |candidate − reference| divided by the
reference's max |value| on that grid (vehicle acceleration, jerk, engine speed);
the j_max error is |Δj_max| / j_max,ref; the t_start error is absolute, in s.

A setting *qualifies* when it ran, reached the same status as the reference, and
every checked error is within its tolerance; the recommendation is the qualifying
setting with the least wall time (the reference itself is never recommended: it is
not verified against anything finer). A setting that raised SimulationError is
``diverged``; one with non-finite output, or an error > 10× its tolerance that is
still growing at the end of the run, is ``unstable``.
"""
from __future__ import annotations

import csv
import json
import math
import os
import re
import sys
import time
import tomllib
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from twin.result import jsonable as _jsonable
from twin.errors import ScenarioError, SimulationError

# --- the ladder ------------------------------------------------------------------------------

INTEGRATOR_ORDER = ("generalized_alpha", "trapezoidal", "rk44")
#: steps tried per integrator (all divide the default 0.5 ms output / 1 ms ECU sample times).
#: rk44 is unstable above h ≈ 2.5e-5 on this model (mesh modes up to ~16 kHz): 5e-5 is in the
#: ladder on purpose, as the stability probe, and is expected to be flagged ``diverged``.
STEPS = {
    "generalized_alpha": (5e-5, 1e-4, 2.5e-4, 5e-4, 1e-3, 2e-3),
    "trapezoidal": (1e-4, 2.5e-4, 5e-4, 1e-3),
    "rk44": (2e-5, 2.5e-5, 5e-5),
}
IMPLICIT_FALLBACK_STEPS = (1e-4, 5e-4, 1e-3)
#: steps around which rho_inf, the ECU sample time and the output sample time are varied
PROBE_STEPS = (1e-4, 5e-4, 1e-3)
SPECTRAL_RADII = (0.0, 0.5, 1.0)
ECU_FACTORS = (2, 5)          # × the scenario's control.sample_time_s
OUTPUT_FACTORS = (2, 4)       # × the scenario's output.sample_time_s
QUICK_STEPS = (1e-4, 5e-4, 1e-3)

REFERENCE_INTEGRATOR = "generalized_alpha"
REFERENCE_STEP_S = 2e-5

_MULTIPLE_RTOL = 1e-6


@dataclass(frozen=True)
class Setting:
    """One point of the ladder: the solver keys of a scenario."""
    integrator: str
    step_s: float
    spectral_radius: float
    control_sample_s: float
    output_sample_s: float

    def overrides(self) -> dict[str, Any]:
        return {"solver.integrator": self.integrator, "solver.step_s": self.step_s,
                "solver.spectral_radius": self.spectral_radius,
                "control.sample_time_s": self.control_sample_s,
                "output.sample_time_s": self.output_sample_s}

    def key(self) -> tuple:
        return (self.integrator, _r(self.step_s), _r(self.spectral_radius), _r(self.control_sample_s),
                _r(self.output_sample_s))

    def label(self) -> str:
        s = f"{self.integrator} h={self.step_s:g}"
        if self.integrator == "generalized_alpha":
            s += f" rho={self.spectral_radius:g}"
        return s + f" ecu={self.control_sample_s:g} out={self.output_sample_s:g}"


def _r(x: float) -> float:
    return float(f"{x:.9g}")


def order_key(s: Setting) -> tuple:
    """Ladder order: integrator (INTEGRATOR_ORDER), then step, ECU and output sample time
    ascending, then rho_inf descending (less numerical damping first)."""
    i = INTEGRATOR_ORDER.index(s.integrator) if s.integrator in INTEGRATOR_ORDER else len(INTEGRATOR_ORDER)
    return (i, s.integrator, s.step_s, s.control_sample_s, s.output_sample_s, -s.spectral_radius)


def is_multiple(a: float, h: float) -> bool:
    """a is a whole number (≥ 1) of steps h."""
    if h <= 0 or a <= 0:
        return False
    n = round(a / h)
    return n >= 1 and abs(a - n * h) <= _MULTIPLE_RTOL * a


def snap_up(a: float, h: float) -> float:
    """The smallest whole multiple of h that is ≥ a (a itself when it already is one)."""
    if is_multiple(a, h):
        return a
    return _r(max(1, math.ceil(a / h - 1e-9)) * h)


def validate_setting(s: Setting) -> list[str]:
    """What is wrong with a setting (empty when it is valid). Sample times must be whole
    multiples of the step: the ECU then samples on its own grid, and the output grid is
    uniform, which the jerk filter assumes (a 0.5 ms output at h = 2e-4 records at
    alternating 0.4/0.6 ms and inflates j_max by ~8 %)."""
    p = []
    if s.integrator not in INTEGRATOR_ORDER:
        p.append(f"unknown integrator {s.integrator!r}")
    if not (s.step_s > 0 and math.isfinite(s.step_s)):
        p.append(f"step {s.step_s!r} must be > 0")
        return p
    if not 0.0 <= s.spectral_radius <= 1.0:
        p.append(f"spectral radius {s.spectral_radius:g} outside [0, 1]")
    for name, v in (("ECU sample time", s.control_sample_s), ("output sample time", s.output_sample_s)):
        if v < s.step_s * (1 - _MULTIPLE_RTOL):
            p.append(f"{name} {v:g} s is shorter than the step {s.step_s:g} s")
        elif not is_multiple(v, s.step_s):
            p.append(f"{name} {v:g} s is not a whole multiple of the step {s.step_s:g} s")
    return p


def base_setting(sc) -> Setting:
    """The scenario's own solver setting."""
    return Setting(sc["solver.integrator"], sc["solver.step_s"], sc["solver.spectral_radius"],
                   sc["control.sample_time_s"], sc["output.sample_time_s"])


def reference_setting(base: Setting, integrator: str = REFERENCE_INTEGRATOR,
                      step_s: float = REFERENCE_STEP_S) -> Setting:
    ref = Setting(integrator, step_s, base.spectral_radius, base.control_sample_s, base.output_sample_s)
    problems = validate_setting(ref)
    if problems:
        raise ScenarioError("reference setting: " + "; ".join(problems)
                            + " (choose --ref-step so that it divides the ECU and output sample times)")
    return ref


def _fit(s: Setting) -> Setting:
    """Raise the sample times to whole multiples of the step (coarse steps need that)."""
    return replace(s, control_sample_s=snap_up(s.control_sample_s, s.step_s),
                   output_sample_s=snap_up(s.output_sample_s, s.step_s))


def finish_ladder(rows: Iterable[Setting], reference: Setting | None = None) -> list[Setting]:
    """Valid, distinct settings (the reference left out), in ladder order."""
    seen = set() if reference is None else {reference.key()}
    out = []
    for s in rows:
        if validate_setting(s) or s.key() in seen:
            continue
        seen.add(s.key())
        out.append(s)
    return sorted(out, key=order_key)


def default_ladder(base: Setting, reference: Setting | None = None,
                   integrators: Iterable[str] = INTEGRATOR_ORDER) -> list[Setting]:
    rows = []
    for integ in integrators:
        for h in STEPS.get(integ, IMPLICIT_FALLBACK_STEPS):
            rows.append(_fit(Setting(integ, h, base.spectral_radius, base.control_sample_s, base.output_sample_s)))
    ga = "generalized_alpha"
    if ga in integrators:
        for h in PROBE_STEPS:
            for rho in SPECTRAL_RADII:
                rows.append(_fit(Setting(ga, h, rho, base.control_sample_s, base.output_sample_s)))
            for k in ECU_FACTORS:
                rows.append(_fit(Setting(ga, h, base.spectral_radius, _r(k * base.control_sample_s),
                                         base.output_sample_s)))
            for k in OUTPUT_FACTORS:
                rows.append(_fit(Setting(ga, h, base.spectral_radius, base.control_sample_s,
                                         _r(k * base.output_sample_s))))
    return finish_ladder(rows, reference)


def quick_ladder(base: Setting, reference: Setting | None = None) -> list[Setting]:
    """Three generalized-alpha steps at the scenario's sample times."""
    return finish_ladder((_fit(Setting("generalized_alpha", h, base.spectral_radius, base.control_sample_s,
                                       base.output_sample_s)) for h in QUICK_STEPS), reference)


LADDERS = {"default": default_ladder, "quick": quick_ladder}

# --- errors ----------------------------------------------------------------------------------


@dataclass
class TraceError:
    abs_max: float          # max |candidate − reference| on the common grid
    rel_max: float          # abs_max / max |reference| on that grid
    t_at_s: float           # where the largest error occurs
    growing: bool           # error still growing at the end of the grid (see growing())


def common_grid(t_ref: np.ndarray, t: np.ndarray, t_from: float | None = None) -> np.ndarray:
    """Boolean mask of the reference's times that the candidate also covers (from t_from on)."""
    lo = max(float(t_ref[0]), float(t[0]), -math.inf if t_from is None else t_from)
    hi = min(float(t_ref[-1]), float(t[-1]))
    return (t_ref >= lo - 1e-12) & (t_ref <= hi + 1e-12)


def growing(e: np.ndarray, segments: int = 10) -> bool:
    """An error still growing at the end of the window, as an instability does: the error's
    envelope (max per tenth of the window) is at least half its peak in the last tenth, rose over
    the last three tenths, and is ≥ 10× what it was at mid-window. A stable but inaccurate run's
    error peaks at transients, and one shifted in time (a later ignition) stays about level."""
    a = np.abs(np.asarray(e, dtype=float))
    if a.size and not np.all(np.isfinite(a)):
        return True
    if a.size < 2 * segments:
        return False
    env = np.array([seg.max() for seg in np.array_split(a, segments)])
    peak = float(env.max())
    if peak <= 0.0:
        return False
    last = env[-1]
    return bool(last >= 0.5 * peak and env[-1] >= env[-2] >= env[-3] and last >= 10.0 * env[segments // 2])


def trace_error(t_ref, y_ref, t, y, t_from: float | None = None) -> TraceError:
    """Max error of y(t) against y_ref(t_ref) on the reference's grid (see module doc)."""
    t_ref, y_ref, t, y = (np.asarray(v, dtype=float) for v in (t_ref, y_ref, t, y))
    m = common_grid(t_ref, t, t_from)
    if not m.any():
        return TraceError(math.inf, math.inf, math.nan, False)
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(t))):
        return TraceError(math.inf, math.inf, math.nan, True)
    grid = t_ref[m]
    e = np.interp(grid, t, y) - y_ref[m]
    k = int(np.argmax(np.abs(e)))
    abs_max = float(abs(e[k]))
    scale = float(np.max(np.abs(y_ref[m])))
    rel = abs_max / scale if scale > 0 else (0.0 if abs_max == 0 else math.inf)
    return TraceError(abs_max, rel, float(grid[k]), growing(e))


def rel_diff(x: float | None, ref: float | None) -> float:
    if x is None or ref is None:
        return 0.0 if x is None and ref is None else math.inf
    if not (math.isfinite(x) and math.isfinite(ref)):
        return math.inf
    if ref == 0:
        return 0.0 if x == 0 else math.inf
    return abs(x - ref) / abs(ref)


def abs_diff(x: float | None, ref: float | None) -> float:
    if x is None or ref is None:
        return 0.0 if x is None and ref is None else math.inf
    return abs(x - ref) if math.isfinite(x) and math.isfinite(ref) else math.inf


def ecu_slips(t_log, ts: float, h: float) -> int:
    """ECU samples that came a solver step (or more) off their nominal time k·ts (k ≥ 1;
    the first sample is taken at the first step)."""
    t = np.asarray(t_log, dtype=float)[1:]
    if t.size == 0:
        return 0
    k = np.round(t / ts)
    return int(np.sum(np.abs(t - k * ts) > 0.5 * h))


TRACES = {"jerk": "jerk_m_s3", "accel": "a_vehicle_m_s2", "speed": "w_engine_rad_s"}


def compare(ref: dict, run: dict) -> tuple[dict, dict]:
    """Errors of one run against the reference. Both dicts: ``metrics`` (j_max, t_start,
    t_release) and ``series`` (t_s and the TRACES columns). Returns (errors, trace details):
    errors = j_max (relative), t_start (absolute, s), jerk / accel / speed (relative traces)."""
    t_from = ref["metrics"].get("t_release")
    errs = {"j_max": rel_diff(run["metrics"]["j_max"], ref["metrics"]["j_max"]),
            "t_start": abs_diff(run["metrics"]["t_start"], ref["metrics"]["t_start"])}
    detail = {}
    for name, col in TRACES.items():
        te = trace_error(ref["series"]["t_s"], ref["series"][col], run["series"]["t_s"], run["series"][col], t_from)
        errs[name] = te.rel_max
        detail[name] = te
    return errs, detail


# --- tolerances, rows and the recommendation --------------------------------------------------

CRITERIA = ("j_max", "jerk", "speed", "accel", "t_start")
CRITERION_TEXT = {"j_max": "j_max (rel.)", "jerk": "jerk trace (rel.)", "speed": "engine speed trace (rel.)",
                  "accel": "vehicle accel. trace (rel.)", "t_start": "t_start (abs., s)"}
UNSTABLE_FACTOR = 10.0


@dataclass
class Tolerances:
    """Each None = reported, not checked. t_start defaults to one ECU sample time of the
    scenario (t_start is measured on that grid). The jerk *trace* default is looser than
    j_max's: the TDS friction washers stick at slightly different twists for different steps,
    which moves the post-ignition jerk wiggles by 1–3 % of j_max even between h = 1e-5 and
    2e-5, so a 1 % trace tolerance cannot be verified on the baseline."""
    j_max: float | None = 0.01
    jerk: float | None = 0.05
    speed: float | None = 0.01
    accel: float | None = None
    t_start: float | None = None

    def checked(self) -> dict[str, float]:
        return {k: v for k, v in asdict(self).items() if v is not None}


@dataclass
class Row:
    setting: Setting
    is_reference: bool = False
    status: str = "ok"                  # ok | not_started | diverged | unstable | invalid
    message: str = ""
    wall_s: float | None = None         # min over the repeats
    wall_all_s: list = field(default_factory=list)
    sim_time_s: float | None = None
    rtf: float | None = None
    j_max: float | None = None
    t_start: float | None = None
    errors: dict = field(default_factory=dict)
    error_at_s: dict = field(default_factory=dict)
    growing: dict = field(default_factory=dict)
    failed: list = field(default_factory=list)
    ecu_slips: int = 0
    recommended: bool = False

    @property
    def ran(self) -> bool:
        return self.status in ("ok", "not_started", "unstable")

    @property
    def qualifies(self) -> bool:
        return not self.is_reference and self.status in ("ok", "not_started") and not self.failed

    def flags(self) -> str:
        f = []
        if self.is_reference:
            f.append("REF")
        if self.recommended:
            f.append("RECOMMENDED")
        if self.status == "diverged":
            f.append("DIVERGED")
        elif self.status == "unstable":
            f.append("UNSTABLE")
        elif self.status == "invalid":
            f.append("INVALID")
        elif not self.is_reference:
            f.append("ok" if not self.failed else "over:" + ",".join(self.failed))
        if self.ecu_slips:
            f.append(f"ecu-slip x{self.ecu_slips}")
        return " ".join(f)


def evaluate(row: Row, tol: Tolerances, ref_status: str = "ok") -> Row:
    """Fill row.failed from its errors, and mark it unstable when an error is far over its
    tolerance and still growing (or non-finite)."""
    if not row.ran:
        row.failed = []
        return row
    checked = tol.checked()
    row.failed = [c for c in CRITERIA if c in checked and not (row.errors.get(c, math.inf) <= checked[c])]
    if row.status != ref_status and not row.is_reference:
        row.failed.append("status")
    nonfinite = any(not math.isfinite(row.errors.get(c, 0.0)) for c in TRACES)
    far = [c for c in TRACES if c in checked and row.errors.get(c, 0.0) > UNSTABLE_FACTOR * checked[c]
           and row.growing.get(c)]
    if nonfinite or far or (row.j_max is not None and not math.isfinite(row.j_max)):
        row.status = "unstable"
        row.message = row.message or ("non-finite output" if nonfinite else
                                      "error " + ", ".join(far) + f" > {UNSTABLE_FACTOR:g}x tolerance and growing")
    return row


def common_failures(rows: list[Row], share: float = 0.75) -> list[str]:
    """A note for each criterion that most of the ladder fails: then the reference itself, or a
    threshold in the model (an ignition speed barely reached), is the likely cause, not the steps."""
    ran = [r for r in rows if r.ran and not r.is_reference]
    if len(ran) < 4:
        return []
    common = [(c, sum(c in r.failed for r in ran)) for c in (*CRITERIA, "status")]
    common = [(c, n) for c, n in common if n >= share * len(ran)]
    if not common:
        return []
    what = ", ".join(f"{CRITERION_TEXT.get(c, c)} ({n} of {len(ran)})" for c, n in common)
    return [f"most settings fail {what} against the reference: the reference may be the odd one out, or "
            "the model sensitive there (e.g. an ignition speed barely reached); compare with --ref-step 1e-5 "
            "or --ref-integrator rk44"]


@dataclass
class Recommendation:
    row: Row | None
    reason: str
    near: list = field(default_factory=list)   # other qualifying rows within 10 % of its cost


def recommend(rows: list[Row], tol: Tolerances | None = None, near_frac: float = 0.10) -> Recommendation:
    """Cheapest (least wall time) qualifying setting; refuses (row None) when none qualifies.
    With `tol`, settings within `near_frac` of the least wall time count as equally cheap and
    the one with the most margin to the tolerances is taken."""
    ok = [r for r in rows if r.qualifies and r.wall_s is not None and math.isfinite(r.wall_s)]
    if not ok:
        ran = [r for r in rows if r.ran and not r.is_reference]
        why = "no setting of the ladder is within the tolerances"
        if ran:
            best = {}
            for r in ran:
                for c in r.failed:
                    if c in r.errors and (c not in best or r.errors[c] < best[c]):
                        best[c] = r.errors[c]
            if best:
                why += " (smallest errors over the ladder: " + ", ".join(
                    f"{c} {_fmt_err(c, v)}" for c, v in best.items()) + ")"
        return Recommendation(None, why)
    ok.sort(key=lambda r: (r.wall_s, order_key(r.setting)))
    cheapest = ok[0].wall_s
    tied = [r for r in ok if r.wall_s <= cheapest * (1 + near_frac)]
    if tol is not None and len(tied) > 1:
        # wall times are noisy (±10 % between repeats on a busy machine): among the settings that
        # cost within near_frac of the cheapest, take the one with the most margin to its tolerances
        best = min(tied, key=lambda r: (margin(r, tol), r.wall_s, order_key(r.setting)))
        why = (f"cheapest of {len(ok)} qualifying settings (of the {len(tied)} within {near_frac:.0%} of the least "
               f"wall time, the one with the largest margin: worst error/tolerance {margin(best, tol):.2f})")
    else:
        best = ok[0]
        why = f"cheapest of {len(ok)} qualifying settings"
    near = [r for r in tied if r is not best]
    return Recommendation(best, why, near)


def margin(row: Row, tol: Tolerances) -> float:
    """Worst error / tolerance over the checked criteria (< 1 = within all tolerances)."""
    return max((row.errors.get(c, math.inf) / v for c, v in tol.checked().items()), default=0.0)


# --- running ---------------------------------------------------------------------------------

KEEP_SERIES = ("t_s", "jerk_m_s3", "a_vehicle_m_s2", "w_engine_rad_s", "T_mg1_Nm", "T_mg2_Nm")


def run_once(sc, setting: Setting) -> dict:
    """One run of the scenario at a setting: metrics, kept series, ECU log times.
    Raises ScenarioError / SimulationError."""
    from twin import api
    import exudyn
    exudyn.config.suppressWarnings = True
    res = api.run(sc, setting.overrides())
    m = res.metrics
    return {"metrics": {k: m.get(k) for k in ("j_max", "t_start", "t0", "tf", "t_release", "status", "message",
                                                 "wall_s", "sim_time_s", "real_time_factor", "ignored_keys")},
            "series": {k: np.asarray(res.series[k], dtype=float) for k in KEEP_SERIES},
            "ecu_slips": ecu_slips(res.ecu_log["t"], setting.control_sample_s, setting.step_s)}


def _row_from_run(setting: Setting, out: dict, walls: list[float], is_reference=False) -> Row:
    m = out["metrics"]
    wall = min(walls)
    return Row(setting=setting, is_reference=is_reference, status=m["status"], message=m.get("message") or "",
               wall_s=wall, wall_all_s=walls, sim_time_s=m["sim_time_s"],
               rtf=m["sim_time_s"] / wall if wall > 0 else math.inf, j_max=m["j_max"], t_start=m["t_start"],
               ecu_slips=out["ecu_slips"])


def measure(sc, setting: Setting, repeat: int = 1) -> tuple[dict, list[float]]:
    """Run a setting `repeat` times: the first run's output (runs are deterministic) and all
    wall times."""
    out = run_once(sc, setting)
    walls = [out["metrics"]["wall_s"]]
    while len(walls) < repeat:
        walls.append(run_once(sc, setting)["metrics"]["wall_s"])
    return out, walls


@dataclass
class TuneReport:
    scenario: str
    engine_model: str
    reference: Row
    rows: list
    tolerances: Tolerances
    recommendation: Recommendation
    total_wall_s: float
    notes: list = field(default_factory=list)

    # -- text --
    def table(self) -> str:
        return format_table(self)

    def to_json(self) -> dict:
        def row(r: Row):
            d = {**{k: v for k, v in asdict(r).items() if k not in ("setting",)},
                 "setting": asdict(r.setting), "flags": r.flags(), "qualifies": r.qualifies}
            return _jsonable(d)
        rec = self.recommendation
        return _jsonable({
            "scenario": self.scenario, "engine_model": self.engine_model,
            "tolerances": asdict(self.tolerances),
            "error_definition": ERROR_DEFINITION,
            "reference": row(self.reference), "rows": [row(r) for r in self.rows],
            "recommendation": None if rec.row is None else {"setting": asdict(rec.row.setting),
                                                            "overrides": rec.row.setting.overrides(),
                                                            "wall_s": rec.row.wall_s},
            "recommendation_reason": rec.reason, "total_wall_s": self.total_wall_s, "notes": self.notes})

    def save(self, out_dir: str | Path) -> Path:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "tune_table.txt").write_text(self.table() + "\n")
        (out_dir / "tune.json").write_text(json.dumps(self.to_json(), indent=2) + "\n")
        with (out_dir / "tune.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["integrator", "step_s", "spectral_radius", "control_sample_s", "output_sample_s", "status",
                        "wall_s", "real_time_factor", "j_max", "t_start", "err_j_max_rel", "err_jerk_rel",
                        "err_accel_rel", "err_speed_rel", "err_t_start_s", "ecu_slips", "qualifies", "flags"])
            for r in [self.reference, *self.rows]:
                s = r.setting
                w.writerow([s.integrator, s.step_s, s.spectral_radius, s.control_sample_s, s.output_sample_s, r.status,
                            r.wall_s, r.rtf, r.j_max, r.t_start, *(r.errors.get(c) for c in
                                                                   ("j_max", "jerk", "accel", "speed", "t_start")),
                            r.ecu_slips, r.qualifies, r.flags()])
        plot_error_vs_cost(self, out_dir / "error_vs_cost.png")
        return out_dir


ERROR_DEFINITION = ("errors against the reference on a common grid (the reference's output times from its B1 "
                    "release to the end of the shorter run; the candidate linearly interpolated): trace errors "
                    "(jerk, vehicle acceleration a_v, engine speed w_e) are max |candidate - reference| relative "
                    "to the reference's max |value| on that grid; j_max error relative; t_start error absolute")


def tune(sc, ladder: list[Setting], reference: Setting, tol: Tolerances, repeat: int = 3,
         log: Callable[[str], None] | None = None, repeat_below_s: float = 0.6) -> TuneReport:
    """Run the reference and every ladder setting; compare, flag and recommend. Settings whose
    first run took less than `repeat_below_s` are run `repeat` times in all (min wall kept)."""
    log = log or (lambda s: None)
    t_wall0 = time.perf_counter()
    if tol.t_start is None:
        tol = replace(tol, t_start=sc["control.sample_time_s"])
    log(f"reference  {reference.label()} ...")
    try:
        ref_out, ref_walls = measure(sc, reference, repeat=1)
    except SimulationError as exc:
        raise SimulationError(f"the reference run ({reference.label()}) failed: {exc}") from None
    ref_row = _row_from_run(reference, ref_out, ref_walls, is_reference=True)
    ref_row.errors = {c: 0.0 for c in CRITERIA}
    notes = []
    if ref_row.ecu_slips:
        notes.append(f"the reference's ECU sampled {ref_row.ecu_slips} times a step late (float time round-off): "
                     "choose another --ref-step")
    rows = []
    for i, s in enumerate(ladder, 1):
        problems = validate_setting(s)
        if problems:
            rows.append(Row(setting=s, status="invalid", message="; ".join(problems)))
            continue
        try:
            out, walls = measure(sc, s, repeat=1)
        except SimulationError as exc:
            rows.append(Row(setting=s, status="diverged", message=one_line(exc)))
            log(f"[{i:2d}/{len(ladder)}] {s.label():60s} DIVERGED: {one_line(exc)}")
            continue
        except ScenarioError as exc:
            rows.append(Row(setting=s, status="invalid", message=one_line(exc)))
            continue
        row = _row_from_run(s, out, walls)
        errs, detail = compare(ref_out, out)
        row.errors = errs
        row.error_at_s = {k: d.t_at_s for k, d in detail.items()}
        row.growing = {k: d.growing for k, d in detail.items()}
        evaluate(row, tol, ref_row.status)
        rows.append(row)
        log(f"[{i:2d}/{len(ladder)}] {s.label():60s} wall {row.wall_s:.3f} s  {row.flags()}")
    # more timing samples, in passes over the ladder rather than back to back, so that a burst of
    # load on the machine does not hit every sample of one setting; only cheap settings (where
    # the ranking is decided) are repeated
    for k in range(repeat - 1):
        log(f"timing pass {k + 2}/{repeat} (settings under {repeat_below_s:g} s)")
        for row in rows:
            if row.ran and row.wall_s is not None and row.wall_s < repeat_below_s:
                w = run_once(sc, row.setting)["metrics"]["wall_s"]
                row.wall_all_s.append(w)
                row.wall_s = min(row.wall_all_s)
                row.rtf = row.sim_time_s / row.wall_s if row.wall_s > 0 else math.inf
    rec = recommend(rows, tol)
    if rec.row is not None:
        rec.row.recommended = True
    notes.extend(common_failures(rows))
    ignored = ref_out["metrics"].get("ignored_keys") or []
    if ignored:
        notes.append(f"engine.model = '{sc['engine.model']}' ignores " + ", ".join(ignored))
    return TuneReport(scenario=str(sc.source), engine_model=sc["engine.model"], reference=ref_row, rows=rows,
                      tolerances=tol, recommendation=rec, total_wall_s=time.perf_counter() - t_wall0, notes=notes)


# --- presentation ----------------------------------------------------------------------------


def one_line(exc: BaseException | str, limit: int = 200) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _fmt_err(c: str, v: float | None) -> str:
    if v is None:
        return "-"
    if not math.isfinite(v):
        return "inf"
    if c == "t_start":
        return f"{v * 1e3:.2f}ms"
    return f"{100 * v:.3g}%"


def _fmt(v, spec) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, spec)


def format_table(rep: TuneReport) -> str:
    ref = rep.reference
    tol = rep.tolerances
    head = [f"hevtwin tune  {rep.scenario}  (engine.model = {rep.engine_model})",
            f"reference     {ref.setting.label()}: wall {ref.wall_s:.3f} s, j_max {_fmt(ref.j_max, '.3f')} m/s3, "
            f"t_start {_fmt(ref.t_start, '.4f')} s, status {ref.status}",
            "errors        " + ERROR_DEFINITION,
            "tolerances    " + ", ".join(
                f"{CRITERION_TEXT[c]} <= {_fmt_err(c, getattr(tol, c))}" if getattr(tol, c) is not None
                else f"{CRITERION_TEXT[c]} not checked" for c in CRITERIA),
            "wall          solver wall time, min over the repeats; RTF = simulated time / wall"]
    cols = ["#", "integrator", "h [s]", "rho", "ECU [s]", "out [s]", "wall [s]", "RTF", "j_max", "t_start",
            "e_jmax", "e_jerk", "e_a_v", "e_w_e", "e_tstart", "flags"]
    lines = []
    for i, r in enumerate([ref, *rep.rows]):
        s = r.setting
        e = r.errors
        lines.append(["ref" if r.is_reference else str(i), s.integrator, f"{s.step_s:g}",
                      f"{s.spectral_radius:g}" if s.integrator == "generalized_alpha" else "-",
                      f"{s.control_sample_s:g}", f"{s.output_sample_s:g}", _fmt(r.wall_s, ".3f"),
                      _fmt(r.rtf, ".1f"), _fmt(r.j_max, ".3f"), _fmt(r.t_start, ".4f"),
                      *(_fmt_err(c, e.get(c)) if r.ran else "-" for c in ("j_max", "jerk", "accel", "speed",
                                                                         "t_start")),
                      r.flags()])
    widths = [max(len(cols[k]), *(len(l[k]) for l in lines)) for k in range(len(cols) - 1)]
    fmt_row = lambda vals: "  ".join(v.rjust(w) if k not in (1,) else v.ljust(w)
                                     for k, (v, w) in enumerate(zip(vals, widths))) + "  " + vals[-1]
    body = [fmt_row(cols), *(fmt_row(l) for l in lines)]
    tail = []
    for r in rep.rows:
        if r.status in ("diverged", "unstable", "invalid") and r.message:
            tail.append(f"  {r.status:9s} {r.setting.label()}: {r.message}")
    rec = rep.recommendation
    if rec.row is not None:
        s = rec.row.setting
        tail.append(f"recommended   {s.label()}  (wall {rec.row.wall_s:.3f} s, RTF {rec.row.rtf:.1f}; "
                    f"reference wall {ref.wall_s:.3f} s) - {rec.reason}")
        for r in rec.near:
            tail.append(f"  about as cheap: {r.setting.label()} (wall {r.wall_s:.3f} s, "
                        f"worst error/tolerance {margin(r, tol):.2f})")
    else:
        tail.append(f"recommended   none - {rec.reason}")
    for n in rep.notes:
        tail.append(f"note          {n}")
    tail.append(f"tune wall     {rep.total_wall_s:.1f} s for {len(rep.rows) + 1} settings")
    return "\n".join(head + [""] + body + [""] + tail)


def plot_error_vs_cost(rep: TuneReport, path: str | Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter, NullFormatter
    panels = [("j_max", "j_max error (relative)"), ("jerk", "jerk trace error (rel. to max |j_ref|)"),
              ("speed", "engine speed error (rel. to max |w_ref|)"), ("accel", "vehicle accel. error (rel. to max |a_ref|)")]
    markers = {"generalized_alpha": "o", "trapezoidal": "s", "rk44": "^"}
    colors = {"generalized_alpha": "tab:blue", "trapezoidal": "tab:green", "rk44": "tab:red"}
    fig, axes = plt.subplots(2, 2, figsize=(12, 8.5))
    ran = [r for r in rep.rows if r.ran and r.wall_s]
    walls = [r.wall_s for r in ran] + [rep.reference.wall_s]
    floor = 1e-6
    for ax, (c, title) in zip(axes.flat, panels):
        ymax = 1.0
        for integ in INTEGRATOR_ORDER:
            pts = [r for r in ran if r.setting.integrator == integ]
            if not pts:
                continue
            for filled in (True, False):
                sel = [r for r in pts if r.qualifies == filled]
                if not sel:
                    continue
                y = [max(min(r.errors.get(c, math.inf), 1e3), floor) for r in sel]
                ymax = max(ymax, *y)
                ax.scatter([r.wall_s for r in sel], y, marker=markers.get(integ, "o"),
                           facecolors=colors.get(integ, "k") if filled else "none",
                           edgecolors=colors.get(integ, "k"), s=40,
                           label=f"{integ} ({'qualifies' if filled else 'over tolerance'})")
        rec = rep.recommendation.row
        if rec is not None:
            ax.scatter([rec.wall_s], [max(rec.errors.get(c, floor), floor)], marker="*", s=260, facecolors="none",
                       edgecolors="k", linewidths=1.5, label="recommended", zorder=5)
        lim = getattr(rep.tolerances, c)
        if lim is not None:
            ax.axhline(lim, color="k", ls="--", lw=0.8, label="tolerance")
        bad = [r for r in rep.rows if r.status in ("diverged", "unstable")]
        for r in bad:
            x = r.wall_s if r.wall_s else min(walls) * 0.7
            ax.scatter([x], [ymax * 2], marker="x", color=colors.get(r.setting.integrator, "k"), s=50)
            ax.annotate(f"{r.status} {r.setting.integrator} h={r.setting.step_s:g}", (x, ymax * 2), fontsize=7,
                        xytext=(4, -10), textcoords="offset points")
        ax.axvline(rep.reference.wall_s, color="0.5", lw=0.8, ls=":")
        ax.text(rep.reference.wall_s, 0.02, " reference", transform=ax.get_xaxis_transform(), fontsize=7,
                rotation=90, color="0.4", va="bottom", ha="right")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("solver wall time [s]  (min over repeats)")
        ax.set_title(title, fontsize=10)
        ax.grid(True, which="both", lw=0.3)
    h, l = axes.flat[0].get_legend_handles_labels()
    uniq = dict(zip(l, h))
    fig.legend(uniq.values(), uniq.keys(), loc="lower center", ncol=4, fontsize=8)
    fig.suptitle(f"hevtwin tune: error vs cost - {Path(rep.scenario).name} (reference {rep.reference.setting.label()})",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0.07, 1, 0.96))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


# --- write-back ------------------------------------------------------------------------------

_HEADER = re.compile(r"^\s*\[\s*([A-Za-z0-9_\-\.\" ]+?)\s*\]\s*(#.*)?$")
_ANY_HEADER = re.compile(r"^\s*\[")
TUNE_COMMENT = "# hevtwin tune:"


def writeback_values(setting: Setting) -> dict[str, dict[str, Any]]:
    """Tables and keys written back: the [solver] block, and the ladder's sample times."""
    solver = {"integrator": setting.integrator, "step_s": setting.step_s}
    if setting.integrator == "generalized_alpha":
        solver["spectral_radius"] = setting.spectral_radius
    return {"solver": solver, "control": {"sample_time_s": setting.control_sample_s},
            "output": {"sample_time_s": setting.output_sample_s}}


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(float(v))


def update_toml_text(text: str, tables: dict[str, dict[str, Any]], comment: str | None = None) -> str:
    """Set keys of top-level tables in TOML text, keeping everything else (comments included):
    a key line present in its table is rewritten in place (its trailing comment kept), a missing
    key is added at the end of its table, a missing table is appended at the end of the file."""
    lines = text.splitlines()
    for table, values in tables.items():
        start = None
        for i, line in enumerate(lines):
            m = _HEADER.match(line)
            if m and m.group(1).strip() == table and not line.lstrip().startswith("[["):
                start = i
                break
        if start is None:
            if lines and lines[-1].strip():
                lines.append("")
            lines.append(f"[{table}]")
            if comment and table == "solver":
                lines.append(comment)
            lines.extend(f"{k} = {_toml_value(v)}" for k, v in values.items())
            continue
        end = len(lines)
        for j in range(start + 1, len(lines)):
            if _ANY_HEADER.match(lines[j]):
                end = j
                break
        pending = dict(values)
        for j in range(start + 1, end):
            m = re.match(r"^(\s*)([A-Za-z0-9_\-]+)(\s*=\s*)([^#]*?)(\s*#.*)?$", lines[j])
            if m and m.group(2) in pending:
                lines[j] = f"{m.group(1)}{m.group(2)}{m.group(3)}{_toml_value(pending.pop(m.group(2)))}{m.group(5) or ''}"
        if comment and table == "solver":
            old = [j for j in range(start + 1, end) if lines[j].strip().startswith(TUNE_COMMENT)]
            if old:
                lines[old[0]] = comment
            else:
                lines.insert(start + 1, comment)
                end += 1
        if pending:
            insert_at = end
            while insert_at - 1 > start and not lines[insert_at - 1].strip():
                insert_at -= 1
            lines[insert_at:insert_at] = [f"{k} = {_toml_value(v)}" for k, v in pending.items()]
    return "\n".join(lines) + "\n"


def write_back(setting: Setting, target: str | Path, source: str | Path | None = None,
               comment: str | None = None) -> Path:
    """Write the setting into `target`: update its tables in place when it exists, else create it
    as a copy of `source` (the tuned scenario) with the tables updated. The result is checked to
    load as a scenario carrying exactly these values before it replaces anything."""
    from twin.scenario import Scenario
    target = Path(target)
    if target.exists():
        text = target.read_text()
    elif source is not None and Path(source).is_file():
        text = f"# Written by hevtwin tune from {source}\n" + Path(source).read_text()
    else:
        text = ""
    tables = writeback_values(setting)
    new = update_toml_text(text, tables, comment)
    try:
        tree = tomllib.loads(new)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"--write-back {target}: could not update it as TOML ({exc}); "
                            "write to a new file instead") from None
    for table, values in tables.items():
        for k, v in values.items():
            got = tree.get(table, {}).get(k) if isinstance(tree.get(table), dict) else None
            if got != v:
                raise ScenarioError(f"--write-back {target}: {table}.{k} would read {got!r}, not {v!r} "
                                    "(the file sets it in a form this tool does not edit); write to a new file")
    sc = Scenario.from_dict(tree, str(target))     # validates every key
    for k, v in setting.overrides().items():
        if k == "solver.spectral_radius" and setting.integrator != "generalized_alpha":
            continue
        if sc[k] != v:
            raise ScenarioError(f"--write-back {target}: {k} = {sc[k]!r} after writing, expected {v!r}")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.tmp{os.getpid()}")
    tmp.write_text(new)
    os.replace(tmp, target)
    return target


# --- command line ----------------------------------------------------------------------------


def add_subcommand(sub) -> None:
    t = sub.add_parser("tune", help="run a scenario over a ladder of solver settings against a fine reference",
                       description="Run SCENARIO over a ladder of solver settings, compare each with a reference "
                                   "run (generalized-alpha, h = 2e-5 s), print and write a table and an error-vs-cost "
                                   "plot, and recommend the cheapest setting within the tolerances.")
    t.add_argument("scenario", help="scenario TOML file")
    t.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key (as in `run`)")
    t.add_argument("--tol-jerk", type=float, default=0.01, metavar="REL",
                   help="relative j_max error (default 0.01)")
    t.add_argument("--tol-jerk-trace", type=float, default=0.05, metavar="REL",
                   help="jerk-trace error relative to the reference's max |jerk| (default 0.05; 'inf' = not checked)")
    t.add_argument("--tol-tstart", type=float, default=None, metavar="S",
                   help="absolute t_start error in s (default: the scenario's control.sample_time_s)")
    t.add_argument("--tol-speed", type=float, default=0.01, metavar="REL",
                   help="engine-speed trace error relative to the reference's max |w_e| (default 0.01)")
    t.add_argument("--tol-accel", type=float, default=None, metavar="REL",
                   help="vehicle-acceleration trace error, relative (default: reported, not checked - the raw "
                        "acceleration carries kHz mesh vibration that explicit integrators do not damp)")
    t.add_argument("--ladder", choices=sorted(LADDERS), default="default", help="ladder of settings (default: default)")
    t.add_argument("--ref-step", type=float, default=REFERENCE_STEP_S, metavar="S", help="reference step (2e-5)")
    t.add_argument("--ref-integrator", default=REFERENCE_INTEGRATOR, choices=INTEGRATOR_ORDER,
                   help="reference integrator (generalized_alpha)")
    t.add_argument("--repeat", type=int, default=3, metavar="N",
                   help="runs per setting for the wall time (min taken, in passes over the ladder; only settings "
                        "faster than 0.6 s are repeated; default 3)")
    t.add_argument("--write-back", metavar="FILE",
                   help="write the recommended [solver] block (and the ECU/output sample times) into FILE: "
                        "updates an existing scenario in place, or creates FILE as a copy of SCENARIO")
    t.add_argument("--out", metavar="DIR", help="output folder (default results/tune/<scenario name>)")
    t.add_argument("--serve", action="store_true", help="start the live tuning page instead of the ladder")
    t.add_argument("--port", type=int, default=8765, help="port of --serve (127.0.0.1 only; 0 = any free port)")
    t.add_argument("--quiet", action="store_true", help="no progress lines")
    t.set_defaults(func=cmd_tune)


def _tol(v: float | None) -> float | None:
    if v is None or math.isinf(v):
        return None
    if not v > 0 or math.isnan(v):
        raise ScenarioError(f"tolerances must be > 0, got {v}")
    return v


def cmd_tune(args) -> int:
    from twin import api
    from twin.scenario import parse_override
    overrides = dict(parse_override(s) for s in args.set or [])
    sc = api.load_scenario(args.scenario, overrides)
    tol = Tolerances(j_max=_tol(args.tol_jerk), jerk=_tol(args.tol_jerk_trace), speed=_tol(args.tol_speed),
                     accel=_tol(args.tol_accel), t_start=_tol(args.tol_tstart))
    base = base_setting(sc)
    ref = reference_setting(base, args.ref_integrator, args.ref_step)
    if args.serve:
        from .server import serve
        return serve(args.scenario, overrides, port=args.port, tolerances=tol, reference=ref)
    if args.repeat < 1:
        raise ScenarioError("--repeat must be >= 1")
    ladder = LADDERS[args.ladder](base, ref)
    log = None if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    rep = tune(sc, ladder, ref, tol, repeat=args.repeat, log=log)
    out = Path(args.out) if args.out else Path("results") / "tune" / Path(args.scenario).stem
    rep.save(out)
    print(rep.table())
    print(f"written       {out}/ (tune_table.txt, tune.csv, tune.json, error_vs_cost.png)")
    if args.write_back:
        if rep.recommendation.row is None:
            raise ScenarioError(f"--write-back {args.write_back}: nothing written, {rep.recommendation.reason}")
        s = rep.recommendation.row.setting
        comment = (f"{TUNE_COMMENT} cheapest within tolerances ({', '.join(f'{k} {_fmt_err(k, v)}' for k, v in tol.checked().items() if k != 't_start')}"
                   f", t_start {_fmt_err('t_start', rep.tolerances.t_start)}) against {ref.label()}")
        path = write_back(s, args.write_back, source=args.scenario, comment=comment)
        print(f"write-back    {path}: solver.integrator = {s.integrator!r}, solver.step_s = {s.step_s:g}"
              + (f", solver.spectral_radius = {s.spectral_radius:g}" if s.integrator == "generalized_alpha" else "")
              + f", control.sample_time_s = {s.control_sample_s:g}, output.sample_time_s = {s.output_sample_s:g}")
    return 0
