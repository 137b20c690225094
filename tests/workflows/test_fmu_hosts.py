"""The FMU in hosts other than this Python process, each of which must exit 0.

- Fresh Python processes that import only fmpy and numpy, never hevtwin (the FMU imports it):
  docs/fmu.md's examples verbatim, simulate_fmu for FMI 2.0 and 3.0, two FMUs one after another,
  two instances stepped alternately, 100 instantiations with refused values in between. 32
  processes, three at a time.
- A C host (tests/fmu_host/fmi2_host.c, compiled here with gcc): its outputs are fmpy's, to the bit.
- libcosimpy (libcosim, C++: it steps the FMU on a thread of its own), where installed: its
  outputs are fmpy's.
"""
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import textwrap
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pythonfmu")
pytest.importorskip("pythonfmu3")
fmpy = pytest.importorskip("fmpy")

from twin.workflows.cli import main                          # noqa: E402

pytestmark = pytest.mark.fmu
ROOT = Path(__file__).resolve().parents[2]
SHORT = ['--set', 'engine.model="mean"', "--set", "simulation.end_time_s=0.3"]
#: name -> (FMI version, overrides): a2/a3 the short FMUs, b2/b3 others like them, hevtwin.fmu the docs' one
FMUS = {"a2": (2, SHORT), "b2": (2, SHORT + ["--set", "engine.coolant_temp_C=85"]),
        "a3": (3, SHORT), "b3": (3, SHORT + ["--set", "engine.coolant_temp_C=85"]),
        "hevtwin": (2, ['--set', 'engine.model="mean"', "--set", "simulation.end_time_s=1.2"])}

SIMULATE = """
import sys
import numpy as np, fmpy
start = np.array([(0.0, False), (0.1, True)], dtype=[("time", float), ("engine_start_request", np.bool_)])
for path in sys.argv[1:]:                     # one FMU after another in this process
    r = fmpy.simulate_fmu(path, stop_time=0.3, output_interval=5e-4, input=start)
    assert np.isfinite(r["w_engine"]).all() and r["stage"].max() >= 2, path
print("ok")
"""
SLAVES = """
import math, sys
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
path = sys.argv[1]
md = read_model_description(path)
fmi3 = md.fmiVersion.startswith("3")
vr = {v.name: v.valueReference for v in md.modelVariables}
unzip = extract(path)
OUT = ["w_engine", "w_mg1", "w_mg2", "v_vehicle", "a_vehicle", "soc"]

def new(name):
    s = (FMU3Slave if fmi3 else FMU2Slave)(guid=md.guid, unzipDirectory=unzip, instanceName=name,
                                            modelIdentifier=md.coSimulation.modelIdentifier)
    s.instantiate()
    return s

def initialise(s):
    if not fmi3:
        s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()

def set_real(s, name, value):
    (s.setFloat64 if fmi3 else s.setReal)([vr[name]], [value])

def outputs(s):
    return (s.getFloat64 if fmi3 else s.getReal)([vr[n] for n in OUT])
"""
ALTERNATE = SLAVES + """
a, b = new("a"), new("b")
initialise(a); initialise(b)
t = 0.0
for k in range(300):                          # stepped in turn: the instances share nothing
    if k == 100:
        a.setBoolean([vr["engine_start_request"]], [True]); b.setBoolean([vr["engine_start_request"]], [True])
    a.doStep(t, 1e-3); b.doStep(t, 1e-3)
    t += 1e-3
    ya, yb = outputs(a), outputs(b)
    assert ya == yb and all(map(math.isfinite, ya)), (k, ya, yb)
for s in (a, b):
    s.terminate(); s.freeInstance()
print("ok")
"""
MANY = SLAVES + """
for k in range(100):
    s = new(f"i{k}")
    if k % 3 == 0:
        set_real(s, "engine.coolant_temp_C", 500.0)           # out of range: refused
    initialise(s)
    if k % 3 == 1:
        set_real(s, "engine.coolant_temp_C", 85.0)            # after initialisation: refused
        set_real(s, "ring_demand", float("nan"))              # refused
    t = 0.0
    for _ in range(4):
        s.doStep(t, 1e-3); t += 1e-3
    if k % 3 == 2:
        try:
            s.doStep(t, -1e-3)                                # refused, the instance stays at t
        except FMICallException:
            pass
    s.doStep(t, 1e-3)
    assert all(map(math.isfinite, outputs(s))), k
    s.terminate(); s.freeInstance()
print("ok")
"""


def docs_example(marker: str) -> str:
    """The code block of docs/fmu.md (fenced or indented) that contains ``marker``, as a script."""
    text = (ROOT / "docs" / "fmu.md").read_text()
    blocks = re.findall(r"^```python\n(.*?)^```", text, flags=re.M | re.S)
    blocks += [textwrap.dedent(b) for b in re.findall(r"(?:^(?: {4}.*)?\n)+", text, flags=re.M)]
    found = [b for b in blocks if marker in b]
    assert len(found) == 1, marker
    return found[0]


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fmus")
    paths = {}
    for name, (fmi, overrides) in FMUS.items():
        paths[name] = folder / f"{name}.fmu"
        assert main(["fmu", "scenarios/baseline.toml", "--fmi", str(fmi), "--out", str(paths[name])] + overrides) == 0
    return paths


def jobs(fmus) -> dict:
    """Case -> [(script, arguments)], one entry per process."""
    p = {k: str(v) for k, v in fmus.items()}
    cases = {"docs simulate_fmu example": [(docs_example("fmpy.simulate_fmu("), [])] * 3,
             "docs rollback example": [(docs_example("getFMUstate()"), [])] * 3,
             "simulate_fmu FMI 2.0": [(SIMULATE, [p["a2"]])] * 4,
             "simulate_fmu FMI 3.0": [(SIMULATE, [p["a3"]])] * 4,
             "two instances stepped alternately, FMI 2.0": [(ALTERNATE, [p["a2"]])] * 2,
             "two instances stepped alternately, FMI 3.0": [(ALTERNATE, [p["a3"]])] * 2,
             "100 instantiations, FMI 2.0": [(MANY, [p["a2"]])],
             "100 instantiations, FMI 3.0": [(MANY, [p["a3"]])]}
    for first, second in (("a2", "b2"), ("a3", "b3"), ("a2", "a3"), ("a3", "a2")):
        cases[f"two FMUs one after another, FMI {first[1]} + {second[1]}"] = [(SIMULATE, [p[first], p[second]])] * 3
    return cases


def run_script(script: str, args: list, cwd: Path) -> tuple[int, str]:
    """A fresh Python that never imports hevtwin itself: its exit code and its output's tail."""
    env = {**os.environ, "PYTHONFAULTHANDLER": "1"}
    r = subprocess.run([sys.executable, "-c", script, *args], cwd=cwd, env=env, capture_output=True,
                       text=True, timeout=900)
    return r.returncode, (r.stdout + r.stderr)[-1500:]


@pytest.fixture(scope="module")
def host_runs(fmus):
    cases = jobs(fmus)
    assert sum(map(len, cases.values())) >= 30
    cwd = fmus["hevtwin"].parent                 # the docs' examples open hevtwin.fmu
    with ThreadPoolExecutor(max_workers=3) as pool:
        futures = {case: [pool.submit(run_script, script, args, cwd) for script, args in runs]
                   for case, runs in cases.items()}
        return {case: [f.result() for f in fs] for case, fs in futures.items()}


CASES = ["docs simulate_fmu example", "docs rollback example", "simulate_fmu FMI 2.0", "simulate_fmu FMI 3.0",
         "two FMUs one after another, FMI 2 + 2", "two FMUs one after another, FMI 3 + 3",
         "two FMUs one after another, FMI 2 + 3", "two FMUs one after another, FMI 3 + 2",
         "two instances stepped alternately, FMI 2.0", "two instances stepped alternately, FMI 3.0",
         "100 instantiations, FMI 2.0", "100 instantiations, FMI 3.0"]


@pytest.mark.parametrize("case", CASES)
def test_every_host_process_exits_0(host_runs, case):
    runs = host_runs[case]
    failed = [(code, tail) for code, tail in runs if code != 0]
    assert not failed, f"{len(failed)} of {len(runs)} processes failed; the first: exit {failed[0][0]}\n{failed[0][1]}"


# --- a second importer: the C host -----------------------------------------------------------------
C_OUTPUTS = ("w_engine", "w_mg1", "w_mg2", "v_vehicle", "a_vehicle", "T_mg1", "soc", "jerk")
STEP, N_STEPS, T_REQUEST = 5e-4, 600, 0.05


def c_host_env() -> dict:
    """What the C host needs to run the FMU's Python: libpython preloaded (pythonfmu's library
    does not link it), and this Python's home and packages."""
    libpython = Path(sysconfig.get_config_var("LIBDIR") or "") / (sysconfig.get_config_var("INSTSONAME") or "")
    if not libpython.is_file():
        pytest.skip(f"this Python has no shared libpython ({libpython}): a C host cannot run its FMU")
    import site
    path = [str(ROOT)] + site.getsitepackages()
    return {**os.environ, "LD_PRELOAD": str(libpython), "PYTHONHOME": sys.base_prefix,
            "PYTHONPATH": os.pathsep.join(path)}


def fmpy_run(fmu, vr) -> np.ndarray:
    """The C host's stepping, in fmpy."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    md = read_model_description(fmu)
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(fmu), modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="fmpy")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    out = [vr[n] for n in C_OUTPUTS]
    rows, t, requested = [[0.0] + s.getReal(out)], 0.0, False
    for k in range(N_STEPS):
        if not requested and t >= T_REQUEST - 1e-9:
            s.setBoolean([vr["engine_start_request"]], [True])
            requested = True
        s.doStep(t, STEP)
        t = (k + 1) * STEP
        rows.append([t] + s.getReal(out))
    s.terminate()
    s.freeInstance()
    return np.array(rows)


def test_a_c_host_gives_fmpys_outputs(fmus, tmp_path):
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("no gcc: the C host (tests/fmu_host/fmi2_host.c) cannot be built")
    host = tmp_path / "fmi2_host"
    subprocess.run([gcc, "-O2", "-o", str(host), str(ROOT / "tests" / "fmu_host" / "fmi2_host.c"), "-ldl"], check=True)
    fmu = str(fmus["a2"])
    md = fmpy.read_model_description(fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzipped = tmp_path / "a2"
    shutil.unpack_archive(fmu, unzipped, "zip")
    r = subprocess.run([str(host), str(unzipped), md.coSimulation.modelIdentifier, md.guid, repr(STEP), str(N_STEPS),
                        repr(T_REQUEST), str(vr["engine_start_request"])] + [str(vr[n]) for n in C_OUTPUTS],
                       env=c_host_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    c_rows = np.loadtxt(r.stdout.splitlines(), delimiter=",")
    assert c_rows.shape == (N_STEPS + 1, len(C_OUTPUTS) + 1)
    assert (np.diff(c_rows[:, C_OUTPUTS.index("w_engine") + 1]) != 0).any()        # the start ran
    np.testing.assert_array_equal(c_rows, fmpy_run(fmu, vr))


LIBCOSIM = """
import sys
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimManipulator import CosimManipulator
from libcosimpy.CosimObserver import CosimObserver
from libcosimpy.CosimSlave import CosimLocalSlave
fmu, request, *outs = sys.argv[1:]
log_output_level(CosimLogLevel.WARNING)
ex = CosimExecution.from_step_size(step_size=500_000)                 # 0.5 ms, in ns
i = ex.add_local_slave(local_slave=CosimLocalSlave(fmu_path=fmu, instance_name="hevtwin"))
observer, override = CosimObserver.create_last_value(), CosimManipulator.create_override()
ex.add_observer(observer=observer)
ex.add_manipulator(manipulator=override)
assert ex.step(step_count=100)                                        # to T_REQUEST = 0.05 s
override.slave_boolean_values(slave_index=i, variable_references=[int(request)], values=[True])
assert ex.step(step_count=500)                                        # to N_STEPS
print("outputs", *map(repr, observer.last_real_values(slave_index=i, variable_references=[int(v) for v in outs])))
"""


def test_libcosim_gives_fmpys_outputs(fmus):
    """libcosim steps the FMU on its own worker thread, a thread Python did not start (it hung in
    exitInitializationMode before the slave kept such a thread's Python state: native.py)."""
    pytest.importorskip("libcosimpy")
    fmu = str(fmus["a2"])
    vr = {v.name: v.valueReference for v in fmpy.read_model_description(fmu).modelVariables}
    code, tail = run_script(LIBCOSIM, [fmu, str(vr["engine_start_request"])] + [str(vr[n]) for n in C_OUTPUTS],
                            fmus["a2"].parent)
    assert code == 0, tail
    y = np.array([float(v) for v in re.search(r"^outputs (.*)$", tail, flags=re.M).group(1).split()])
    ref = fmpy_run(fmu, vr)[-1, 1:]
    model = [k for k, n in enumerate(C_OUTPUTS) if n != "jerk"]
    np.testing.assert_array_equal(y[model], ref[model])
    # jerk differs in the last digits: libcosim's step is 500000 ns, converted to seconds
    assert y[C_OUTPUTS.index("jerk")] == pytest.approx(ref[C_OUTPUTS.index("jerk")], rel=1e-12)
