"""The FMI 3.0 co-simulation slave (pythonfmu3): the same slave as slave.py (HevTwinCore: its
parameters, inputs, outputs, run and state), registered with FMI 3.0's variable kinds, its units
declared, and the independent variable FMI 3.0 asks for. Needs pythonfmu3 where the FMU is built
and where it runs (pip install 'hevtwin[fmu]')."""
from __future__ import annotations

import math

from pythonfmu3 import (Boolean, DefaultExperiment, Float64, Fmi3Causality, Fmi3Slave, Fmi3Status,
                        Fmi3Variability, Int32, String, Unit)
from pythonfmu3.fmi3slave import Fmi3StepResult

from .slave import HevTwinCore, guard_calls


class Fmi3Types:
    """The FMI 3.0 variable kinds and statuses (pythonfmu3)."""
    IN, OUT, PARAM = Fmi3Causality.input, Fmi3Causality.output, Fmi3Causality.parameter
    DISCRETE, FIXED = Fmi3Variability.discrete, Fmi3Variability.fixed
    OK, DISCARD, ERROR = Fmi3Status.ok, Fmi3Status.discard, Fmi3Status.error
    DefaultExperiment = DefaultExperiment
    #: the calls pythonfmu3's wrapper makes -> what each returns if it fails (native.guard)
    GETTERS = {"get_float64": math.nan, "get_int32": 0, "get_int64": 0, "get_boolean": False, "get_string": ""}
    SETTERS = ("set_float64", "set_int32", "set_int64", "set_uint64", "set_boolean", "set_string")

    @staticmethod
    def real(name, unit="", **kw):
        return Float64(name, unit=unit or None, **kw)

    boolean, integer, string = staticmethod(Boolean), staticmethod(Int32), staticmethod(String)

    @staticmethod
    def step_result(status):
        """do_step's answer: pythonfmu3 returns its status to the importer."""
        return Fmi3StepResult(status=status)


@guard_calls
class HevTwinSlave3(HevTwinCore, Fmi3Slave):
    """hevtwin as an FMI 3.0 co-simulation slave (subclassed, empty, in the FMU's script)."""

    T = Fmi3Types

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        now = lambda: self.t_offset + (self.sim.time_s if self.sim is not None else 0.0)   # noqa: E731
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous, getter=now), nested=False)
        units = sorted({v.unit for v in self.vars.values() if getattr(v, "unit", None)})
        self.register_units([Unit(u) for u in units])
