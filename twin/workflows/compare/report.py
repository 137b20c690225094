"""The output of calibrate --trace and compare: fit.toml, the tables, the overlay figures, the
resolved scenario and versions — every file staged beside its name and renamed into place only
when all are written (twin/outdir.py), so a failure leaves the folder as it was."""
from __future__ import annotations

import csv
import io
import json
import math
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from .recording import Recording, twin_dimension

#: files calibrate --trace writes besides one overlay figure per channel
FIT_FILES = ("fit.toml", "fit.json", "identifiability.csv", "channels.csv", "residuals.csv", "report.md",
             "scenario.toml", "versions.json")
#: files compare writes besides one overlay figure per channel
COMPARE_FILES = ("compare.json", "channels.csv", "report.md", "scenario.toml", "versions.json")


def overlay_name(signal: str) -> str:
    return f"overlay_{signal}.png"


def is_synthetic(rec: Recording) -> bool:
    return "synthetic" in (rec.comment or "").lower()


def _fmt(v, spec=".4g") -> str:
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


# --- fit.toml -------------------------------------------------------------------------------------
def fit_toml(fr, rec: Recording, command: str) -> str:
    """The fitted values as scenario tables ([data.<component>.<table>], [<section>]): a scenario
    accepts the file as it is; each value is also what calibration.toml's
    [parameters."KEY"] value = ... takes."""
    from twin.scenario import _fmt as toml_value
    lines = ["# Fitted by hevtwin calibrate --trace to a recorded engine start" +
             (" (a SYNTHETIC recording)" if is_synthetic(rec) else "") + ".",
             f"#   recording {rec.path.name} ({rec.format.upper()}); channels {', '.join(fr.aligned.channels)}",
             f"#   window {fr.aligned.grid[0]:.3f}-{fr.aligned.grid[-1]:.3f} s (recording time); offset "
             f"{fr.offset:+.4f} s (recording - twin time{', fitted' if fr.offset_fitted else ', given'})",
             f"#   command: {command}",
             "# Use: these tables in a scenario file (or --set KEY=VALUE), or each value as the",
             "# value = ... of its [parameters.\"KEY\"] entry in scenarios/data/calibration.toml.",
             "# Standard errors are linearised (the Jacobian at the fit), 1 sigma."]
    missing = [t for t in fr.table if not t.identifiable]
    if missing:
        lines.append("# Not identifiable from this recording, left at the prior (not written below):")
        lines += [f"#   {t.key} = {t.prior:.6g}  ({t.why})" for t in missing]
    tables: dict[str, list[str]] = {}
    for t in fr.table:
        if not t.identifiable:
            continue
        table, name = t.key.rsplit(".", 1)
        tables.setdefault(table, []).append(
            f"{name} = {toml_value(float(t.value))}   # +- {t.std_error:.3g}; prior {t.prior:.6g}; "
            f"range {t.lo:g}-{t.hi:g} ({t.range_from})")
    if not tables:
        lines.append("# (no key could be fitted)")
    for table, rows in tables.items():
        lines += ["", f"[{table}]"] + rows
    return "\n".join(lines) + "\n"


# --- tables ---------------------------------------------------------------------------------------
def _csv(rows: list[list], header: list[str]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        w.writerow(["" if v is None or (isinstance(v, float) and not math.isfinite(v)) else
                    (f"{v:.9g}" if isinstance(v, float) else v) for v in r])
    return buf.getvalue()


def identifiability_csv(fr) -> str:
    rows = [[t.key, t.status, t.prior, t.value, t.lo, t.hi, t.range_from, t.std_error, t.rel_std_error,
             t.sensitivity, t.why] for t in fr.table]
    return _csv(rows, ["key", "status", "prior", "value", "lo", "hi", "range_from", "std_error",
                       "std_error_of_range", "sensitivity", "why"])


def channels_rows(al, rec: Recording, nrmse: dict[str, dict]) -> list[list]:
    rows = []
    for s, g in al.channels.items():
        c = rec.channels[s]
        rows.append([s, c.source, c.unit, twin_dimension(s)[2], round(c.rate_Hz, 3), g.samples_in_window,
                     int(g.valid.sum()), int((~g.valid).sum()), al.scales[s], al.weights[s],
                     *[nrmse[k].get(s) for k in nrmse]])
    return rows


def channels_csv(al, rec, nrmse: dict[str, dict]) -> str:
    return _csv(channels_rows(al, rec, nrmse),
                ["signal", "recording_channel", "recorded_unit", "twin_unit", "rate_Hz", "samples_in_window",
                 "grid_points", "masked_points", "range", "weight", *[f"nrmse_{k}" for k in nrmse]])


def residuals_csv(fr) -> str:
    """On the grid (recording time): per channel measured, twin before and after, residual after
    (empty where masked)."""
    al = fr.aligned
    cols, header = [al.grid], ["t_s"]
    for s, g in al.channels.items():
        before = np.interp(al.grid - fr.offset_before, fr.before["t"], fr.before[s]) if "t" in fr.before else None
        after = np.interp(al.grid - fr.offset, fr.after["t"], fr.after[s])
        meas = np.where(g.valid, g.y, np.nan)
        cols += [meas, before if before is not None else np.full_like(meas, np.nan), after,
                 np.where(g.valid, after - g.y, np.nan)]
        header += [f"{s}_measured", f"{s}_twin_before", f"{s}_twin_after", f"{s}_residual"]
    return _csv([list(r) for r in np.column_stack(cols)], header)


# --- figures --------------------------------------------------------------------------------------
_EVENT_NAMES = {2: "B1 release", 3: "cranking", 4: "ignition"}


def _events(ax, stage_start: dict, offset: float, label: bool) -> None:
    """Dotted lines at the twin's stage changes (recording time); names above the top panel,
    staggered in two rows when close."""
    x0, x1 = ax.get_xlim()
    last, row = None, 0
    for st, t in sorted(stage_start.items()):
        if st <= 1 or t is None:
            continue
        x = t + offset
        ax.axvline(x, color="0.45", ls=":", lw=0.8)
        if label and x0 <= x <= x1:
            row = 1 - row if last is not None and x - last < 0.09 * (x1 - x0) else 0
            ax.annotate(f"{_EVENT_NAMES.get(st, st)} (twin)", (x, 1.0), xycoords=("data", "axes fraction"),
                        xytext=(2, 3 + 10 * row), textcoords="offset points", fontsize=7.5, color="0.3",
                        annotation_clip=False)
            last = x


def _broken(t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The samples with a NaN inserted wherever the time steps over a gap (no line across it)."""
    if len(t) < 3:
        return t, x
    d = np.diff(t)
    cut = np.flatnonzero(d > 1.5 * np.median(d))
    return np.insert(t, cut + 1, np.nan), np.insert(x, cut + 1, np.nan)


def draw_overlay(signal: str, rec: Recording, al, curves: list[tuple[str, dict, float, dict]], title: str,
                 subtitle: str):
    """One channel: the recording (its own samples) and twin curves ``(label, run outputs,
    offset, style)`` over the window, masked gaps shaded; below, each curve's residual."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    c = rec.channels[signal]
    g = al.channels[signal]
    lo, hi = float(al.grid[0]), float(al.grid[-1])
    pad = 0.02 * (hi - lo)
    fig, (ax, axr) = plt.subplots(2, 1, figsize=(10, 6.2), sharex=True, gridspec_kw={"height_ratios": [3, 1.3]})
    fig.subplots_adjust(left=0.11, right=0.80, top=0.86, bottom=0.09, hspace=0.08)
    inw = (c.t >= lo - pad) & (c.t <= hi + pad)
    n = int(inw.sum())
    tt, xx = _broken(c.t[inw], c.x[inw])
    dense = n > 3000          # a fast noisy channel: a thin line; else a broad light band under the twin
    ax.plot(tt, xx, color="0.55" if dense else "0.72", lw=0.6 if dense else 3.0, solid_capstyle="butt",
            marker="o" if n <= 150 else None, ms=2.5, mfc="0.45", mec="none",
            label=f"recorded\n{c.source} [{c.unit}]\n{c.rate_Hz:.0f} Hz")
    ys = [c.x[inw][np.isfinite(c.x[inw])]]
    for label, out, off, style in curves:
        if "t" not in out:
            continue
        tt_w = out["t"] + off
        shown = (tt_w >= lo - pad) & (tt_w <= hi + pad)
        ax.plot(tt_w[shown], out[signal][shown], label=label, **style)
        ys.append(out[signal][shown])
        r = np.where(g.valid, np.interp(al.grid - off, out["t"], out[signal]) - g.y, np.nan)
        axr.plot(al.grid, r, **{**style, "lw": 0.9})
    axr.axhline(0.0, color="0.3", lw=0.6)
    shaded = False
    for a, b, what in g.gaps:
        if what == "masked":
            for x in (ax, axr):
                x.axvspan(a, b, color="C3", alpha=0.12, lw=0, label="gap (masked)" if x is ax and not shaded else None)
            shaded = True
    if curves:
        _events(ax, curves[-1][1].get("stage_start_s", {}), curves[-1][2], True)
        _events(axr, curves[-1][1].get("stage_start_s", {}), curves[-1][2], False)
    unit = twin_dimension(signal)[2]
    ax.set_ylabel(f"{signal}\n[{unit}]")
    axr.set_ylabel(f"twin − recorded\n[{unit}]")
    axr.set_xlabel("recording time [s]")
    ax.set_xlim(lo - pad, hi + pad)
    v = np.concatenate([y for y in ys if len(y)]) if any(len(y) for y in ys) else g.y[g.valid]
    span = float(np.ptp(v)) or 1.0
    ax.set_ylim(float(np.min(v)) - 0.06 * span, float(np.max(v)) + 0.10 * span)
    for x in (ax, axr):
        x.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4), useMathText=True)
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8, frameon=False)
    for x in (ax, axr):
        x.grid(True, lw=0.3, alpha=0.5)
    fig.suptitle(title, fontsize=10.5, y=0.975)
    fig.text(0.5, 0.915, subtitle, ha="center", fontsize=8.5, color="0.25")
    return fig


BEFORE = {"color": "C1", "ls": "--", "lw": 1.2}
AFTER = {"color": "C0", "ls": "-", "lw": 1.3}
TWIN = {"color": "C0", "ls": "-", "lw": 1.3}


def _source_line(rec: Recording) -> str:
    return f"{rec.path.name}" + ("  (SYNTHETIC recording)" if is_synthetic(rec) else "")


# --- folders --------------------------------------------------------------------------------------
def write_fit_folder(folder: Path, fr, rec: Recording, sc_fitted, command: str) -> list[str]:
    """Every file of calibrate --trace into a claimed folder (staged; renamed when all are done)."""
    from twin import outdir
    from twin.result import jsonable, versions
    names = list(FIT_FILES) + [overlay_name(s) for s in fr.aligned.channels]
    nrmse = {"before": fr.nrmse_before, "after": fr.nrmse_after}
    record = {
        "recording": str(rec.path), "format": rec.format, "synthetic": is_synthetic(rec), "comment": rec.comment,
        "command": command, "scenario": sc_fitted.label(),
        "values": fr.values, "fitted": fr.fitted, "not_identifiable": fr.not_identifiable,
        "table": [vars(t) | {"status": t.status} for t in fr.table],
        "offset_s": fr.offset, "offset_event_s": fr.offset_prior, "offset_fitted": fr.offset_fitted,
        "event": vars(fr.aligned.event) if fr.aligned.event else None,
        "window_s": [float(fr.aligned.grid[0]), float(fr.aligned.grid[-1])],
        "grid_step_s": float(fr.aligned.grid[1] - fr.aligned.grid[0]),
        "cost_before": fr.cost_before, "cost_after": fr.cost_after, "nrmse": nrmse,
        "singular_values": fr.singular_values, "runs": fr.runs, "wall_s": fr.wall_s, "optimizer": fr.optimizer,
        "notes": fr.notes, "metrics_after": fr.after.get("metrics"), "metrics_before": fr.before.get("metrics"),
    }
    with ExitStack() as stage:
        tmp = {n: stage.enter_context(outdir.replacing(folder / n)) for n in names}
        tmp["fit.toml"].write_text(fit_toml(fr, rec, command), encoding="utf-8")
        tmp["fit.json"].write_text(json.dumps(jsonable(record), indent=2) + "\n", encoding="utf-8")
        tmp["identifiability.csv"].write_text(identifiability_csv(fr), encoding="utf-8")
        tmp["channels.csv"].write_text(channels_csv(fr.aligned, rec, nrmse), encoding="utf-8")
        tmp["residuals.csv"].write_text(residuals_csv(fr), encoding="utf-8")
        tmp["report.md"].write_text(fit_markdown(fr, rec, command), encoding="utf-8")
        tmp["scenario.toml"].write_text(sc_fitted.to_toml(), encoding="utf-8")
        tmp["versions.json"].write_text(json.dumps(versions(), indent=2) + "\n", encoding="utf-8")
        import matplotlib.pyplot as plt
        for s in fr.aligned.channels:
            fig = draw_overlay(s, rec, fr.aligned,
                               [("twin before the fit\n(prior values)", fr.before, fr.offset_before, BEFORE),
                                ("twin after the fit", fr.after, fr.offset, AFTER)],
                               f"{s}: twin against the recording, before and after the fit",
                               f"{_source_line(rec)};  NRMSE {100 * fr.nrmse_before[s]:.2f} % before, "
                               f"{100 * fr.nrmse_after[s]:.2f} % after (of the recorded range)")
            fig.savefig(tmp[overlay_name(s)], format="png", dpi=110, metadata=outdir.PNG_METADATA)
            plt.close(fig)
    return names


def fit_markdown(fr, rec: Recording, command: str) -> str:
    al = fr.aligned
    out = [f"# Fit to {rec.path.name}" + (" (SYNTHETIC recording)" if is_synthetic(rec) else ""), "",
           f"`{command}`", ""]
    if rec.comment:
        out += [f"> {rec.comment}", ""]
    ev = al.event
    head = (f"Aligned on the {ev.name} (recording {ev.t_recording:.4f} s = twin {ev.t_twin:.4f} s)" if ev
            else "Offset given")
    out += [head + f"; offset {fr.offset:+.4f} s{' (fitted)' if fr.offset_fitted else ''}. "
            f"Window {al.grid[0]:.3f}–{al.grid[-1]:.3f} s, {len(al.grid)} points of {1e3 * (al.grid[1] - al.grid[0]):.0f} ms. "
            f"{fr.runs} runs, {fr.wall_s:.1f} s. Cost {fr.cost_before:.4g} → {fr.cost_after:.4g}.", ""]
    out += ["| key | status | prior | value | ± s.e. | s.e. / range | range |", "|---|---|---|---|---|---|---|"]
    for t in fr.table:
        st = "fitted" if t.identifiable else f"**not identifiable from this recording** ({t.why}); left at the prior"
        out.append(f"| `{t.key}` | {st} | {t.prior:.6g} | {t.value:.6g} | {_fmt(t.std_error, '.3g')} | "
                   f"{_fmt(100 * t.rel_std_error, '.2g') + ' %' if math.isfinite(t.rel_std_error) else '—'} | "
                   f"{t.lo:g}–{t.hi:g} ({t.range_from}) |")
    out += ["", f"Singular values of the fitted keys' Jacobian: {', '.join(f'{x:.3g}' for x in fr.singular_values) or '—'}.",
            "", "| channel | recorded as | NRMSE before | NRMSE after |", "|---|---|---|---|"]
    for s in al.channels:
        c = rec.channels[s]
        out.append(f"| `{s}` | {c.source} [{c.unit}], {c.rate_Hz:.0f} Hz | {100 * fr.nrmse_before[s]:.2f} % | "
                   f"{100 * fr.nrmse_after[s]:.2f} % |")
    if fr.notes:
        out += ["", "Notes:", ""] + [f"- {n}" for n in fr.notes]
    out += ["", "Figures: " + ", ".join(f"[{overlay_name(s)}]({overlay_name(s)})" for s in al.channels), ""]
    return "\n".join(out)


def write_compare_folder(folder: Path, cmp: dict, rec: Recording, al, twin_out: dict, offset: float, sc) -> list[str]:
    from twin import outdir
    from twin.result import jsonable, versions
    names = list(COMPARE_FILES) + [overlay_name(s) for s in al.channels]
    with ExitStack() as stage:
        tmp = {n: stage.enter_context(outdir.replacing(folder / n)) for n in names}
        tmp["compare.json"].write_text(json.dumps(jsonable(cmp), indent=2) + "\n", encoding="utf-8")
        tmp["channels.csv"].write_text(channels_csv(al, rec, {"twin": cmp["nrmse"]}), encoding="utf-8")
        tmp["report.md"].write_text(compare_markdown(cmp, rec), encoding="utf-8")
        tmp["scenario.toml"].write_text(sc.to_toml(), encoding="utf-8")
        tmp["versions.json"].write_text(json.dumps(versions(), indent=2) + "\n", encoding="utf-8")
        import matplotlib.pyplot as plt
        for s in al.channels:
            tol = cmp["tolerances"].get(s)
            fig = draw_overlay(s, rec, al, [("twin", twin_out, offset, TWIN)],
                               f"{s}: the twin at its current data against the recording",
                               f"{_source_line(rec)};  NRMSE {100 * cmp['nrmse'][s]:.2f} % of the recorded range"
                               + (f" (tolerance {100 * tol:g} %)" if tol is not None else ""))
            fig.savefig(tmp[overlay_name(s)], format="png", dpi=110, metadata=outdir.PNG_METADATA)
            plt.close(fig)
    return names


def compare_markdown(cmp: dict, rec: Recording) -> str:
    out = [f"# The twin against {rec.path.name}" + (" (SYNTHETIC recording)" if is_synthetic(rec) else ""), "",
           f"`{cmp['command']}`", "", f"**{'PASS' if cmp['passed'] else 'FAIL'}** "
           f"({len(cmp['failed'])} beyond tolerance{': ' + ', '.join(cmp['failed']) if cmp['failed'] else ''}).", "",
           "| check | twin | recording | error | tolerance | |", "|---|---|---|---|---|---|"]
    for row in cmp["checks"]:
        out.append(f"| {row['name']} | {_fmt(row.get('twin'))} | {_fmt(row.get('recorded'))} | "
                   f"{_fmt(row.get('error'), '.3g')} | {_fmt(row.get('tolerance'), '.3g')} | "
                   f"{row['verdict']} |")
    out += ["", "Channel errors are normalised RMS errors (of the recorded range in the window); j_max and "
            "t_start relative errors (twin − recording) / recording.", ""]
    for k, v in cmp["recorded"]["how"].items():
        out.append(f"- recorded {k}: {v}")
    if cmp.get("notes"):
        out += [""] + [f"- {n}" for n in cmp["notes"]]
    return "\n".join(out) + "\n"
