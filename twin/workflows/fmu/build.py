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

hold_module_dict(globals())     # pythonfmu 0.7 releases this dict once per instantiation (native.py)


class HevTwin(HevTwinSlave):
    """The slave pythonfmu instantiates (the model identifier is this class's name)."""
'''
#: the FMI 3.0 script (pythonfmu3)
SCRIPT3 = '''"""hevtwin FMU (FMI 3.0 co-simulation): needs Python with hevtwin installed."""
from pythonfmu3 import Fmi3Slave

from twin.workflows.fmu.slave3 import HevTwinSlave3


class HevTwin(HevTwinSlave3, Fmi3Slave):
    """The slave pythonfmu3 instantiates (the model identifier is this class's name; pythonfmu3's
    builder finds it by its Fmi3Slave base)."""
'''
MODULE = "hevtwin_fmu_slave"
MODULE3 = "hevtwin_fmu3_slave"    # its own name: an importer holding both FMUs imports both scripts


def build_fmu(sc: Scenario, out: str | Path = "hevtwin.fmu", fmi: int = 2) -> Path:
    """Write the FMU (FMI 2.0 or 3.0 co-simulation) for scenario ``sc`` to ``out``; returns its path."""
    if fmi == 3:
        from pythonfmu3 import FmuBuilder
        state = dict(canGetAndSetFMUState=True, canSerializeFMUState=True)
    else:
        from pythonfmu import FmuBuilder
        state = dict(canGetAndSetFMUstate=True, canSerializeFMUstate=True)
    from .slave import SCENARIO_RESOURCE
    from twin.outdir import check_output_file, staged
    out = check_output_file(out, ".fmu")           # never over a file hevtwin did not build
    with tempfile.TemporaryDirectory(prefix="hevtwin_fmu_") as tmp:
        src = Path(tmp) / "src"
        src.mkdir()
        module = MODULE3 if fmi == 3 else MODULE
        script = src / f"{module}.py"
        script.write_text(SCRIPT3 if fmi == 3 else SCRIPT)
        res = Path(tmp) / SCENARIO_RESOURCE
        res.write_text(sc.to_toml())
        try:
            built = FmuBuilder.build_FMU(script, dest=Path(tmp) / out.name, project_files=[res], **state)
            with staged(out) as part:                   # beside its name, then renamed over it
                shutil.copyfile(built, part)
        finally:          # the builder imports the script from its folder: leave no trace of it
            sys.modules.pop(module, None)
            while str(src) in sys.path:
                sys.path.remove(str(src))
    return out
