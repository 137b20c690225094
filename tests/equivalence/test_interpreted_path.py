"""Both paths stay true: the behaviour tests marked ``reference`` (control law, ECU, power limit,
battery, PMSM, metrics, an electrical run) run again here with every compiled law switched to its
interpreted form (HEVTWIN_PYTHON_ECU, _PMSM, _METRICS = 1), in a fresh interpreter (the switch
is read at import). The compiled path is what the rest of the suite runs."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SWITCH = {"HEVTWIN_PYTHON_ECU": "1", "HEVTWIN_PYTHON_PMSM": "1", "HEVTWIN_PYTHON_METRICS": "1"}


@pytest.mark.skipif(any(os.environ.get(k) for k in SWITCH), reason="already under the interpreted switch")
def test_marked_behaviour_tests_pass_with_every_law_interpreted():
    proc = subprocess.run([sys.executable, "-m", "pytest", "-o", "addopts=", "-q", "-m", "reference", "-p", "no:cacheprovider", "tests"],
                          cwd=ROOT, env={**os.environ, **SWITCH}, capture_output=True, text=True, timeout=900)
    tail = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else proc.stderr[-500:]
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-1000:]
    assert " passed" in tail and "failed" not in tail, tail


def test_the_switch_reaches_every_kernel():
    """Under the switch no kernel is compiled (so the subset above really ran the interpreted laws)."""
    code = ("import bodies.pmsm_kernel as a, bodies.battery_kernel as b, bodies.dc_bus_kernel as c, "
            "controllers.power_limit_kernel as d, controllers.ecu_kernel as e, twin.sample_kernel as f, "
            "twin.butterworth as g, controllers.basic_control as h, controllers.sequencer as i; "
            "print(a.COMPILED, b.COMPILED, c.COMPILED, d.COMPILED, e.COMPILED, f.COMPILED, g.COMPILED, "
            "h.COMPILED, i.COMPILED)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env={**os.environ, **SWITCH},
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-1000:]
    assert out.stdout.split() == ["False"] * 9


def test_the_cylinder_switch_reaches_the_cylinder_kernel():
    code = "import bodies.cylinder.kernel as k; print(k._COMPILED)"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env={**os.environ, "HEVTWIN_PYTHON_CYLINDER": "1"},
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-1000:]
    assert out.stdout.split() == ["False"]


def test_the_environment_is_read_in_one_place():
    """No module reads a HEVTWIN_ variable but bodies/config.py (docs/run.md, "Configuration"), and
    every variable it reads is documented there."""
    import re
    bad = []
    for pkg in ("bodies", "controllers", "twin"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            if path == ROOT / "bodies" / "config.py":
                continue
            text = path.read_text()
            if re.search(r"(environ|getenv)[^\n]*HEVTWIN_|HEVTWIN_[A-Z_]*['\"]\s*\]", text):
                bad.append(str(path.relative_to(ROOT)))
    assert bad == []
    from bodies.config import VARIABLES
    doc = (ROOT / "docs" / "run.md").read_text()
    assert all(f"`{v}`" in doc for v in VARIABLES.values())
