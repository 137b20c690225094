"""``hevtwin compare FILE`` (the twin against a recording; exit 1 beyond the tolerances) and the
body of ``hevtwin calibrate --trace FILE`` (the calibrate command's parser holds its options and
calls :func:`cmd_calibrate_trace`)."""
from __future__ import annotations

import json
import math
import shlex
import sys
from pathlib import Path

from twin.workflows.options import add_force_argument

ROOT = Path(__file__).resolve().parents[3]
BASELINE = ROOT / "scenarios" / "baseline.toml"

#: compare's default tolerances: a channel's normalised RMS error (of its recorded range), and
#: the relative errors of j_max and t_start (twin against the recording)
DEFAULT_TOLERANCES = {"channels": 0.10, "j_max": 0.15, "t_start": 0.10}


def _log(s: str) -> None:
    print(s, file=sys.stderr)


def parse_window(text: str | None) -> tuple[float, float] | None:
    from twin.errors import ScenarioError
    if not text:
        return None
    try:
        a, b = (float(v) for v in text.split(":"))
    except ValueError:
        raise ScenarioError(f"--window {text}: expected START:END in seconds of the recording") from None
    if not (math.isfinite(a) and math.isfinite(b) and b > a):
        raise ScenarioError(f"--window {text}: need START < END")
    return a, b


def load_inputs(args):
    """The scenario (with --set), the recording through its channel map: every check before any run."""
    from twin.scenario import Scenario, parse_override
    from .recording import load_recording
    overrides = dict(parse_override(s) for s in args.set or [])
    sc = Scenario.from_file(args.scenario or BASELINE).with_overrides(overrides)
    rec = load_recording(args.trace_file, args.channels)
    return sc, rec, overrides


def _default_out(kind: str, rec_path: str, overrides: dict) -> Path:
    from twin.outdir import results_name
    return Path("results") / kind / results_name(Path(rec_path).stem, overrides)


# --- calibrate --trace ----------------------------------------------------------------------------
def add_trace_arguments(c) -> None:
    """calibrate's --trace options (its --out, --force, --workers, --starts, --maxfev, --dry-run serve too)."""
    g = c.add_argument_group("fitting to a recording (--trace; docs/trace.md)")
    g.add_argument("--trace", metavar="FILE", dest="trace_file",
                   help="fit to a recorded engine start (CSV or ASAM MDF 4 .mf4) instead of the study's numbers; "
                        "writes DIR (default results/trace/<recording name>)")
    g.add_argument("--channels", metavar="MAP", help="channel map TOML: recording channel -> twin signal, unit, sign "
                                                     "(none needed for a CSV named like timeseries.csv)")
    g.add_argument("--scenario", metavar="FILE", help="the scenario that reproduces the test (default scenarios/baseline.toml)")
    g.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    g.add_argument("--fit", action="append", metavar="KEY[,KEY...]",
                   help="keys to fit, each KEY or KEY=LO:HI (default: the parameters of scenarios/data/calibration.toml)")
    g.add_argument("--offset", type=float, metavar="SECONDS",
                   help="recording time minus twin time (default: found from the start event, then fitted)")
    g.add_argument("--window", metavar="START:END", help="the window in recording time (default: the B1 release "
                                                         "- 50 ms to metrics.window_after_ignition_s after ignition)")
    g.add_argument("--refine", type=int, default=3, metavar="N",
                   help="least squares from each of the N best start points (3; the best result is kept)")
    g.add_argument("--max-se", type=float, default=0.1, metavar="X",
                   help="a key counts as pinned when its standard error is at most X of its range (0.1)")
    import argparse
    for flag, kw in (("--out", dict(metavar="DIR", help="output folder (with --trace: default "
                                                          "results/trace/<recording name>)")),
                     ("--force", dict(action="store_true", help="write into a folder that holds files "
                                                                "hevtwin did not write"))):
        try:                       # calibrate's own --out and --force serve --trace too, when it has them
            c.add_argument(flag, **kw)
        except argparse.ArgumentError:
            pass
    c.set_defaults(trace_out_default=c.get_default("out"))      # --out not given: results/trace/<name>


def trace_requested(args) -> bool:
    """Whether calibrate was given --trace; its options without it are one line (exit 2)."""
    from twin.errors import ScenarioError
    if getattr(args, "trace_file", None):
        return True
    given = [f"--{k.replace('_', '-')}" for k in ("channels", "scenario", "set", "fit", "offset", "window")
             if getattr(args, k, None) is not None]
    if getattr(args, "max_se", 0.1) != 0.1:
        given.append("--max-se")
    if getattr(args, "refine", 3) != 3:
        given.append("--refine")
    if given:
        raise ScenarioError(f"{given[0]} applies to calibrate --trace FILE only")
    return False


def cmd_calibrate_trace(args, default_out: str | None = None) -> int:
    from twin import outdir
    from twin.errors import ScenarioError
    from .fit import fit_trace, parse_fit
    from .report import FIT_FILES, overlay_name, write_fit_folder
    if getattr(args, "finish_from", None):
        raise ScenarioError("--finish-from does not apply to --trace")
    if not 0 < args.max_se < 10:
        raise ScenarioError(f"--max-se {args.max_se:g}: need a fraction of the range, e.g. 0.1")
    if args.refine < 1 or args.starts < 0 or args.maxfev < 1:
        raise ScenarioError("--refine and --maxfev need at least 1, --starts at least 0")
    window = parse_window(args.window)
    sc, rec, overrides = load_inputs(args)
    given = getattr(args, "out", None)
    out = Path(given) if given and given != default_out else _default_out("trace", args.trace_file, overrides)
    names = list(FIT_FILES) + [overlay_name(s) for s in rec.fitted]
    if not args.dry_run:
        outdir.claim(out, force=getattr(args, "force", False), names=names, create=False)   # before any run
    keys = parse_fit(args.fit, sc)
    workers = min(2, args.workers or 2)
    fr = fit_trace(rec, sc, keys, offset=args.offset, window=window, starts=args.starts, maxfev=args.maxfev,
                   workers=workers, max_se=args.max_se, refine_starts=args.refine, log=_log)
    print(f"fitted to {rec.path.name} in {fr.runs} runs ({fr.wall_s:.1f} s); cost {fr.cost_before:.4g} -> "
          f"{fr.cost_after:.4g}; offset {fr.offset:+.4f} s")
    for t in fr.table:
        if t.identifiable:
            print(f"  {t.key:<46} = {t.value:<11.6g} +- {t.std_error:.3g}  (prior {t.prior:.6g})")
        else:
            print(f"  {t.key:<46}   not identifiable from this recording ({t.why}); left at {t.prior:.6g}")
    for s in fr.aligned.channels:
        print(f"  {s:<24} NRMSE {100 * fr.nrmse_before[s]:6.2f} % -> {100 * fr.nrmse_after[s]:6.2f} %")
    if args.dry_run:
        return 0
    folder = outdir.claim(out, force=getattr(args, "force", False), names=names)
    command = command_line("calibrate", args, out)
    write_fit_folder(folder, fr, rec, sc.with_overrides(fr.fitted), command)
    print(f"results       {out}/ (fit.toml, identifiability.csv, channels.csv, residuals.csv, report.md, "
          f"overlay_*.png, scenario.toml, versions.json)")
    return 0


def command_line(kind: str, args, out: Path | None = None) -> str:
    """The command that made a folder, from its parsed options (rerunnable as it is)."""
    parts = ["hevtwin", kind] + (["--trace"] if kind == "calibrate" else []) + [str(args.trace_file)]
    for opt in ("channels", "scenario", "offset", "window"):
        v = getattr(args, opt, None)
        if v is not None:
            parts += [f"--{opt}", str(v)]
    for opt in ("set", "fit", "tol"):
        for v in getattr(args, opt, None) or []:
            parts += [f"--{opt}", v]
    if kind == "calibrate":
        parts += ["--starts", str(args.starts), "--maxfev", str(args.maxfev), "--refine", str(args.refine)]
        if args.max_se != 0.1:
            parts += ["--max-se", f"{args.max_se:g}"]
    if out is not None:
        parts += ["--out", str(out)]
    return " ".join(shlex.quote(p) for p in parts)


# --- compare --------------------------------------------------------------------------------------
def parse_tolerances(texts: list[str] | None, signals) -> dict:
    from twin.errors import ScenarioError
    from .recording import TWIN_SIGNALS
    tol = dict(DEFAULT_TOLERANCES)
    for t in texts or []:
        k, sep, v = t.partition("=")
        k = k.strip()
        try:
            x = float(v)
        except ValueError:
            x = math.nan
        if not sep or not math.isfinite(x) or x < 0:
            raise ScenarioError(f"--tol {t}: expected CHANNEL=X with X >= 0 (a fraction: 0.1 = 10 %)")
        if k not in tol and k not in TWIN_SIGNALS:
            raise ScenarioError(f"--tol {k}: not a twin signal, j_max, t_start or channels")
        tol[k] = x
    return tol


def compare(rec, sc, offset=None, window=None, tol=None, log=_log) -> tuple[dict, object, dict, float]:
    """The twin at its current data against the recording: (the comparison, the aligned
    recording, the twin's outputs, the offset used)."""
    from .align import align, recorded_metrics
    from .fit import Residuals, best_offset, prior_run
    signals = rec.fitted
    out, m = prior_run(sc.with_overrides({"simulation.after_ignition_s": max(sc["simulation.after_ignition_s"],
                                                                            sc["metrics.window_after_ignition_s"] + 0.1)}),
                       signals)
    out["stage_start_s"] = m["stage_start_s"]
    al = align(rec, out["t"], out, m["stage_start_s"], m["tf"], sc["metrics.window_after_ignition_s"],
               offset=offset, window=window)
    res = Residuals(al)
    off = best_offset(res, out, al.offset0 - 0.05, al.offset0 + 0.05) if offset is None else offset
    nrmse = res.nrmse(out, off)
    recd = recorded_metrics(rec, sc, off, m["stage_start_s"])
    tol = tol or dict(DEFAULT_TOLERANCES)
    checks, failed = [], []
    for s, e in nrmse.items():
        t = tol.get(s, tol["channels"])
        ok = e <= t
        checks.append({"name": s, "kind": "nrmse", "twin": None, "recorded": None, "error": e, "tolerance": t,
                       "verdict": "ok" if ok else "FAIL"})
        if not ok:
            failed.append(s)
    for k in ("j_max", "t_start"):
        tw, rc = m.get(k), recd.get(k)
        if rc is None or tw is None or not rc:
            checks.append({"name": k, "kind": "relative", "twin": tw, "recorded": rc, "error": None,
                           "tolerance": tol[k], "verdict": "not measured" if rc is None else "twin gave none"})
            if tw is None and rc is not None:
                failed.append(k)
            continue
        e = (tw - rc) / rc
        ok = abs(e) <= tol[k]
        checks.append({"name": k, "kind": "relative", "twin": tw, "recorded": rc, "error": e, "tolerance": tol[k],
                       "verdict": "ok" if ok else "FAIL"})
        if not ok:
            failed.append(k)
    cmp = {"recording": str(rec.path), "synthetic": "synthetic" in rec.comment.lower(), "scenario": sc.label(),
           "offset_s": off, "event": vars(al.event) if al.event else None,
           "window_s": [float(al.grid[0]), float(al.grid[-1])], "nrmse": nrmse,
           "twin": {k: m.get(k) for k in ("j_max", "t_start", "t0", "tf", "t_release")},
           "recorded": recd, "tolerances": {**tol, **{s: tol.get(s, tol["channels"]) for s in nrmse}},
           "checks": checks, "failed": failed, "passed": not failed, "notes": list(rec.notes) + list(al.notes)}
    return cmp, al, out, off


def cmd_compare(args) -> int:
    from twin import outdir
    from .report import COMPARE_FILES, overlay_name, write_compare_folder
    window = parse_window(args.window)
    sc, rec, overrides = load_inputs(args)
    tol = parse_tolerances(args.tol, rec.fitted)
    out = Path(args.out) if args.out else _default_out("compare", args.trace_file, overrides)
    names = list(COMPARE_FILES) + [overlay_name(s) for s in rec.fitted]
    outdir.claim(out, force=args.force, names=names, create=False)           # before the run
    cmp, al, twin_out, off = compare(rec, sc, args.offset, window, tol)
    cmp["command"] = command_line("compare", args, out)
    folder = outdir.claim(out, force=args.force, names=names)
    write_compare_folder(folder, cmp, rec, al, twin_out, off, sc)
    if args.json:
        from twin.result import jsonable
        print(json.dumps(jsonable({**cmp, "out": str(out)})))
    else:
        print(f"{'PASS' if cmp['passed'] else 'FAIL'}  {rec.path.name} against the twin ({sc.label()}); "
              f"offset {off:+.4f} s")
        for row in cmp["checks"]:
            if row["kind"] == "nrmse":
                print(f"  {row['name']:<24} NRMSE {100 * row['error']:6.2f} %   (tolerance {100 * row['tolerance']:g} %)"
                      f"  {row['verdict']}")
            else:
                f = lambda v: "—" if v is None else f"{v:.4g}"
                e = "" if row["error"] is None else f"error {100 * row['error']:+6.2f} %"
                print(f"  {row['name']:<24} twin {f(row['twin'])}, recorded {f(row['recorded'])}  {e}   "
                      f"(tolerance {100 * row['tolerance']:g} %)  {row['verdict']}")
        print(f"results       {out}/ (compare.json, channels.csv, report.md, overlay_*.png)")
    return 0 if cmp["passed"] else 1


def add_subcommand(sub) -> None:
    p = sub.add_parser("compare", help="the twin at its current data against a recorded engine start "
                                       "(exit 1 beyond the tolerances)")
    p.add_argument("trace_file", metavar="FILE", help="the recording: CSV or ASAM MDF 4 (.mf4)")
    p.add_argument("--channels", metavar="MAP", help="channel map TOML (docs/trace.md)")
    p.add_argument("--scenario", metavar="FILE", help="the scenario of the test (default scenarios/baseline.toml)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    p.add_argument("--offset", type=float, metavar="SECONDS", help="recording time minus twin time (default: found)")
    p.add_argument("--window", metavar="START:END", help="the window in recording time")
    p.add_argument("--tol", action="append", metavar="CHANNEL=X",
                   help="tolerance: a channel's NRMSE, j_max or t_start relative error, or 'channels' for every "
                        "channel (defaults: channels 0.1, j_max 0.15, t_start 0.1)")
    p.add_argument("--out", metavar="DIR", help="output folder (default results/compare/<recording name>)")
    add_force_argument(p)
    p.add_argument("--json", action="store_true", help="print the comparison as one JSON object")
    p.set_defaults(func=cmd_compare)
