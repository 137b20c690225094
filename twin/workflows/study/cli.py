"""``hevtwin study FILE [--out DIR] [--workers N] [--scheduler ADDRESS] [--resume] [--set key=value]... [--strict]``."""
from __future__ import annotations


def cmd_study(args) -> int:
    from twin.scenario import parse_override
    from twin.workflows.study.study import run_study
    overrides = dict(parse_override(s) for s in args.set or [])
    summary = run_study(args.study, out=args.out, workers=args.workers, scheduler=args.scheduler,
                        resume=args.resume, overrides=overrides)
    print(summary.text())
    return 1 if args.strict and summary.errors else 0


def add_subcommand(sub) -> None:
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
