"""The one configuration point: the ``HEVTWIN_*`` environment variables, read once, here.

No other module reads them (docs/run.md, "Configuration"):

=========================== ====================================================================
``HEVTWIN_PYTHON_ECU``      the ECU's laws, the DC bus, the battery tables, the power limit and
                            the per-sample chain run interpreted (the reference), not compiled
``HEVTWIN_PYTHON_PMSM``     the PMSM operating point runs interpreted (and so everything that
                            calls it: the bus, the power limit, the ECU, the per-sample chain)
``HEVTWIN_PYTHON_METRICS``  the jerk filter runs interpreted
``HEVTWIN_PYTHON_CYLINDER`` the crank-angle engine's gas step runs interpreted (slow: ~10 us a step)
``HEVTWIN_DEBUG``           ``hevtwin`` shows the traceback of an internal error
=========================== ====================================================================

A variable is on when set to anything but empty or ``0``. They are read when this module is
first imported: a kernel is compiled or not for the life of the process (tests that need the
other path start a fresh interpreter). Without numba every kernel runs interpreted.
"""
from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass

#: the variables, by field of :class:`Config`
VARIABLES = {"python_ecu": "HEVTWIN_PYTHON_ECU", "python_pmsm": "HEVTWIN_PYTHON_PMSM",
             "python_metrics": "HEVTWIN_PYTHON_METRICS", "python_cylinder": "HEVTWIN_PYTHON_CYLINDER",
             "debug": "HEVTWIN_DEBUG"}


def _on(environ, name: str) -> bool:
    return environ.get(name, "") not in ("", "0")


@dataclass(frozen=True)
class Config:
    python_ecu: bool = False
    python_pmsm: bool = False
    python_metrics: bool = False
    python_cylinder: bool = False
    debug: bool = False
    numba: bool = True               # numba is installed (else every kernel runs interpreted)

    @classmethod
    def from_environ(cls, environ=os.environ) -> "Config":
        return cls(**{field: _on(environ, var) for field, var in VARIABLES.items()},
                   numba=importlib.util.find_spec("numba") is not None)

    def compiled(self, part: str) -> bool:
        """Whether the kernels of ``part`` (``"ecu"``, ``"pmsm"``, ``"metrics"``, ``"cylinder"``)
        are compiled: numba is there and the part's switch does not ask for the reference."""
        return self.numba and not getattr(self, f"python_{part}")


#: read once, at the first import
CONFIG = Config.from_environ()
