"""Package the slave class and a resolved scenario into an FMU with pythonfmu's builder."""
from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

from twin.scenario import Scenario

#: the script pythonfmu packages: the class comes from the installed hevtwin, so the FMU holds
#: no model code (the importer's Python must have hevtwin)
SCRIPT = '''"""hevtwin FMU (FMI 2.0 co-simulation): needs Python with hevtwin installed."""
from twin.workflows.fmu.slave import HevTwinSlave, hold_module_dict

hold_module_dict(globals())


class HevTwin(HevTwinSlave):
    """The slave pythonfmu instantiates (the model identifier is this class's name)."""
'''
MODULE = "hevtwin_fmu_slave"


def build_fmu(sc: Scenario, out: str | Path = "hevtwin.fmu") -> Path:
    """Write the FMU for scenario ``sc`` to ``out``; returns its path."""
    from pythonfmu import FmuBuilder
    from .slave import SCENARIO_RESOURCE
    from twin.outdir import check_output_file, staged
    out = check_output_file(out, ".fmu")           # never over a file hevtwin did not build
    with tempfile.TemporaryDirectory(prefix="hevtwin_fmu_") as tmp:
        src = Path(tmp) / "src"
        src.mkdir()
        script = src / f"{MODULE}.py"
        script.write_text(SCRIPT)
        res = Path(tmp) / SCENARIO_RESOURCE
        res.write_text(sc.to_toml())
        try:
            built = FmuBuilder.build_FMU(script, dest=Path(tmp) / out.name, project_files=[res],
                                         canGetAndSetFMUstate=True, canSerializeFMUstate=True)
            with staged(out) as part:                   # beside its name, then renamed over it
                shutil.copyfile(built, part)
        finally:          # the builder imports the script from its folder: leave no trace of it
            sys.modules.pop(MODULE, None)
            while str(src) in sys.path:
                sys.path.remove(str(src))
    return out
