"""``hevtwin modes SCENARIO [--set key=value]... [--out DIR]``: the driveline's modes along the start,
checked against Exudyn, and a Campbell diagram of the scenario's crank."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from twin.workflows.options import add_force_argument, add_scenario_arguments


def cmd_modes(args) -> int:
    from twin import api, outdir
    from twin.scenario import Scenario, parse_override

    from . import modes as M
    from . import report
    overrides = dict(parse_override(s) for s in args.set or [])
    sc = Scenario.from_file(args.scenario).with_overrides(overrides)
    out = Path(args.out) if args.out else Path("results") / outdir.results_name(Path(args.scenario).stem,
                                                                                 overrides) / "modes"
    out = outdir.claim(out, force=args.force, names=report.FILES)
    run = api.run(sc)
    a = M.analyse(sc, run)
    check = M.checks(sc)
    title = Path(args.scenario).stem + "".join(f", {k} = {v}" for k, v in overrides.items())
    if a.get("crossings") is not None:
        report.campbell(a, out / "campbell.png", title)
    report.mode_shapes(a, out / "mode_shapes.png", title)
    t, j = run.series["t_s"], run.series["jerk_m_s3"]
    lo, hi = run.metrics["jerk_window_s"]
    w = (t >= lo) & (t <= hi)
    j_at = float(t[w][np.argmax(np.abs(j[w]))]) if w.any() else None
    md = report.write(out, a, check, title, j_at)
    for name, _, ms in a["states"]:
        print(f"{name:40s} " + ", ".join(f"{m.f_Hz:.1f} Hz (ζ {m.zeta:.2f})" for m in ms))
    for c in a.get("crossings", []):
        when = "not reached" if c["t_s"] is None else f"at {c['t_s']:.3f} s, {1e3 * c['dwell_s']:.0f} ms within ±10 %"
        print(f"  order {c['order']} crosses {c['f_Hz']:.1f} Hz ({c['state'].split(', ')[-1]}) at {c['n_rpm']:.0f} rpm: {when}")
    print(f"check         {check[-1][0]}: {check[-1][1]} Hz against the linear model's {check[-1][2]} Hz")
    print(f"report        {md}")
    return 0


def add_subcommand(sub) -> None:
    m = sub.add_parser("modes", help="driveline modes along the start and a Campbell diagram of the crank")
    add_scenario_arguments(m)
    m.add_argument("--out", metavar="DIR", help="report folder (default results/<scenario name>/modes)")
    add_force_argument(m)
    m.set_defaults(func=cmd_modes)
