"""``hevtwin sensitivity SPEC [--out DIR] [--workers N] [--scheduler ADDRESS] [--resume] [--set key=value]...
[--method morris|sobol]... [--trajectories R] [--sobol-n N] [--evaluator module:function]``."""
from __future__ import annotations

from twin.workflows.options import add_spec_command


def run(args, **kw):
    from twin.workflows.sensitivity.sensitivity import run_sensitivity
    return run_sensitivity(args.spec, methods=args.method, trajectories=args.trajectories, sobol_n=args.sobol_n, **kw)


def add_subcommand(sub) -> None:
    p = add_spec_command(sub, "sensitivity", "global sensitivity (Morris, Sobol') of j_max, t_start over factor ranges",
                         "sensitivity spec TOML (scenarios/sensitivity/*.toml)", "the sampled values still win", run)
    p.add_argument("--method", action="append", choices=("morris", "sobol"),
                   help="run only this method (repeatable; default: the spec's methods)")
    p.add_argument("--trajectories", type=int, metavar="R", help="Morris trajectories (overrides the spec)")
    p.add_argument("--sobol-n", type=int, metavar="N", help="Sobol' base sample size, a power of 2 (overrides the spec)")
