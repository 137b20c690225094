"""``hevtwin run SCENARIO [--set key=value]... [--out DIR] [--json]``."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from twin.workflows.options import add_force_argument, add_scenario_arguments


def _progress_printer():
    if not sys.stderr.isatty():
        return None

    def show(t, t_end):
        frac = min(t / t_end, 1.0) if t_end > 0 else 1.0
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r  simulating [{bar:<30}] t = {t:6.3f} s (cap {t_end:g} s)")
        sys.stderr.flush()
    return show



def cmd_run(args) -> int:
    from twin.figure_workers import FigureWorkers
    from twin.outdir import claim, results_name
    from twin.result import Result, _jsonable
    from twin.scenario import Scenario, parse_override
    overrides = dict(parse_override(s) for s in args.set or [])
    sc = Scenario.from_file(args.scenario).with_overrides(overrides)
    out = Path(args.out) if args.out else Path("results") / results_name(Path(args.scenario).stem, overrides)
    claim(out, force=args.force, names=Result.FILES, create=False)    # before the run: one line, exit 2
    # two figure processes import matplotlib while this one imports the solver and simulates:
    # one forked now, one once the imports are done (each overlaps one phase on the second core)
    with FigureWorkers(1) as figures:
        from twin import api
        figures.add()
        progress = None if args.json else _progress_printer()
        res = api.run(sc, progress=progress)
        if progress:
            sys.stderr.write("\r" + " " * 70 + "\r")
        res.save(out, force=args.force, figures=figures)
    if args.json:
        print(json.dumps(_jsonable({**res.metrics, "out": str(out)})))
    else:
        print(res.summary())
        print(f"results       {out}/ (scenario.toml, versions.json, metrics.json, timeseries.csv, start.png, electrical.png)")
    return 0


def add_subcommand(sub) -> None:
    r = sub.add_parser("run", help="simulate one scenario and write a results folder")
    add_scenario_arguments(r)
    r.add_argument("--out", metavar="DIR", help="results folder (default results/<scenario name>)")
    add_force_argument(r)
    r.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    r.set_defaults(func=cmd_run)
