"""``hevtwin study FILE [--out DIR] [--workers N] [--scheduler ADDRESS] [--resume] [--set key=value]... [--strict]
[--posterior N [--posterior-file CSV] [--validity]]``."""
from __future__ import annotations

from twin.workflows.options import add_executor_options, executor_kwargs


def cmd_study(args) -> int:
    from twin.workflows.study.study import run_study
    summary = run_study(args.study, **executor_kwargs(args), posterior=args.posterior,
                        posterior_file=args.posterior_file, validity=args.validity)
    print(summary.text())
    return 1 if args.strict and summary.errors else 0


def add_subcommand(sub) -> None:
    st = sub.add_parser("study", help="run a study (sweeps or variants) into a results table and a report")
    st.add_argument("study", help="study TOML file (scenarios/studies/*.toml)")
    add_executor_options(st, "results/studies/<study name>")
    st.add_argument("--strict", action="store_true", help="exit 1 if any run failed (for pipelines)")
    st.add_argument("--posterior", type=int, metavar="N",
                    help="also run every row at N draws of the calibration's posterior (scenarios/data/posterior.csv): "
                         "median and 5-95 %% band of j_max, t_start and comfort in bands.csv, the report and figures")
    st.add_argument("--posterior-file", metavar="CSV", help="with --posterior: another posterior file "
                    "(default scenarios/data/posterior.csv, which hevtwin calibrate --posterior writes)")
    st.add_argument("--validity", action="store_true",
                    help="with --posterior: the validity map (validity.md): each swept factor's band and predictive "
                         "band, and whether each of the study's released numbers falls inside")
    st.set_defaults(func=cmd_study)
