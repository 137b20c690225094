"""``hevtwin study FILE [--out DIR] [--workers N] [--scheduler ADDRESS] [--resume] [--set key=value]... [--strict]``."""
from __future__ import annotations


def add_executor_options(p, out_default: str, varied: str = "the swept values still win",
                         evaluator: bool = False) -> None:
    """The study executor's options, shared by every workflow that runs through it."""
    p.add_argument("--out", metavar="DIR", help=f"output folder (default {out_default})")
    p.add_argument("--workers", type=int, metavar="N",
                   help="local worker processes (default: all cores; 1 = serial, in this process)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on a Dask distributed cluster (e.g. tcp://host:8786) instead of locally")
    p.add_argument("--resume", action="store_true",
                   help="keep the finished rows of DIR/results.csv and run only the missing ones")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help=f"override a scenario key in every run ({varied})")
    if evaluator:
        p.add_argument("--evaluator", metavar="MODULE:FUNCTION",
                       help="evaluate each resolved scenario with this function instead of the twin "
                            "(analytic stand-ins, tests)")


def overrides_of(args) -> dict:
    """The --set options as a dict of scenario keys."""
    from twin.scenario import parse_override
    return dict(parse_override(s) for s in args.set or [])


def cmd_study(args) -> int:
    from twin.workflows.study.study import run_study
    summary = run_study(args.study, out=args.out, workers=args.workers, scheduler=args.scheduler,
                        resume=args.resume, overrides=overrides_of(args))
    print(summary.text())
    return 1 if args.strict and summary.errors else 0


def add_subcommand(sub) -> None:
    st = sub.add_parser("study", help="run a study (sweeps or variants) into a results table and a report")
    st.add_argument("study", help="study TOML file (scenarios/studies/*.toml)")
    add_executor_options(st, "results/studies/<study name>")
    st.add_argument("--strict", action="store_true", help="exit 1 if any run failed (for pipelines)")
    st.set_defaults(func=cmd_study)
