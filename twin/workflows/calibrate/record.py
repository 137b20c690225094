"""The record of a calibration: the fitted values and the fit's result written back into
scenarios/data/calibration.toml, the identifiability table, and docs/calibration.md."""
from __future__ import annotations

import json
import math
from pathlib import Path

from twin.calibrated import _spec

def identifiability_markdown(record: dict) -> str:
    """The identifiability table as Markdown: d(relative error of target)/d(parameter over its range)."""
    ident = record.get("identifiability") or {}
    if not ident:
        return ""
    names = list(next(iter(ident.values())))
    short = [n.split(".")[-1] for n in names]
    lines = ["| target | " + " | ".join(short) + " |", "|---" * (len(names) + 1) + "|"]
    for row, d in ident.items():
        lines.append(f"| {row} | " + " | ".join(f"{d[n]:+.2f}" for n in names) + " |")
    lines.append("")
    lines.append(f"Condition number of the scaled Jacobian: {record.get('condition_number', math.nan):.3g}; "
                 "singular values " + ", ".join(f"{x:.3g}" for x in record.get("singular_values", [])) + ".")
    return "\n".join(lines) + "\n"


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(v)


def write_file(path: Path, sp: dict, values: dict, record: dict) -> None:
    """Rewrite the calibration file: header comment, parameters with fitted values, targets, record."""
    text = Path(path).read_text()
    header = text[: text.index("[parameters.")] if "[parameters." in text else ""
    out = [header.rstrip() + "\n"]
    for name, p in sp["parameters"].items():
        out.append(f"\n[parameters.{json.dumps(name)}]\n")
        out.append(f"lo = {_toml_value(float(p['lo']))}\nhi = {_toml_value(float(p['hi']))}\n")
        out.append(f"why = {json.dumps(p['why'])}\n")
        out.append(f"value = {_toml_value(float(values[name]))}   # fitted {record['date']}\n")
    if sp.get("fit"):
        out.append("\n[fit]\n")
        for k, v in sp["fit"].items():
            out.append(f"{k} = {_toml_value(v)}\n")
    if sp.get("constraints"):
        out.append("\n[constraints]\n")
        for k, v in sp["constraints"].items():
            out.append(f"{k} = {_toml_value(v)}\n")
    for name, t in sp["targets"].items():
        out.append(f"\n[targets.{name}]\n")
        for k, v in t.items():
            out.append(f"{k} = {_toml_value(v)}\n")
    out.append("\n[result]\n# record of the last calibration (achieved values are this twin's, at the fitted values)\n")
    for k in ("date", "optimizer", "objective", "evaluations", "wall_s"):
        out.append(f"{k} = {_toml_value(record[k])}\n")
    if "singular_values" in record:
        out.append(f"singular_values = [{', '.join(_toml_value(float(x)) for x in record['singular_values'])}]\n")
        out.append(f"condition_number = {_toml_value(float(record['condition_number']))}\n")
    for k in ("targets", "constraints", "achieved", "before", "relative_error", "identifiability"):
        if not record.get(k):
            continue
        out.append(f"\n[result.{k}]\n")
        for name, v in record[k].items():
            if isinstance(v, dict):
                v = {m: x for m, x in v.items() if x is not None}
            out.append(f"{json.dumps(name)} = {_toml_value(v)}\n")
    Path(path).write_text("".join(out))
    _spec.cache_clear()


def calibration_report(rec: dict, values: dict, ident_md: str) -> str:
    """docs/calibration.md: the fitted values, per-target achieved value and error, identifiability."""
    lines = ["# Calibration record", "",
             f"Written by `hevtwin calibrate` on {rec['date']}: {rec['optimizer']}, "
             f"{rec['evaluations']} evaluations, {rec['wall_s']:.0f} s wall, objective {rec['objective']:.4g}. "
             "Declared parameters and the reasons they are uncertain: `scenarios/data/calibration.toml`.", "",
             "## Fitted parameters", "", "| parameter | value |", "|---|---|"]
    lines += [f"| `{k}` | {v:.6g} |" for k, v in values.items()]
    lines += ["", "## Targets (the study's published numbers)", "",
              "| target | study | at the start of the fit | fitted | error |", "|---|---|---|---|---|"]
    for name, t in rec["targets"].items():
        for m, goal in t.items():
            if m not in ("j_max", "t_start"):
                continue
            b = rec.get("before", {}).get(name, {}).get(m)
            a = rec["achieved"].get(name, {}).get(m)
            e = rec["relative_error"].get(f"{name}.{m}")
            fmt = (lambda x: "—" if x is None else f"{x:.4g}")
            lines.append(f"| {name}.{m} | {goal:g} | {fmt(b)} | {fmt(a)} | "
                         f"{'—' if e is None else f'{100 * e:+.1f} %'} |")
    lines += ["", "## Identifiability", "",
              "Change of each target's relative error when a parameter moves over its whole declared "
              "range (forward differences at the fit): a column of zeros is a parameter no target pins; "
              "a row of zeros, a target no parameter moves.", "", ident_md]
    return "\n".join(lines) + "\n"


#: docs/calibration.md: the checkout's record (written by the calibrate commands, not ./docs)
RECORD_MD = Path(__file__).resolve().parents[3] / "docs" / "calibration.md"


def _markers(name: str) -> tuple[str, str]:
    return f"<!-- begin {name}: written by hevtwin calibrate -->", f"<!-- end {name} -->"


def sections(md: str) -> dict[str, str]:
    """The generated sections of a record ({name: the text between its markers, markers included})."""
    import re
    return {m.group(1): m.group(0) for m in re.finditer(
        r"<!-- begin (\S+): written by hevtwin calibrate -->.*?<!-- end \1 -->", md, flags=re.S)}


def with_section(md: str, name: str, body: str) -> str:
    """``md`` with the generated section ``name`` replaced by ``body`` (appended if new)."""
    begin, end = _markers(name)
    block = f"{begin}\n{body.rstrip()}\n{end}"
    old = sections(md).get(name)
    return md.replace(old, block) if old else md.rstrip() + "\n\n" + block + "\n"


def write_section(name: str, body: str, path: Path = RECORD_MD) -> Path | None:
    """Write one generated section into the checkout's docs/calibration.md (None: no docs folder)."""
    if not path.parent.is_dir():
        return None
    md = path.read_text() if path.is_file() else "# Calibration record\n"
    path.write_text(with_section(md, name, body))
    return path
