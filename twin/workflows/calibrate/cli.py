"""``hevtwin calibrate [--workers N] [--starts N] [--maxfev N] [--out DIR] [--dry-run] [--finish-from HISTORY]``.

The evaluations are logged to ``DIR/history.jsonl`` (default ``results/calibration``), a folder
claimed before any run as every output folder is (twin/outdir.py); ``--dry-run`` writes nothing
at all: no history, no calibration file, no record."""
from __future__ import annotations

import os
import sys
from pathlib import Path

HISTORY = "history.jsonl"


def cmd_cv(args) -> int:
    from twin import outdir
    from twin.workflows.calibrate.cv import markdown, run_cv
    out = outdir.claim(args.out_cv, force=args.force, names=("cv.json", "cv.md"))
    results = run_cv(args.cv, args.variant, out, args.workers, log=lambda s: print(s, file=sys.stderr),
                     n_start=args.cv_starts, maxfev=args.cv_maxfev, fold_maxfev=args.cv_fold_maxfev)
    print(markdown(results), end="")
    print(f"written to {out / 'cv.md'} and {out / 'cv.json'}")
    if not args.variant:                     # every variant: the record's cross-validation section
        from twin.workflows.calibrate.cv import record_section
        from twin.workflows.calibrate.record import write_section
        where = write_section("cross-validation", record_section(results))
        if where:
            print(f"cross-validation table: {where}")
    return 0


def cmd_posterior(args) -> int:
    import shutil
    from twin import outdir
    from twin.calibrated import POSTERIOR_FILE, is_posterior_file
    from twin.errors import OutputError
    from twin.workflows.calibrate.posterior import calibrate_posterior
    names = ("design.jsonl", "posterior.csv", "posterior.json", "posterior_corner.png")
    if POSTERIOR_FILE.exists() and not is_posterior_file(POSTERIOR_FILE):
        raise OutputError(f"{POSTERIOR_FILE}: exists and was not written by hevtwin; not replaced")
    out = outdir.claim(args.out_posterior, force=args.force, names=names)
    rec = calibrate_posterior(out, design_n=args.design, round_n=args.round_points, rounds=args.rounds,
                              steps=args.steps, workers=args.workers, log=lambda s: print(s, file=sys.stderr))
    with outdir.staged(POSTERIOR_FILE) as tmp:          # beside calibration.toml: what every command reads
        shutil.copyfile(out / "posterior.csv", tmp)
    d = rec["diagnostics"]
    print(f"posterior of {len(rec['parameters'])} parameters from {rec['design_points']} design points "
          f"({rec['design_runs']} runs, {rec['wall_s']:.0f} s): acceptance {d['acceptance']:.2f}, "
          f"max R-hat {max(d['rhat']):.3f}, min ESS {min(d['ess']):.0f}")
    print(f"written to {out} and {POSTERIOR_FILE}")
    from twin.workflows.calibrate.posterior import record_section
    from twin.workflows.calibrate.record import write_section
    where = write_section("posterior", record_section(rec, out))
    if where:
        print(f"posterior record: {where}")
    return 0


def cmd_calibrate(args) -> int:
    from twin.workflows.compare.cli import cmd_calibrate_trace, trace_requested
    if trace_requested(args):                 # --trace FILE: fit to a recording (docs/trace.md)
        return cmd_calibrate_trace(args, default_out=args.trace_out_default)
    if args.cv is not None:
        return cmd_cv(args)
    if args.posterior:
        return cmd_posterior(args)
    from twin.workflows.calibrate.calibration import CALIBRATION_FILE, calibrate
    from twin.workflows.calibrate.record import calibration_report, identifiability_markdown
    from twin import outdir
    from twin.errors import OutputError
    history = None
    if not args.dry_run:         # checked before any run; a dry run writes nothing
        if not os.access(CALIBRATION_FILE, os.W_OK):
            raise OutputError(f"{CALIBRATION_FILE}: cannot write the fitted values there (read-only); "
                              "use --dry-run to fit and print only")
        folder = outdir.claim(args.out, force=args.force, names=(HISTORY,))
        history = folder / HISTORY
        outdir.adopt(history)
    out = calibrate(workers=args.workers, n_start=args.starts, maxfev=args.maxfev, write=not args.dry_run,
                    log=lambda s: print(s, file=sys.stderr), history=history,
                    finish_from=Path(args.finish_from) if args.finish_from else None)
    rec = out["record"]
    print(f"calibrated {len(out['values'])} parameters in {rec['evaluations']} evaluations "
          f"({rec['wall_s']:.0f} s); objective {rec['objective']:.4g}")
    for k, v in out["values"].items():
        print(f"  {k:<48} = {v:.6g}")
    for k, e in rec["relative_error"].items():
        print(f"  {k:<24} error {100 * e:+6.2f} %")
    if not args.dry_run:
        print(f"written to {CALIBRATION_FILE}")
        md = CALIBRATION_FILE.parents[2] / "docs" / "calibration.md"    # the checkout's record, not ./docs
        if md.parent.is_dir():
            from twin.workflows.calibrate.record import sections, with_section
            text = calibration_report(rec, out["values"], identifiability_markdown(rec))
            old = sections(md.read_text()) if md.is_file() else {}
            for name, block in old.items():      # the cross-validation and posterior sections stay
                text = text.rstrip() + "\n\n" + block + "\n"
            md.write_text(text)
            print(f"record and identifiability table: {md}")
    return 0


def add_subcommand(sub) -> None:
    c = sub.add_parser("calibrate", help="fit the uncertain parameters of scenarios/data/calibration.toml "
                                         "to the study's published numbers")
    c.add_argument("--workers", type=int, metavar="N", help="worker processes (default: cores)")
    c.add_argument("--starts", type=int, default=40, metavar="N", help="Latin-hypercube start points (40)")
    c.add_argument("--maxfev", type=int, default=25, metavar="N",
                   help="least-squares steps after the start (25; each costs one Jacobian)")
    c.add_argument("--out", default=str(Path("results") / "calibration"), metavar="DIR",
                   help="folder of the evaluation log history.jsonl (default results/calibration)")
    c.add_argument("--force", action="store_true", help="write into a folder that holds files hevtwin did not write")
    c.add_argument("--dry-run", action="store_true", help="fit and print; write nothing (no log, no file)")
    c.add_argument("--finish-from", metavar="HISTORY",
                   help="no search: take the best evaluation of an interrupted calibration's history "
                        "(JSON lines), compute its identifiability table and write the record")
    c.add_argument("--cv", type=int, metavar="K",
                   help="cross-validate the structural variants (scenarios/calibration/variants.toml) over K folds of the "
                        "study's cases instead of fitting; writes cv.md and cv.json (folder: --out-cv)")
    c.add_argument("--variant", action="append", metavar="NAME", help="with --cv: only this variant (repeatable)")
    c.add_argument("--out-cv", default=str(Path("results") / "calibration" / "cv"), metavar="DIR",
                   help="with --cv: its folder (default results/calibration/cv; a finished variant is kept)")
    c.add_argument("--cv-starts", type=int, default=2, metavar="N", help="with --cv: Latin-hypercube starts of each full fit (2)")
    c.add_argument("--cv-maxfev", type=int, default=8, metavar="N", help="with --cv: least-squares steps of each full fit (8)")
    c.add_argument("--cv-fold-maxfev", type=int, default=4, metavar="N",
                   help="with --cv: least-squares steps of each fold's refit, from the full fit (4)")
    c.add_argument("--posterior", action="store_true",
                   help="Bayesian calibration: posterior draws of the parameters (emulator + emcee), written to "
                        "--out-posterior and beside calibration.toml (scenarios/data/posterior.csv)")
    c.add_argument("--out-posterior", default=str(Path("results") / "calibration" / "posterior"), metavar="DIR",
                   help="with --posterior: its folder (design.jsonl resumes an interrupted run)")
    c.add_argument("--design", type=int, default=160, metavar="N", help="with --posterior: first-round points (160)")
    c.add_argument("--round-points", type=int, default=100, metavar="N",
                   help="with --posterior: points drawn from the posterior in each later round (100)")
    c.add_argument("--rounds", type=int, default=2, metavar="N", help="with --posterior: later rounds (2)")
    c.add_argument("--steps", type=int, default=3000, metavar="N", help="with --posterior: emcee steps per round (3000)")
    c.set_defaults(func=cmd_calibrate)
    from twin.workflows.compare.cli import add_trace_arguments     # --trace FILE and its options
    add_trace_arguments(c)
