"""Command line: ``hevtwin run SCENARIO [--set key=value]... [--out DIR] [--json]`` and
``hevtwin study FILE [--out DIR] [--workers N] [--scheduler ADDRESS] [--resume] [--set key=value]...``.

Errors a user can fix (bad scenario, diverged run) print one line and exit 2;
anything else prints one line naming the internal error and exits 3
(``HEVTWIN_DEBUG=1`` shows the traceback).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from twin.errors import HevtwinError


def _progress_printer():
    if not sys.stderr.isatty():
        return None

    def show(t, t_end):
        frac = min(t / t_end, 1.0) if t_end > 0 else 1.0
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r  simulating [{bar:<30}] t = {t:6.3f} s (cap {t_end:g} s)")
        sys.stderr.flush()
    return show


def cmd_run(args) -> int:
    from twin import api
    from twin.result import _jsonable
    from twin.scenario import parse_override
    overrides = dict(parse_override(s) for s in args.set or [])
    sc = api.load_scenario(args.scenario, overrides)
    progress = None if args.json else _progress_printer()
    res = api.run(sc, progress=progress)
    if progress:
        sys.stderr.write("\r" + " " * 70 + "\r")
    out = Path(args.out) if args.out else Path("results") / Path(args.scenario).stem
    res.save(out)
    if args.json:
        print(json.dumps(_jsonable({**res.metrics, "out": str(out)})))
    else:
        print(res.summary())
        print(f"results       {out}/ (scenario.toml, versions.json, metrics.json, timeseries.csv, start.png, electrical.png)")
    return 0


def cmd_study(args) -> int:
    from twin.scenario import parse_override
    from twin.workflows.study.study import run_study
    overrides = dict(parse_override(s) for s in args.set or [])
    summary = run_study(args.study, out=args.out, workers=args.workers, scheduler=args.scheduler,
                        resume=args.resume, overrides=overrides)
    print(summary.text())
    return 1 if args.strict and summary.errors else 0


def cmd_calibrate(args) -> int:
    from twin.workflows.calibrate.calibration import CALIBRATION_FILE, calibrate
    out = calibrate(workers=args.workers, n_start=args.starts, maxfev=args.maxfev, write=not args.dry_run,
                    log=lambda s: print(s, file=sys.stderr))
    rec = out["record"]
    print(f"calibrated {len(out['values'])} parameters in {rec['evaluations']} evaluations "
          f"({rec['wall_s']:.0f} s); objective {rec['objective']:.4g}")
    for k, v in out["values"].items():
        print(f"  {k:<48} = {v:.6g}")
    for k, e in rec["relative_error"].items():
        print(f"  {k:<12} error {100 * e:+6.2f} %")
    if not args.dry_run:
        print(f"written to {CALIBRATION_FILE}")
    return 0


def cmd_validate(args) -> int:
    from twin.workflows.validate.validate import table, validate
    out = Path(args.out) if args.out else Path("results") / "validation"
    checks = validate(out, quick=args.quick, update_reference=args.update_reference,
                      log=lambda s: print(s, file=sys.stderr))
    print(table(checks))
    failed = sum(not c.passed for c in checks)
    print(f"{len(checks) - failed} passed, {failed} failed  (details: {out}/validation.md)")
    return 1 if failed else 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hevtwin", description="Engine-start digital twin of a power-split hybrid.")
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="simulate one scenario and write a results folder")
    r.add_argument("scenario", help="scenario TOML file")
    r.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario key (value read as TOML: numbers, true/false, strings)")
    r.add_argument("--out", metavar="DIR", help="results folder (default results/<scenario name>)")
    r.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    r.set_defaults(func=cmd_run)
    st = sub.add_parser("study", help="run a study (sweeps or variants) into a results table and a report")
    st.add_argument("study", help="study TOML file (scenarios/studies/*.toml)")
    st.add_argument("--out", metavar="DIR", help="output folder (default results/studies/<study name>)")
    st.add_argument("--workers", type=int, metavar="N",
                    help="local worker processes (default: all cores; 1 = serial, in this process)")
    st.add_argument("--scheduler", metavar="ADDRESS",
                    help="run on a Dask distributed cluster (e.g. tcp://host:8786) instead of locally")
    st.add_argument("--resume", action="store_true",
                    help="keep the finished rows of DIR/results.csv and run only the missing ones")
    st.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="override a scenario key in every run (the swept values still win)")
    st.add_argument("--strict", action="store_true", help="exit 1 if any run failed (for pipelines)")
    st.set_defaults(func=cmd_study)
    c = sub.add_parser("calibrate", help="fit the uncertain parameters of scenarios/data/calibration.toml "
                                         "to the study's baseline numbers")
    c.add_argument("--workers", type=int, metavar="N", help="worker processes (default: cores)")
    c.add_argument("--starts", type=int, default=12, metavar="N", help="Latin-hypercube start points (12)")
    c.add_argument("--maxfev", type=int, default=60, metavar="N", help="Nelder-Mead evaluations (60)")
    c.add_argument("--dry-run", action="store_true", help="fit and print, but do not write the file")
    c.set_defaults(func=cmd_calibrate)
    v = sub.add_parser("validate", help="verification, calibration targets and regression; exit 1 on failure")
    v.add_argument("--out", metavar="DIR", help="output folder (default results/validation)")
    v.add_argument("--quick", action="store_true", help="regression on the baseline only (not the study set)")
    v.add_argument("--update-reference", action="store_true",
                   help="write the regression reference from this run instead of comparing")
    v.set_defaults(func=cmd_validate)
    from twin.workflows.tune.tune import add_subcommand as add_tune   # hevtwin tune: twin/workflows/tune/
    add_tune(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        return args.func(args)
    except HevtwinError as exc:
        print(f"hevtwin: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hevtwin: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug, not bad input: still one line unless debugging
        if os.environ.get("HEVTWIN_DEBUG"):
            raise
        print(f"hevtwin: internal error: {type(exc).__name__}: {exc} (HEVTWIN_DEBUG=1 for the traceback)",
              file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
