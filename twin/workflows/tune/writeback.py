"""Write-back of the recommended setting into a scenario TOML file (in place, comments kept)."""
from __future__ import annotations

import json
import os
from pathlib import Path
import re
import tomllib
from typing import Any

from twin.errors import ScenarioError

from .ladder import Setting


_HEADER = re.compile(r"^\s*\[\s*([A-Za-z0-9_\-\.\" ]+?)\s*\]\s*(#.*)?$")
_ANY_HEADER = re.compile(r"^\s*\[")
TUNE_COMMENT = "# hevtwin tune:"


def writeback_values(setting: Setting) -> dict[str, dict[str, Any]]:
    """Tables and keys written back: the [solver] block, and the ladder's sample times."""
    solver = {"integrator": setting.integrator, "step_s": setting.step_s}
    if setting.integrator == "generalized_alpha":
        solver["spectral_radius"] = setting.spectral_radius
    return {"solver": solver, "control": {"sample_time_s": setting.control_sample_s},
            "output": {"sample_time_s": setting.output_sample_s}}


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(float(v))


def update_toml_text(text: str, tables: dict[str, dict[str, Any]], comment: str | None = None) -> str:
    """Set keys of top-level tables in TOML text, keeping everything else (comments included):
    a key line present in its table is rewritten in place (its trailing comment kept), a missing
    key is added at the end of its table, a missing table is appended at the end of the file."""
    lines = text.splitlines()
    for table, values in tables.items():
        start = None
        for i, line in enumerate(lines):
            m = _HEADER.match(line)
            if m and m.group(1).strip() == table and not line.lstrip().startswith("[["):
                start = i
                break
        if start is None:
            if lines and lines[-1].strip():
                lines.append("")
            lines.append(f"[{table}]")
            if comment and table == "solver":
                lines.append(comment)
            lines.extend(f"{k} = {_toml_value(v)}" for k, v in values.items())
            continue
        end = len(lines)
        for j in range(start + 1, len(lines)):
            if _ANY_HEADER.match(lines[j]):
                end = j
                break
        pending = dict(values)
        for j in range(start + 1, end):
            m = re.match(r"^(\s*)([A-Za-z0-9_\-]+)(\s*=\s*)([^#]*?)(\s*#.*)?$", lines[j])
            if m and m.group(2) in pending:
                lines[j] = f"{m.group(1)}{m.group(2)}{m.group(3)}{_toml_value(pending.pop(m.group(2)))}{m.group(5) or ''}"
        if comment and table == "solver":
            old = [j for j in range(start + 1, end) if lines[j].strip().startswith(TUNE_COMMENT)]
            if old:
                lines[old[0]] = comment
            else:
                lines.insert(start + 1, comment)
                end += 1
        if pending:
            insert_at = end
            while insert_at - 1 > start and not lines[insert_at - 1].strip():
                insert_at -= 1
            lines[insert_at:insert_at] = [f"{k} = {_toml_value(v)}" for k, v in pending.items()]
    return "\n".join(lines) + "\n"


def check_write_back(target: str | Path) -> Path:
    """Before the ladder runs: the write-back target is a TOML file that can be updated (or created)."""
    from twin.errors import OutputError
    from twin.outdir import check_creatable
    from twin.scenario import read_toml
    target = Path(target)
    if target.is_dir():
        raise OutputError(f"--write-back {target}: is a folder; name a scenario file")
    if target.exists():
        read_toml(target, "--write-back")                     # text, TOML: one line each otherwise
        if not os.access(target, os.W_OK):
            raise OutputError(f"--write-back {target}: not writable")
    else:
        check_creatable(Path(os.path.abspath(target)).parent, target, "--write-back")
    return target


def write_back(setting: Setting, target: str | Path, source: str | Path | None = None,
               comment: str | None = None) -> Path:
    """Write the setting into `target`: update its tables in place when it exists, else create it
    as a copy of `source` (the tuned scenario) with the tables updated. The result is checked to
    load as a scenario carrying exactly these values before it replaces anything."""
    from twin.scenario import Scenario
    target = Path(target)
    if target.exists():
        text = target.read_text()
    elif source is not None and Path(source).is_file():
        text = f"# Written by hevtwin tune from {source}\n" + Path(source).read_text()
    else:
        text = ""
    tables = writeback_values(setting)
    new = update_toml_text(text, tables, comment)
    try:
        tree = tomllib.loads(new)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"--write-back {target}: could not update it as TOML ({exc}); "
                            "write to a new file instead") from None
    for table, values in tables.items():
        for k, v in values.items():
            got = tree.get(table, {}).get(k) if isinstance(tree.get(table), dict) else None
            if got != v:
                raise ScenarioError(f"--write-back {target}: {table}.{k} would read {got!r}, not {v!r} "
                                    "(the file sets it in a form this tool does not edit); write to a new file")
    sc = Scenario.from_dict(tree, str(target))     # validates every key
    for k, v in setting.overrides().items():
        if k == "solver.spectral_radius" and setting.integrator != "generalized_alpha":
            continue
        if sc[k] != v:
            raise ScenarioError(f"--write-back {target}: {k} = {sc[k]!r} after writing, expected {v!r}")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.tmp{os.getpid()}")
    tmp.write_text(new)
    os.replace(tmp, target)
    return target
