"""``hevtwin validate [--out DIR] [--quick] [--update-reference]``."""
from __future__ import annotations

import sys
from pathlib import Path

from twin.workflows.options import add_force_argument


def cmd_validate(args) -> int:
    from twin.workflows.validate.validate import table, validate
    out = Path(args.out) if args.out else Path("results") / "validation"
    checks, edges = validate(out, quick=args.quick, update_reference=args.update_reference,
                             log=lambda s: print(s, file=sys.stderr), force=args.force)
    print(table(checks))
    for e in edges:
        if e.flagged:
            print(f"flag: {e.case} is {100 * e.distance:.1f} % from a no-start edge ({e.key} = {e.edge:.4g} "
                  f"against its {e.value:.4g})")
    failed = sum(not c.passed for c in checks)
    print(f"{len(checks) - failed} passed, {failed} failed  (details: {out}/validation.md)")
    return 1 if failed else 0


def add_subcommand(sub) -> None:
    v = sub.add_parser("validate", help="verification, calibration targets and regression; exit 1 on failure")
    v.add_argument("--out", metavar="DIR", help="output folder (default results/validation)")
    add_force_argument(v)
    v.add_argument("--quick", action="store_true", help="regression on the baseline only (not the study set)")
    v.add_argument("--update-reference", action="store_true",
                   help="write the regression reference from this run instead of comparing")
    v.set_defaults(func=cmd_validate)
