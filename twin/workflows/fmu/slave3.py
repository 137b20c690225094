"""The FMI 3.0 co-simulation slave (pythonfmu3): the same slave as slave.py (HevTwinCore: its
parameters, inputs, outputs, run and state), registered with FMI 3.0's variable kinds, its units
declared, and the independent variable FMI 3.0 asks for. Needs pythonfmu3 where the FMU is built
and where it runs (pip install 'hevtwin[fmu]')."""
from __future__ import annotations

from pythonfmu3 import (Boolean, DefaultExperiment, Float64, Fmi3Causality, Fmi3Slave, Fmi3Status,
                        Fmi3Variability, Int32, String, Unit)

from .slave import HevTwinCore


class Fmi3Types:
    """The FMI 3.0 variable kinds (pythonfmu3)."""
    IN, OUT, PARAM = Fmi3Causality.input, Fmi3Causality.output, Fmi3Causality.parameter
    DISCRETE, FIXED = Fmi3Variability.discrete, Fmi3Variability.fixed
    ERROR = Fmi3Status.error
    DefaultExperiment = DefaultExperiment

    @staticmethod
    def real(name, unit="", **kw):
        return Float64(name, unit=unit or None, **kw)

    boolean, integer, string = staticmethod(Boolean), staticmethod(Int32), staticmethod(String)


class HevTwinSlave3(HevTwinCore, Fmi3Slave):
    """hevtwin as an FMI 3.0 co-simulation slave (subclassed, empty, in the FMU's script)."""

    T = Fmi3Types

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous,
                                       getter=lambda: self.t_offset + (self.sim.time_s if self.sim is not None else 0.0)),
                               nested=False)
        units = sorted({v.unit for v in self.vars.values() if getattr(v, "unit", None)})
        self.register_units([Unit(u) for u in units])
