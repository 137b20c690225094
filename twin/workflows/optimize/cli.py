"""``hevtwin optimize SPEC [--out DIR] [--workers N] [--scheduler ADDRESS] [--resume] [--set key=value]...
[--trials N] [--batch N] [--storage URL] [--evaluator module:function] [--per-point]``."""
from __future__ import annotations

from twin.workflows.options import add_spec_command


def run(args, **kw):
    from twin.workflows.optimize.optimize import run_optimize
    return run_optimize(args.spec, trials=args.trials, batch=args.batch, storage=args.storage,
                        per_point=args.per_point, **kw)


def add_subcommand(sub) -> None:
    p = add_spec_command(sub, "optimize", "search the start settings: worst-case j_max over A-I, t_start bound, Pareto",
                         "optimize spec TOML (scenarios/optimize/*.toml)", "the searched settings still win", run,
                         resume="; continue the search in DIR/optuna.db (interrupted trials are proposed again)")
    p.add_argument("--trials", type=int, metavar="N", help="trials in the search (overrides the spec)")
    p.add_argument("--batch", type=int, metavar="N", help="trials run together (overrides the spec)")
    p.add_argument("--storage", metavar="URL",
                   help="Optuna storage shared by several workers (e.g. sqlite:///path/optuna.db); "
                        "default DIR/optuna.db, restarted unless --resume")
    p.add_argument("--per-point", action="store_true",
                   help="then the ECU map: one search of the control settings per condition point, the hardware "
                        "settings held at the single optimum; DIR/ecu_map.toml and DIR/per_point.md")
