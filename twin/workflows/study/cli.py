"""``hevtwin study FILE [--out DIR] [--workers N] [--scheduler ADDRESS] [--resume] [--set key=value]... [--strict]``."""
from __future__ import annotations

from twin.workflows.options import add_executor_options, executor_kwargs


def cmd_study(args) -> int:
    from twin.workflows.study.study import run_study
    summary = run_study(args.study, **executor_kwargs(args))
    print(summary.text())
    return 1 if args.strict and summary.errors else 0


def add_subcommand(sub) -> None:
    st = sub.add_parser("study", help="run a study (sweeps or variants) into a results table and a report")
    st.add_argument("study", help="study TOML file (scenarios/studies/*.toml)")
    add_executor_options(st, "results/studies/<study name>")
    st.add_argument("--strict", action="store_true", help="exit 1 if any run failed (for pipelines)")
    st.set_defaults(func=cmd_study)
