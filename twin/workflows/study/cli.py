"""``hevtwin study FILE [--out DIR] [--workers N] [--scheduler ADDRESS] [--resume] [--set key=value]... [--strict]``."""
from __future__ import annotations

from twin.workflows.run.cli import add_force_argument


def add_executor_options(p, out_default: str, varied: str = "the swept values still win",
                         evaluator: bool = False, resume: str = "") -> None:
    """The study executor's options, shared by every workflow that runs through it."""
    p.add_argument("--out", metavar="DIR", help=f"output folder (default {out_default})")
    p.add_argument("--workers", type=int, metavar="N",
                   help="local worker processes (default: all cores; 1 = serial, in this process)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on a Dask distributed cluster (e.g. tcp://host:8786) instead of locally")
    p.add_argument("--resume", action="store_true",
                   help="keep the finished rows of DIR/results.csv and run only the missing ones" + resume)
    add_force_argument(p)
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help=f"override a scenario key in every run ({varied})")
    if evaluator:
        p.add_argument("--evaluator", metavar="MODULE:FUNCTION",
                       help="evaluate each resolved scenario with this function instead of the twin "
                            "(analytic stand-ins, tests)")


def executor_kwargs(args) -> dict:
    """The options of add_executor_options as keyword arguments (--set as a dict of scenario keys)."""
    from twin.scenario import parse_override
    kw = dict(out=args.out, workers=args.workers, scheduler=args.scheduler, resume=args.resume, force=args.force,
              overrides=dict(parse_override(s) for s in args.set or []))
    if hasattr(args, "evaluator"):
        kw["evaluator"] = args.evaluator
    return kw


def add_spec_command(sub, name: str, help: str, spec_help: str, varied: str, run, resume: str = ""):
    """A subcommand ``name SPEC`` with the executor options (and --evaluator) that prints the
    summary ``run(args, **executor_kwargs(args))`` returns (its ``text()``); returns the parser for
    the command's own options."""
    p = sub.add_parser(name, help=help)
    p.add_argument("spec", help=spec_help)
    add_executor_options(p, f"results/{name}/<spec name>", varied, evaluator=True, resume=resume)

    def cmd(args) -> int:
        print(run(args, **executor_kwargs(args)).text())
        return 0
    p.set_defaults(func=cmd)
    return p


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
