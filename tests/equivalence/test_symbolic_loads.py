"""The mean engine's torque as a symbolic (C++) speed force (twin.symbolic_loads.add_speed_torque, MeanEngineTorque):
the recorded expressions equal the Python model (and the road load's formula, which could be
wired the same way), the sign is the torque on the rotor, and the
implicit torque (evaluated at the Newton iterate) is closer to the exact solution than the torque
held over the step from its start."""
import math

import exudyn as exu
import numpy as np
import pytest
from exudyn.itemInterface import MarkerNodeCoordinate, Node1D, NodePointGround, ObjectRotationalMass1D

from bodies import datafile, vehicle
from bodies.engine_mean import MeanEngine, fired_torque_Nm
from twin import api
from twin.symbolic_loads import MeanEngineTorque, StepConstant, add_speed_torque
from twin.simulate import Simulation

ENG = datafile.load("engine")
J_CRANK = 0.15          # kg·m², a crank with flywheel (the rig only)


def _rig(w0=0.0, J=J_CRANK):
    sc = exu.SystemContainer()
    mbs = sc.AddSystem()
    n = mbs.AddNode(Node1D(referenceCoordinates=[0.0], initialCoordinates=[0.0], initialVelocities=[w0]))
    mbs.AddObject(ObjectRotationalMass1D(inertia=J, nodeNumber=n))
    m = mbs.AddMarker(MarkerNodeCoordinate(nodeNumber=n, coordinate=0))
    g = mbs.AddNode(NodePointGround(referenceCoordinates=[0, 0, 0]))
    mg = mbs.AddMarker(MarkerNodeCoordinate(nodeNumber=g, coordinate=0))
    return sc, mbs, n, mg, m


def _mean_item(engine, mbs, mg, m):
    return MeanEngineTorque(mbs, mg, m, engine, f"test{id(engine)}_")


def _evaluate(item, mbs, t, w):
    """The item's torque on the rotor at (t, w): -f (Exudyn applies -f on the second marker)."""
    sym = item.sym if isinstance(item, MeanEngineTorque) else item
    return -sym.Evaluate(mbs, t, 0, 0.0, w, 0.0, 0.0, 0.0)


SPEEDS = [-300.0, -20.0, -1.0, 0.0, 1e-3, 0.7, 5.0, 60.0, 150.0, 420.0]


@pytest.mark.parametrize("coolant,manifold", [(25.0, 101.0), (85.0, 60.0), (-10.0, 80.0)])
def test_symbolic_mean_torque_is_torque_at(coolant, manifold):
    e = MeanEngine(ENG, coolant_temp_C=coolant, manifold_pressure_kPa=manifold)
    sc, mbs, *_, mg, m = _rig()
    sym = _mean_item(e, mbs, mg, m)
    ref = MeanEngine(ENG, coolant_temp_C=coolant, manifold_pressure_kPa=manifold)
    for t in (0.0, 0.1, 0.35):                   # unfired: the motoring map
        for w in SPEEDS:
            assert _evaluate(sym, mbs, t, w) == pytest.approx(ref.torque_at(t, w), rel=1e-14, abs=1e-12)
            assert e.torque_value(t, w) == pytest.approx(ref.torque_at(t, w), rel=1e-14, abs=1e-12)
    e.fire(60.0, 0.2)                            # fired at 0.2 s: blended to the demand by the lag
    ref._t = 0.2
    ref.fire(60.0)
    for t in (0.1, 0.2, 0.2001, 0.25, 0.3, 0.6, 2.0):
        for w in SPEEDS:
            assert _evaluate(sym, mbs, t, w) == pytest.approx(ref.torque_at(t, w), rel=1e-14, abs=1e-12)
    e.set_demand(-15.0)
    ref.set_demand(-15.0)
    assert _evaluate(sym, mbs, 0.27, 90.0) == pytest.approx(ref.torque_at(0.27, 90.0), rel=1e-14)
    assert e.torque_params()["t_fire_s"] == 0.2 and sym.fired
    e.reset()                                    # unfired again: the map's expression again
    assert not sym.fired
    assert _evaluate(sym, mbs, 0.3, 90.0) == pytest.approx(e._motoring(90.0), rel=1e-14)
    sc.Reset()


def test_torque_value_is_torque_at():
    """torque_value (the expressions recorded for the solver) = torque_at (the per-step reference):
    the unfired map bit for bit, the fired blend to round-off (one exp instead of two)."""
    e = MeanEngine(ENG, coolant_temp_C=25.0, manifold_pressure_kPa=101.0)
    for w in SPEEDS:
        assert e.torque_value(0.4, w) == e.torque_at(0.4, w)
    e._t = 0.3
    e.fire(40.0)
    for t in (0.2, 0.3, 0.31, 0.5):
        for w in SPEEDS:
            assert e.torque_value(t, w) == pytest.approx(e.torque_at(t, w), rel=1e-14, abs=1e-12)
            assert fired_torque_Nm(t, w, e._coef, e._band, e.tau_s, 0.3, 40.0) == e.torque_value(t, w)


def test_symbolic_road_load_is_road_load():
    veh, i0 = datafile.load("vehicle"), 3.3
    for grade in (0.0, math.radians(8.0), math.radians(-5.0)):
        road = vehicle.RoadLoad(veh, i0, grade)
        sc, mbs, *_, mg, m = _rig()
        k_v, aero, roll, gr, band = road.params()
        _, sym = add_speed_torque(mbs, mg, m, lambda t, w: vehicle.road_torque_Nm(
            w, k_v, aero, roll, gr, band, exu.symbolic.tanh))
        for w in SPEEDS:
            assert _evaluate(sym, mbs, 0.5, w) == pytest.approx(road(w), rel=1e-14, abs=1e-12)
        sc.Reset()


def _solve(mbs, h, t_end, pre_step=None):
    mbs.Assemble()
    if pre_step is not None:
        mbs.SetPreStepUserFunction(pre_step)
    ss = exu.SimulationSettings()
    ss.timeIntegration.numberOfSteps = int(round(t_end / h))
    ss.timeIntegration.endTime = t_end
    ss.timeIntegration.verboseMode = 0
    ss.timeIntegration.generalizedAlpha.spectralRadius = 0.8
    ss.timeIntegration.generalizedAlpha.computeInitialAccelerations = True
    ss.solutionSettings.writeSolutionToFile = False
    ss.displayStatistics = False
    exu.SolveDynamic(mbs, ss, exu.DynamicSolverType.GeneralizedAlpha)


def _exact(engine, w0, t_end, n=20000):
    """J·dw/dt = T(t, w) by RK4 at t_end/n."""
    w, t, dt = w0, 0.0, t_end / n
    f = engine.torque_value
    for _ in range(n):
        k1 = f(t, w)
        k2 = f(t + dt / 2, w + dt / 2 * k1 / J_CRANK)
        k3 = f(t + dt / 2, w + dt / 2 * k2 / J_CRANK)
        k4 = f(t + dt, w + dt * k3 / J_CRANK)
        w += dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4) / J_CRANK
        t += dt
    return w


def _crank_run(engine, w0, h, t_end, implicit):
    sc, mbs, n, mg, m = _rig(w0)
    if implicit:
        sym = _mean_item(engine, mbs, mg, m)
        _solve(mbs, h, t_end)
    else:                   # the previous coupling: torque at the step's end from the speed at its start
        from exudyn.itemInterface import LoadCoordinate
        const = StepConstant("test_crank_T", 0.0)
        ld = mbs.AddLoad(LoadCoordinate(markerNumber=m, load=0.0))
        sym = const.attach(mbs, ld)

        def pre(mbs_, t):
            exu.symbolic.variables.Set(const.name, engine.torque_at(t, mbs_.GetNodeOutput(
                n, exu.OutputVariableType.Coordinates_t)))
            return True
        _solve(mbs, h, t_end, pre)
    w = mbs.GetNodeOutput(n, exu.OutputVariableType.Coordinates_t)
    mbs.SetPreStepUserFunction(0)
    sc.Reset()
    return w


def test_crank_alone_decelerates_under_the_motoring_torque():
    """Sign convention: the unfired crank spun to 150 rad/s slows down, at the exact rate."""
    e = MeanEngine(ENG, coolant_temp_C=25.0, manifold_pressure_kPa=101.0)
    w = _crank_run(e, 150.0, 1e-3, 0.3, implicit=True)
    w_exact = _exact(e, 150.0, 0.3)
    assert w < 150.0 - 10.0 and w_exact < 150.0 - 10.0
    assert w == pytest.approx(w_exact, rel=1e-4)
    assert w == pytest.approx(_crank_run(e, 150.0, 1e-3, 0.3, implicit=False), rel=2e-3)


@pytest.mark.parametrize("h", [1e-3, 4e-3])
def test_implicit_torque_is_closer_to_the_exact_solution(h):
    """Fired at t = 0 from 80 rad/s (torque rising through the lag from the motoring map to the
    demand): the torque at the Newton iterate beats the torque held from the step's start."""
    def fired():
        e = MeanEngine(ENG, coolant_temp_C=85.0, manifold_pressure_kPa=101.0)
        e.fire(60.0, 0.0)
        return e
    w_exact = _exact(fired(), 80.0, 0.2)
    err_imp = abs(_crank_run(fired(), 80.0, h, 0.2, implicit=True) - w_exact)
    err_exp = abs(_crank_run(fired(), 80.0, h, 0.2, implicit=False) - w_exact)
    assert err_imp < 0.2 * err_exp
    assert err_imp < 1e-4 * w_exact


def test_twin_mean_engine_torque_output_is_the_items_force():
    """In the twin the recorded T_engine (= -force of the engine item) is the mean engine's torque
    at the recorded time and crank speed; outputs() gives the same."""
    sc = api.load_scenario("scenarios/baseline.toml", {"engine.model": "mean", "simulation.end_time_s": 0.9,
                                                       "simulation.after_ignition_s": 0.05})
    sim = Simulation(sc)
    sim.initialize()
    sim.advance_to(0.82)
    y = sim.outputs()
    e, plant = sim.engine, sim.plant
    assert e.fired and plant.engine_mean_implicit
    assert y["T_engine_Nm"] == pytest.approx(e.torque_value(y["t_s"], y["w_engine_rad_s"]), rel=1e-14)
    raw = sim.finish()
    s = raw.series
    ref = np.array([e.torque_value(t, w) for t, w in zip(s["t"], s["w_engine"])])
    np.testing.assert_allclose(s["T_engine"], ref, rtol=1e-12, atol=1e-9)
    assert np.all(s["T_road"] < 0)          # the road load (held between ECU samples) brakes


def test_a_systems_variable_names_are_its_own_and_deterministic():
    """Each live system's variables have their own prefix, the lowest free one: a run alone in its
    process has the same names whatever ran before it."""
    from twin.symbolic_loads import Namespace
    a = Namespace()
    b = Namespace()
    assert a.prefix != b.prefix and a("x") == a.prefix + "x"
    n = a.number
    a.release()
    c = Namespace()
    assert c.number == n
    b.release()
    c.release()
