"""The FMU's answers to bad values and bad calls (docs/fmu.md#inputs-statuses-and-messages), FMI 2.0
and 3.0, through fmpy's low-level API with a logger: each is refused with a status and a log line
that names what was wrong, and the instance goes on (the next valid doStep works, outputs finite).
"""
import math

import pytest

pytest.importorskip("pythonfmu")
pytest.importorskip("pythonfmu3")
fmpy = pytest.importorskip("fmpy")

from fmpy import calloc, extract, free, read_model_description        # noqa: E402
from fmpy.fmi1 import FMICallException                                 # noqa: E402
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,  # noqa: E402
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy.fmi3 import FMU3Slave                                        # noqa: E402

from twin.errors import SimulationError                               # noqa: E402
from twin.workflows.cli import main                                   # noqa: E402

pytestmark = pytest.mark.fmu
OK, DISCARD, ERROR = 0, 2, 3
OUT = ("w_engine", "w_mg1", "w_mg2", "v_vehicle", "a_vehicle", "soc", "jerk")


@pytest.fixture(scope="module", params=[2, 3], ids=["FMI2", "FMI3"])
def fmu(request, tmp_path_factory):
    path = tmp_path_factory.mktemp("fmu") / f"hevtwin{request.param}.fmu"
    assert main(["fmu", "scenarios/baseline.toml", "--fmi", str(request.param), "--out", str(path),
                 "--set", 'engine.model="mean"', "--set", "simulation.end_time_s=0.3"]) == 0
    md = read_model_description(str(path))
    return md, extract(str(path))


class Instance:
    """One FMU instance with its log: (status, message) of every line."""

    def __init__(self, fmu, initialise=True):
        md, unzipped = fmu
        self.fmi3 = md.fmiVersion.startswith("3")
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.log = []
        cls = FMU3Slave if self.fmi3 else FMU2Slave
        self.s = cls(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier,
                     instanceName="status")
        if self.fmi3:
            self.s.instantiate(loggingOn=True, logMessage=lambda env, status, cat, msg: self.note(status, msg))
        else:
            cb = self.callbacks = fmi2CallbackFunctions()
            cb.logger = fmi2CallbackLoggerTYPE(lambda env, name, status, cat, msg: self.note(status, msg))
            cb.allocateMemory, cb.freeMemory = fmi2CallbackAllocateMemoryTYPE(calloc), fmi2CallbackFreeMemoryTYPE(free)
            self.s.instantiate(callbacks=cb, loggingOn=True)
        if initialise:
            self.initialise()

    def note(self, status, message: bytes):
        self.log.append((status, message.decode()))

    def initialise(self):
        if not self.fmi3:
            self.s.setupExperiment(startTime=0.0)
        self.s.enterInitializationMode()
        self.s.exitInitializationMode()

    def status(self, call, *args) -> int:
        try:
            getattr(self.s, call)(*args)
            return OK
        except FMICallException as exc:
            return exc.status

    def set_real(self, name, value) -> int:
        return self.status("setFloat64" if self.fmi3 else "setReal", [self.vr[name]], [value])

    def get_real(self, *names):
        return (self.s.getFloat64 if self.fmi3 else self.s.getReal)([self.vr[n] for n in names])

    def step(self, t, h) -> int:
        return self.status("doStep", t, h)

    def close(self):
        self.s.terminate()
        self.s.freeInstance()


def assert_goes_on(inst, t=0.0):
    """The instance is where it was: a valid step from t works and gives finite outputs."""
    assert inst.step(t, 1e-3) == OK, inst.log[-3:]
    assert all(map(math.isfinite, inst.get_real(*OUT)))


def refusal(inst, *words):
    """The one Error/Discard line that names all of ``words``."""
    lines = [(status, m) for status, m in inst.log if status in (DISCARD, ERROR) and all(w in m for w in words)]
    assert len(lines) == 1, inst.log
    return lines[0]


@pytest.mark.parametrize("name, value, shown, kept_range", [
    ("ring_demand", math.nan, "nan", "[-500, 500] N·m"),
    ("ring_demand", math.inf, "inf", "[-500, 500] N·m"),
    ("ring_demand", 1e9, "1e+09", "[-500, 500] N·m"),
    ("discharge_limit", math.nan, "nan", "[0, 500] kW"),
    ("charge_limit", math.nan, "nan", "[0, 500] kW"),
])
def test_a_bad_input_is_refused_and_the_old_value_kept(fmu, name, value, shown, kept_range):
    inst = Instance(fmu)
    old = inst.get_real(name)[0]
    # pythonfmu's wrapper returns OK from every set call: the refusal is the Error line
    assert inst.set_real(name, value) == OK
    status, _ = refusal(inst, f"{name} = {shown} refused", kept_range)
    assert status == ERROR
    assert inst.get_real(name) == [old]
    assert_goes_on(inst)
    inst.close()


@pytest.mark.parametrize("name, value, words, kept", [
    ("engine.coolant_temp_C", 500.0, ("engine.coolant_temp_C = 500 is out of range [-40, 130] °C", "keeps 25"), 25.0),
    ("engine.model", "diesel", ("engine.model: 'diesel' is not one of mean, cylinder", "keeps 'mean'"), "mean"),
])
def test_a_bad_parameter_is_refused(fmu, name, value, words, kept):
    inst = Instance(fmu, initialise=False)
    if isinstance(value, str):
        assert inst.status("setString", [inst.vr[name]], [value]) == OK
    else:
        assert inst.set_real(name, value) == OK
    status, _ = refusal(inst, *words, "refused")
    assert status == ERROR
    inst.initialise()                       # with the kept value
    got = inst.s.getString([inst.vr[name]]) if isinstance(value, str) else inst.get_real(name)
    assert [g.decode() if isinstance(g, bytes) else g for g in got] == [kept]      # fmpy: FMI 2.0 strings as bytes
    assert_goes_on(inst)
    inst.close()


def test_a_parameter_set_after_initialisation_is_refused(fmu):
    inst = Instance(fmu)
    assert inst.set_real("engine.coolant_temp_C", 85.0) == OK
    status, _ = refusal(inst, "engine.coolant_temp_C = 85 refused", "fixed after initialisation")
    assert status == ERROR
    assert inst.get_real("engine.coolant_temp_C") == [25.0]
    assert_goes_on(inst)
    inst.close()


@pytest.mark.parametrize("t, h, words, fmi2_status, fmi3_status", [
    (0.0, -1e-3, ("communication step -0.001 s is negative",), DISCARD, ERROR),
    (0.0, 0.0, ("communication step is zero",), DISCARD, ERROR),
    (0.0, 3.75e-4, ("communication step 0.000375 s is not a whole multiple of solver.step_s = 0.0005 s",),
     DISCARD, DISCARD),
    (0.5, 1e-3, ("doStep at t = 0.5 s, but the FMU is at t = 0 s",), DISCARD, ERROR),
    (0.0, 1.0, ("beyond the FMU's horizon", "simulation.end_time_s = 0.3 s"), DISCARD, DISCARD),
], ids=["negative", "zero", "off-grid", "wrong time", "beyond the horizon"])
def test_a_refused_step_leaves_the_instance_at_its_time(fmu, t, h, words, fmi2_status, fmi3_status):
    inst = Instance(fmu)
    # pythonfmu 0.7's wrapper reports every failed doStep as Discard; pythonfmu3 passes ours on,
    # and the log line carries it in both
    assert inst.step(t, h) == (fmi3_status if inst.fmi3 else fmi2_status)
    assert refusal(inst, *words)[0] == fmi3_status
    assert_goes_on(inst)                     # from t = 0: the refused step moved nothing
    inst.close()


def test_a_model_failure_fails_the_instance_until_a_rollback(fmu, monkeypatch):
    """A step in which the model fails (here a divergence forced at the second step) fails the
    instance with Error and a message; a setFMUstate before it continues."""
    from twin.simulate import Simulation
    inst = Instance(fmu)
    assert inst.step(0.0, 1e-3) == OK
    state = inst.s.getFMUstate() if not inst.fmi3 else inst.s.getFMUState()
    before = inst.get_real(*OUT)
    advance = Simulation.advance_to

    def diverge(sim, t_s):
        raise SimulationError(f"Newton did not converge at t = {sim.time_s:.4f} s")
    monkeypatch.setattr(Simulation, "advance_to", diverge)
    assert inst.step(1e-3, 1e-3) == (ERROR if inst.fmi3 else DISCARD)
    refusal(inst, "the model failed in the step from t = 0.001 s", "Newton did not converge")
    monkeypatch.setattr(Simulation, "advance_to", advance)
    assert inst.get_real(*OUT) == before                      # the last good outputs
    assert inst.step(1e-3, 1e-3) == (ERROR if inst.fmi3 else DISCARD)   # failed until a rollback
    assert "refused: the model failed" in inst.log[-1][1]
    (inst.s.setFMUState if inst.fmi3 else inst.s.setFMUstate)(state)
    assert_goes_on(inst, 1e-3)
    inst.close()
