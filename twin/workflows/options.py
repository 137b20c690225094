"""Command-line options shared by several commands: the scenario and its overrides, --force, and
the batch commands' executor options (study, sensitivity, optimize)."""
from __future__ import annotations


def add_scenario_arguments(parser, scenario_help: str = "scenario TOML file") -> None:
    """SCENARIO and --set key=value (also used by ``hevtwin fmu``)."""
    parser.add_argument("scenario", help=scenario_help)
    parser.add_argument("--set", action="append", metavar="KEY=VALUE",
                        help="override a scenario key (value read as TOML: numbers, true/false, strings)")


def add_force_argument(parser) -> None:
    """--force: write into a non-empty folder hevtwin did not make (never over a file it did not write)."""
    parser.add_argument("--force", action="store_true",
                        help="write into a non-empty folder that holds no hevtwin results (files hevtwin "
                             "did not write are never replaced or removed)")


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
