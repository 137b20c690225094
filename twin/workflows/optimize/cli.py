"""``hevtwin optimize SPEC [--out DIR] [--workers N] [--scheduler ADDRESS] [--resume] [--set key=value]...
[--trials N] [--batch N] [--storage URL] [--evaluator module:function]``."""
from __future__ import annotations

from twin.workflows.study.cli import add_executor_options, overrides_of


def cmd_optimize(args) -> int:
    from twin.workflows.optimize.optimize import run_optimize
    summary = run_optimize(args.spec, out=args.out, workers=args.workers, scheduler=args.scheduler,
                           resume=args.resume, overrides=overrides_of(args), trials=args.trials, batch=args.batch,
                           storage=args.storage, evaluator=args.evaluator)
    print(summary.text())
    return 0


def add_subcommand(sub) -> None:
    p = sub.add_parser("optimize", help="search the start settings: worst-case j_max over A-I, t_start bound, Pareto")
    p.add_argument("spec", help="optimize spec TOML (scenarios/optimize/*.toml)")
    add_executor_options(p, "results/optimize/<spec name>", "the searched settings still win", evaluator=True)
    p.add_argument("--trials", type=int, metavar="N", help="trials in the search (overrides the spec)")
    p.add_argument("--batch", type=int, metavar="N", help="trials run together (overrides the spec)")
    p.add_argument("--storage", metavar="URL",
                   help="Optuna storage shared by several workers (e.g. sqlite:///path/optuna.db); "
                        "default DIR/optuna.db, restarted unless --resume")
    p.set_defaults(func=cmd_optimize)
