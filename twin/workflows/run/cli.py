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



POSTERIOR_TABLE = "posterior_draws.csv"


def run_draws(scenario: str, overrides: dict, draws: list[dict], workers: int | None) -> dict:
    """The scenario at each posterior draw (the draw's data under the user's --set), through the
    batch engine's executor; the bands of the indexes and each draw's numbers."""
    from twin.bands import BAND_METRICS, bands
    from twin.scenario import Scenario
    from twin.workflows.runs.executors import execute
    from twin.workflows.runs.progress import Progress
    base = Scenario.from_file(scenario)
    scs = [base.with_overrides({**d, **overrides}) for d in draws]
    tasks = list({sc.hash(): sc.to_tree() for sc in scs}.items())      # a repeated draw runs once
    got: dict[str, dict] = {}
    bar = Progress(len(tasks), sys.stderr, label="posterior draws")

    def done(key, outcome):
        got[key] = outcome
        bar.update(failed=outcome["metrics"] is None)
    execute(tasks, done, workers=workers)
    outcome = [got[sc.hash()] for sc in scs]
    per = [o["metrics"] for o in outcome]
    rows = [{"draw": k, **d, "status": "error" if m is None else m["status"],
             **{x: None if m is None else m.get(x) for x in BAND_METRICS}, "error": o["error"] or ""}
            for k, (d, m, o) in enumerate(zip(draws, per, outcome))]
    return {**bands(per), "rows": rows}


def write_draws_table(path, posterior: dict) -> None:
    import csv
    import io
    from twin.outdir import write_text
    rows = posterior["rows"]
    buf = io.StringIO()
    w = csv.DictWriter(buf, list(rows[0]), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    write_text(path, buf.getvalue())


def cmd_run(args) -> int:
    from twin.figure_workers import FigureWorkers
    from twin.outdir import claim, results_name
    from twin.result import Result, _jsonable
    from twin.scenario import Scenario, parse_override
    overrides = dict(parse_override(s) for s in args.set or [])
    sc = Scenario.from_file(args.scenario).with_overrides(overrides)
    out = Path(args.out) if args.out else Path("results") / results_name(Path(args.scenario).stem, overrides)
    draws = None
    if args.posterior is not None:                 # the draws checked before any work, like the folder
        from twin.calibrated import posterior_draws
        draws = posterior_draws(args.posterior, *([Path(args.posterior_file)] if args.posterior_file else []))
        for d in draws:
            Scenario.from_file(args.scenario).with_overrides({**d, **overrides})
    claim(out, force=args.force, names=Result.FILES + ((POSTERIOR_TABLE,) if draws else ()), create=False)
    # two figure processes import matplotlib while this one imports the solver and simulates:
    # one forked now, one once the imports are done (each overlaps one phase on the second core)
    with FigureWorkers(1) as figures:
        from twin import api
        figures.add()
        progress = None if args.json else _progress_printer()
        res = api.run(sc, progress=progress)
        if progress:
            sys.stderr.write("\r" + " " * 70 + "\r")
        if draws:
            res.metrics["posterior"] = run_draws(args.scenario, overrides, draws, args.workers)
        res.save(out, force=args.force, figures=figures)
        if draws:
            write_draws_table(out / POSTERIOR_TABLE, res.metrics["posterior"])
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
    r.add_argument("--posterior", type=int, metavar="N",
                   help="also run N draws of the calibration's posterior (scenarios/data/posterior.csv) and "
                        "report the median and 5-95 %% band of j_max, t_start and comfort")
    r.add_argument("--posterior-file", metavar="CSV", help="with --posterior: another posterior file "
                   "(default scenarios/data/posterior.csv, which hevtwin calibrate --posterior writes)")
    r.add_argument("--workers", type=int, metavar="N", help="with --posterior: worker processes (default: cores)")
    r.set_defaults(func=cmd_run)
