"""The outputs of a search: best.toml, trials.csv, points.csv, the Pareto plot and report.md."""
from __future__ import annotations

import csv
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from twin import outdir  # noqa: E402
from twin.workflows.runs.doc import Doc  # noqa: E402

from .trials import (BEST_SCENARIO, COMPARE_TABLE, OPTIMUM, TRIALS_TABLE, completed, feasible,  # noqa: E402
                     finished, pareto_front, result, trial_values, write_trials)

FIG = "pareto.png"
MARKERS = {"BC": "s", "IVCT + ICA": "D", "synthesis": "*", OPTIMUM: "o"}
#: for a study written before trials recorded their "no_start" points: a start's t_start ends before
#: the run's cap; a worst t_start within this of the cap is the censored value (end_time_s - t0,
#: t0 ~ 0.17 s) of a start that did not happen
NO_START_WITHIN_S = 0.3


def _f(v: float, spec: str) -> str:
    return "—" if v is None or not math.isfinite(v) else format(v, spec)


def _no_start(per_point: dict, end: float) -> bool:
    """Whether a start at some point did not happen, guessed from its t_start near the censored end
    time (only for studies whose trials do not record "no_start")."""
    return any(v[1] >= end - NO_START_WITHIN_S for v in per_point.values())


def trial_no_start(trial, end: float) -> bool:
    """Whether a trial has a point whose start did not happen: its recorded "no_start" points, or
    for an old study without them the censored-time heuristic."""
    r = result(trial)
    return bool(r["no_start"]) if "no_start" in r else _no_start(r.get("per_point", {}), end)


def t_cell(e, p: str, t: float) -> str:
    """A setting's t_start at point p as the report shows it: 'no start' (with how many of the
    draws, when there are draws), never the censored end time."""
    ns = e.no_start()
    if p in ns:
        n = e.draws_per_point()
        return "no start" + (f" ({ns[p]} of {n} draws)" if n > 1 else "")
    return _f(t, ".3f")


def worst_t(e, t: float) -> str:
    """A setting's slowest start, or 'no start at A, I' where a start did not happen."""
    ns = e.no_start()
    return f"no start at {', '.join(ns)}" if ns else f"{t:.3f} s"


def _count(what: str, pts: list) -> str:
    n, d = len(pts), len(set(pts))
    return f"{what}: {n} trial{'s' * (n != 1)}" + (f" at {d} point{'s' * (d != 1)}" if d < n else "")


def pareto_figure(path: Path, spec, study, refs: dict, end: float) -> None:
    """Every complete trial (worst t_start, worst objective), the Pareto front as a staircase (what
    it attains: nothing below and left of it), the compared settings, the bound. A trial or setting
    with a start that did not happen is a marker at the right edge (its t_start is no number), said
    in the legend with how many trials are drawn at how many points."""
    from twin.plotting import variant_colours
    obj, unit, fmt = _objective(spec)
    fig, ax = plt.subplots(figsize=(9.0, 5.2), layout="constrained")
    done = completed(study)
    none = [t for t in done if trial_no_start(t, end)]
    skip = {t.number for t in none}
    started = [t for t in done if t.number not in skip]
    ok = [trial_values(t) for t in started if feasible(t, spec)]
    bad = [trial_values(t) for t in started if not feasible(t, spec)]
    if bad:
        ax.scatter([v[1] for v in bad], [v[0] for v in bad], marker="x", s=14, color="0.65",
                   label=_count("infeasible", bad))
    if ok:
        ax.scatter([v[1] for v in ok], [v[0] for v in ok], s=12, color="0.3", alpha=0.5, label=_count("feasible", ok))
    front = [trial_values(t) for t in pareto_front(study, spec) if t.number not in skip]
    if front:
        ax.step([v[1] for v in front], [v[0] for v in front], where="post", color="k", lw=1.3, marker="o", ms=3.5,
                label=f"Pareto front ({len(front)} trials)")
    colours = variant_colours(refs)
    shown = {}
    for name, e in refs.items():
        j, t = e.worst(end)
        if not math.isfinite(j):
            continue
        shown[name] = (j, t, bool(e.no_start()))
    xs = [v[1] for v in ok + bad + front] + [t for j, t, n in shown.values() if not n] + (
        [spec.t_start_max] if spec.t_start_max is not None else [])
    ys = [v[0] for v in ok + bad + front] + [j for j, _, _ in shown.values()] + [trial_values(t)[0] for t in none]
    if xs:
        lo, hi = min(xs), max(xs)
        span = (hi - lo) or max(hi, 1.0) * 0.1
        ax.set_xlim(lo - 0.05 * span, hi + (0.14 if none or any(n for *_, n in shown.values()) else 0.05) * span)
    if ys:
        lo, hi = min(ys), max(ys)
        span = (hi - lo) or max(hi, 1.0) * 0.1
        ax.set_ylim(lo - 0.07 * span, hi + 0.07 * span)
    if none:
        ax.scatter([0.965] * len(none), [trial_values(t)[0] for t in none], marker=">", s=22, color="0.45",
                   transform=ax.get_yaxis_transform(),
                   label=_count("no start at some point (off the t_start axis)", [trial_values(t) for t in none]))
    for name, (j, t, no) in shown.items():
        m = MARKERS.get(name, "P")
        kw = dict(marker=m, s=150 if m == "*" else 70, color=colours[name], edgecolor="white", zorder=5)
        if no:
            ax.scatter([0.965], [j], transform=ax.get_yaxis_transform(), label=f"{name}: {fmt(j)} {unit}, no start",
                       **kw)
        else:
            ax.scatter([t], [j], label=f"{name}: {fmt(j)} {unit}, {t:.3f} s", **kw)
    if spec.t_start_max is not None:
        ax.axvline(spec.t_start_max, ls="--", color="0.4", lw=0.9, label=f"bound t_start ≤ {spec.t_start_max:g} s")
    ax.set_xlabel(f"worst-case t_start over {', '.join(spec.points)} [s]")
    ax.set_ylabel(f"worst-case {obj} [{unit}]")
    robust = f", × {spec.draws} draws of the uncertain factors" if spec.robust else ""
    ax.set_title(f"{spec.title}{robust}", fontsize=10)
    ax.legend(fontsize=7.5, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    ax.grid(alpha=0.3)
    outdir.savefig(fig, path, dpi=110)
    plt.close(fig)


def write_best(path: Path, spec, best, values: tuple[float, float], no_start: dict | None = None) -> None:
    sc = spec.base.with_overrides(dict(best.params))
    t = f"no start at {', '.join(no_start)}" if no_start else f"{values[1]:.4f} s"
    head = (f"# Best start settings of `hevtwin optimize {spec.path.name}` (trial {best.number}):\n"
            f"# worst case over points {', '.join(spec.points)}: {spec.objective} {values[0]:.4g} "
            f"{UNITS.get(spec.objective, '')}, "
            f"t_start {t}" + (f" (bound {spec.t_start_max:g} s)" if spec.t_start_max else "") + ".\n"
            "# Settings: " + ", ".join(f"{k} = {v!r}" for k, v in best.params.items()) + "\n"
            f"# Runs at point {sc['operating_point.name']}; set operating_point.name for another.\n")
    outdir.write_text(path, head + sc.to_toml())


def write_outputs(out: Path, spec, study, best, refs: dict, spreads: dict | None = None) -> Path:
    obj, unit, fmt = _objective(spec)
    end = float(spec.base["simulation.end_time_s"])
    write_trials(out / TRIALS_TABLE, study, spec)
    if best is not None:
        write_best(out / BEST_SCENARIO, spec, best, refs[OPTIMUM].worst(end), refs[OPTIMUM].no_start())
    pareto_figure(out / FIG, spec, study, refs, end)
    names = list(refs)
    pp = {n: refs[n].per_point(end) for n in names}
    ns = {n: refs[n].no_start() for n in names}
    with outdir.replacing(out / COMPARE_TABLE) as tmp, tmp.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")       # t_start of a run that did not start: censored, counted
        w.writerow(["point", *(f"{n} {q}" for n in names for q in (spec.objective, "t_start")),
                    *(f"{n} not_started" for n in names)])
        for p in [*spec.points, "worst"]:
            vals = [refs[n].worst(end) if p == "worst" else pp[n][p] for n in names]
            w.writerow([p, *(repr(float(x)) for v in vals for x in v),
                        *(sum(ns[n].values()) if p == "worst" else ns[n].get(p, 0) for n in names)])

    doc = Doc()
    doc.h(1, spec.title)
    if spec.description:
        doc.p(spec.description)
    short = summary_paragraph(spec, best, pp, {n: refs[n].worst(end) for n in names}, ns, spreads)
    if short:
        doc.p(short)
    done = completed(study)
    ran = finished(study)
    n_fail = sum(1 for t in ran if t.state.name == "FAIL")
    n_none = sum(1 for t in done if trial_no_start(t, end))
    doc.p(f"Mode `{spec.mode}`, sampler `{spec.sampler}`, {len(ran)} trials ({len(done)} complete, "
          f"{sum(feasible(t, spec) for t in done)} feasible, {n_fail} failed, {n_none} with a start that did not "
          f"happen), each at points {', '.join(spec.points)}" + (f" × {robust_words(spec)}" if spec.robust else "")
          + f"; engine `{spec.base['engine.model']}`. Objective: the worst-case {obj}"
          + (f" subject to worst-case t_start ≤ {spec.t_start_max:g} s" if spec.t_start_max else "")
          + (f"; the Pareto front of worst-case {obj} against worst-case t_start." if spec.mode == "pareto" else "."))
    seeded = study.user_attrs.get("seeded", [])
    waiting = {t.number for t in study.trials if t.state.name == "WAITING"}
    reached = [n for i, n in enumerate(seeded) if i not in waiting]
    if reached:
        doc.p("The search was seeded with " + ", ".join(f"**{n}**" for n in reached)
              + " as its first trials (the [compare] settings inside the variables' ranges).")
    if len(reached) < len(seeded):
        doc.p("Not reached by the budget of " + f"{len(ran)} trials, so not tried as a seed: "
              + ", ".join(f"**{n}**" for n in seeded if n not in reached) + ".")
    doc.table(["variable", "range or values", OPTIMUM],
              [[f"`{f.key}`", f.describe(), "—" if best is None else _val(best.params[f.key])]
               for f in spec.variables])
    if best is None:
        doc.p("No feasible trial: relax t_start_max or widen the variables.")
    doc.h(2, "Pareto plot")
    doc.img(FIG, "Pareto front")
    front = pareto_front(study, spec)
    if front:
        doc.table(["trial", f"worst {obj}", "worst t_start", *[f"`{f.key}`" for f in spec.variables]],
                  [[str(t.number), fmt(trial_values(t)[0]),
                    "no start" if trial_no_start(t, end) else _f(trial_values(t)[1], ".3f"),
                    *(_val(t.params[f.key]) for f in spec.variables)] for t in front])
    doc.h(2, "Per point")
    note = " (worst over the draws)" if spec.robust else ""
    doc.p(f"{obj} [{unit}] / t_start [s] at each point{note}; the settings: "
          + "; ".join(f"**{n}** " + (", ".join(f"`{k}` = {_val(v)}" for k, v in refs[n].settings.items()) or "the base")
                      for n in names) + ".")
    body = []
    for p in [*spec.points, "worst"]:
        vals = {n: refs[n].worst(end) if p == "worst" else pp[n][p] for n in names}
        row = [p] + [f"{fmt(vals[n][0])} / "
                     + (worst_t(refs[n], vals[n][1]).removesuffix(" s") if p == "worst" else
                        t_cell(refs[n], p, vals[n][1])) for n in names]
        if OPTIMUM in vals and "synthesis" in vals:
            started = p == "worst" and not (ns[OPTIMUM] or ns["synthesis"]) or (
                p != "worst" and p not in ns[OPTIMUM] and p not in ns["synthesis"])
            row.append(_verdict(vals[OPTIMUM], vals["synthesis"]) if started else "— (no start)")
        body.append(row)
    head = ["point", *names] + ([f"optimum vs synthesis ({obj})"] if OPTIMUM in names and "synthesis" in names else [])
    doc.table(head, body)
    goal = goal_sentence(spec, pp, {n: refs[n].worst(end) for n in names}, ns)
    if goal:
        doc.p(goal)
    for n in names:
        if n != OPTIMUM and OPTIMUM in refs:
            doc.p(comparison_sentence(n, refs[n], refs[OPTIMUM], spec, end))
    if spreads:
        from .robustness import add_section
        add_section(doc, spec, spec.robustness, spreads, {n: refs[n].worst(end) for n in names}, fmt,
                    {n: f"{fmt(refs[n].worst(end)[0])} / {worst_t(refs[n], refs[n].worst(end)[1])}" for n in names},
                    unit=unit)
    failed = [t for t in ran if t.state.name == "FAIL"]
    if failed:
        doc.h(2, "Failed trials")
        doc.table(["trial", "error"], [[str(t.number), result(t).get("error", "")] for t in failed[:30]])
    path = out / "report.md"
    outdir.write_text(path, doc.markdown())
    outdir.write_text(out / "report.html", doc.html(spec.title))
    return path


def comparison_sentence(name: str, ref, opt, spec, end: float) -> str:
    """Why the optimum and a compared setting stand as they do, in one sentence: where the setting
    is smoother, and whether the search could have chosen it (its worst start within the bound)."""
    pr, po = ref.per_point(end), opt.per_point(end)
    pts = [p for p in spec.points if p in pr and p in po]
    smoother = [p for p in pts if pr[p][0] < po[p][0]]
    (j_ref, t_ref), (j_opt, _) = ref.worst(end), opt.worst(end)
    obj, unit, fmt = _objective(spec)
    slow = max(pts, key=lambda p: pr[p][1]) if pts else None
    bound = spec.t_start_max
    none = ref.no_start()
    infeasible = bool(none) or (bool(bound) and t_ref > bound)
    if none:
        breaks = f"it does not start at {', '.join(none)} (no start within the run)"
    else:
        breaks = (f"its slowest start, {t_ref:.3f} s at {slow}, breaks the t_start bound of {bound:g} s"
                  if infeasible else "")
    if not smoother:
        return (f"**{name}**: the optimum is smoother at every point (worst {obj} {fmt(j_opt)} against "
                f"{fmt(j_ref)} {unit})" + (f", and {name} cannot be chosen anyway: {breaks}." if infeasible else "."))
    lead = (f"**{name}** is smoother than the optimum at {len(smoother)} of {len(pts)} points"
            + (f" ({', '.join(smoother)})" if len(smoother) < len(pts) else ""))
    if infeasible:
        return (lead + f", but the search cannot choose it: {breaks}. Within the bound it found nothing "
                f"smoother in the worst case than {fmt(j_opt)} {unit} ({name}: {fmt(j_ref)}).")
    if j_ref < j_opt:
        return (lead + f" and keeps the bound (slowest start {t_ref:.3f} s), so the search missed it: worst "
                f"{obj} {fmt(j_ref)} against the optimum's {fmt(j_opt)} {unit} (a larger budget or a seeded "
                "search would find it).")
    return (lead + f"; in the worst case, which the search minimises, the optimum is smoother ({fmt(j_opt)} "
            f"against {fmt(j_ref)} {unit}).")


UNITS = {"j_max": "m/s³", "a_w_rms": "m/s²", "mtvv": "m/s²", "vdv": "m/s^1.75", "a_pp": "m/s²", "j_rms": "m/s³"}


def _objective(spec) -> tuple[str, str, callable]:
    """(name, unit, number format) of the spec's objective."""
    name = spec.objective
    return name, UNITS.get(name, ""), (lambda v: _f(v, ".1f")) if name == "j_max" else (lambda v: _f(v, ".4g"))


def _val(v) -> str:
    if isinstance(v, bool):
        return "on" if v else "off"
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def _verdict(opt: tuple[float, float], ref: tuple[float, float]) -> str:
    """The optimum against a reference at one point: its objective (equal within 1 %), and whether
    it dominates (no harsher and no slower)."""
    if not all(math.isfinite(x) for x in (*opt, *ref)):
        return "—"
    d = (opt[0] - ref[0]) / ref[0]
    word = "equal" if abs(d) < 0.01 else "better" if d < 0 else "worse"
    return f"{word} ({100 * d:+.0f} %)" + (", dominates" if _dominates(opt, ref) else "")


def _dominates(opt: tuple[float, float], ref: tuple[float, float]) -> bool:
    """No harsher (objective within 1 % or below) and no slower (t_start within 1 ms or below)."""
    return opt[0] <= 1.01 * ref[0] and opt[1] <= ref[1] + 1e-3


def _slowest(worst: tuple[float, float], none: dict) -> str:
    """'slowest start 0.885 s', or 'no start at A' where a start did not happen."""
    return f"no start at {', '.join(none)}" if none else f"slowest start {worst[1]:.3f} s"


def summary_paragraph(spec, best, pp: dict, worst: dict, no_start: dict | None = None,
                      spreads: dict | None = None) -> str | None:
    """The report's first paragraph, in words: what to set, what it buys against BC and the
    synthesis, what it costs in start time, and every risk the report's tables show: a start that
    did not happen (nominal, or in robustness draws), draws outside the bound, failed runs.
    ``no_start``: name -> {point: runs not started}; ``spreads``: the robustness table's."""
    if best is None or OPTIMUM not in pp:
        return None
    obj, unit, fmt = _objective(spec)
    ns = no_start or {}
    o = pp[OPTIMUM]
    pts = [p for p in spec.points if p in o]
    text = ("**In short.** Set " + ", ".join(f"`{k}` = {_val(v)}" for k, v in best.params.items())
            + f" at every point: the worst case over {', '.join(pts)} is {fmt(worst[OPTIMUM][0])} {unit} with "
            + ("" if ns.get(OPTIMUM) else "the ") + f"{_slowest(worst[OPTIMUM], ns.get(OPTIMUM))}.")
    for name in ("BC", "synthesis"):
        if name not in pp:
            continue
        r = pp[name]
        none = ns.get(name, {})
        better = [p for p in pts if o[p][0] < r[p][0]]
        d = [100.0 * (r[p][0] - o[p][0]) / r[p][0] for p in better if r[p][0]]
        quicker = [p for p in pts if o[p][1] < r[p][1]]
        text += (f" Against {name} ({fmt(worst[name][0])} {unit}, {_slowest(worst[name], none)}) it is "
                 f"smoother at {len(better)} of {len(pts)} points" + (_by(d) if d else "")
                 + f" and quicker at {len(quicker)}")
        both = [p for p in pts if p not in none and p not in ns.get(OPTIMUM, {})]   # both started
        slower = [o[p][1] - r[p][1] for p in both if o[p][1] > r[p][1]]
        text += (f"; where it is slower, by up to {max(slower):.3f} s." if slower else ".")
        if name == "synthesis" and spec.t_start_max and (none or worst[name][1] > spec.t_start_max) and better != pts:
            how = (f"it does not start at {', '.join(none)}" if none else
                   f"its slowest start breaks the {spec.t_start_max:g} s bound")
            text += (f" The synthesis is the smoother at {len(pts) - len(better)} of {len(pts)} points, but {how}, "
                     "and no single setting within the bound matched it; an ECU map by point can (`--per-point`).")
    if spreads and OPTIMUM in spreads:
        from .robustness import risk_sentence, start_text
        bound = spec.t_start_max
        text += " " + risk_sentence("the optimum", spreads[OPTIMUM], bound, fmt, obj, unit)
        others = [n for n in spreads if n != OPTIMUM]
        if others:
            text += (" Draws with every start " + (f"within {bound:g} s" if bound else "happening") + ": "
                     + ", ".join(f"{n} {start_text(spreads[n], bound)}" for n in others) + ".")
    return text


def robust_words(spec) -> str:
    """What a robust search's draws vary: '3 draws of `key` (...), draw k paired with posterior draw k'."""
    twin = ""
    if spec.twin_draws:
        from .robustness import _shown
        twin = f"the twin's calibrated parameters (evenly spaced through `{_shown(spec.posterior_file)}`)"
    if not spec.uncertain:
        return f"{spec.draws} posterior draws of {twin}"
    text = f"{spec.draws} draws of " + ", ".join(f"`{f.key}` ({f.describe()})" for f in spec.uncertain)
    return text + (f", draw k paired with posterior draw k of {twin}" if twin else "")


def _by(d: list[float]) -> str:
    lo, hi = f"{min(d):.0f}", f"{max(d):.0f}"
    return f" (by {lo} %)" if lo == hi else f" (by {lo}–{hi} %)"


def goal_sentence(spec, pp: dict, worst: dict, no_start: dict | None = None) -> str | None:
    """Against the synthesis: at how many points the optimum is no harsher, with every start within
    the bound (the issue's goal: at least 8 of 9). ``no_start``: name -> {point: runs not started}."""
    if OPTIMUM not in pp or "synthesis" not in pp:
        return None
    ns = no_start or {}
    obj = spec.objective
    pts = [p for p in spec.points if p in pp[OPTIMUM] and p in pp["synthesis"]]
    no_harsher = [p for p in pts if pp[OPTIMUM][p][0] <= 1.01 * pp["synthesis"][p][0]]
    none_o, none_s = ns.get(OPTIMUM, {}), ns.get("synthesis", {})
    dominated = [p for p in pts if p not in none_o and _dominates(pp[OPTIMUM][p], pp["synthesis"][p])]
    bound = spec.t_start_max

    def slowest(name: str, none: dict, it: str) -> str:
        if none:
            return f"no start at {', '.join(none)}"
        t = worst[name][1]
        return f"{t:.3f} s" + (f", {'within' if t <= bound else 'beyond'} {it}" if bound else "")
    return (f"Against the synthesis: the optimum is no harsher in {obj} at {len(no_harsher)} of {len(pts)} points"
            + (f" (not at {', '.join(p for p in pts if p not in no_harsher)})" if len(no_harsher) < len(pts) else "")
            + f" and dominates it (no harsher and no slower) at {len(dominated)}; its slowest start is "
            + slowest(OPTIMUM, none_o, f"the bound of {bound:g} s" if bound else "")
            + f" (the synthesis: {slowest('synthesis', none_s, 'it')}).")
