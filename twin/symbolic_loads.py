"""Exudyn symbolic (C++) load items whose few parameters Python sets: a torque linear in time over
a solver step, a constant held between updates, a torque of a coordinate's state or speed recorded
as a spring-damper force to ground, and the mean engine's torque as such a force (twin/plant.py
wires them)."""
from __future__ import annotations

import weakref

import exudyn as exu
from exudyn.itemInterface import CoordinateSpringDamper


class Namespace:
    """The prefix of one system's symbolic variables. Exudyn's variables are one table per process,
    so two systems alive at once need different names; each takes the lowest number no live system
    holds (a run alone in its process always has the same names, whatever ran before it) and gives
    it back in :meth:`release` (or when it is collected)."""

    _taken: set[int] = set()

    def __init__(self):
        n = 0
        while n in Namespace._taken:
            n += 1
        Namespace._taken.add(n)
        self.number = n
        self.prefix = f"s{n}_"
        self._finalizer = weakref.finalize(self, Namespace._taken.discard, n)

    def __call__(self, name: str) -> str:
        """The variable ``name`` of this system."""
        return self.prefix + name

    def release(self) -> None:
        self._finalizer()


class LinearInStep:
    """A torque linear in time over the present solver step, T0 + (T1 - T0)·(t - t0)/h, as an
    Exudyn symbolic load function whose four parameters the pre-step sets (:meth:`set`)."""

    def __init__(self, prefix: str, initial_Nm: float = 0.0):
        self.prefix = prefix
        #: the variables of the step's start time, its start and end torques (set every step);
        #: the step's length is set apart (:meth:`set_step`: it rarely changes)
        self.keys = (prefix + "t0", prefix + "T0", prefix + "T1")
        self.h = None
        self.set(0.0, 1.0, initial_Nm, initial_Nm)

    def set_step(self, h: float) -> None:
        """The step's length h [s]."""
        self.h = h
        exu.symbolic.variables.Set(self.prefix + "h", h)

    def set(self, t0: float, h: float, t_start_Nm: float, t_end_Nm: float) -> None:
        """The step [t0, t0 + h] and the torques at its ends [N·m]. (A pre-step on the hot path sets
        ``keys`` itself, and calls set_step when h changes: the same variables, no call.)"""
        if h != self.h:
            self.set_step(h)
        var_set, (k_t0, k_T0, k_T1) = exu.symbolic.variables.Set, self.keys
        var_set(k_t0, t0)
        var_set(k_T0, t_start_Nm)
        var_set(k_T1, t_end_Nm)

    def attach(self, mbs, load: int):
        from exudyn.advancedUtilities import CreateSymbolicUserFunction
        get, pre = exu.symbolic.variables.Get, self.prefix

        def uf(mbs_, t, load_):
            return get(pre + "T0") + (get(pre + "T1") - get(pre + "T0")) * (t - get(pre + "t0")) / get(pre + "h")

        sym = CreateSymbolicUserFunction(mbs, uf, "loadUserFunction", load)
        mbs.SetLoadParameter(load, "loadUserFunction", sym)
        return sym


class StepConstant:
    """A torque constant over the present solver step, as an Exudyn symbolic load function of
    one variable (``name``) that the pre-step sets (cheaper than SetLoadParameter's keyword dispatch)."""

    def __init__(self, name: str, initial_Nm: float = 0.0):
        self.name = name
        exu.symbolic.variables.Set(self.name, initial_Nm)

    def attach(self, mbs, load: int):
        from exudyn.advancedUtilities import CreateSymbolicUserFunction
        get, name = exu.symbolic.variables.Get, self.name

        def uf(mbs_, t, load_):
            return get(name)

        sym = CreateSymbolicUserFunction(mbs, uf, "loadUserFunction", load)
        mbs.SetLoadParameter(load, "loadUserFunction", sym)
        return sym


def add_state_torque(mbs, m_ground: int, m_node: int, torque):
    """A torque T(t, q, w) on a rotor (q its angle, w its speed) as a CoordinateSpringDamper
    (ground, rotor) whose symbolic spring force is f = -T(t, deltaL, deltaL_t) (Exudyn: -f acts
    on the second marker; deltaL, deltaL_t = the rotor's angle and speed): :func:`set_state_torque`.
    Returns (object, symbolic function: keep it)."""
    obj = mbs.AddObject(CoordinateSpringDamper(markerNumbers=[m_ground, m_node], stiffness=0.0, damping=0.0))
    return obj, set_state_torque(mbs, obj, torque)


def set_state_torque(mbs, obj: int, torque):
    """Install T(t, q, w) on the item of :func:`add_state_torque`: ``torque(t, q, w)`` is recorded
    once with symbolic arguments (use exudyn.symbolic's functions in it), then the solver evaluates
    it in C++ at every Newton iterate (implicit, no Python per step). Returns the symbolic function."""
    from exudyn.advancedUtilities import CreateSymbolicUserFunction

    def uf(mbs_, t, itemNumber, deltaL, deltaL_t, stiffness, damping, offset):
        return -torque(t, deltaL, deltaL_t)

    sym = CreateSymbolicUserFunction(mbs, uf, "springForceUserFunction", obj)
    mbs.SetObjectParameter(obj, "springForceUserFunction", sym)
    return sym


def add_speed_torque(mbs, m_ground: int, m_node: int, torque):
    """:func:`add_state_torque` for a torque T(t, w) of the rotor's speed alone."""
    return add_state_torque(mbs, m_ground, m_node, lambda t, q, w: torque(t, w))


def set_speed_torque(mbs, obj: int, torque):
    """:func:`set_state_torque` for a torque T(t, w) of the rotor's speed alone."""
    return set_state_torque(mbs, obj, lambda t, q, w: torque(t, w))


def mean_engine_torque(engine, prefix: str):
    """The mean engine's T(t, w) for :func:`add_speed_torque`, for its present fired state:
    bodies.engine_mean's map (unfired) or fired torque with exudyn.symbolic's functions, its
    firing time and demand the symbolic variables named in the returned keys (set by
    :func:`publish_mean_engine`). Returns (keys, torque)."""
    from bodies.engine_mean import fired_torque_Nm, motoring_torque_Nm
    keys = (prefix + "tf", prefix + "Td")
    par = engine.torque_params()
    coef, band, tau = par["coef"], par["band_rad_s"], par["tau_s"]
    esym = exu.symbolic
    ops, get = (esym.abs, esym.tanh, esym.exp, esym.max), esym.variables.Get
    publish_mean_engine(engine, keys)      # the variables must exist when the function is recorded
    if par["fired"]:
        def torque(t, w):
            return fired_torque_Nm(t, w, coef, band, tau, get(keys[0]), get(keys[1]), ops)
    else:
        def torque(t, w):
            return motoring_torque_Nm(w, coef, band, ops)
    return keys, torque


def publish_mean_engine(engine, keys) -> None:
    """The mean engine's firing time and demand into the symbolic variables ``keys``."""
    par, var_set = engine.torque_params(), exu.symbolic.variables.Set
    var_set(keys[0], par["t_fire_s"])
    var_set(keys[1], par["demand_Nm"])


class MeanEngineTorque:
    """The mean engine's torque T(t, w) on the crank as a speed force item (:func:`add_speed_torque`).
    Until firing its expression is the motoring map alone; when the engine's fired state changes
    (``MeanEngine.on_change``) the fired expression (map blended to the demand) is recorded in its
    place; firing time and demand are symbolic variables, set only when they change."""

    def __init__(self, mbs, m_ground: int, m_node: int, engine, prefix: str):
        self.mbs, self.engine, self.prefix = mbs, engine, prefix
        self.keys, torque = mean_engine_torque(engine, prefix)
        self.fired = engine.fired
        self.obj, self.sym = add_speed_torque(mbs, m_ground, m_node, torque)
        self._old = []                  # replaced functions: kept alive with the system
        engine.on_change = self.publish

    def publish(self) -> None:
        engine = self.engine
        if engine.fired != self.fired:
            self.fired = engine.fired
            self.keys, torque = mean_engine_torque(engine, self.prefix)
            self._old.append(self.sym)
            self.sym = set_speed_torque(self.mbs, self.obj, torque)
        else:
            publish_mean_engine(engine, self.keys)

    def detach(self) -> None:
        if self.engine.on_change == self.publish:
            self.engine.on_change = None
        self._old = []
