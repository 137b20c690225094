"""The command line ``hevtwin`` (entry point of pyproject's [project.scripts]).

One subcommand per workflow, each added by its folder's ``add_subcommand(sub)``
(listed once in SUBCOMMANDS below): a new workflow is a new folder under
twin/workflows/ and one line here.

Errors a user can fix (bad scenario, diverged run) print one line and exit 2;
anything else prints one line naming the internal error and exits 3
(``HEVTWIN_DEBUG=1`` shows the traceback).
"""
from __future__ import annotations

import argparse
import os
import sys

from twin.errors import HevtwinError
from twin.workflows.calibrate import cli as calibrate_cli
from twin.workflows.compare import cli as compare_cli
from twin.workflows.optimize import cli as optimize_cli
from twin.workflows.fmu import cli as fmu_cli
from twin.workflows.modes import cli as modes_cli
from twin.workflows.run import cli as run_cli
from twin.workflows.sensitivity import cli as sensitivity_cli
from twin.workflows.study import cli as study_cli
from twin.workflows.tune import cli as tune_cli
from twin.workflows.validate import cli as validate_cli


#: one line per workflow: each module's add_subcommand(sub) adds its subcommand (in this order in --help)
SUBCOMMANDS = (
    run_cli.add_subcommand,          # hevtwin run:       twin/workflows/run/
    study_cli.add_subcommand,        # hevtwin study:     twin/workflows/study/
    calibrate_cli.add_subcommand,    # hevtwin calibrate: twin/workflows/calibrate/
    validate_cli.add_subcommand,     # hevtwin validate:  twin/workflows/validate/
    tune_cli.add_subcommand,         # hevtwin tune:      twin/workflows/tune/
    sensitivity_cli.add_subcommand,  # hevtwin sensitivity: twin/workflows/sensitivity/
    optimize_cli.add_subcommand,     # hevtwin optimize:  twin/workflows/optimize/
    fmu_cli.add_subcommand,          # hevtwin fmu:       twin/workflows/fmu/
    modes_cli.add_subcommand,        # hevtwin modes:     twin/workflows/modes/
    compare_cli.add_subcommand,      # hevtwin compare:   twin/workflows/compare/ (and calibrate --trace)
)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hevtwin", description="Engine-start digital twin of a power-split hybrid.")
    sub = ap.add_subparsers(dest="command", required=True)
    for add_subcommand in SUBCOMMANDS:
        add_subcommand(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        return args.func(args)
    except HevtwinError as exc:
        print(f"hevtwin: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hevtwin: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug, not bad input: still one line unless debugging
        from bodies.config import CONFIG        # HEVTWIN_DEBUG, read once there
        if CONFIG.debug:
            raise
        print(f"hevtwin: internal error: {type(exc).__name__}: {exc} (HEVTWIN_DEBUG=1 for the traceback)",
              file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
