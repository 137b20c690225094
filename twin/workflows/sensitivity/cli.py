"""``hevtwin sensitivity SPEC [--out DIR] [--workers N] [--scheduler ADDRESS] [--resume] [--set key=value]...
[--method morris|sobol]... [--trajectories R] [--sobol-n N] [--evaluator module:function]``."""
from __future__ import annotations

from twin.workflows.study.cli import add_executor_options, overrides_of


def cmd_sensitivity(args) -> int:
    from twin.workflows.sensitivity.sensitivity import run_sensitivity
    summary = run_sensitivity(args.spec, out=args.out, workers=args.workers, scheduler=args.scheduler,
                              resume=args.resume, overrides=overrides_of(args), methods=args.method,
                              trajectories=args.trajectories, sobol_n=args.sobol_n, evaluator=args.evaluator)
    print(summary.text())
    return 0


def add_subcommand(sub) -> None:
    p = sub.add_parser("sensitivity", help="global sensitivity (Morris, Sobol') of j_max, t_start over factor ranges")
    p.add_argument("spec", help="sensitivity spec TOML (scenarios/sensitivity/*.toml)")
    add_executor_options(p, "results/sensitivity/<spec name>", "the sampled values still win", evaluator=True)
    p.add_argument("--method", action="append", choices=("morris", "sobol"),
                   help="run only this method (repeatable; default: the spec's methods)")
    p.add_argument("--trajectories", type=int, metavar="R", help="Morris trajectories (overrides the spec)")
    p.add_argument("--sobol-n", type=int, metavar="N", help="Sobol' base sample size, a power of 2 (overrides the spec)")
    p.set_defaults(func=cmd_sensitivity)
