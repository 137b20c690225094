"""Checkpoints of a step-wise run: what determines a :class:`twin.simulate.Simulation`'s future, and
putting it back.

A run is deterministic: the same scenario, the same inputs at the same solver steps, give the same
run bit for bit, whatever the sizes of the ``advance_to`` calls (tests/equivalence). So a
checkpoint is the scenario (resolved, with its hash), the run's flags, the inputs the caller gave
(``set_ring_demand``, ``request_engine_start``, ``set_battery_limits``, ``start_solver``) with the
solver step each came at, and the step reached. :func:`restore` rebuilds the run and replays it to
that step, so everything inside it (Exudyn's coordinates and the generalized-alpha solver's
algorithmic accelerations, which Exudyn does not let a caller set; the ECU, bus, battery, engine
gas states, filters, the log and the sensors) is back exactly. The cost is building the run anew
and replaying it: 61–85 ms for a crank-angle engine run restored at 0.5 s on this machine.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass

from .errors import ScenarioError

INPUTS = ("set_ring_demand", "request_engine_start", "set_battery_limits", "start_solver")
FORMAT = "hevtwin-checkpoint-1"


@dataclass(frozen=True)
class Checkpoint:
    scenario: dict               # the resolved scenario tree
    scenario_hash: str
    auto_start: bool
    stop_after_ignition: bool
    full_record: bool
    steps: int                   # solver steps solved at the checkpoint
    inputs: tuple                # ((step, input name, arguments), ...) in the order given

    @property
    def time_s(self) -> float:
        """The simulated time reached [s]."""
        return self.steps * float(self.scenario["solver"]["step_s"])

    def to_bytes(self) -> bytes:
        """The checkpoint as bytes (JSON), for an FMU's serialised state or a file."""
        return json.dumps({"format": FORMAT, **asdict(self)}, sort_keys=True).encode()

    @classmethod
    def from_bytes(cls, data: bytes) -> "Checkpoint":
        try:
            d = json.loads(bytes(data).decode())
        except (UnicodeDecodeError, json.JSONDecodeError, TypeError) as exc:
            raise ScenarioError(f"checkpoint: not a hevtwin checkpoint ({exc})") from None
        if not isinstance(d, dict) or d.pop("format", None) != FORMAT:
            raise ScenarioError(f"checkpoint: not a hevtwin checkpoint (format {FORMAT!r} expected)")
        d["inputs"] = tuple((int(s), str(n), tuple(a)) for s, n, a in d["inputs"])
        return cls(**d)


def take(sim) -> Checkpoint:
    """The checkpoint of an initialised, unfinished Simulation at its present step."""
    if not sim.initialized or sim.finished:
        raise RuntimeError("checkpoint needs an initialized, unfinished Simulation")
    return Checkpoint(sim.sc.to_tree(), sim.sc.hash(), sim.auto_start, sim.stop_after_ignition, sim.full_record,
                      sim._steps_done, tuple(sim.inputs))


def restore(sim, cp: Checkpoint) -> None:
    """Put ``sim`` (any Simulation of the same scenario and flags: this one, or a fresh one) in the
    state of ``cp``: rebuilt from scratch, the inputs replayed at their steps, advanced to cp.steps."""
    if not isinstance(cp, Checkpoint):
        raise ScenarioError(f"restore: expected a Checkpoint, got {type(cp).__name__}")
    if cp.scenario_hash != sim.sc.hash():
        raise ScenarioError("restore: the checkpoint is of another scenario "
                            f"(hash {cp.scenario_hash[:12]}, this run's {sim.sc.hash()[:12]})")
    flags = ("auto_start", "stop_after_ignition", "full_record")
    for f in flags:
        if getattr(cp, f) != getattr(sim, f):
            raise ScenarioError(f"restore: the checkpoint's run has {f} = {getattr(cp, f)}, this one {getattr(sim, f)}")
    if sim.initialized and not sim.finished:
        sim.close()
    sim.initialized = sim.finished = False
    sim.initialize()
    h = sim.h
    for step, name, args in cp.inputs:
        if name not in INPUTS:
            raise ScenarioError(f"restore: unknown input {name!r} in the checkpoint")
        sim.advance_to(step * h)
        getattr(sim, name)(*args)
    sim.advance_to(cp.steps * h)
