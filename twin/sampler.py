"""One ECU sample of a running Simulation: read the measured speeds, run the DC bus, battery and ECU,
hand the new motor, road and brake commands to the plant, log the sample.

The sample itself is one call of :func:`twin.sample_kernel.sample` (compiled, or interpreted under
``HEVTWIN_PYTHON_ECU=1``: the same function) over the components' own vectors; :class:`Sampler`
keeps what is not numbers: the Exudyn calls, the engine's fire, the counts of the limits, the
progress, and the message of a sample the law refuses (a diverged speed, or the bus's or the ECU's
own, which their views give).
"""
from __future__ import annotations

import math
from functools import partial

import exudyn as exu
import numpy as np

from bodies import vehicle
from bodies.layout import INDEX
from controllers.ecu_kernel import map_tanh_input, primary_limit

from . import sample_kernel as law
from .recorder import ECU_KEYS, ELEC_KEYS

_VEL = exu.OutputVariableType.Coordinates_t


def make_sampler(sim) -> "Sampler":
    """The sampler of an initialised, assembled Simulation."""
    return Sampler(sim)


class Sampler:
    """The ECU sample of one Simulation (``sample(t) -> bool``: False stops the run; ``pull()`` /
    ``push()`` around each solver call keep the motors' lag objects and the last sample's values)."""

    def __init__(self, sim):
        self.sim = sim
        plant, ecu, bus = sim.plant, sim.ecu, sim.bus
        road = plant.road_torque
        if type(road) is not vehicle.RoadLoad:
            raise TypeError(f"the ECU sample needs a bodies.vehicle.RoadLoad, got {type(road).__name__}")
        mbs = plant.mbs
        head = law.PARAMS.size
        self.P = law.PARAMS.pack({
            "node": [mbs.GetNodeODE2Index(plant.nodes[INDEX[name]]) for name in law.MEASURED],
            "speed_bound_rad_s": list(law.MEASURED.values()),
            "i0": sim.p.i0, "road_on": float(road.active), "road_k_v": road.k_v, "road_aero": road.aero,
            "road_roll": road.roll, "road_grade": road.grade, "road_band": road.band,
            "tau_mg1_s": plant.mg1.tau, "tau_mg2_s": plant.mg2.tau, "sample_time_s": sim.ts,
            "after_ignition_s": sim.after if sim.stop_after_ignition else math.inf,
            "bus_params_at": head, "ecu_params_at": head + len(bus.P)}, np.concatenate([bus.P, ecu.P]))
        self.lag = law.LAG.zeros()
        self._lag = law.LAG.view(self.lag)
        self._law = law.sample
        self._vectors = (self.lag, bus.S, ecu.S)
        self._need_tanh = not ecu.cfg.compensation
        self._map = (ecu.map_signed, ecu.map_band)
        self._i_engine = int(self.P[law.SP.node + law.MI.engine])
        self._get_velocities = mbs.systemData.GetODE2Coordinates_t
        self._brake_force = partial(mbs.GetObjectOutput, plant.b1, exu.OutputVariableType.Force)
        self._var_set = exu.symbolic.variables.Set
        self._road_name = plant.road_const.name
        self._lag_names = tuple(mg.prefix + k for mg in (plant.mg1, plant.mg2) for k in ("cmd", "Tk", "tk"))
        self._b1_pressure = plant.b1_pressure

    def pull(self) -> None:
        """The lag states from the motors' lag objects (at the start of a solver call)."""
        lag, plant = self._lag, self.sim.plant
        for mg, k in ((plant.mg1, "mg1"), (plant.mg2, "mg2")):
            for attr in ("cmd", "t_k_val", "t_k"):
                setattr(lag, f"{attr}_{k}", getattr(mg, attr))

    def push(self) -> None:
        """The motors' lag objects from the lag states, and the last sample's bus/ECU values."""
        sim = self.sim
        lag = self._lag
        for mg, k in ((sim.plant.mg1, "mg1"), (sim.plant.mg2, "mg2")):
            for attr in ("cmd", "t_k_val", "t_k"):
                setattr(mg, attr, getattr(lag, f"{attr}_{k}"))
        if sim.log.n:
            last = sim.log.last()
            sim.elec = {k: last[k] for k in ELEC_KEYS}
            sim.ecu_out = {k: last[k] for k in ECU_KEYS}
            sim.ecu_out.update(stage=int(last["stage"]), fire=sim.ecu.fired, limited_by=sim.ecu.limited_by)

    def sample(self, t: float) -> bool:
        sim, log = self.sim, self.sim.log
        row = log.n
        v = self._get_velocities()
        if row >= len(log.rows):
            log.grow()
        th = map_tanh_input(v[self._i_engine], *self._map) if self._need_tanh else 0.0
        code, detail, road, c1, c2, brake, fire, why, done, a1, a2 = self._law(
            t, v, self._b1_pressure.value, -self._brake_force(), th, self.P, *self._vectors, log.rows, row)
        state = sim.state
        if code:
            state["stop"] = self._refused(t, v, code, int(detail), a1, a2)
            return False
        state["next"] += sim.ts
        log.n = row + 1
        var_set, (n1, n2, n3, n4, n5, n6) = self._var_set, self._lag_names
        var_set(self._road_name, road)      # aero + rolling: changes < 0.1 % per ms, refreshed at 1 kHz
        var_set(n1, c1)
        var_set(n2, a1)
        var_set(n3, t)
        var_set(n4, c2)
        var_set(n5, a2)
        var_set(n6, t)
        self._b1_pressure.cmd = brake
        if fire and not sim.engine.fired:
            sim.fire_engine(t)
        if why:
            name = primary_limit(why)
            sim.limited[name] = sim.limited.get(name, 0) + 1
        sim.report_progress(t)
        if done:
            state["stop"] = "done"
            return False
        return True

    def _refused(self, t: float, v: np.ndarray, code: int, detail: int, a1: float, a2: float) -> str:
        """The stop message of a sample the law refused: the diverged speed, or the bus's message
        (its view, asked for the same sample), or the ECU's (raised, as any component refusing its
        inputs: the pre-step turns it into the run's message)."""
        sim = self.sim
        P = self.P
        w = {name: float(v[int(P[law.SP.node + k])]) for k, name in enumerate(law.MEASURED)}
        if code == law.DIVERGED:
            name = list(law.MEASURED)[detail]
            return law.divergence_message(t, name, w[name])
        try:
            elec = sim.bus.sample(sim.ts, a1, w["mg1"], a2, w["mg2"])
        except ValueError as exc:       # battery driven outside its physics (SOC, max power), a motor off its map
            return f"electrical system failed at t = {t:.4f} s: {exc}"
        sim.ecu.sample(t, w["engine"], w["mg1"], w["mg2"], w["vehicle"] / sim.p.i0, self._b1_pressure.value,
                       sim.bus.voltage_V, elec["P_bus_W"])      # raises the ECU's message
        raise RuntimeError(f"the ECU sample at t = {t:.4f} s was refused (code {code}, {detail}), "
                           "but its components' views take it")
