"""The engine protocol: what the twin asks of an engine model, whichever it is.

Two models implement it: the crank-angle resolved cylinder engine (bodies/engine_cylinder.py)
and the mean-value engine (bodies/engine_mean.py). The plant, the simulation and the ECU use
only these members, so a third model is one more class with them (no probing with hasattr).
"""
from __future__ import annotations

from typing import Callable, Protocol, runtime_checkable


@runtime_checkable
class EngineModel(Protocol):
    #: True: the torque carries the cylinders' ripple and is stepped once per solver step with the
    #: crank (``float_stepper``, ``torque``); False: the torque is a function of time and crank
    #: speed that the solver evaluates itself (``torque_at``, ``torque_value``)
    RIPPLE: bool
    #: scenario keys this model does not use (recorded and named in a run's output)
    ignored_keys: tuple[str, ...]
    fired: bool

    def mean_motoring_torque_Nm(self, omega_rad_s): ...
    """Cycle-mean motoring torque at constant speed [N·m] (the ECU's engine map)."""

    def motoring_map_params(self) -> dict: ...
    """What mean_motoring_torque_Nm computes, as data for the ECU's compiled map
    (controllers.ecu_kernel.engine_map): ``kind`` "polynomial" or "table" and its numbers."""

    def build_maps(self) -> None: ...
    """Build what the model needs before the clock starts (maps); may do nothing."""

    def fire(self, torque_demand_Nm: float, t_s: float | None = None) -> None: ...
    """Ignite at the ECU sample t_s, asking for this net torque."""

    def diagnostics(self) -> dict | None: ...
    """In-cylinder state for the run's record (``peak_pressure_max_Pa``), or None."""


#: what a ripple engine adds: a per-step torque stepper (theta, omega, dt) -> torque
RippleStepper = Callable[[float, float, float], float]
