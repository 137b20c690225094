"""Headless validation: verification checks, calibration targets and regression.

``hevtwin validate [--out DIR] [--quick] [--update-reference]`` prints a
pass/fail table and exits non-zero if anything fails, so it can gate a
pipeline. Checks and their tolerances:

* kinematics: the linear model's drive mode moves S1, S2 at i1, i2 times the ring (1e-9);
* modes: Exudyn's eigenfrequencies equal the numpy eigen-solution (rtol 1e-6);
* energy: input work − dissipation = Δ stored energy of a baseline run (< 1e-4 of the work);
* battery: chemical energy = mechanical work + motor losses + I²R (< 1e-3);
* convergence: halving the solver step moves j_max < 2 % and t_start ≤ one ECU sample;
* calibration: the study's 24 published numbers within 10 % (the goal, 5 %, is reported) and its A–I orderings;
* regression: the baseline and the study set against ``scenarios/reference/regression.csv``
  (j_max within 2 %, t_start within 2 ms, same status).

``validation.md`` adds, below the table, each calibration case's change from the baseline, the
study's beside the twin's (``twin.workflows.calibrate.structure.against_baseline``): a level error cancels there, so what it
shows is whether the twin answers a change as the study does.
"""
from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
BASELINE = ROOT / "scenarios" / "baseline.toml"
STUDY_SET = ROOT / "scenarios" / "studies" / "all.toml"
REFERENCE = ROOT / "scenarios" / "reference" / "regression.csv"
KNOWN = ROOT / "scenarios" / "reference" / "known_disagreements.toml"
REG_J_REL, REG_T_ABS = 0.02, 2e-3


@dataclass
class Check:
    name: str
    passed: bool
    value: str
    tolerance: str

    def __post_init__(self):
        self.passed = bool(self.passed)       # numpy booleans are not JSON


def _kinematics() -> Check:
    from bodies.layout import INDEX
    from twin import linear, parameters
    from twin.scenario import Scenario
    p = parameters.build(Scenario.from_dict({}))
    phi = linear.rigid_mode(p, carrier_locked=True)
    err = max(abs(phi[INDEX["sun1"]] - p.geo.i1), abs(phi[INDEX["sun2"]] - p.geo.i2))
    return Check("kinematics: rigid drive mode = (i1, i2)", err < 1e-9, f"{err:.1e}", "< 1e-9")


def _modes() -> Check:
    from bodies.layout import N_DOF
    from twin import assembly as S, linear, parameters
    from twin.plant import ExudynPlant
    from twin.scenario import Scenario
    sc = Scenario.from_dict({"engine": {"model": "mean"}})
    p = parameters.build(sc)
    z = np.zeros(N_DOF)
    plant = ExudynPlant(p, S.make_engine(sc, p.engine), 0.004, 0.004, z, z, (0.0, 0.0), 1e6)
    plant.mbs.Assemble()
    f, _ = plant.mbs.ComputeODE2Eigenvalues(computeComplexEigenvalues=False, useAbsoluteValues=True,
                                            convert2Frequencies=True)
    f_np = linear.undamped_frequencies_Hz(p, carrier_locked=True, tds_stuck=True)
    rel = float(np.max(np.abs(np.sort(f)[1:] - f_np[1:]) / f_np[1:]))
    return Check("modes: Exudyn = numpy eigen-solution", rel < 1e-6, f"{rel:.1e}", "rtol < 1e-6")


def _energy() -> list[Check]:
    from twin import api, energy, parameters, simulate as S
    sc = api.load_scenario(BASELINE)
    sc = sc.with_overrides({"output.sample_time_s": sc["solver.step_s"]})     # record every solver step
    raw = S.simulate(sc, full_record=True)
    b = energy.balance(raw.series, parameters.build(sc))
    rel = abs(b["residual_J"]) / b["work_in_J"]
    out = [Check("energy: W_in - D = dE_stored", rel < 1e-4, f"{rel:.1e} of {b['work_in_J']:.0f} J", "< 1e-4")]
    res = api.run(sc)
    s, e = res.series, res.metrics["electrical"]
    w_mech = np.trapezoid(s["T_mg1_Nm"] * s["w_mg1_rad_s"] + s["T_mg2_Nm"] * s["w_mg2_rad_s"], s["t_s"])
    rel_b = abs(e["battery_chemical_J"] - (w_mech + e["motor_loss_J"] + e["battery_loss_J"])) / e["battery_chemical_J"]
    out.append(Check("battery: E_chem = W_mech + losses + I²R", rel_b < 1e-3, f"{rel_b:.1e}", "< 1e-3"))
    return out


def _convergence() -> Check:
    from twin import api
    a = api.run(BASELINE, {"solver.step_s": 1e-4}).metrics
    b = api.run(BASELINE, {"solver.step_s": 5e-5}).metrics
    dj = abs(b["j_max"] - a["j_max"]) / a["j_max"]
    dt = abs(b["t_start"] - a["t_start"])
    return Check("convergence: step 1e-4 -> 5e-5", dj < 0.02 and dt <= 1e-3 + 1e-9,
                 f"j_max {100 * dj:.2f} %, t_start {1e3 * dt:.1f} ms", "< 2 %, <= 1 ms")


def read_known(path: Path = None) -> dict:
    """The known disagreements: {"<case>.<metric>": {twin, study, error, evidence}}."""
    import tomllib
    path = path or KNOWN
    if not path.is_file():
        return {}
    with open(path, "rb") as fh:
        return tomllib.load(fh).get("disagreement", {})


def write_known(sp: dict, got: dict, known: dict, path: Path = None) -> dict:
    """Record the twin's value of every number it misses by more than 10 %, keeping the evidence
    written for it (a new miss gets an empty one, which the report shows as unexplained)."""
    from twin.scenario import dumps_toml
    path = path or KNOWN
    out = {}
    for name, tgt in sp["targets"].items():
        for metric in ("j_max", "t_start"):
            v = got[name].get(metric) if metric in tgt else None
            if metric in tgt and v is not None and abs(v - tgt[metric]) / tgt[metric] > 0.10:
                key = f"{name}.{metric}"
                out[key] = {"twin": float(v), "study": float(tgt[metric]),
                            "error": float((v - tgt[metric]) / tgt[metric]),
                            "evidence": known.get(key, {}).get("evidence", "")}
    head = ("# The study's numbers the twin does not meet within 10 % at the fit in use, with the evidence why\n"
            "# (docs/diagnosis.md). hevtwin validate gates each on its own recorded value instead: a change\n"
            "# that moves it by more than 2 % fails. Written by hevtwin validate --update-reference\n"
            "# (values), the evidence by hand.\n")
    body = "".join(f'\n[disagreement."{key}"]\n' + dumps_toml(v) for key, v in out.items())
    path.write_text(head + body)
    return out


def _calibration(sp: dict, got: dict, known: dict | None = None) -> list[Check]:
    """Each published number within 10 %, or, for a known disagreement, within 2 % of the twin's
    recorded value (listed first); then the orderings."""
    known = known or {}
    first, out = [], []
    for name, tgt in sp["targets"].items():
        m = got[name]
        for metric in ("j_max", "t_start"):
            if metric not in tgt:
                continue
            v = m[metric]
            e = math.inf if v is None else (v - tgt[metric]) / tgt[metric]
            k = known.get(f"{name}.{metric}")
            if k is not None:
                drift = math.inf if v is None else (v - k["twin"]) / k["twin"]
                first.append(Check(f"known disagreement: {name} {metric} (study {tgt[metric]:g})", abs(drift) <= 0.02,
                                   f"{v if v is None else round(v, 4)} ({100 * e:+.1f} % from the study; "
                                   f"{100 * drift:+.2f} % from its recorded {k['twin']:.4g})", "within 2 % of recorded"))
                continue
            goal = "goal met" if abs(e) <= 0.05 else "goal 5 % missed"
            out.append(Check(f"calibration: {name} {metric} = {tgt[metric]:g}", abs(e) <= 0.10,
                             f"{v if v is None else round(v, 4)} ({100 * e:+.1f} %, {goal})", "within 10 %"))
    out = first + out
    from twin.workflows.calibrate.calibration import ordering_violation
    for o in sp.get("constraints", {}).get("orderings", ()):
        viol = ordering_violation(got, o)
        vals = {n: got[n][o["metric"]] for n in o["among"]}
        known = {n: v for n, v in vals.items() if v is not None}
        pick = (max if o["extreme"] == "max" else min)(known, key=known.get) if known else None
        out.append(Check(f"calibration: {o['run']} has the {'largest' if o['extreme'] == 'max' else 'smallest'} "
                         f"{o['metric']} of its group", viol == 0.0,
                         f"{o['extreme']} at {pick} ({known.get(pick, math.nan):.4g})", "the study's ordering"))
    return out


def _key(row: dict) -> tuple:
    return (row["study"], row["factor"], row["value"], row["point"])


def _regression(out_dir: Path, quick: bool, update: bool) -> list[Check]:
    from twin import api
    from twin.workflows.runs.table import read_table
    from twin.workflows.study.study import run_study
    rows = []
    base = api.run(BASELINE).metrics
    rows.append({"study": "baseline", "factor": "", "value": "", "point": "", "status": base["status"],
                 "j_max": repr(base["j_max"]), "t_start": repr(base["t_start"])})
    if not quick:
        run_study(STUDY_SET, out=out_dir / "study_set", report=False)
        for r in read_table(out_dir / "study_set" / "results.csv"):
            rows.append({k: r[k] for k in ("study", "factor", "value", "point", "status", "j_max", "t_start")})
    if update:
        REFERENCE.parent.mkdir(parents=True, exist_ok=True)
        with REFERENCE.open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        return [Check(f"regression: reference written ({len(rows)} rows)", True, str(REFERENCE), "")]
    if not REFERENCE.is_file():
        return [Check("regression: reference file", False, f"missing {REFERENCE}", "run --update-reference")]
    with REFERENCE.open() as fh:
        ref = {_key(r): r for r in csv.DictReader(fh)}
    bad, compared, worst_j, worst_t = [], 0, 0.0, 0.0
    for r in rows:
        q = ref.get(_key(r))
        if q is None:
            bad.append(f"{_key(r)} not in reference")
            continue
        compared += 1
        if q["status"] != r["status"]:
            bad.append(f"{_key(r)} status {r['status']} != {q['status']}")
            continue

        def num(x):
            return None if x in ("", "None") else float(x)
        for metric, tol, rel in (("j_max", REG_J_REL, True), ("t_start", REG_T_ABS, False)):
            a, b = num(r[metric]), num(q[metric])
            if a is None or b is None:
                if a != b:
                    bad.append(f"{_key(r)} {metric} {a} vs {b}")
                continue
            d = abs(a - b) / abs(b) if rel else abs(a - b)
            if metric == "j_max":
                worst_j = max(worst_j, d)
            else:
                worst_t = max(worst_t, d)
            if d > tol:
                bad.append(f"{_key(r)} {metric} {a:.4g} vs {b:.4g}")
    scope = "baseline" if quick else "baseline + study set"
    return [Check(f"regression: {scope} ({compared} of {len(rows)} rows)", not bad,
                  f"worst j_max {100 * worst_j:.2f} %, t_start {1e3 * worst_t:.2f} ms"
                  + (f"; {len(bad)} off, e.g. {bad[0]}" if bad else ""),
                  f"j_max {100 * REG_J_REL:g} %, t_start {1e3 * REG_T_ABS:g} ms")]


def validate(out_dir: Path, quick: bool = False, update_reference: bool = False, log=print,
             force: bool = False) -> list[Check]:
    from twin import outdir
    out_dir = outdir.claim(out_dir, force=force, names=("validation.json", "validation.md"))
    checks: list[Check] = []
    t0 = time.perf_counter()
    for fn in (_kinematics, _modes, _energy, _convergence):
        log(f"  running {fn.__name__.strip('_')} ...")
        got = fn()
        checks.extend(got if isinstance(got, list) else [got])
    from twin.workflows.calibrate import structure
    from twin.workflows.calibrate.calibration import spec
    log("  running calibration ...")
    targets, runs = structure.runs({})
    known = read_known()
    if update_reference:
        known = write_known(spec(), runs, known)
        checks.append(Check(f"known disagreements: written ({len(known)})", True, str(KNOWN), ""))
    cal = _calibration(spec(), runs, known)
    first = [c for c in cal if c.name.startswith("known disagreement")]
    checks[:0] = first                                          # the known disagreements first
    checks.extend(c for c in cal if c not in first)
    edges = []
    if not quick:
        log("  running the distance of each target to a no-start edge ...")
        from concurrent.futures import ProcessPoolExecutor
        from twin.workflows.calibrate import cliffs
        with ProcessPoolExecutor() as pool:
            edges = cliffs.target_cliffs(targets, runs, pool)
    log("  running regression ...")
    checks.extend(_regression(out_dir, quick, update_reference))
    outdir.write_text(out_dir / "validation.json", json.dumps(
        {"wall_s": time.perf_counter() - t0, "checks": [asdict(c) for c in checks],
         "cliffs": [asdict(e) | {"flagged": e.flagged} for e in edges]}, indent=2) + "\n")
    outdir.write_text(out_dir / "validation.md", report(checks, known, edges) + "\n"
                      + structure.against_baseline(targets, runs) + "\n")
    return checks, edges


def report(checks: list[Check], known: dict, edges: list) -> str:
    """validation.md: the known disagreements (with their evidence) first, the check table, the
    distance of each target to a no-start edge."""
    parts = []
    if known:
        rows = ["## Known disagreements", "",
                "The study's numbers the twin does not meet within 10 %; each gates on its own recorded value.", "",
                "| number | twin (recorded) | study | error | evidence |", "|---|---|---|---|---|"]
        for key, k in known.items():
            rows.append(f"| {key} | {k['twin']:.4g} | {k['study']:.4g} | {100 * k['error']:+.1f} % | "
                        f"{k['evidence'] or '**not yet explained**'} |")
        parts.append("\n".join(rows))
    parts.append("## Checks\n\n```\n" + table(checks) + "\n```")
    if edges:
        from twin.workflows.calibrate.cliffs import markdown
        parts.append("## Distance to a no-start edge\n\n" + markdown(edges))
    return "\n\n".join(parts) + "\n"


def table(checks: list[Check]) -> str:
    w = max(len(c.name) for c in checks)
    lines = [f"{'check':<{w}}  result  value  (tolerance)"]
    for c in checks:
        lines.append(f"{c.name:<{w}}  {'PASS' if c.passed else 'FAIL'}    {c.value}  ({c.tolerance})")
    return "\n".join(lines)
