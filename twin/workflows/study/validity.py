"""The validity map (``hevtwin study FILE --posterior N --validity``): for every factor the study
sweeps, the twin's bands over the sweep, and for each of the study's released numbers (the
calibration targets, scenarios/data/calibration.toml ``[targets]``) whether it falls inside them.

Two bands per row and index, both 5-95 %:

- the *parameter band*: the quantiles of the row's posterior draws (cells.draw_bands);
- the *predictive band*: the quantiles of what the study would measure if the twin at a draw were
  the truth up to its model discrepancy, ``y_k * exp(sigma_k * z)`` with ``sigma_k`` the draw's
  ``sigma_j_max`` or ``sigma_t_start`` (twin/workflows/calibrate/posterior.py). Computed
  analytically: the quantiles of the equal-weight mixture of the draws' log-normals (no sampling,
  no seed). The comfort indexes have no discrepancy sigma and no predictive band.

A released number maps to the study rows whose scenario is the target's (the study's base with
the target's overrides: its scenario hash), so the baseline's numbers sit at every factor's base
value. A target that changes one swept key to a value its sweep lacks gets that value added to
the sweep (``add_released_values``), so every released number has its row.

A draw that did not start has no t_start: it enters no t_start band and is counted beside it.
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from twin import outdir
from twin.errors import ScenarioError
from twin.workflows.runs.doc import Doc, factor_label

from .cells import _fmt_value, _is_number, _num, _slug, _value, draw_bands, row_key, split_draws
from .figures import POINT_KEY, draw_figures, point_conditions, sweep_figure

VALIDITY = "validity.md"
FIG_DIR = "figures"
INDEXES = (("j_max", ".1f", "m/s³"), ("t_start", ".3f", "s"))
FMT = {i: f for i, f, _ in INDEXES}


def calibration_targets() -> dict:
    """The calibration's targets ({name: {overrides, j_max, t_start}})."""
    from twin.calibrated import spec
    return spec()["targets"]


def released(targets: dict) -> list[tuple[str, dict, str, float]]:
    """(target name, overrides, index, number) of every number the study released."""
    return [(name, dict(t.get("overrides", {})), index, float(t[index]))
            for name, t in targets.items() for index, _, _ in INDEXES if index in t]


def add_released_values(study, targets: dict) -> list[str]:
    """Add to a sweep each value a target sets its one swept key to and the sweep lacks (among its
    numbers in order); returns what was added (``key = value``)."""
    added = []
    for name, t in targets.items():
        ov = t.get("overrides", {})
        if len(ov) != 1:
            continue
        (key, value), = ov.items()
        for spec in study.specs:
            vals = spec.sweep.get(key)
            if vals is None or any(v == value and isinstance(v, bool) == isinstance(value, bool) for v in vals):
                continue
            at = next((i for i, v in enumerate(vals) if _is_number(v) and _is_number(value) and v > value), len(vals))
            vals.insert(at, value)
            added.append(f"`{key} = {json.dumps(value)}` ({spec.name}, for {name})")
    return added


def draw_sigmas(draws: list[dict], path: Path) -> list[dict[str, float]]:
    """Each draw's model-discrepancy sigmas {index: sigma}, from its row of the posterior file."""
    from twin.calibrated import SIGMA_COLUMNS
    with open(path, encoding="utf-8") as fh:
        rows = list(csv.DictReader(line for line in fh if not line.startswith("#")))
    missing = [c for c in SIGMA_COLUMNS if c not in (rows[0] if rows else {})]
    if missing:
        raise ScenarioError(f"--validity: {path} has no {missing[0]} column (the predictive band needs it)")
    keys = list(draws[0])
    sigma = {tuple(float(r[k]) for k in keys): {c.removeprefix("sigma_"): float(r[c]) for c in SIGMA_COLUMNS}
             for r in rows}
    return [sigma[tuple(d[k] for k in keys)] for d in draws]


def mixture_band(values: list[float], sigmas: list[float]) -> dict | None:
    """{median, q05, q95, n} of the equal mixture of log-normals ``value * exp(sigma * z)`` (values
    > 0; None when there is none): each quantile the root of the mixture's distribution function."""
    from scipy.optimize import brentq
    from scipy.special import ndtr
    pairs = [(math.log(v), max(s, 1e-9)) for v, s in zip(values, sigmas) if v is not None and v > 0]
    if not pairs:
        return None
    mu, s = np.array(pairs).T
    lo, hi = float(np.min(mu - 10 * s)), float(np.max(mu + 10 * s))
    q = {p: math.exp(brentq(lambda x: float(np.mean(ndtr((x - mu) / s))) - p, lo, hi, xtol=1e-12))
         for p in (0.05, 0.5, 0.95)}
    return {"median": q[0.5], "q05": q[0.05], "q95": q[0.95], "n": len(pairs)}


def predictive_bands(draw_rows: list[dict], sigmas: list[dict[str, float]]) -> dict:
    """{index: mixture_band} of one row's draws (j_max over the draws that ran, t_start over those
    that started; a failed draw enters none)."""
    out = {}
    for index, _, _ in INDEXES:
        use = [r for r in draw_rows if r["status"] == "ok" or (r["status"] == "not_started" and index != "t_start")]
        out[index] = mixture_band([_num(r[index]) for r in use], [sigmas[int(r["draw"])][index] for r in use])
    return out


def figure_name(spec_name: str, factor: str) -> str:
    return f"validity__{_slug(spec_name)}__{_slug(factor)}.png"


def planned_files(study) -> tuple[str, ...]:
    """The files write_validity writes (claimed with the study's before any run)."""
    return (VALIDITY,) + tuple(f"{FIG_DIR}/{figure_name(s.name, k)}" for s in study.specs for k in s.sweep)


def _band_cell(b: dict | None, spec: str) -> str:
    return "—" if not b else f"{b['median']:{spec}} [{b['q05']:{spec}}, {b['q95']:{spec}}]"


def _inside(x: float, b: dict | None) -> str:
    return "—" if not b else ("yes" if b["q05"] <= x <= b["q95"] else "**no**")


def _width(bs: list[dict | None]) -> str:
    """Median relative width (q95 − q05) / median over the rows, in per cent."""
    w = [(b["q95"] - b["q05"]) / b["median"] for b in bs if b and b["median"] > 0]
    return f"{100 * float(np.median(w)):.0f} %" if w else "—"


def write_validity(out: Path, study, rows: list[dict], targets: dict, sigmas: list[dict[str, float]],
                   added: list[str] = (), workers: int = 1) -> Path:
    """``validity.md`` and one figure per swept factor (``figures/validity__…png``); returns the .md path.
    ``added``: the values add_released_values put into the sweeps (named in the text)."""
    nominal, draws = split_draws(rows)
    numbers = released(targets)
    # the study's numbers by the scenario they were measured in: the rows of that scenario carry them
    where: dict[tuple[str, str], list[tuple[str, str, float]]] = {}      # (study, hash) -> [(target, index, number)]
    for spec in study.specs:
        for name, ov, index, x in numbers:
            try:
                h = spec.base.with_overrides(ov).hash()
            except ScenarioError:
                continue
            where.setdefault((spec.name, h), []).append((name, index, x))

    def of(r):
        return where.get((r["study"], r["scenario_hash"]), []) if r["scenario_hash"] else []

    got: dict[tuple, dict] = {}                 # row key -> its bands, predictive bands
    for r in nominal:
        if row_key(r) in draws:
            got[row_key(r)] = {"band": draw_bands(draws[row_key(r)]),
                               "pred": predictive_bands(draws[row_key(r)], sigmas)}
    n_draws = max((len(v) for v in draws.values()), default=0)

    doc = Doc()
    doc.h(1, f"Validity map: {study.title}")
    doc.p(f"Each row of the study at {n_draws} draws of the calibration's posterior. **Band**: median [5 %, 95 %] "
          "of the draws' values, the twin's parameter uncertainty. **Predictive**: median [5 %, 95 %] of "
          "value × exp(σ z) over the draws, σ the draw's model discrepancy of that index (`sigma_j_max`, "
          "`sigma_t_start`; log scale), computed analytically as the quantiles of the draws' log-normal mixture: "
          "what the study would measure if the twin were right up to its discrepancy. A released number inside "
          "the band is an answer the twin gives with its parameters' confidence; inside the predictive band only, "
          "one it gives within its known discrepancy; outside both, one it does not give. A draw that did not "
          "start enters no t_start band and is counted. Made by `hevtwin study FILE --posterior N --validity`.")

    # --- the released numbers ---
    table, tally = [], {"band": 0, "pred": 0, "rows": 0}
    for name, ov, index, x in numbers:
        r = next((r for r in nominal if any(t == name and i == index for t, i, _ in of(r))), None)
        g = got.get(row_key(r)) if r else None
        spec_ = FMT[index]
        if r is None:
            table.append([name, _ov_text(ov), index, f"{x:g}", "no study row", "—", "—", "—", "—"])
            continue
        tally["rows"] += 1
        b, p = (g["band"][index], g["pred"][index]) if g else (None, None)
        tally["band"] += _in(x, b)
        tally["pred"] += _in(x, p)
        table.append([name, _ov_text(ov), index, f"{x:g}", _nominal(r, index, spec_), _band_cell(b, spec_),
                      _band_cell(p, spec_), _inside(x, b), _inside(x, p)])
    doc.h(2, "The study's released numbers")
    doc.p(f"{len(numbers)} numbers; {tally['rows']} with a study row: {tally['band']} inside the twin's band, "
          f"{tally['pred']} inside its predictive band. Nominal: the twin at the calibrated values.")
    doc.table(["target", "overrides", "index", "study", "nominal", "band", "predictive", "in band", "in predictive"],
              table)
    if added:
        doc.p("Added to the sweeps for a released number: " + "; ".join(added) + ".")

    # --- per factor ---
    sections = [(spec, key, [r for r in nominal if r["study"] == spec.name and r["factor"] == key])
                for spec in study.specs for key in spec.sweep]
    doc.h(2, "Factors")
    doc.p("The band's median relative width, (q95 − q05) / median over the factor's values, and how many of the "
          "released numbers on the factor's rows lie inside the band / the predictive band.")
    over = []
    for spec, key, frows in sections:
        hits = [(x, got.get(row_key(r)), i) for r in frows for _, i, x in of(r)]
        over.append([f"`{key}`", spec.title, *(_width([got.get(row_key(r), {}).get(w, {}).get(i) for r in frows])
                                               for i, _, _ in INDEXES for w in ("band", "pred")),
                     f"{sum(bool(g) and _in(x, g['band'][i]) for x, g, i in hits)} / "
                     f"{sum(bool(g) and _in(x, g['pred'][i]) for x, g, i in hits)} of {len(hits)}" if hits else "—"])
    doc.table(["factor", "study", "j_max band width", "predictive", "t_start band width", "predictive",
               "released inside"], over)

    jobs = []
    for spec, key, frows in sections:
        doc.h(3, factor_label(key))
        crossed = any(r["point"] for r in frows)
        table = []
        for r in frows:
            g = got.get(row_key(r))
            mine = {i: x for _, i, x in of(r)}
            for index, spec_, _ in INDEXES:
                b, p = (g["band"][index], g["pred"][index]) if g else (None, None)
                x = mine.get(index)
                miss = g["band"]["not_started"] if g and index == "t_start" else 0
                table.append([_fmt_value(_value(r))] + ([r["point"]] if crossed else []) + [
                    index, _nominal(r, index, spec_),
                    _band_cell(b, spec_) + (f" ({miss} of {g['band']['draws']} draws did not start)" if miss else ""),
                    _band_cell(p, spec_), "" if x is None else f"{x:g}",
                    "" if x is None else _inside(x, b), "" if x is None else _inside(x, p)])
        doc.table([key] + (["point"] if crossed else []) + ["index", "nominal", "band", "predictive", "study",
                                                             "in band", "in predictive"], table)
        fig = out / FIG_DIR / figure_name(spec.name, key)
        cell = {(r["value"], r["point"]): got[row_key(r)] for r in frows if row_key(r) in got}
        jobs.append((sweep_figure, (f"Validity: {spec.title}: {key}", key, frows, spec.reference(key), fig,
                                    point_conditions(spec.base, (spec.sweep.get(POINT_KEY) or []) + (spec.points or [])),
                                    {k: v["band"] for k, v in cell.items()}, {k: v["pred"] for k, v in cell.items()},
                                    {(r["value"], r["point"]): {i: x for _, i, x in of(r)} for r in frows if of(r)})))
        doc.img(f"{FIG_DIR}/{fig.name}", f"validity: {key}")
    (out / FIG_DIR).mkdir(parents=True, exist_ok=True)
    draw_figures(jobs, workers)
    return outdir.write_text(out / VALIDITY, doc.markdown())


def _in(x: float, b: dict | None) -> bool:
    return bool(b) and b["q05"] <= x <= b["q95"]


def _nominal(r: dict, index: str, spec: str) -> str:
    if r["status"] == "error":
        return "failed"
    if r["status"] == "not_started" and index == "t_start":
        return "no start"
    v = _num(r[index])
    return "—" if v is None else format(v, spec)


def _ov_text(ov: dict) -> str:
    return ", ".join(f"`{k} = {json.dumps(v)}`" for k, v in ov.items()) or "baseline"
