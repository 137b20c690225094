"""The layout of the code (docs/layout.md): bodies/ -> controllers/ -> twin/ core -> twin/workflows/.

Each room imports only the rooms before it, and no module takes part in an import cycle.
The import graph is read from the source (every import statement, also the ones inside
functions); every module is also imported for real, each in a fresh interpreter state.
"""
from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("bodies", "controllers", "twin")


def modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            out[name.removesuffix(".__init__")] = path
    return out


def imports(name: str, path: Path, known: dict) -> set[str]:
    """Project modules `name` imports (absolute or relative; `from pkg import mod` counts as mod)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            found.add(base)
            found.update(f"{base}.{a.name}" for a in node.names)
    return {m for m in found if m in known and m != name}


def graph() -> dict[str, set[str]]:
    known = modules()
    return {name: imports(name, path, known) for name, path in known.items()}


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (a package's __init__ importing
    its own submodules is not a cycle: it is how a package re-exports)."""
    index, low, stack, on, comps, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in g[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            real = [m for m in comp if modules()[m].name != "__init__.py"]
            if len(real) > 1:
                comps.append(sorted(real))

    sys.setrecursionlimit(10000)
    for v in g:
        if v not in index:
            visit(v)
    return comps


def room(name: str) -> str:
    if name.startswith("twin.workflows"):
        return "workflows"
    return name.split(".")[0]          # bodies, controllers, twin (the core)


#: which rooms each room may import
ALLOWED = {"bodies": {"bodies"}, "controllers": {"bodies", "controllers"},
           "twin": {"bodies", "controllers", "twin"}, "workflows": {"bodies", "controllers", "twin", "workflows"}}


def workflow(name: str) -> str | None:
    """The workflow folder of a module (``study`` for twin.workflows.study.report), or None."""
    parts = name.split(".")
    return parts[2] if len(parts) > 3 and parts[:2] == ["twin", "workflows"] else None


#: a workflow folder imports the shared rooms (the batch engine runs/, options.py) and itself, and
#: only these others: validate checks the calibration targets and reruns the study set, and the
#: figures draw the FMU against a run
WORKFLOW_USES = {"validate": {"calibrate", "study"}, "figures": {"fmu"}, "calibrate": {"compare"}}


def test_workflows_meet_only_in_the_shared_rooms():
    """Commands share code through twin/workflows/runs/ (batch engine) and twin/workflows/options.py
    (CLI options), never through another command's folder; runs/ imports no command."""
    bad = []
    for m, deps in graph().items():
        w = workflow(m)
        if w is None:
            continue
        for i in sorted(deps):
            v = workflow(i)
            if v is None or v == w or v == "runs":
                continue
            if w == "runs" or v not in WORKFLOW_USES.get(w, set()):
                bad.append(f"{m} imports {i}")
    assert bad == []


def test_no_import_cycles():
    assert cycles(graph()) == []


def test_each_room_imports_only_the_rooms_before_it():
    bad = [f"{m} imports {i}" for m, deps in graph().items() for i in sorted(deps)
           if room(i) not in ALLOWED[room(m)]]
    assert bad == []


def test_the_core_is_what_api_run_needs():
    """Every core module of twin/ is reachable from twin.api (through the model or the results)."""
    g = graph()
    seen, todo = set(), ["twin.api"]
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo.extend(g[m])
    core = {m for m in g if room(m) == "twin" and m != "twin"}
    unused = core - seen - {"twin.energy"}      # energy: the power balance of a run (validate, tests)
    assert unused == set()


def test_every_module_imports_in_a_fresh_interpreter():
    """Import each module on its own (project modules dropped from sys.modules in between), so an
    import that only works after another module was loaded fails here; and importing the whole core
    loads no workflow module."""
    names = sorted(modules())
    core = [m for m in names if room(m) != "workflows"]
    script = f"""
import importlib, json, sys
names, core = {names!r}, {core!r}
failed = {{}}
def drop():
    for m in [m for m in sys.modules if m.split(".")[0] in ("bodies", "controllers", "twin")]:
        del sys.modules[m]
for name in names:
    drop()
    try:
        importlib.import_module(name)
    except Exception as exc:
        failed[name] = f"{{type(exc).__name__}}: {{exc}}"
drop()
for name in core:
    importlib.import_module(name)
loaded = sorted(m for m in sys.modules if m.startswith("twin.workflows"))
print(json.dumps({{"failed": failed, "workflows_loaded_by_core": loaded}}))
"""
    proc = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out == {"failed": {}, "workflows_loaded_by_core": []}


def test_pyproject_lists_every_package():
    """An installed hevtwin has every room: each package folder is in [tool.setuptools] packages."""
    import tomllib
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {m for m, path in modules().items() if path.name == "__init__.py"}
    assert listed == found
