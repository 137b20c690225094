"""``hevtwin fmu SCENARIO [--out hevtwin.fmu] [--set key=value]...``."""
from __future__ import annotations

from twin.workflows.options import add_scenario_arguments


def cmd_fmu(args) -> int:
    from twin import api
    from twin.errors import HevtwinError
    from twin.scenario import parse_override
    try:
        import pythonfmu  # noqa: F401
    except ImportError:
        raise HevtwinError("hevtwin fmu needs pythonfmu: pip install 'hevtwin[fmu]' (or pip install pythonfmu)") from None
    from .build import build_fmu
    overrides = dict(parse_override(s) for s in args.set or [])
    sc = api.load_scenario(args.scenario, overrides)
    path = build_fmu(sc, args.out)               # checks --out before it builds: one line, exit 2
    print(f"fmu           {path} (FMI 2.0 co-simulation; the importer needs Python with hevtwin installed)")
    return 0


def add_subcommand(sub) -> None:
    r = sub.add_parser("fmu", help="build an FMI 2.0 co-simulation FMU of one scenario (pythonfmu)")
    add_scenario_arguments(r, "scenario TOML file (resolved and embedded in the FMU)")
    r.add_argument("--out", default="hevtwin.fmu", metavar="FILE", help="FMU file (default hevtwin.fmu)")
    r.set_defaults(func=cmd_fmu)
