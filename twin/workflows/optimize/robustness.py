"""The optimum re-evaluated over what the ECU cannot know: the spec's optional ``[robustness]`` table.

    [robustness]                                   # report only: the search itself is not changed
    draws = 16                                     # Latin-hypercube draws, the same for every setting
    seed = 1
    posterior = 16                                 # optional: posterior draw k of the twin with draw k
    posterior_file = "../data/posterior.csv"       # optional (relative to the spec; default the shipped one)
    "battery.temperature_C" = [-10, 55]            # an absolute value over a range
    "engine.coolant_temp_C" = { values = [25, 85] }
    "engine.initial_crank_angle_deg" = { offset = [-10, 10] }   # a scatter about each setting's own value
    "data.driveline.tds.stop_angle_deg" = { scale = [0.9, 1.1] } # +-10 % of the value the runs use

After the search, the optimum and every [compare] setting are run at every point and draw (into
``DIR/robustness/``), and the report gets a table: per setting the probability that every start
happens within the t_start bound (the fraction of draws whose worst case over the points started
everywhere and met the bound; a run that never starts is a failure, shown as "no start"), the 90th
percentile of the per-draw worst-case jerk, the number of draws, and in which draws a start did
not happen. A robust *search* (the worst case or the 90th percentile over draws as the objective)
is the spec's [uncertain] + [robust] tables (optimize.py); both take ``posterior``.

``posterior = N``: each draw is also a plausible twin, posterior draw k of the calibration
(twin.calibrated.posterior_draws, evenly spaced through the file) paired with draw k of the
conditions, so N must equal ``draws`` (which it sets when ``draws`` is not given). Paired, not
crossed: the conditions and the twin are independent, so N pairs are N draws of the joint
(twin, conditions) distribution and the fraction of draws within the bound estimates the
probability over both; crossing would cost N² runs per setting and point for draws that are not
independent of one another (every condition repeated with every twin). A calibrated parameter
cannot also be a factor of the table or a decision variable (one line, before any run); a value
in [fixed] or --set wins over the draws, as in ``hevtwin run --posterior``.
"""
from __future__ import annotations

import dataclasses
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from twin import outdir
from twin.workflows.runs.factors import Factor, fail, parse_factors, positive_int

from .trials import OPTIMUM

SECTION, KNOWN, FOLDER = "robustness", ("draws", "seed", "posterior", "posterior_file"), "robustness"
POSTERIOR_KEYS = ("posterior", "posterior_file")


@dataclass
class RobustnessSpec:
    factors: list[Factor]
    draws: int
    seed: int
    twin_draws: list[dict] = field(default_factory=list)    # posterior draws, paired with the draws
    posterior_file: Path | None = None


def parse_posterior(path: Path, sec: dict, where: str, base, fixed: dict, taken: set[str]
                    ) -> tuple[list[dict], Path | None]:
    """``posterior = N`` (and ``posterior_file``) of a spec section: N posterior draws of the twin as
    overrides, checked against the scenario before any run; ([], None) without the option."""
    from twin.calibrated import POSTERIOR_FILE, posterior_draws
    from twin.errors import ScenarioError
    if "posterior" not in sec:
        if "posterior_file" in sec:
            fail(path, f"{where}.posterior_file: give {where}.posterior = N (the number of draws) with it")
        return [], None
    n = positive_int(path, sec, where, "posterior", 1)
    name = sec.get("posterior_file")
    if name is not None and not isinstance(name, str):
        fail(path, f"{where}.posterior_file: expected a file name (relative to the spec), got {name!r}")
    file = POSTERIOR_FILE if name is None else Path(os.path.normpath(path.parent / name))
    try:
        draws = posterior_draws(n, file)
    except ScenarioError as exc:
        fail(path, f"{where}.posterior: " + re.sub(r"^--posterior( \d+)?: ", "", str(exc)))
    clash = [k for k in draws[0] if k in taken]
    if clash:
        fail(path, f"{where}.posterior: the posterior draws `{clash[0]}`, which is also a factor or a decision "
                   "variable; drop one of the two")
    draws = [{k: v for k, v in d.items() if k not in fixed} for d in draws]     # [fixed] and --set win
    for k, d in enumerate(draws):
        try:
            base.with_overrides(d)
        except ScenarioError as exc:
            fail(path, f"{where}.posterior: draw {k} of {file} is rejected: {exc}")
    return draws, file


def paired_draws(path: Path, sec: dict, where: str, twins: list, default: int) -> int:
    """The number of draws: ``draws``, or the posterior's; paired draws need the two to be equal."""
    if twins and "draws" not in sec:
        return len(twins)
    n = positive_int(path, sec, where, "draws", default)
    if twins and n != len(twins):
        fail(path, f"{where}.posterior: draw k of the conditions is paired with posterior draw k, so posterior "
                   f"must equal draws ({n}), got {len(twins)}")
    return n


def parse(path: Path, tree: dict, base, fixed: dict, variables: set[str]) -> RobustnessSpec | None:
    sec = tree.get(SECTION)
    if sec is None:
        return None
    if not isinstance(sec, dict):
        fail(path, f"[{SECTION}] must be a table")
    wanted = {k: v for k, v in sec.items() if k not in KNOWN}
    factors = parse_factors(path, {SECTION: wanted}, SECTION, required="posterior" not in sec, allow_offset=True)
    for f in factors:
        if f.offset and f.key not in base.values:
            fail(path, f"{SECTION}.{f.key}: an offset needs a scenario key (a data value takes a range)")
    twins, file = parse_posterior(path, sec, SECTION, base, fixed, {f.key for f in factors} | variables)
    return RobustnessSpec(factors, paired_draws(path, sec, SECTION, twins, 16),
                          positive_int(path, sec, SECTION, "seed", 1, 0), twins, file)


@dataclass
class SettingSpread:
    """One setting over the draws: per draw the worst case over the points, and the points where a
    start did not happen or a run failed (a failure either way)."""
    draw_j: list[float]
    draw_t: list[float]                       # the slowest start that happened (nan: none did)
    worst_j_point: str
    worst_t_point: str
    conditions: list[dict] = dataclasses.field(default_factory=list)   # per draw: the drawn values
    no_start: list[list[str]] = dataclasses.field(default_factory=list)  # per draw: points not started
    failed: list[list[str]] = dataclasses.field(default_factory=list)    # per draw: points with an error

    @property
    def n(self) -> int:
        return len(self.draw_j)

    def ok(self, d: int, bound: float | None) -> bool:
        """Draw d started everywhere, without a failed run, and (with a bound) within it."""
        return (not self.no_start[d] and not self.failed[d]
                and (bound is None or (np.isfinite(self.draw_t[d]) and self.draw_t[d] <= bound)))

    def within(self, bound: float | None) -> int:
        return sum(self.ok(d, bound) for d in range(self.n))

    def p_within(self, bound: float | None) -> float:
        return self.within(bound) / self.n if self.n else float("nan")

    def p90_j(self) -> float:
        j = np.asarray(self.draw_j, dtype=float)
        return float(np.percentile(j[np.isfinite(j)], 90)) if np.isfinite(j).any() else float("nan")

    def no_start_counts(self) -> dict[str, int]:
        """Point -> in how many draws its start did not happen (points in the order first seen)."""
        out: dict[str, int] = {}
        for pts in self.no_start:
            for p in pts:
                out[p] = out.get(p, 0) + 1
        return out

    def failed_draws(self) -> int:
        return sum(1 for f in self.failed if f)


def spread(e, points: list[str], n: int, objective: str, end: float, conditions: list[dict]) -> SettingSpread:
    """A setting's Evaluation (runs point-major, then draw) as its spread over the n draws."""
    from twin.workflows.runs.table import output_value
    dj, dt, ns, fl = [], [], [], []
    jmax, tmax = (-np.inf, ""), (-np.inf, "")
    for d in range(n):
        js, ts, none, bad = [], [], [], []
        for i, p in enumerate(points):
            row = e.rows[i * n + d]
            j = output_value(row, objective, end)[0]
            if row["status"] == "not_started":
                none.append(p)
            elif row["status"] != "ok":
                bad.append(p)
            else:
                t = output_value(row, "t_start", end)[0]
                ts.append(t)
                if t > tmax[0]:
                    tmax = (t, p)
            if np.isfinite(j):
                js.append(j)
                if j > jmax[0]:
                    jmax = (j, p)
        dj.append(max(js) if js and not bad else float("nan"))
        dt.append(max(ts) if ts else float("nan"))
        ns.append(none)
        fl.append(bad)
    return SettingSpread(dj, dt, jmax[1], tmax[1], conditions, ns, fl)


def evaluate(spec, rs: RobustnessSpec, out: Path, items, evaluator_cls, **kw) -> tuple[dict[str, SettingSpread], int]:
    """Run ``items`` [(name, name, settings)] at every point and draw; each setting's spread, and
    the number of runs simulated."""
    rspec = dataclasses.replace(spec, uncertain=rs.factors, draws=rs.draws, robust_seed=rs.seed,
                                twin_draws=rs.twin_draws)
    folder = outdir.claim(out / FOLDER, force=True)     # checked before any run (optimize.planned_files)
    ev = evaluator_cls(rspec, folder, **kw)
    end = float(spec.base["simulation.end_time_s"])
    draws = rspec.draw_values()
    if rs.twin_draws:                                   # the report names the twin by its draw
        draws = [{**c, POSTERIOR_DRAW: k} for k, c in enumerate(draws)]
    result = {name: spread(e, spec.points, len(draws), spec.objective, end, draws)
              for (name, _, _), e in zip(items, ev.evaluate(items))}
    return result, ev.executed


POSTERIOR_DRAW = "posterior draw"


def describe(rs: RobustnessSpec) -> str:
    """What the draws vary, in words: '16 Latin-hypercube draws of `a` (..), each with posterior draw k ...'."""
    twin = (f"the twin's calibrated parameters (evenly spaced through `{_shown(rs.posterior_file)}`)"
            if rs.twin_draws else "")
    if not rs.factors:
        return f"{rs.draws} posterior draws of {twin}"
    text = f"{rs.draws} Latin-hypercube draws of " + ", ".join(f"`{f.key}` ({f.describe()})" for f in rs.factors)
    return text + (f", draw k paired with posterior draw k of {twin}" if twin else "")


def _shown(path) -> str:
    rel = os.path.relpath(Path(path).resolve(), Path.cwd())
    return str(path) if rel.startswith("..") else rel


def start_text(s: SettingSpread, bound: float | None) -> str:
    """'11 of 16 (0.69)': the draws in which every start happened within the bound."""
    return f"{s.within(bound)} of {s.n} ({s.p_within(bound):.2f})"


def no_start_text(s: SettingSpread) -> str:
    """'at I in 5 of 16 draws, at H in 1' or 'none'."""
    c = s.no_start_counts()
    if not c:
        return "none"
    items = sorted(c.items(), key=lambda kv: -kv[1])
    return ", ".join(f"at {p} in {k} of {s.n} draws" if i == 0 else f"at {p} in {k}" for i, (p, k) in enumerate(items))


def risk_sentence(name: str, s: SettingSpread, bound: float | None, fmt, objective: str, unit: str = "") -> str:
    """The risks of one setting over the draws, in one sentence (for the "In short" paragraphs)."""
    what = f" within {bound:g} s" if bound else ""
    text = (f"Over the {s.n} robustness draws, every start of {name} happens{what} in {s.within(bound)} of "
            f"{s.n} (probability {s.p_within(bound):.2f})")
    c = s.no_start_counts()
    if c:
        text += "; it does not start " + no_start_text(s)
    if s.failed_draws():
        text += f"; {s.failed_draws()} of {s.n} draws have a failed run"
    late = sum(1 for d in range(s.n) if not s.no_start[d] and not s.failed[d] and not s.ok(d, bound))
    if late:
        text += f"; in {late} draw{'s' * (late != 1)} a start happens but later than the bound"
    return text + f"; the 90th percentile of its worst-case {objective} is {fmt(s.p90_j())}{unit and ' ' + unit}."


def add_section(doc, spec, rs: RobustnessSpec, spreads: dict[str, SettingSpread], nominal: dict, fmt,
                nominal_text=None, runs_in: str = f"`{FOLDER}/results.csv`", unit: str = "") -> None:
    """The report's robustness section (``nominal``: name -> the setting's worst case at the base;
    ``nominal_text``: name -> how that worst case is shown, e.g. with "no start")."""
    obj = spec.objective
    doc.h(2, "Robustness: what the ECU cannot know")
    doc.p("Each setting re-run at every point over " + describe(rs)
          + f"; per draw the worst case over the points. Runs in {runs_in}. A draw counts as within "
          "the bound only if every start happened and the slowest met it: a run that never starts is a failure "
          "(\"no start\"), never its censored end time.")
    bound = spec.t_start_max
    rows = []
    for name, s in spreads.items():
        j = np.asarray(s.draw_j, dtype=float)
        shown = nominal_text[name] if nominal_text else f"{fmt(nominal[name][0])} / {nominal[name][1]:.3f}"
        slow = (f"{float(np.nanmax(s.draw_t)):.3f} ({s.worst_t_point})" if np.isfinite(s.draw_t).any()
                else "no start")
        rows.append([f"**{name}**", shown, start_text(s, bound), fmt(s.p90_j()),
                     f"{fmt(float(np.nanmax(j)))} ({s.worst_j_point})" if np.isfinite(j).any() else "—",
                     f"{fmt(float(np.nanmin(j)))} … {fmt(float(np.nanmax(j)))}" if np.isfinite(j).any() else "—",
                     slow, no_start_text(s)])
    doc.table(["setting", f"nominal worst {obj} / t_start",
               "draws with every start ≤ " + (f"{bound:g} s" if bound else "end") + " (probability)",
               f"90th percentile of the worst {obj}", f"worst {obj} over draws (point)",
               f"range of the per-draw worst {obj}", "slowest start that happened (point)", "no start"], rows)
    if OPTIMUM in spreads:
        o = spreads[OPTIMUM]
        worst = float(np.nanmax(o.draw_j)) if np.isfinite(o.draw_j).any() else float("nan")
        smoother = [n for n, s in spreads.items() if n != OPTIMUM and np.isfinite(s.draw_j).any()
                    and np.nanmax(s.draw_j) < worst]
        doc.p(f"Over the draws the optimum's worst {obj} is {fmt(worst)}, at point {o.worst_j_point}. "
              + risk_sentence("the optimum", o, bound, fmt, obj, unit) + " "
              + (("Smoother than it in the worst case over the draws: " + ", ".join(f"**{n}**" for n in smoother) + ".")
                 if smoother else "No compared setting is smoother in the worst case over the draws."))
        bad = [d for d in range(o.n) if not o.ok(d, bound)]
        if bad:
            kind = {f.key: f for f in rs.factors}
            said = []
            for d in bad:
                what = (f"no start at {', '.join(o.no_start[d])}" if o.no_start[d] else
                        f"a failed run at {', '.join(o.failed[d])}" if o.failed[d] else f"{o.draw_t[d]:.3f} s")
                c = o.conditions[d] if d < len(o.conditions) else {}
                said.append(f"draw {d}: {what}, at " + ", ".join(_drawn(kind.get(k), k, v) for k, v in c.items()))
            doc.p("The draws in which one of the optimum's starts breaks the bound or does not happen (what "
                  "happened; the drawn conditions): " + "; ".join(said) + ".")


def _drawn(f, key: str, v) -> str:
    """A drawn condition as the report says it: `key` = value, × factor (a scale) or ± offset."""
    if key == POSTERIOR_DRAW:
        return f"posterior draw {v}"
    if f is not None and f.scale:
        return f"`{key}` × {_v(v)}"
    if f is not None and f.offset:
        return f"`{key}` {float(v):+.3g}"
    return f"`{key}` = {_v(v)}"


def _v(v) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)

