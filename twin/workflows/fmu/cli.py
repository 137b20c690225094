"""``hevtwin fmu SCENARIO [--out hevtwin.fmu] [--fmi 2|3] [--set key=value]...``."""
from __future__ import annotations

from twin.workflows.options import add_scenario_arguments

BUILDERS = {2: "pythonfmu", 3: "pythonfmu3"}


def cmd_fmu(args) -> int:
    import importlib

    from twin import api
    from twin.errors import HevtwinError
    from twin.scenario import parse_override
    for fmi in sorted({2, args.fmi}):          # the FMI 3.0 slave shares the FMI 2.0 one's core
        try:
            importlib.import_module(BUILDERS[fmi])
        except ImportError:
            raise HevtwinError(f"hevtwin fmu --fmi {args.fmi} needs {BUILDERS[fmi]}: pip install 'hevtwin[fmu]' "
                               f"(or pip install {BUILDERS[fmi]})") from None
    from .build import build_fmu
    overrides = dict(parse_override(s) for s in args.set or [])
    sc = api.load_scenario(args.scenario, overrides)
    path = build_fmu(sc, args.out, fmi=args.fmi)      # checks --out before it builds: one line, exit 2
    print(f"fmu           {path} (FMI {args.fmi}.0 co-simulation; the importer needs Python with hevtwin installed)")
    return 0


def add_subcommand(sub) -> None:
    r = sub.add_parser("fmu", help="build an FMI 2.0 (or 3.0) co-simulation FMU of one scenario (pythonfmu)")
    add_scenario_arguments(r, "scenario TOML file (resolved and embedded in the FMU)")
    r.add_argument("--out", default="hevtwin.fmu", metavar="FILE", help="FMU file (default hevtwin.fmu)")
    r.add_argument("--fmi", type=int, choices=(2, 3), default=2, help="FMI version (default 2; 3 needs pythonfmu3)")
    r.set_defaults(func=cmd_fmu)
