"""``hevtwin tune SCENARIO ...``: the subcommand (flags documented in the package docstring and README)."""
from __future__ import annotations

import math
from pathlib import Path
import sys

from twin.errors import ScenarioError
from twin.outdir import claim
from twin.workflows.options import add_force_argument

from .ladder import INTEGRATOR_ORDER, LADDERS, REFERENCE_INTEGRATOR, REFERENCE_STEP_S, base_setting, reference_setting
from .measures import _fmt_err
from .recommend import Tolerances
from .session import TuneReport, tune
from .writeback import TUNE_COMMENT, check_write_back, write_back


def add_subcommand(sub) -> None:
    t = sub.add_parser("tune", help="run a scenario over a ladder of solver settings against a fine reference",
                       description="Run SCENARIO over a ladder of solver settings, compare each with a reference "
                                   "run (RK44, h = 1e-5 s), print and write a table and an error-vs-cost "
                                   "plot, and recommend the cheapest setting within the tolerances.")
    t.add_argument("scenario", help="scenario TOML file")
    t.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key (as in `run`)")
    t.add_argument("--tol-jerk", type=float, default=0.01, metavar="REL",
                   help="relative j_max error (default 0.01)")
    t.add_argument("--tol-jerk-trace", type=float, default=0.05, metavar="REL",
                   help="jerk-trace error relative to the reference's max |jerk| (default 0.05; 'inf' = not checked)")
    t.add_argument("--tol-tstart", type=float, default=None, metavar="S",
                   help="absolute t_start error in s (default: the scenario's control.sample_time_s)")
    t.add_argument("--tol-speed", type=float, default=0.01, metavar="REL",
                   help="engine-speed trace error relative to the reference's max |w_e| (default 0.01)")
    t.add_argument("--tol-accel", type=float, default=None, metavar="REL",
                   help="vehicle-acceleration trace error, relative (default: reported, not checked - the raw "
                        "acceleration carries kHz mesh vibration that explicit integrators do not damp)")
    t.add_argument("--ladder", choices=sorted(LADDERS), default="default", help="ladder of settings (default: default)")
    t.add_argument("--ref-step", type=float, default=REFERENCE_STEP_S, metavar="S", help=f"reference step ({REFERENCE_STEP_S:g})")
    t.add_argument("--ref-integrator", default=REFERENCE_INTEGRATOR, choices=INTEGRATOR_ORDER,
                   help=f"reference integrator ({REFERENCE_INTEGRATOR})")
    t.add_argument("--repeat", type=int, default=3, metavar="N",
                   help="runs per setting for the wall time (min taken, in passes over the ladder; only settings "
                        "faster than 0.6 s are repeated; default 3)")
    t.add_argument("--write-back", metavar="FILE",
                   help="write the recommended [solver] block (and the ECU/output sample times) into FILE: "
                        "updates an existing scenario in place, or creates FILE as a copy of SCENARIO")
    t.add_argument("--out", metavar="DIR", help="output folder (default results/tune/<scenario name>)")
    add_force_argument(t)
    t.add_argument("--serve", action="store_true", help="start the live tuning page instead of the ladder")
    t.add_argument("--port", type=int, default=8765, help="port of --serve (127.0.0.1 only; 0 = any free port)")
    t.add_argument("--quiet", action="store_true", help="no progress lines")
    t.set_defaults(func=cmd_tune)


def _tol(v: float | None) -> float | None:
    if v is None or math.isinf(v):
        return None
    if not v > 0 or math.isnan(v):
        raise ScenarioError(f"tolerances must be > 0, got {v}")
    return v


def cmd_tune(args) -> int:
    from twin import api
    from twin.scenario import parse_override
    overrides = dict(parse_override(s) for s in args.set or [])
    sc = api.load_scenario(args.scenario, overrides)
    tol = Tolerances(j_max=_tol(args.tol_jerk), jerk=_tol(args.tol_jerk_trace), speed=_tol(args.tol_speed),
                     accel=_tol(args.tol_accel), t_start=_tol(args.tol_tstart))
    base = base_setting(sc)
    ref = reference_setting(base, args.ref_integrator, args.ref_step)
    if args.serve:
        from .server import serve
        return serve(args.scenario, overrides, port=args.port, tolerances=tol, reference=ref)
    if args.repeat < 1:
        raise ScenarioError("--repeat must be >= 1")
    ladder = LADDERS[args.ladder](base, ref)
    out = Path(args.out) if args.out else Path("results") / "tune" / Path(args.scenario).stem
    claim(out, force=args.force, names=TuneReport.FILES, create=False)     # before the ladder runs
    if args.write_back:
        check_write_back(args.write_back)
    log = None if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    rep = tune(sc, ladder, ref, tol, repeat=args.repeat, log=log)
    rep.save(out, force=args.force)
    print(rep.table())
    print(f"written       {out}/ (tune_table.txt, tune.csv, tune.json, error_vs_cost.png)")
    if args.write_back:
        if rep.recommendation.row is None:
            raise ScenarioError(f"--write-back {args.write_back}: nothing written, {rep.recommendation.reason}")
        s = rep.recommendation.row.setting
        comment = (f"{TUNE_COMMENT} cheapest within tolerances ({', '.join(f'{k} {_fmt_err(k, v)}' for k, v in tol.checked().items() if k != 't_start')}"
                   f", t_start {_fmt_err('t_start', rep.tolerances.t_start)}) against {ref.label()}")
        path = write_back(s, args.write_back, source=args.scenario, comment=comment)
        print(f"write-back    {path}: solver.integrator = {s.integrator!r}, solver.step_s = {s.step_s:g}"
              + (f", solver.spectral_radius = {s.spectral_radius:g}" if s.integrator == "generalized_alpha" else "")
              + f", control.sample_time_s = {s.control_sample_s:g}, output.sample_time_s = {s.output_sample_s:g}")
    return 0
