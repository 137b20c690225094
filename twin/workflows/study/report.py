"""A study's report, made from its results table (the figures: figures.py).

The report (``report.md``, and the same content as ``report.html``) holds an
overview of what moves j_max and t_start, each factor's figure and table,
and the failed runs.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from twin import outdir
from twin.workflows.runs.doc import Doc, factor_label

from . import comfort_rank
from .cells import (J_LABEL, T_LABEL, _engine_model, _fmt, _fmt_value, _ignored, _is_number, _num, _slug, _value,
                    draw_bands, row_key, section_bands, split_draws)
from .figures import POINT_KEY, draw_figures, point_conditions, sweep_figure, variant_figure

FIG_DIR = "figures"
BANDS_TABLE = "bands.csv"
#: the banded indexes of the report's tables: (metrics key, heading, format, unit)
BAND_COLUMNS = (("j_max", "j_max", ".1f", "m/s³"), ("t_start", "t_start", ".3f", "s"),
                ("a_w_rms", "W_d r.m.s.", ".3f", "m/s²"), ("vdv", "VDV", ".3f", "m/s^1.75"),
                ("mtvv", "MTVV", ".3f", "m/s²"))


def _range(vals: list[float], spec: str) -> tuple[str, str]:
    if not vals:
        return "—", "—"
    return f"{min(vals):{spec}} – {max(vals):{spec}}", f"{max(vals) - min(vals):{spec}}"


def figure_name(spec_name: str, factor: str) -> str:
    """The file under ``figures/`` of one study's factor (its sweep or its variants)."""
    return f"{_slug(spec_name)}__{_slug(factor)}.png"


def planned_files(runs) -> tuple[str, ...]:
    """Every file the report writes into the folder, from the expanded runs (before any runs, so a
    user's file of the same name is refused up front: twin/outdir.claim)."""
    sections = dict.fromkeys((r.study, r.factor) for r in runs)
    return ("report.md", "report.html", "versions.json") + tuple(
        f"{FIG_DIR}/{figure_name(study, factor)}" for study, factor in sections)


def write_bands_table(out: Path, rows: list[dict]) -> Path:
    """``bands.csv``: one row per nominal row that has draws: its key columns, the median and
    5-95 % band of each index over its draws, and the counts (the draws that did not start named
    by index in ``not_started_draws``)."""
    import csv
    import io
    from twin.bands import BAND_METRICS
    nominal, draws = split_draws(rows)
    head = ["run", "study", "factor", "value", "point",
            *(f"{m}_{q}" for m in BAND_METRICS for q in ("median", "q05", "q95")),
            "draws", "started", "not_started", "failed", "not_started_draws"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    for r in nominal:
        if row_key(r) not in draws:
            continue
        b = draw_bands(draws[row_key(r)])
        w.writerow([r["run"], r["study"], r["factor"], r["value"], r["point"],
                    *("" if b[m] is None else repr(b[m][q]) for m in BAND_METRICS for q in ("median", "q05", "q95")),
                    b["draws"], b["started"], b["not_started"], b["failed"],
                    " ".join(str(k) for k in b["not_started_draws"])])
    return outdir.write_text(out / BANDS_TABLE, buf.getvalue())


def _draws_cell(b: dict) -> str:
    """'16' or '16; no start: draws 2, 7; failed: draw 3'."""
    text = str(b["draws"])
    for what, ks in (("no start", b["not_started_draws"]), ("failed", b["failed_draws"])):
        if ks:
            text += f"; {what}: draw{'s' if len(ks) > 1 else ''} " + ", ".join(map(str, ks))
    return text


def _band_table(doc: Doc, rows: list[dict], draws: dict, first: str, crossed: bool) -> None:
    """The section's bands: median [5 %, 95 %] of each index over each row's draws."""
    from twin.bands import band_text
    table = []
    for r in rows:
        if row_key(r) not in draws:
            continue
        b = draw_bands(draws[row_key(r)])
        table.append([_fmt_value(_value(r))] + ([r["point"]] if crossed else [])
                     + [band_text(b, k, f, "") for k, _, f, _ in BAND_COLUMNS] + [_draws_cell(b)])
    if table:
        doc.p("Posterior bands, median [5 %, 95 %] over the draws (t_start over the draws that started):")
        doc.table([first] + (["point"] if crossed else []) + [f"{h} [{u}]" for _, h, _, u in BAND_COLUMNS] + ["draws"],
                  table)


def _overrides_text(ov: dict) -> str:
    return ", ".join(f"`{k} = {json.dumps(v)}`" for k, v in ov.items()) or "none"


def write_report(out: Path, study, rows: list[dict], workers: int = 1) -> Path:
    """Figures under ``out/figures`` and ``out/report.md`` (+ ``report.html``); returns the .md path.
    ``workers`` > 1 draws the figures in that many forked processes (where fork exists)."""
    from twin.result import versions
    fig_dir = out / FIG_DIR
    outdir.retire(out, under=FIG_DIR)          # the figures of an earlier report (only files hevtwin wrote)
    fig_dir.mkdir(parents=True, exist_ok=True)
    v = versions()
    outdir.write_text(out / "versions.json", json.dumps(v, indent=2) + "\n")
    all_rows = rows
    rows, draws = split_draws(all_rows)          # the nominal rows; each one's draw rows

    doc = Doc()
    doc.h(1, study.title)
    if study.description:
        doc.p(study.description)
    status = [r["status"] for r in rows]
    walls = {r["scenario_hash"] or f"row{r['run']}": _num(r["wall_s"]) for r in all_rows}   # duplicates ran once
    wall = sum(w for w in walls.values() if w is not None)
    doc.p(f"{len(rows)} runs: {status.count('ok')} ok, {status.count('not_started')} not started, "
          f"{status.count('error')} failed. Engine model: `{_engine_model(rows)}`. "
          f"Table: `results.csv` (one row per run). hevtwin {v.get('hevtwin')}"
          + (f", commit `{v['git_commit'][:10]}`{' (dirty)' if v.get('git_dirty') else ''}"
             if v.get("git_commit") else "") + f"; wall time of the simulations, summed: {wall:.1f} s"
          + (" (the draws' included)." if draws else "."))
    cutoffs = sorted({c for c in (_num(r.get("jerk_filter_Hz", "")) for r in rows) if c is not None})
    cut = " / ".join(f"{c:.3g}" for c in cutoffs) or "?"
    doc.p("j_max is the largest |jerk| of the vehicle from the B1 release to the end of the jerk window "
          f"after ignition ({cut} Hz zero-phase low-pass, central differences); t_start = tf − t0, "
          "cranking start to ignition. "
          "▽ at the top edge: no start (the engine never reached its ignition speed), not part of the line.")
    if draws:
        dstatus = [r["status"] for rs in draws.values() for r in rs]
        n = max(len(rs) for rs in draws.values())
        doc.p(f"Posterior: every row also ran at {n} draws of the calibration's posterior (the rows of "
              f"`results.csv` with a `draw` index; {len(dstatus)} runs: {dstatus.count('ok')} ok, "
              f"{dstatus.count('not_started')} not started, {dstatus.count('error')} failed). The shaded band "
              "(error bars on bar charts) is the 5–95 % band of the draws' values, their median and band in "
              "each table and in `bands.csv`. A draw that did not start is counted and named, never its "
              "censored t_start: the t_start band is over the draws that started, and a grey ▽ at the top "
              "edge marks a value where some draws did not start (how many beside it).")

    figures: list[tuple] = []                          # (figure function, its arguments), drawn at the end
    sections = []                                       # (spec, factor, rows)
    for spec in study.specs:
        srows = [r for r in rows if r["study"] == spec.name]
        for factor in dict.fromkeys(r["factor"] for r in srows):
            sections.append((spec, factor, [r for r in srows if r["factor"] == factor]))

    if len(sections) > 1:
        doc.h(2, "Overview")
        doc.p("Spread of each index over each factor's values (max − min): the larger, the more the factor "
              "matters around the base.")
        table = []
        for spec, factor, frows in sections:
            vals = [_fmt_value(_value(r)) for r in frows]
            j_rng, j_d = _range([x for x in (_num(r["j_max"]) for r in frows) if x is not None], ".1f")
            t_rng, t_d = _range([x for x in (_num(r["t_start"]) for r in frows) if x is not None], ".3f")
            uniq = list(dict.fromkeys(vals))
            span = ", ".join(uniq) if len(uniq) <= 4 else f"{uniq[0]} … {uniq[-1]} ({len(uniq)})"
            bad = sum(r["status"] != "ok" for r in frows)
            table.append([spec.title, f"`{factor}`", span, j_rng, j_d, t_rng, t_d, str(bad) if bad else ""])
        doc.table(["study", "factor", "values", J_LABEL, "Δ j_max", T_LABEL, "Δ t_start", "not ok"], table)
        doc.p("\"not ok\": runs that did not ignite or failed (their t_start is missing from the spread).")
        _comfort_section(doc, sections)

    for spec in study.specs:
        doc.h(2, spec.title)
        if spec.description:
            doc.p(spec.description)
        doc.p(f"Base scenario `{spec.base_path.as_posix()}`; fixed overrides: {_overrides_text(spec.fixed)}"
              + (f"; crossed with condition points {', '.join(spec.points)}" if spec.points else "") + ".")
        for sp, factor, frows in sections:
            if sp is not spec:
                continue
            name = figure_name(spec.name, factor)
            if factor == "variant":
                _variant_section(doc, spec, frows, fig_dir / name, figures, draws)
            else:
                _sweep_section(doc, spec, factor, frows, fig_dir / name, figures, draws)
            doc.img(f"{FIG_DIR}/{name}", f"{spec.title}: {factor}")

    failed = [r for r in all_rows if r["status"] == "error"]
    if failed:
        doc.h(2, "Failed runs")
        doc.table(["run", "study", "factor", "value", "point"] + (["draw"] if draws else []) + ["error"],
                  [[r["run"], r["study"], f"`{r['factor']}`", _fmt_value(_value(r)), r["point"]]
                   + ([r["draw"]] if draws else []) + [r["error"]] for r in failed])
    draw_figures(figures, workers)
    md = out / "report.md"
    outdir.write_text(md, doc.markdown())
    outdir.write_text(out / "report.html", doc.html(study.title))
    return md


def _comfort_section(doc: Doc, sections: list) -> None:
    """Do the ISO 2631-1 indexes rank each factor's levels as j_max does (twin/workflows/study/comfort_rank.py)?"""
    rows = []
    for spec, factor, frows in sections:
        if factor == "variant":
            continue
        got = comfort_rank.agreement([_fmt_value(_value(r)) for r in frows],
                                     [{k: _num(r.get(k, "")) for k in ("j_max", "a_w_rms", "vdv")} for r in frows])
        if got is None:
            continue
        rho = [got[f"rho_{k}"] for k, _ in comfort_rank.INDEXES]
        same = got["smoothest_j_max"] == got["smoothest_a_w_rms"] == got["smoothest_vdv"]
        rows.append([f"`{factor}`", str(got["n"]), f"{100 * got['j_max_spread']:.0f} %",
                     *(f"{x:+.2f}" if math.isfinite(x) else "—" for x in rho),
                     got["smoothest_j_max"], got["smoothest_a_w_rms"], got["smoothest_vdv"],
                     "" if same and min(rho) >= 0.7 else "differ"])
    if not rows:
        return
    doc.h(2, "Comfort indexes against j_max")
    doc.p("Spearman's rank correlation over each factor's values of j_max with the ISO 2631-1 W_d-weighted "
          "r.m.s. and with the VDV (started runs), and the value each index finds the smoothest. "
          "\"differ\": a correlation below 0.7 or another smoothest value. Where j_max hardly moves "
          "(its spread, max − min over min, of a few per cent) the ranks are the noise of the damper's "
          "stick-slip, not a finding.")
    doc.table(["factor", "runs", "j_max spread", "ρ(j_max, r.m.s.)", "ρ(j_max, VDV)", "smoothest by j_max", "by r.m.s.",
               "by VDV", ""], rows)


def _sweep_section(doc: Doc, spec, factor: str, rows: list[dict], fig: Path, figures: list,
                   draws: dict | None = None) -> None:
    ref = spec.reference(factor)
    doc.h(3, factor_label(factor))
    if factor in _ignored(rows):
        doc.p(f"Note: engine model `{_engine_model(rows)}` does not use `{factor}`; "
              "the indexes cannot change along this factor.")
    points = [v for v in spec.sweep.get(POINT_KEY, [])] + list(spec.points or [])
    figures.append((sweep_figure, (f"{spec.title}: {factor}", factor, rows, ref, fig,
                                   point_conditions(spec.base, points))
                    + ((section_bands(draws, rows),) if draws else ())))
    crossed = any(r["point"] for r in rows)
    table = []
    for r in rows:
        v = _value(r)
        base = " (base)" if (_is_number(v) and _is_number(ref) and float(v) == float(ref)) or v == ref else ""
        table.append([_fmt_value(v) + base] + ([r["point"]] if crossed else [])
                     + [_fmt(_num(r["j_max"]), ".1f"), _fmt(_num(r["t_start"]), ".3f"),
                        r["status"] + (f" ({r['error']})" if r["error"] else "")])
    doc.table([factor] + (["point"] if crossed else []) + [J_LABEL, T_LABEL, "status"], table)
    if draws:
        _band_table(doc, rows, draws, factor, crossed)


def _variant_section(doc: Doc, spec, rows: list[dict], fig: Path, figures: list, draws: dict | None = None) -> None:
    doc.h(3, "Variants")
    doc.table(["variant", "overrides (on top of the base)"],
              [[name, _overrides_text(ov)] for name, ov in spec.variants])
    ignored = _ignored(rows) & {k for _, ov in spec.variants for k in ov}
    if ignored:
        doc.p(f"Note: engine model `{_engine_model(rows)}` does not use "
              + ", ".join(f"`{k}`" for k in sorted(ignored)) + ".")
    figures.append((variant_figure, (spec.title, rows, fig, point_conditions(spec.base, spec.points or []))
                    + ((section_bands(draws, rows),) if draws else ())))
    names = [n for n, _ in spec.variants]
    if spec.points:
        for col, label, f in (("j_max", J_LABEL, ".1f"), ("t_start", T_LABEL, ".3f")):
            cell = {(_value(r), r["point"]): r for r in rows}
            table = [[p] + [_fmt(_num(cell[(n, p)][col]), f) if (n, p) in cell and cell[(n, p)]["status"] != "error"
                            else "error" for n in names] for p in spec.points]
            doc.p(f"**{label}** per condition point:")
            doc.table(["point"] + names, table)
    else:
        doc.table(["variant", J_LABEL, T_LABEL, "status"],
                  [[_fmt_value(_value(r)), _fmt(_num(r["j_max"]), ".1f"), _fmt(_num(r["t_start"]), ".3f"),
                    r["status"] + (f" ({r['error']})" if r["error"] else "")] for r in rows])
    if draws:
        _band_table(doc, rows, draws, "variant", bool(spec.points))
