"""How the twin answers the study's changes, with trial settings: each calibration case's change
from the baseline, the study's beside the twin's.

    python -m twin.workflows.calibrate.structure [--set key=value]... [--workers N]

A level error moves the baseline and the case alike and cancels in the ratio, so this separates
what a refit of levels can fix from what it cannot (docs/diagnosis.md, §3). ``--set``
applies an override to every run, baseline included, to try a hypothesis before a refit; the
scenario's overrides of each case still apply on top. ``hevtwin validate`` writes the same table
for the fit in use.
"""
from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor

from twin.errors import ScenarioError
from twin.scenario import parse_override

from .calibration import BASE_SCENARIO, _evaluate, spec


def against_baseline(targets: dict, got: dict, base: str = "cold") -> str:
    """A Markdown table: each target's change from the baseline target ``base``, the study's and
    the twin's, for j_max and t_start. A level error moves both runs alike and cancels here; what
    is left is how the twin answers the change (a case the twin finds inert shows +0 % where the
    study moved; a run whose engine did not start shows "no start")."""
    def change(v, b):
        return None if v is None or b is None or not b else 100.0 * (v / b - 1.0)

    def cell(x):
        return "—" if x is None else f"{x:+.0f} %"

    lines = [f"Each case against the baseline ({base}): the study's change and the twin's.", "",
             "| case | j_max: study | j_max: twin | t_start: study | t_start: twin |", "|---|---|---|---|---|"]
    tb, gb = targets[base], got[base]
    for name, tgt in targets.items():
        if name == base or not ("j_max" in tgt or "t_start" in tgt):   # B-I: orderings only
            continue
        row = [name]
        started = got[name].get("status", "ok") == "ok"
        for metric in ("j_max", "t_start"):
            study = change(tgt.get(metric), tb.get(metric))
            twin = change(got[name].get(metric), gb.get(metric)) if metric in tgt else None
            row += [cell(study), cell(twin) if started or metric not in tgt else "no start"]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def runs(common: dict, workers: int | None = None) -> tuple[dict, dict]:
    """(targets, {target: metrics}) with ``common`` applied to every target's run (the ordering-only
    targets B-I included: hevtwin validate checks the orderings on the same runs)."""
    from twin import api
    api.load_scenario(BASE_SCENARIO, common)          # a bad key or value: one clear error, no runs
    targets = spec()["targets"]
    jobs = [(name, {**common, **t.get("overrides", {})}) for name, t in targets.items()]
    with ProcessPoolExecutor(workers) as ex:
        got = dict(ex.map(_evaluate, jobs))
    failed = {n: g["error"] for n, g in got.items() if "error" in g}
    if failed:
        name, err = next(iter(failed.items()))
        raise ScenarioError(f"{len(failed)} run(s) failed, first {name}: {err}")
    return targets, got


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m twin.workflows.calibrate.structure")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override for every run (repeatable)")
    ap.add_argument("--workers", type=int, default=None)
    a = ap.parse_args(argv)
    try:
        common = dict(parse_override(s) for s in a.set)
        targets, got = runs(common, a.workers)
    except (ScenarioError, ValueError) as exc:
        print(f"structure: {exc}", file=sys.stderr)
        return 2
    print(against_baseline(targets, got))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
