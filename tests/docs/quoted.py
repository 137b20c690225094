"""The numbers the README and the manuals quote from a run, and where each comes from.

One entry per quote: the file, the quoted text as a pattern, and for each number in it the value
that produces it — a metric of a fresh run of a scenario with overrides, a line the run prints,
a figure computed from several runs, or a shipped record that a long command wrote (a report's
table, the calibration record). tests/docs/test_quoted.py finds every pattern in its file, runs
each distinct scenario once, and checks each quoted number against the fresh value to its
printed precision (half a unit of its last digit) and each quoted line verbatim.

Pattern syntax: literal text, in which a space matches any run of white space (a quote may wrap
in prose), ``{n}`` a quoted number (``108.0``, ``41,792``, ``−27``), ``{line}`` the rest of
the line and ``{code}`` the rest of an inline code span (each compared verbatim), ``{pad}`` two
or more spaces (a printed summary's column), and a leading ``^`` the start of a line.

When a doc's number changes because the model changed, rerun the scenario, write the fresh value
into the doc; this file changes only when a quote's wording or source does.
"""
from __future__ import annotations

import csv
import re
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parents[2]
BASE = "scenarios/baseline.toml"


@dataclass(frozen=True)
class Run:
    """One run: a scenario file and its overrides."""
    overrides: tuple = ()
    scenario: str = BASE

    @property
    def over(self) -> dict:
        return dict(self.overrides)

    def __str__(self):
        sets = " ".join(f"--set {k}={v}" for k, v in self.overrides)
        return f"hevtwin run {self.scenario}{' ' + sets if sets else ''}"


def run(over: dict | None = None, scenario: str = BASE) -> Run:
    return Run(tuple(sorted((over or {}).items())), scenario)


@dataclass(frozen=True)
class Value:
    """Where one quoted number (or line) comes from: ``get`` maps the results of ``runs`` (in
    order) to it; ``argv``: a hevtwin command run in-process instead, ``get`` reading its output."""
    what: str
    get: Callable
    runs: tuple = ()
    argv: tuple = ()
    tol: float | None = None            # absolute; None: half a unit of the quoted last digit


def _metric(res, name: str):
    if name == "j_max_at":              # the instant of j_max: its phase's largest |jerk|
        return max(res.metrics["jerk_phases"], key=lambda p: p["j_max"])["t_s"]
    value = res.metrics
    for part in name.split("."):
        value = value[part]
    return value


def m(metric: str, over: dict | None = None, scenario: str = BASE, tol: float | None = None) -> Value:
    """A metric of one run (dotted for nested entries, ``j_max_at`` for j_max's instant)."""
    r = run(over, scenario)
    return Value(f"{metric} of `{r}`", lambda res: _metric(res[0], metric), (r,), tol=tol)


def line(label: str, over: dict | None = None) -> Value:
    """The line of the run's printed summary that starts with ``label`` (the text after it)."""
    r = run(over)

    def get(res):
        for ln in res[0].summary().splitlines():
            if ln.startswith(label + " "):
                return ln[len(label):].strip()
        return f"(no {label!r} line)"
    return Value(f"the {label!r} line of `{r}`", get, (r,))


def calc(what: str, fn: Callable, *runs: Run, tol: float | None = None) -> Value:
    """A figure computed from several runs' results."""
    return Value(what, lambda res: fn(*res), tuple(runs), tol=tol)


def rec(what: str, fn: Callable, tol: float | None = None) -> Value:
    """A figure read from a shipped record a long command wrote."""
    return Value(what, lambda res: fn(), (), tol=tol)


def printed(argv: tuple, label: str, index: int) -> Value:
    """The ``index``-th number of the first line a hevtwin command prints that starts with
    ``label`` (the command run once in-process, its --out in a temporary folder)."""
    def get(out: str):
        for ln in out.splitlines():
            text = " ".join(ln.split())
            if text.startswith(label + " "):
                return float(re.findall(r"[-+]?\d+(?:\.\d+)?", text[len(label):])[index])
        return None
    return Value(f"number {index} of the line {label!r} that `hevtwin {' '.join(argv)}` prints", get,
                 argv=tuple(argv))


def unchecked(what: str) -> Value:
    """A number in a quote that no short run gives (a timing, a long fit's result): matched, not
    checked."""
    return Value(what, None)


TIMING = unchecked("a timing")


@dataclass(frozen=True)
class Quote:
    file: str
    pattern: str
    values: tuple = field(default_factory=tuple)

    def regex(self) -> re.Pattern:
        text = self.pattern
        head = ""
        if text.startswith("^"):
            head, text = r"^[ \t]*", text[1:]
        parts = re.split(r"(\{n\}|\{line\}|\{code\}|\{pad\})", text)
        out = []
        for p in parts:
            if p == "{n}":
                out.append(r"([−+-]?\d[\d,]*(?:\.\d+)?)")
            elif p == "{line}":
                out.append(r"([^\n]*?)[ \t]*$")
            elif p == "{pad}":
                out.append(r"[ \t]{2,}")
            elif p == "{code}":
                out.append(r"([^`]*)")
            else:
                out.append(r"\s+".join(re.escape(w) for w in p.split(" ")))
        return re.compile(head + "".join(out), re.MULTILINE)


def q(file: str, pattern: str, *values: Value) -> Quote:
    return Quote(file, pattern, tuple(values))


# --- shipped records --------------------------------------------------------------------------

@cache
def calibrated() -> dict:
    from twin.calibrated import calibrated_values
    return calibrated_values()


@cache
def calibration_spec() -> dict:
    from twin.workflows.calibrate.calibration import spec
    return spec()


@cache
def table(path: str) -> list[dict]:
    with (ROOT / path).open() as fh:
        return list(csv.DictReader(fh))


def study_row(study: str, factor: str, value: str, metric: str) -> float:
    """A value of the shipped study table (docs/study/results.csv), which
    `hevtwin study scenarios/studies/all.toml --out docs/study` writes."""
    rows = [r for r in table("docs/study/results.csv")
            if r["study"] == study and r["factor"] == factor and r["value"] == value]
    assert len(rows) == 1, (study, factor, value, len(rows))
    return float(rows[0][metric])


def point_row(report: str, point: str, column: str) -> float:
    """A value of an optimize report's per-point table (docs/optimize*/points.csv)."""
    row = next(r for r in table(f"{report}/points.csv") if r["point"] == point)
    return float(row[column])


def worst(report: str, column: str) -> float:
    return max(float(r[column]) for r in table(f"{report}/points.csv"))


def report_number(path: str, pattern: str, index: int = 0) -> float:
    """A number a generated report states (its ``index``-th group of ``pattern``)."""
    m = re.search(pattern, (ROOT / path).read_text())
    assert m, f"{path} no longer says {pattern!r}"
    return float(m.groups()[index])


SENS_CI = r"known to ± ([\d.]+) \(j_max\), ([\d.]+) \(t_start\), ([\d.]+) \(a_w_rms\), ([\d.]+) \(vdv\)"

BI = "BCDEFGHI"


def column(csv_path: str, col: str, points: str = BI) -> list[float]:
    """A column of a per-point table at the given points (not its "worst" row)."""
    return [float(r[col]) for r in table(csv_path) if r["point"] in points]


def span(csv_path: str, col: str, points: str = BI) -> tuple[Value, Value]:
    """The least and the largest value of a column over points: two quoted numbers."""
    return (rec(f"least {col} at {points} ({csv_path})", lambda: min(column(csv_path, col, points))),
            rec(f"largest {col} at {points} ({csv_path})", lambda: max(column(csv_path, col, points))))


def smoother(csv_path: str, col: str, than: str, points: str = BI) -> tuple[Value, Value]:
    """How much smoother col is than `than` at the points, in %: the least and the largest."""
    def pcts():
        return [100.0 * (1.0 - a / b) for a, b in zip(column(csv_path, col, points), column(csv_path, than, points))]
    return (rec(f"least gain of {col} over {than}", lambda: min(pcts())),
            rec(f"largest gain of {col} over {than}", lambda: max(pcts())))


# --- the calibration targets, fresh ---------------------------------------------------------

def target_runs() -> list[tuple[str, str, float, Run]]:
    """(target, metric, the study's value, its run) of every published number the fit aims at."""
    out = []
    for name, t in calibration_spec()["targets"].items():
        for metric in ("j_max", "t_start"):
            if metric in t:
                out.append((name, metric, t[metric], run(t.get("overrides", {}))))
    return out


def target_errors(*res) -> dict[tuple[str, str], float]:
    """{(target, metric): relative error in %} from the results of target_runs()' runs."""
    return {(n, mt): 100.0 * (_metric(r, mt) / v - 1.0) for (n, mt, v, _), r in zip(target_runs(), res)}


def targets_value(what: str, fn: Callable) -> Value:
    return calc(what, lambda *res: fn(target_errors(*res)), *[r for *_, r in target_runs()])


def published(name: str, metric: str) -> Value:
    """A number the study publishes (scenarios/data/calibration.toml's targets)."""
    return rec(f"the study's {name}.{metric} (calibration.toml)", lambda: calibration_spec()["targets"][name][metric])


def within(errors, pct):
    return sum(abs(e) <= pct for e in errors.values())


# --- errors against hevtwin tune's reference -------------------------------------------------

def reference(over: dict | None = None) -> Run:
    """The fine reference run of `hevtwin tune` (RK44 at 1e-5 s, the scenario's sample times)."""
    from twin import api
    from twin.workflows.tune.ladder import base_setting, reference_setting
    sc = api.load_scenario(ROOT / BASE, over or {})
    return run({**(over or {}), **reference_setting(base_setting(sc)).run_overrides()})


def err(kind: str, over: dict | None = None) -> Value:
    """A run's error against tune's reference, as tune prints it: ``j_max`` (relative), ``jerk``,
    ``speed`` (relative traces) in %, ``t_start`` in ms."""
    from twin.workflows.tune.measures import compare

    def get(res):
        ref, cand = ({"metrics": r.metrics, "series": r.series} for r in res)
        e = compare(ref, cand)[0][kind]
        return 1e3 * e if kind == "t_start" else 100.0 * e
    r = run(over)
    return Value(f"the {kind} error of `{r}` against tune's reference", get, (reference(over), r))


# --- runs used by several quotes ----------------------------------------------------------------

HOT = {"engine.coolant_temp_C": 85.0}
MEAN = {"engine.model": "mean"}
COARSE = {"solver.step_s": 1e-3, "output.sample_time_s": 1e-3}
MODES = ("modes", "scenarios/baseline.toml")
COMPARE = ("compare", "scenarios/traces/engine_start.mf4", "--channels", "scenarios/traces/channels.toml")


def damping(k, **more):
    return {"control.active_damping_Nm_s_rad": float(k), **more}


def pct(a, b):
    """a against b, in %."""
    return 100.0 * (a / b - 1.0)


# --- the quotes ---------------------------------------------------------------------------------

SUMMARY_LINES = ("status", "j_max", "jerk phases", "t_start", "comfort", "damper", "limits")

QUOTES: list[Quote] = [
    # README: the baseline's printed summary, verbatim; the hot start; anti-jerk damping
    *[q(doc, f"^{label}{{pad}}{{line}}", line(label)) for doc in ("README.md", "docs/run.md") for label in SUMMARY_LINES],
    q("docs/run.md", "^sim / wall{pad}{n} s / {n} s (real-time factor {n})", m("sim_time_s"), TIMING, TIMING),
    q("README.md", "The study publishes {n} m/s³ / {n} s for this case",
      published("cold", "j_max"), published("cold", "t_start")),
    q("README.md", "gives the hot start, {n} m/s³ / {n} s (the study: {n} / {n})",
      m("j_max", HOT), m("t_start", HOT), published("hot", "j_max"), published("hot", "t_start")),
    q("README.md", "`--set control.active_damping_Nm_s_rad=30` gives {n} m/s³ / {n} s",
      m("j_max", damping(30)), m("t_start", damping(30))),
    q("README.md", "{n} of the {n} calibration targets are within {n} %",
      targets_value("targets within 10 %", lambda e: within(e, 10.0)),
      rec("the number of targets", lambda: len(target_runs())), rec("the tolerance", lambda: 10)),
    q("README.md", "# {n} factors, {n} runs",
      rec("factors of study_factors.toml", lambda: sensitivity_size()[0]),
      rec("runs of study_factors.toml", lambda: sensitivity_size()[1])),

    # docs/model.md
    *[q("docs/model.md", f"| {row} | {{n}} | {{n}} |", published(t, "j_max"), published(t, "t_start"))
      for row, t in (("baseline, cold (25 °C coolant)", "cold"), ("baseline, hot (85 °C coolant)", "hot"),
                     ("torque compensation on", "compensation"), ("battery charge-power limit 15 kW", "charge_15kW"),
                     ("battery charge-power limit 25 kW", "charge_25kW"),
                     ("start condition point E (smallest jerk and start time of A–I)", "point_E"))],
    q("docs/model.md", "| start condition point A (largest jerk of A–I) | {n} | — |", published("point_A", "j_max")),
    q("docs/model.md", "The fit lands on a long-travel damper (stop ≈ {n}°, ≈ {n} / {n} N·m/rad)",
      rec("the fitted stop angle", lambda: calibrated()["data.driveline.tds.stop_angle_deg"]),
      rec("the fitted stage-1 rate", lambda: calibrated()["data.driveline.tds.stage1_stiffness_Nm_rad"], tol=5.0),
      rec("the fitted stage-2 rate", lambda: calibrated()["data.driveline.tds.stage2_stiffness_Nm_rad"], tol=5.0)),
    q("docs/model.md", "a large friction (hysteresis ≈ {n} N·m) and a light viscous part (≈ {n} N·m·s/rad)",
      rec("the fitted hysteresis", lambda: calibrated()["data.driveline.tds.hysteresis_torque_Nm"]),
      rec("the fitted viscous damping", lambda: calibrated()["data.driveline.tds.viscous_damping_Nm_s_rad"])),
    q("docs/model.md", "| baseline j_max [m/s³] / t_start [s] | {n} / {n} | {n} / {n} | {n} / {n} | {n} / {n} |",
      *[v for k in (0, 10, 30, 100) for v in (m("j_max", damping(k)), m("t_start", damping(k)))]),
    q("docs/model.md", "| MG2 ratio 0.4 | {n} / {n} | {n} / {n} | {n} / {n} | {n} / {n} |",
      *[v for k in (0, 10, 30, 100) for mt in ("j_max", "t_start")
        for v in (m(mt, damping(k, **{"motors.mg2_torque_ratio": 0.4})),)]),
    q("docs/model.md", "| charge limit 15 kW | {n} / {n} | {n} / {n} | {n} / {n} | {n} / {n} |",
      *[v for k in (0, 10, 30, 100) for mt in ("j_max", "t_start")
        for v in (m(mt, damping(k, **{"battery.charge_limit_kW": 15.0})),)]),
    q("docs/model.md", "the baseline's j_max is {n}, {n}, {n} and {n} m/s³ at 100, 200, 400 and 1000 N·m·s/rad",
      *[m("j_max", damping(k)) for k in (100, 200, 400, 1000)]),
    q("docs/model.md", "At the present fit {n} of the {n} are within 10 %",
      targets_value("targets within 10 %", lambda e: within(e, 10.0)),
      rec("the number of targets", lambda: len(target_runs()))),
    q("docs/model.md", "lowers j_max from {n} to {n} m/s³ and t_start from {n} to {n} s",
      m("j_max"), m("j_max", {"control.ring_priority": True}),
      m("t_start"), m("t_start", {"control.ring_priority": True})),
    q("docs/model.md", "torque compensation no longer pays off ({n} m/s³, against {n} without it)",
      m("j_max", {"control.ring_priority": True, "control.compensation": True}),
      m("j_max", {"control.compensation": True})),
    q("docs/model.md", "(fitted: {n} Hz, within the 10–50 Hz of drivability practice)", m("jerk_filter_Hz")),
    q("docs/model.md", "which falls with coolant temperature (fitted: {n} rpm at 25 °C, {n} rpm at 85 °C",
      rec("the fitted cold ignition speed", lambda: calibrated()["data.engine.ignition.cold_speed_rpm"]),
      rec("the fitted warm ignition speed", lambda: calibrated()["data.engine.ignition.warm_speed_rpm"])),
    q("docs/model.md", "At the baseline: {n} m/s² r.m.s., VDV {n} m/s^1.75", m("a_w_rms"), m("vdv")),

    # docs/run.md
    q("docs/run.md", "gives j_max {n} against {n} m/s³ ({n} %;",
      m("j_max", {"solver.newton_modified": False}), m("j_max"),
      calc("full against modified Newton", lambda a, b: abs(pct(a.metrics["j_max"], b.metrics["j_max"])),
           run({"solver.newton_modified": False}), run())),

    # docs/calibrate.md
    q("docs/calibrate.md", "At the present fit {n} of the {n} numbers are within 10 % and {n} within 5 %",
      targets_value("targets within 10 %", lambda e: within(e, 10.0)),
      rec("the number of targets", lambda: len(target_runs())),
      targets_value("targets within 5 %", lambda e: within(e, 5.0))),
    q("docs/calibrate.md", "the jerk at ERT ratio 0.6 and 1.4 ({n} %, {n} %)",
      targets_value("ert_0_6 j_max error", lambda e: e["ert_0_6", "j_max"]),
      targets_value("ert_1_4 j_max error", lambda e: e["ert_1_4", "j_max"])),
    q("docs/calibrate.md", "jerk at a 30 kW discharge limit and the jerk and start time at an MG2 ratio of 0.4 ({n} %, {n} %, {n} %)",
      targets_value("discharge_30kW j_max error", lambda e: e["discharge_30kW", "j_max"]),
      targets_value("mg2_ratio_0_4 j_max error", lambda e: e["mg2_ratio_0_4", "j_max"]),
      targets_value("mg2_ratio_0_4 t_start error", lambda e: e["mg2_ratio_0_4", "t_start"])),

    # docs/validate.md
    q("docs/validate.md", "At the shipped fit both exit 1: {n} of the {n} targets are within 10 %",
      targets_value("targets within 10 %", lambda e: within(e, 10.0)),
      rec("the number of targets", lambda: len(target_runs()))),
    q("docs/validate.md", "the {n} calibration targets (within 10 %, goal 5 %)",
      rec("the number of targets", lambda: len(target_runs()))),

    # docs/sensitivity.md: the shipped report's run counts and confidence
    q("docs/sensitivity.md", "| Morris 160, N = 2048 ({n} runs, 51.6 min) | {n}, {n}, {n}, {n} | — |",
      rec("runs of study_factors.toml", lambda: sensitivity_size()[1]),
      *[rec(f"the report's top-three S_T CI {k}", lambda k=k: report_number("docs/sensitivity/report.md", SENS_CI, k))
        for k in range(4)]),
    q("docs/sensitivity.md", "Morris 160 trajectories ({n} runs) and Sobol' N = 2048 ({n} runs), {n} runs",
      rec("Morris runs", lambda: report_number("docs/sensitivity/report.md", r"morris: (\d+) runs")),
      rec("Sobol' runs", lambda: report_number("docs/sensitivity/report.md", r"sobol: (\d+) runs")),
      rec("runs of study_factors.toml", lambda: sensitivity_size()[1])),

    # docs/performance.md: the accuracy table's indexes (its timings are the benchmark's)
    q("docs/performance.md", "| crank-angle engine, default | 5e-4 | {n} ({n}–{n}) | {n} | {n} | {n} | {n} % | {n} % | {n} % | {n} | yes |",
      *[TIMING] * 4, m("j_max"), m("t_start"), *[err(k) for k in ("j_max", "jerk", "speed", "t_start")]),
    q("docs/performance.md", "| crank-angle engine, h = 1e-3, 1 ms output | 1e-3 | {n} ({n}–{n}) | {n} | {n} | {n} | {n} % | {n} % | {n} % | {n} | yes |",
      *[TIMING] * 4, m("j_max", COARSE), m("t_start", COARSE), *[err(k, COARSE) for k in ("j_max", "jerk", "speed", "t_start")]),
    q("docs/performance.md", "| mean-value engine, default | 5e-4 | {n} ({n}–{n}) | {n} | {n} | {n} |",
      *[TIMING] * 4, m("j_max", MEAN), m("t_start", MEAN)),      # its errors: the mean reference takes ~10 s

    # docs/tune.md: the crank-angle default against the reference (the rest of the ladder is tune's)
    q("docs/tune.md", "Crank-angle engine: at the default, j_max is {n} % off, the jerk trace {n} %, the engine speed {n} % and t_start exact",
      err("j_max"), err("jerk"), err("speed")),

    # docs/fmu.md: the mean engine, as the doc says
    q("docs/fmu.md", "(the calibrated {n} Hz: it lags the zero-phase jerk", m("jerk_filter_Hz")),
    q("docs/fmu.md", "t_start is {n} s in both, and j_max from the FMU's `a_vehicle` through `twin.metrics` is {n} m/s³",
      m("t_start", MEAN), m("j_max", MEAN)),

    # docs/modes.md: hevtwin modes' output at the baseline, and the runs
    *[q("docs/modes.md", f"| {row} | {{n}} ({{n}}), {{n}} ({{n}}){', {n} ({n})' if k == 0 else ''} |",
        *[printed(MODES, label, i) for i in range(6 if k == 0 else 4)])
      for k, (row, label) in enumerate((("EV drive, B1 locked", "EV drive (B1 locked)"),
                                        ("after the release", "after the B1 release (washers stuck)"),
                                        ("cranking, damper stage 1", "cranking, damper stage 1"),
                                        ("cranking, damper stage 2", "cranking, damper stage 2")))],
    q("docs/modes.md", "the 2nd order of the second-stage damper mode ({n} rpm) at {n} s, in {n} ms",
      *[printed(MODES, "order 2 crosses 10.0 Hz (damper stage 2) at", i) for i in (0, 1, 2)]),
    q("docs/modes.md", "the 4th order of the 26–27 Hz modes at {n}–{n} s",
      printed(MODES, "order 4 crosses 25.6 Hz (damper stage 1) at", 1),
      printed(MODES, "order 4 crosses 27.5 Hz (damper stage 2) at", 1)),
    q("docs/modes.md", "The crank's own mode is the engine on the damper: {n} Hz in the first stage, {n} Hz in the second",
      printed(MODES, "cranking, damper stage 1", 0), printed(MODES, "cranking, damper stage 2", 0)),
    q("docs/modes.md", "The run's j_max follows at {n} s", m("j_max_at")),
    q("docs/modes.md", "A's j_max ({n} m/s³) comes at {n} s",
      m("j_max", {"operating_point.name": "A"}), m("j_max_at", {"operating_point.name": "A"})),

    # docs/trace.md: hevtwin compare's output on the shipped recording
    *[q("docs/trace.md", f"^{signal} NRMSE {{n}} % (tolerance 10 %)", printed(COMPARE, f"{signal} NRMSE", 0))
      for signal in ("a_vehicle_m_s2", "w_engine_rad_s", "T_mg1_Nm")],
    *[q("docs/trace.md", f"^{key}{{pad}}= {{n}}{{pad}}+- {{n}}  (prior {{n}})",
        unchecked("the trace fit's value"), unchecked("its standard error"),
        rec(f"the calibrated {key}", lambda key=key: calibrated()[key]))
      for key in ("data.driveline.tds.hysteresis_torque_Nm", "data.engine.ignition.cold_speed_rpm")],
    q("docs/trace.md", "not identifiable from this recording (no influence on the mapped channels); left at {n}",
      rec("the calibrated stop angle", lambda: calibrated()["data.driveline.tds.stop_angle_deg"])),
    q("docs/trace.md", "(its largest twist is ~{n}°)", m("tds_twist_peak_deg", tol=0.5)),
    q("docs/trace.md", "^PASS engine_start.mf4 against the twin (baseline); offset {n} s",
      printed(COMPARE, "PASS engine_start.mf4 against the twin (baseline); offset", 0)),
    q("docs/trace.md", "^j_max twin {n}, recorded {n} error {n} % (tolerance 15 %)",
      *[printed(COMPARE, "j_max twin", i) for i in range(3)]),
    q("docs/trace.md", "^t_start twin {n}, recorded {n} error {n} % (tolerance 10 %)",
      *[printed(COMPARE, "t_start twin", i) for i in range(3)]),

    # docs/study.md: the shipped study table, and the baseline's comfort fresh
    q("docs/study.md", "j_max calls 300 rad/s² the smoothest ({n} against {n} m/s³ at 600)",
      rec("scurve b 300", lambda: study_row("scurve", "control.scurve_b", "300", "j_max")),
      rec("scurve b 600", lambda: study_row("scurve", "control.scurve_b", "600", "j_max"))),
    q("docs/study.md", "(r.m.s. {n} against {n} m/s²)",
      rec("scurve b 600 r.m.s.", lambda: study_row("scurve", "control.scurve_b", "600", "a_w_rms")),
      rec("scurve b 300 r.m.s.", lambda: study_row("scurve", "control.scurve_b", "300", "a_w_rms"))),
    q("docs/study.md", "j_max barely moves ({n} against {n} without one), while the r.m.s. drops {n} % and the VDV {n} %",
      rec("rate limit 1000", lambda: study_row("rate_limit", "control.torque_rate_limit_Nm_s", "1000", "j_max")),
      rec("no rate limit", lambda: study_row("rate_limit", "control.torque_rate_limit_Nm_s", '"none"', "j_max")),
      rec("r.m.s. drop", lambda: -pct(study_row("rate_limit", "control.torque_rate_limit_Nm_s", "1000", "a_w_rms"),
                                      study_row("rate_limit", "control.torque_rate_limit_Nm_s", '"none"', "a_w_rms"))),
      rec("VDV drop", lambda: -pct(study_row("rate_limit", "control.torque_rate_limit_Nm_s", "1000", "vdv"),
                                   study_row("rate_limit", "control.torque_rate_limit_Nm_s", '"none"', "vdv")))),
    q("docs/study.md", "on the baseline it is {n}, {n}, {n} and {n} m/s³ at a 10, 20, {n} and 50 Hz cut-off",
      m("j_max", {"metrics.jerk_filter_Hz": 10.0}), m("j_max", {"metrics.jerk_filter_Hz": 20.0}), m("j_max"),
      m("j_max", {"metrics.jerk_filter_Hz": 50.0}), m("jerk_filter_Hz")),
    q("docs/study.md", "while the r.m.s. ({n} m/s²) and the VDV ({n} m/s^1.75)", m("a_w_rms"), m("vdv")),
    q("docs/study.md", "The start's crest factor is {n} (baseline)", m("crest_factor")),
    q("docs/study.md", "`all.toml` is {n} studies, {n} rows, {n} distinct runs",
      rec("studies of all.toml", lambda: study_size()[0]), rec("rows", lambda: study_size()[1]),
      rec("distinct runs", lambda: study_size()[2])),

    # docs/optimize.md: the shipped reports' per-point tables
    q("docs/optimize.md", "(384 trials, TPE, seed 1) the optimum is {n} m/s³ at {n} s in the worst case, against the synthesis's {n} m/s³ at {n} s",
      rec("optimum worst j_max", lambda: worst("docs/optimize", "optimum j_max")),
      rec("optimum worst t_start", lambda: worst("docs/optimize", "optimum t_start")),
      rec("synthesis worst j_max", lambda: worst("docs/optimize", "synthesis j_max")),
      rec("synthesis worst t_start", lambda: worst("docs/optimize", "synthesis t_start"))),
    q("docs/optimize.md", "Its optimum is a worst case of {n} m/s³ with the slowest start {n} s, against {n} / {n} without the damping",
      rec("damping optimum worst j_max", lambda: worst("docs/optimize_damping", "optimum j_max")),
      rec("damping optimum worst t_start", lambda: worst("docs/optimize_damping", "optimum t_start")),
      rec("optimum worst j_max", lambda: worst("docs/optimize", "optimum j_max")),
      rec("optimum worst t_start", lambda: worst("docs/optimize", "optimum t_start"))),
    q("docs/optimize.md", "smoother at A and harsher at B–I ({n}–{n} against {n}–{n} m/s³)",
      *span("docs/optimize/points.csv", "optimum j_max"), *span("docs/optimize/points.csv", "synthesis j_max")),
    q("docs/optimize.md", "at A the map keeps the single setting ({n} m/s³ / {n} s)",
      *[rec(f"the map at A: {c}", lambda c=c: column("docs/optimize/per_point.csv", f"ECU map {c}", "A")[0])
        for c in ("j_max", "t_start")]),
    q("docs/optimize.md", "at B–I it is {n}–{n} % smoother than the single setting ({n}–{n} against {n}–{n} m/s³)",
      *smoother("docs/optimize/per_point.csv", "ECU map j_max", "single setting j_max"),
      *span("docs/optimize/per_point.csv", "ECU map j_max"), *span("docs/optimize/per_point.csv", "single setting j_max")),
    q("docs/optimize.md", "(synthesis {n}–{n})", *span("docs/optimize/per_point.csv", "synthesis j_max", "ABCDEFGHI")),
    q("docs/optimize.md", "the map starts in {n}–{n} s where the single setting takes {n}–{n} s",
      *span("docs/optimize/per_point.csv", "ECU map t_start", "ABCDEFGHI"),
      *span("docs/optimize/per_point.csv", "single setting t_start")),
    q("docs/optimize.md", "The synthesis with a damping of 30 ({n} / {n})",
      rec("synthesis + damping 30, worst j_max", lambda: worst("docs/optimize_damping", "synthesis + damping 30 j_max")),
      rec("synthesis + damping 30, worst t_start", lambda: worst("docs/optimize_damping", "synthesis + damping 30 t_start"))),
    q("docs/optimize.md", "At B the synthesis stays smoother ({n} against {n} m/s³)",
      rec("synthesis at B", lambda: point_row("docs/optimize_damping", "B", "synthesis j_max")),
      rec("damping optimum at B", lambda: point_row("docs/optimize_damping", "B", "optimum j_max"))),
]


@cache
def sensitivity_size() -> tuple[int, int]:
    """(factors, runs) of scenarios/sensitivity/study_factors.toml: Morris r (D + 1) plus Sobol'
    N (D + 2)."""
    import tomllib
    spec = tomllib.loads((ROOT / "scenarios/sensitivity/study_factors.toml").read_text())
    d = len(spec["factors"])
    return d, spec["morris"]["trajectories"] * (d + 1) + spec["sobol"]["n"] * (d + 2)


@cache
def study_size() -> tuple[int, int, int]:
    """(studies, rows, distinct runs) of scenarios/studies/all.toml, expanded without running."""
    from twin.workflows.study.study import expand, load_study
    study = load_study(ROOT / "scenarios/studies/all.toml")
    rows = expand(study)
    return len({r.study for r in rows}), len(rows), len({r.hash for r in rows if r.hash})
