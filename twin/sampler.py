"""One ECU sample of a running Simulation: read the measured speeds, run the DC bus, battery and ECU,
hand the new motor, road and brake commands to the plant, log the sample.

Two implementations of one interface (``sample(t) -> bool``: False stops the run; ``pull()`` /
``push()`` around each solver call): :class:`ReferenceSampler` runs the Python component objects;
:class:`CompiledSampler` runs the same operations in one compiled call (twin/sample_kernel.py,
bit-identical) and falls back to the reference for a sample it cannot finish. :func:`make_sampler`
picks the compiled one where the kernels are compiled and know the run's components.
"""
from __future__ import annotations

import math
from functools import partial

import exudyn as exu

from bodies.layout import INDEX
from controllers.ecu_kernel import primary_limit

from .recorder import ECU_KEYS, ELEC_KEYS
from .sample_kernel import LOG_KEYS, MEASURED, SampleChain

_VEL = exu.OutputVariableType.Coordinates_t


def make_sampler(sim):
    """The sampler of an initialised, assembled Simulation."""
    chain = SampleChain.build(sim)
    return ReferenceSampler(sim) if chain is None else CompiledSampler(sim, chain)


class ReferenceSampler:
    """The ECU sample through the Python classes (the reference of the compiled chain)."""

    def __init__(self, sim):
        self.sim = sim
        plant = sim.plant
        self._get_node = plant.mbs.GetNodeOutput
        self._measured = tuple((name, plant.nodes[INDEX[name]]) for name in MEASURED)

    def pull(self) -> None:
        """Nothing to do: the objects hold the state."""

    def push(self) -> None:
        """Nothing to do: the objects hold the state."""

    def sample(self, t: float) -> bool:
        sim = self.sim
        state, plant, ts, engine = sim.state, sim.plant, sim.ts, sim.engine
        state["next"] += ts
        plant.update_road_load()     # aero + rolling: changes < 0.1 % per ms, refreshed at 1 kHz
        get_node = self._get_node
        w = {name: get_node(n, _VEL) for name, n in self._measured}
        for name, val in w.items():
            if not math.isfinite(val):
                state["stop"] = f"state went non-finite at t = {t:.4f} s ({name} speed = {val})"
                return False
        if abs(w["engine"]) > 1e4 or abs(w["mg1"]) > 2e3 or abs(w["mg2"]) > 2e3:
            state["stop"] = (f"run diverged at t = {t:.4f} s (engine {w['engine']:.3g}, "
                             f"MG1 {w['mg1']:.3g}, MG2 {w['mg2']:.3g} rad/s)")
            return False
        try:
            elec = sim.bus.sample(ts, plant.mg1.value(t), w["mg1"], plant.mg2.value(t), w["mg2"])
        except ValueError as exc:       # battery driven outside its physics (SOC, max power)
            state["stop"] = f"electrical system failed at t = {t:.4f} s: {exc}"
            return False
        chg_lim, dis_lim = sim.battery.power_limits_W()
        ecu = sim.ecu
        out = ecu.sample(t, w["engine"], w["mg1"], w["mg2"], w["vehicle"] / sim.p.i0,
                         plant.b1_pressure.value, sim.bus.voltage_V, elec["P_bus_W"])
        plant.mg1.command(t, out["t_mg1_cmd"])
        plant.mg2.command(t, out["t_mg2_cmd"])
        plant.b1_pressure.cmd = out["brake_cmd_Pa"]
        if out["fire"] and not engine.fired:
            sim.fire_engine(t)
        if out["limited_by"]:
            sim.limited[out["limited_by"]] = sim.limited.get(out["limited_by"], 0) + 1
        row = {k: out[k] for k in ECU_KEYS}
        row.update(elec, t=t, b1_pressure_Pa=plant.b1_pressure.value, t_brake=plant.brake_torque(),
                   limits_mask=out["limits_mask"],
                   P_charge_limit_W=-chg_lim, P_discharge_limit_W=dis_lim)
        sim.log.append([row[k] for k in LOG_KEYS])
        sim.elec, sim.ecu_out = elec, out
        sim.report_progress(t)
        t_fire = ecu.t_fire_s
        if t_fire is not None and sim.stop_after_ignition and t >= t_fire + sim.after:
            state["stop"] = "done"
            return False
        return True


class CompiledSampler:
    """The ECU sample through twin.sample_kernel: the same operations as ReferenceSampler
    (bit-identical), Python only for the Exudyn calls and bookkeeping."""

    def __init__(self, sim, chain: SampleChain):
        self.sim, self.chain = sim, chain
        self.reference = ReferenceSampler(sim)
        plant = sim.plant
        self._get_velocities = plant.mbs.systemData.GetODE2Coordinates_t
        self._brake_force = partial(plant.mbs.GetObjectOutput, plant.b1, exu.OutputVariableType.Force)
        self._var_set = exu.symbolic.variables.Set
        self._road_name = plant.road_const.name
        self._lag_names = tuple(mg.prefix + k for mg in (plant.mg1, plant.mg2) for k in ("cmd", "Tk", "tk"))
        self._b1_pressure = plant.b1_pressure

    def pull(self) -> None:
        """The chain's state from the objects (at the start of a solver call)."""
        self.chain.pull(self.sim)

    def push(self) -> None:
        """The objects from the chain's state, and the last sample's bus/ECU values."""
        sim = self.sim
        self.chain.push(sim)
        if sim.log.n:
            last = sim.log.last()
            sim.elec = {k: last[k] for k in ELEC_KEYS}
            sim.ecu_out = {k: last[k] for k in ECU_KEYS}
            sim.ecu_out.update(stage=int(last["stage"]), fire=sim.ecu.fired, limited_by=sim.ecu.limited_by)

    def sample(self, t: float) -> bool:
        sim, chain, log = self.sim, self.chain, self.sim.log
        row = log.n
        v = self._get_velocities()
        if row >= len(log.rows):
            log.grow()
        th = chain.tanh_input(v[chain.i_engine]) if chain.need_tanh else 0.0
        code, road, c1, c2, brake, fire, why, done, a1, a2 = chain.sample(
            t, v, self._b1_pressure.value, -self._brake_force(), th, chain.S, chain.P, log.rows, row)
        if code:                        # a component would raise, or a speed is off: the reference's way
            return self._fallback(t)
        state = sim.state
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

    def _fallback(self, t: float) -> bool:
        """A sample the compiled chain does not finish: the objects take its state, the reference
        runs the sample (and raises or stops as it does), the chain takes the state back."""
        self.push()
        try:
            return self.reference.sample(t)
        finally:
            self.chain.pull(self.sim)
