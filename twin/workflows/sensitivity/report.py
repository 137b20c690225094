"""Figures and the report of a sensitivity run: Morris μ*–σ planes, Sobol' S1/ST bars, words.

Which factors dominate: the top of the ranking (μ*, or S_T ≥ 0.1); negligible: S_T + CI below
0.01 (or μ* below 2 % of the largest). Which interact: Sobol' S_T − S1 above 0.05 and above the
S_T CI, with S_T ≥ 0.05; Morris σ/μ* > 1 (the effect changes with where the others are: nonlinear or
interacting; Morris cannot tell which). Which settings make the start smooth (and the "In short"):
every factor with μ* ≥ 10 % of the largest or S_T ≥ 0.05 (LIST_RULE), settings apart from
conditions, none left out.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from twin import outdir  # noqa: E402
from twin.workflows.runs.doc import Doc, factor_label  # noqa: E402

FIG_DIR = "figures"
INTERACTION = 0.05        # S_T - S1 above this counts as an interaction
NEGLIGIBLE_ST = 0.01


def _short(key: str) -> str:
    """The key without its section where that stays unambiguous among the usual keys."""
    section, _, name = key.partition(".")
    return key if section in ("battery", "motors", "operating_point") else name


def morris_figure(o, unit: str, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(7.0, 5.8), layout="constrained")
    ks = list(o.indices)
    mu = np.array([o.indices[k]["mu_star"] for k in ks])
    conf = np.array([o.indices[k]["mu_star_conf"] for k in ks])
    sig = np.array([o.indices[k]["sigma"] for k in ks])
    ax.errorbar(mu, sig, xerr=conf, fmt="o", color="tab:blue", ecolor="0.7", capsize=2)
    top = max(np.nanmax(mu + conf), np.nanmax(sig), 1e-12) * 1.08
    ax.plot([0, top], [0, top], "--", color="0.6", lw=0.8, label="σ = μ* (nonlinear / interacting above)")
    small, placed = [], []                      # label boxes in axes fractions, placed greedily upwards
    for k, x, y in sorted(zip(ks, mu, sig), key=lambda t: (-t[2], -t[1])):
        if max(x, y) < 0.03 * top:
            small.append(_short(k))
            continue
        x0, y0 = x / top + 0.012, y / top + 0.012
        w, h = 0.0115 * len(_short(k)), 0.032
        free = lambda fx, fy: 0.0 <= fy <= 0.9 and not any(      # noqa: E731
            fx < bx + bw and bx < fx + w and fy < by + bh and by < fy + h for bx, by, bw, bh in placed)
        spots = [(x0 + dx, y0 + dy * h) for dx in (0.0, 0.2, 0.4) for n in range(12) for dy in (n, -n)]
        fx, fy = next((p for p in spots if free(*p)), (x0, y0))
        placed.append((fx, fy, w, h))
        moved = abs(fy - y0) + abs(fx - x0) > 1e-9
        ax.annotate(_short(k), (x, y), xytext=(fx * top, fy * top), textcoords="data", fontsize=7, va="bottom",
                    arrowprops=dict(arrowstyle="-", color="0.6", lw=0.5) if moved else None)
    if small:                                   # unlabelled points: named in the legend
        import textwrap
        ax.plot([], [], " ", label=textwrap.fill("near 0: " + ", ".join(small), 70))
    low = min(0.0, float(np.nanmin(mu - conf))) - 0.03 * top      # a point at 0 wholly inside the frame
    ax.set_xlim(low, top)
    ax.set_ylim(-0.03 * top, top)
    ax.set_xlabel(f"μ* of {o.output} {unit}")
    ax.set_ylabel(f"σ of {o.output} {unit}")
    ax.set_title(f"Morris elementary effects: {o.output} ({o.groups_used} trajectories)")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), fontsize=7, frameon=False)   # never over a point
    ax.grid(alpha=0.3)
    outdir.savefig(fig, path, dpi=110)
    plt.close(fig)


def sobol_figure(o, path: Path) -> None:
    ks = o.ranking()[::-1]                     # largest S_T on top
    fig, ax = plt.subplots(figsize=(7.0, 0.32 * len(ks) + 1.4), layout="constrained")
    y = np.arange(len(ks))
    for off, col, name, color in ((0.2, "S1", "S1 (first order)", "tab:blue"), (-0.2, "ST", "S_T (total)", "tab:orange")):
        v = np.array([o.indices[k][col] for k in ks])
        c = np.array([o.indices[k][col + "_conf"] for k in ks])
        ax.barh(y + off, v, height=0.38, xerr=c, color=color, ecolor="0.3", capsize=2, label=name)
    ax.set_yticks(y, [_short(k) for k in ks], fontsize=8)
    ax.set_xlim(-0.25, 1.15)                    # indices live in [0, 1]; a wider CI is cut at the frame
    ax.axvline(0, color="0.3", lw=0.6)
    ax.set_xlabel(f"Sobol' index of {o.output} (bars: {len(ks)} factors, whiskers: bootstrap CI)")
    ax.set_title(f"Sobol' indices: {o.output} (N = {o.groups_used})")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(axis="x", alpha=0.3)
    outdir.savefig(fig, path, dpi=110)
    plt.close(fig)


def _unit(output: str) -> str:
    return {"j_max": "[m/s³]", "t_start": "[s]", "j_rms": "[m/s³]"}.get(output, "")


def _names(ks: list[str]) -> str:
    return ", ".join(f"`{k}`" for k in ks) if ks else "none"


def _stability(o) -> str:
    """How the ranking at half the sample compares with the full one (Spearman ρ over the factors
    that matter, i.e. with an index of at least 5 % of the largest: ties at zero would flatter ρ)."""
    if not o.half:
        return "Half-size ranking: not enough runs."
    from scipy.stats import spearmanr
    full, half = o.ranking(), o.ranking(half=True)
    top = max(o.indices[full[0]][o.measure], 1e-300)
    keys = [k for k in full if o.indices[k][o.measure] >= 0.05 * top]
    keys = keys if len(keys) >= 3 else full[:3]
    a = [full.index(k) for k in keys]
    b = [half.index(k) for k in keys]
    rho = float(spearmanr(a, b).statistic) if len(set(b)) > 1 else float("nan")
    shared = len(set(full[:3]) & set(half[:3]))
    five = len(set(full[:5]) & set(half[:5]))
    moved = max(abs(full.index(k) - half.index(k)) for k in keys)
    if shared == 3 and rho >= 0.8 and moved <= 2:
        verdict = "stable"
    elif shared == 3:
        verdict = "the top three are stable, the order below them is not"
    elif shared == 2:
        verdict = "the leaders are fairly stable, the order below them is not"
    else:
        verdict = "not stable: take a larger sample"
    size = f"{o.groups_total // 2} {'trajectories' if o.method == 'morris' else 'base samples'}"
    rho_text = "—" if rho != rho else f"{rho:.2f}"
    return (f"Ranking stability (the first half of the design, {size}): {shared} of the top three shared"
            + ("" if shared == 3 else f" (at half size: {_names(half[:3])})")
            + f", {five} of the top five"
            + f", Spearman ρ = {rho_text} over the {len(keys)} factors that matter, which move by at most "
            f"{moved} places: {verdict}.")


def morris_words(o) -> str:
    rank = o.ranking()
    ix = o.indices
    top = max(ix[rank[0]]["mu_star"], 1e-300)
    dom = [k for k in rank[:3]]
    neg = [k for k in rank if ix[k]["mu_star"] < 0.02 * top]
    nonlin = [k for k in rank if ix[k]["mu_star"] >= 0.1 * top and ix[k]["sigma"] > ix[k]["mu_star"]]
    return (f"**{o.output}, Morris.** The largest elementary effects: "
            + ", ".join(f"`{k}` (μ* = {ix[k]['mu_star']:.3g} ± {ix[k]['mu_star_conf']:.2g})" for k in dom)
            + f". Negligible (μ* < 2 % of the largest): {_names(neg)}. "
            f"Nonlinear or interacting (σ > μ*, among those with μ* ≥ 10 % of the largest): {_names(nonlin)}.")


def sobol_words(o) -> str:
    rank = o.ranking()
    ix = o.indices
    dom = [k for k in rank if ix[k]["ST"] >= 0.1] or rank[:1]
    neg = [k for k in rank if ix[k]["ST"] + ix[k]["ST_conf"] < NEGLIGIBLE_ST]
    inter = sorted((k for k in rank if ix[k]["ST"] - ix[k]["S1"] > max(INTERACTION, ix[k]["ST_conf"])
                    and ix[k]["ST"] >= INTERACTION),
                   key=lambda k: ix[k]["S1"] - ix[k]["ST"])
    s1sum = sum(max(ix[k]["S1"], 0.0) for k in rank)
    return (f"**{o.output}, Sobol'.** Dominant (S_T ≥ 0.1): "
            + ", ".join(f"`{k}` (S_T = {ix[k]['ST']:.2f} ± {ix[k]['ST_conf']:.2f}, S1 = {ix[k]['S1']:.2f})"
                        for k in dom)
            + f". Interacting (S_T − S1 > {INTERACTION} and above the CI): "
            + (", ".join(f"`{k}` ({ix[k]['ST'] - ix[k]['S1']:.2f})" for k in inter) if inter else "none")
            + f". Negligible (S_T + CI < {NEGLIGIBLE_ST}): {_names(neg)}. "
            f"Σ S1 = {s1sum:.2f}: " + ("above 1, so the estimates are noisy at this sample size" if s1sum > 1.2 else
                                       "the effects mostly add up" if s1sum >= 0.8 else
                                       "a large share of the variance comes from interactions") + ".")


#: factors an engineer cannot choose for a start: where it happens (operating point), the battery's
#: state and limits, the engine's condition and the cylinder-to-cylinder ripple (ERT)
CONDITION_PREFIXES = ("operating_point.", "battery.", "engine.coolant_temp_C", "engine.manifold_pressure_kPa",
                      "engine.ert_ratio")


def is_condition(key: str) -> bool:
    return key.startswith(CONDITION_PREFIXES)


def _span(f) -> str:
    from twin.workflows.runs.factors import _fmt
    if f.values is not None:
        return f"from {_fmt(f.values[0])} to {_fmt(f.values[-1])}"
    return f"over ± {f.lo:g} … {f.hi:g}" if f.offset else f"from {f.lo:g} to {f.hi:g}"


def direction_words(f, o) -> str:
    """One factor's Morris effect on one output in words: the direction (the signed mean μ against
    μ*: the same size when every step moves the output the same way) and whether it depends on the
    other factors (σ > μ*). A list of more than two values that are not numbers (points A–I) has
    no direction: its values are stepped through in the listed order."""
    ix = o.indices[f.key]
    mu, mu_star, sigma = ix["mu"], max(ix["mu_star"], 1e-300), ix["sigma"]
    nominal = f.values is not None and len(f.values) > 2 and not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in f.values)
    if f.values is not None and len(f.values) == 2 and isinstance(f.values[0], bool):
        verb = f"switching `{f.key}` on"
    else:
        verb = f"raising `{f.key}` {_span(f)}"
    if nominal:
        text = f"`{f.key}` ({', '.join(map(str, f.values))}) changes {o.output} (μ* = {mu_star:.3g})"
    elif abs(mu) >= 0.7 * mu_star:
        text = f"{verb} {'raises' if mu > 0 else 'lowers'} {o.output}"
    elif abs(mu) >= 0.3 * mu_star:
        text = f"{verb} mostly {'raises' if mu > 0 else 'lowers'} {o.output}, not everywhere (μ = {mu:.3g}, μ* = {mu_star:.3g})"
    else:
        return (f"{verb} moves {o.output} either way, depending on the other factors (μ = {mu:.3g}, "
                f"μ* = {mu_star:.3g}, σ/μ* = {sigma / mu_star:.1f})")
    if sigma > mu_star:
        text += f"; how much depends on the other factors (σ/μ* = {sigma / mu_star:.1f})"
    return text


#: the lists of "Which settings make the start smooth": a factor is listed when either method finds it
#: influential: Morris μ* at least MU_SHARE of the largest, or Sobol' S_T at least LIST_ST
MU_SHARE, LIST_ST = 0.1, 0.05
LIST_RULE = (f"μ* at least {100 * MU_SHARE:g} % of the largest (Morris) or S_T at least {LIST_ST:g} (Sobol'), "
             "the largest S_T first (μ* where there is no Sobol' analysis)")
RULE_SHORT = f"μ* ≥ {100 * MU_SHARE:g} % of the largest or S_T ≥ {LIST_ST:g}, the largest S_T first"


def influential(spec, outcomes: list) -> dict[str, list[str]]:
    """Output -> every factor the rule LIST_RULE lists for it, the largest S_T first (μ* without
    Sobol'; a factor only one method lists stays in its order after those the ordering ranks)."""
    morris = {o.output: o for o in outcomes if o.method == "morris" and o.indices}
    sobol = {o.output: o for o in outcomes if o.method == "sobol" and o.indices}
    keys = [f.key for f in spec.factors]
    out = {}
    for output in [x for x in spec.outputs if x in morris or x in sobol]:
        m, so = morris.get(output), sobol.get(output)
        listed = set()
        if m:
            top = max(max(m.indices[k]["mu_star"] for k in keys), 1e-300)
            listed |= {k for k in keys if m.indices[k]["mu_star"] >= MU_SHARE * top}
        if so:
            listed |= {k for k in keys if so.indices[k]["ST"] >= LIST_ST}
        order = so.ranking() if so else m.ranking()
        out[output] = [k for k in order if k in listed]
    return out


def _numbers(key: str, m, so) -> str:
    """'μ* = 23.8, S_T = 0.09 ± 0.03' of one factor (what there is)."""
    parts = []
    if m:
        parts.append(f"μ* = {m.indices[key]['mu_star']:.3g}")
    if so:
        parts.append(f"S_T = {so.indices[key]['ST']:.2f} ± {so.indices[key]['ST_conf']:.2f}")
    return ", ".join(parts)


def choice_section(doc, spec, outcomes: list) -> None:
    """What an engineer can choose, apart from what he cannot, with each listed factor's direction
    (Morris) and size (μ*, S_T): every factor the rule LIST_RULE lists, none left out."""
    lists = influential(spec, outcomes)
    if not lists:
        return
    morris = {o.output: o for o in outcomes if o.method == "morris" and o.indices}
    sobol = {o.output: o for o in outcomes if o.method == "sobol" and o.indices}
    factors = {f.key: f for f in spec.factors}
    doc.h(2, "Which settings make the start smooth")
    doc.p("Settings are what a calibration or control engineer chooses (control and engine settings, "
          "motor sizing); conditions are what he cannot (the operating point, the battery's state and "
          f"limits, the engine's condition and its ripple). Each list holds every factor with {LIST_RULE}; "
          "directions come from the Morris elementary effects (μ: their signed mean).")
    for output, ranked in lists.items():
        m, so = morris.get(output), sobol.get(output)
        for label, keep in (("settings", lambda k: not is_condition(k)), ("conditions", is_condition)):
            ks = [k for k in ranked if keep(k)]
            doc.p(f"**{output}, {label}:**" + ("" if ks else " none."))
            if ks:
                doc.bullets([(direction_words(factors[k], m) + f"; {_numbers(k, None, so)}" if m and so else
                              direction_words(factors[k], m) if m else
                              f"`{k}` ({_numbers(k, None, so)}; no Morris run, so no direction)") + "."
                             for k in ks])


def _way(f, o) -> str:
    """A factor's direction in two words (Morris μ against μ*), as direction_words decides it."""
    ix = o.indices[f.key]
    mu, mu_star = ix["mu"], max(ix["mu_star"], 1e-300)
    if f.values is not None and len(f.values) > 2:
        return "by value"
    if abs(mu) < 0.3 * mu_star:
        return "either way"
    what = "on" if f.values is not None and len(f.values) == 2 else "higher"
    return what + (" lowers it" if mu < 0 else " raises it")


def short_paragraph(spec, outcomes: list) -> str | None:
    """The report's first paragraph, in words: per output the first two settings and conditions of
    the lists below (their rule, LIST_RULE) with the directions of the settings and how many more the
    lists hold, what is negligible for every output, and how sure the top Sobol' indices are."""
    lists = influential(spec, outcomes)
    morris = {o.output: o for o in outcomes if o.method == "morris" and o.indices}
    sobol = {o.output: o for o in outcomes if o.method == "sobol" and o.indices}
    if not lists:
        return None
    factors = {f.key: f for f in spec.factors}

    def named(ks: list[str], o, directions: bool) -> str:
        if not ks:
            return "none"
        text = ", ".join(f"`{k}`" + (f" ({_way(factors[k], o)})" if directions and o else "") for k in ks[:2])
        return text + (f" and {len(ks) - 2} more" if len(ks) > 2 else "")
    parts = []
    for out, ranked in lists.items():
        st = [k for k in ranked if not is_condition(k)]
        co = [k for k in ranked if is_condition(k)]
        parts.append(f"{out}: the settings {named(st, morris.get(out), True)}, the conditions "
                     f"{named(co, morris.get(out), False)}")
    negligible = [k for k in factors if all(o.indices[k]["mu_star"] < 0.02 * max(
        o.indices[o.ranking()[0]]["mu_star"], 1e-300) for o in morris.values())] if morris else []
    text = (f"**In short.** What decides each output (the first two of each list under \"Which settings make the "
            f"start smooth\": {RULE_SHORT}): " + "; ".join(parts) + ".")
    if negligible:
        text += f" Negligible for every output (Morris μ* < 2 % of the largest): {_names(negligible)}."
    if sobol:
        ci = {out: max(o.indices[k]["ST_conf"] for k in o.ranking()[:3]) for out, o in sobol.items()}
        n = next(iter(sobol.values())).groups_total
        text += (" The top three Sobol' S_T are known to ± " + ", ".join(f"{v:.2f} ({out})" for out, v in ci.items())
                 + f" at N = {n} base samples.")
    return text


def figure_name(method: str, output: str) -> str:
    return f"{method}_{output}.png"


def planned_files(spec, methods) -> tuple[str, ...]:
    """Every file the report writes (before any run, so a user's file of the same name is refused
    up front: twin/outdir.claim)."""
    return ("report.md", "report.html") + tuple(f"{FIG_DIR}/{figure_name(m, o)}" for m in methods
                                                for o in spec.outputs)


def write_report(out: Path, spec, outcomes: list, rows: list[dict]) -> Path:
    figs = out / FIG_DIR
    outdir.retire(out, under=FIG_DIR)          # the figures of an earlier report (only files hevtwin wrote)
    figs.mkdir(exist_ok=True)
    doc = Doc()
    doc.h(1, spec.title)
    if spec.description:
        doc.p(spec.description)
    short = short_paragraph(spec, outcomes)
    if short:
        doc.p(short)
    status = [r["status"] for r in rows]
    sizes = ", ".join(f"{m}: {n} runs" for m, n in spec.runs_per_method().items())
    doc.p(f"{len(spec.factors)} factors, spec `{spec.path.name}`, {spec.base['engine.model']} engine; "
          f"{sizes}; {status.count('ok')} ok, {status.count('not_started')} not started, "
          f"{status.count('error')} failed.")
    doc.p("Not-started runs enter t_start censored at end_time_s − t0 (a lower bound); a failed run drops its "
          "Morris trajectory or Sobol' block for that output (counts per output below).")
    doc.table(["factor", "range or values"], [[f"`{f.key}`", f.describe()] for f in spec.factors])
    choice_section(doc, spec, outcomes)
    doc.h(2, "Summary")
    for o in outcomes:
        if not o.indices:
            doc.p(f"**{o.output}, {o.method}:** not enough finished runs for indices.")
            continue
        doc.p((morris_words(o) if o.method == "morris" else sobol_words(o)) + " " + _stability(o))
    for o in outcomes:
        if not o.indices:
            continue
        name = figure_name(o.method, o.output)
        if o.method == "morris":
            morris_figure(o, _unit(o.output), figs / name)
        else:
            sobol_figure(o, figs / name)
        doc.h(2, f"{o.output}: {'Morris μ*, σ' if o.method == 'morris' else 'Sobol S1, S_T'}")
        doc.p(f"{o.groups_used} of {o.groups_total} {'trajectories' if o.method == 'morris' else 'base samples'} "
              f"used ({o.failed_runs} runs without a value); {o.censored} censored t_start values.")
        doc.img(f"{FIG_DIR}/{name}", f"{o.method} {o.output}")
        half = o.ranking(half=True)
        if o.method == "morris":
            head = ["rank", "factor", "μ*", "± CI", "σ", "μ", "rank at N/2"]
            body = [[str(i + 1), f"`{k}`", f"{o.indices[k]['mu_star']:.3g}", f"{o.indices[k]['mu_star_conf']:.2g}",
                     f"{o.indices[k]['sigma']:.3g}", f"{o.indices[k]['mu']:.3g}",
                     str(half.index(k) + 1) if half else "—"] for i, k in enumerate(o.ranking())]
        else:
            head = ["rank", "factor", "S1", "± CI", "S_T", "± CI", "S_T − S1", "rank at N/2"]
            body = [[str(i + 1), f"`{k}`", f"{o.indices[k]['S1']:.3f}", f"{o.indices[k]['S1_conf']:.3f}",
                     f"{o.indices[k]['ST']:.3f}", f"{o.indices[k]['ST_conf']:.3f}",
                     f"{o.indices[k]['ST'] - o.indices[k]['S1']:.3f}", str(half.index(k) + 1) if half else "—"]
                    for i, k in enumerate(o.ranking())]
        doc.table(head, body)
    failed = [r for r in rows if r["status"] == "error"]
    if failed:
        doc.h(2, "Failed runs")
        doc.table(["run", "method", "sample", "error"],
                  [[r["run"], r["study"], r["value"], r["error"]] for r in failed[:50]])
    path = out / "report.md"
    outdir.write_text(path, doc.markdown())
    outdir.write_text(out / "report.html", doc.html(spec.title))
    return path


__all__ = ["write_report", "factor_label"]
