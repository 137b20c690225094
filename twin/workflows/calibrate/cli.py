"""``hevtwin calibrate [--workers N] [--starts N] [--maxfev N] [--dry-run]``."""
from __future__ import annotations

import sys


def cmd_calibrate(args) -> int:
    from twin.workflows.calibrate.calibration import CALIBRATION_FILE, calibrate
    out = calibrate(workers=args.workers, n_start=args.starts, maxfev=args.maxfev, write=not args.dry_run,
                    log=lambda s: print(s, file=sys.stderr))
    rec = out["record"]
    print(f"calibrated {len(out['values'])} parameters in {rec['evaluations']} evaluations "
          f"({rec['wall_s']:.0f} s); objective {rec['objective']:.4g}")
    for k, v in out["values"].items():
        print(f"  {k:<48} = {v:.6g}")
    for k, e in rec["relative_error"].items():
        print(f"  {k:<12} error {100 * e:+6.2f} %")
    if not args.dry_run:
        print(f"written to {CALIBRATION_FILE}")
    return 0


def add_subcommand(sub) -> None:
    c = sub.add_parser("calibrate", help="fit the uncertain parameters of scenarios/data/calibration.toml "
                                         "to the study's baseline numbers")
    c.add_argument("--workers", type=int, metavar="N", help="worker processes (default: cores)")
    c.add_argument("--starts", type=int, default=12, metavar="N", help="Latin-hypercube start points (12)")
    c.add_argument("--maxfev", type=int, default=60, metavar="N", help="Nelder-Mead evaluations (60)")
    c.add_argument("--dry-run", action="store_true", help="fit and print, but do not write the file")
    c.set_defaults(func=cmd_calibrate)
