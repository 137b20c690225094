"""Running the ladder: each setting (wall time = min over repeats) against the reference, into a TuneReport."""
from __future__ import annotations

import csv
from dataclasses import asdict, dataclass, field, replace
import json
import math
from pathlib import Path
import time
from typing import Callable

import numpy as np

from twin.errors import ScenarioError, SimulationError
from twin.result import jsonable as _jsonable

from .ladder import Setting, validate_setting
from .measures import ERROR_DEFINITION, compare, ecu_slips
from .recommend import CRITERIA, Recommendation, Row, Tolerances, common_failures, evaluate, recommend
from .report import format_table, one_line, plot_error_vs_cost


KEEP_SERIES = ("t_s", "jerk_m_s3", "a_vehicle_m_s2", "w_engine_rad_s", "T_mg1_Nm", "T_mg2_Nm")


def run_once(sc, setting: Setting) -> dict:
    """One run of the scenario at a setting: metrics, kept series, ECU log times.
    Raises ScenarioError / SimulationError."""
    from twin import api
    import exudyn
    exudyn.config.suppressWarnings = True
    res = api.run(sc, setting.run_overrides())
    m = res.metrics
    return {"metrics": {k: m.get(k) for k in ("j_max", "t_start", "t0", "tf", "t_release", "status", "message",
                                                 "wall_s", "sim_time_s", "real_time_factor", "ignored_keys")},
            "series": {k: np.asarray(res.series[k], dtype=float) for k in KEEP_SERIES},
            "ecu_slips": ecu_slips(res.ecu_log["t"], setting.control_sample_s, setting.step_s)}


def _row_from_run(setting: Setting, out: dict, walls: list[float], is_reference=False) -> Row:
    m = out["metrics"]
    wall = min(walls)
    return Row(setting=setting, is_reference=is_reference, status=m["status"], message=m.get("message") or "",
               wall_s=wall, wall_all_s=walls, sim_time_s=m["sim_time_s"],
               rtf=m["sim_time_s"] / wall if wall > 0 else math.inf, j_max=m["j_max"], t_start=m["t_start"],
               ecu_slips=out["ecu_slips"])


def measure(sc, setting: Setting, repeat: int = 1) -> tuple[dict, list[float]]:
    """Run a setting `repeat` times: the first run's output (runs are deterministic) and all
    wall times."""
    out = run_once(sc, setting)
    walls = [out["metrics"]["wall_s"]]
    while len(walls) < repeat:
        walls.append(run_once(sc, setting)["metrics"]["wall_s"])
    return out, walls


@dataclass
class TuneReport:
    scenario: str
    engine_model: str
    reference: Row
    rows: list
    tolerances: Tolerances
    recommendation: Recommendation
    total_wall_s: float
    notes: list = field(default_factory=list)

    # -- text --
    def table(self) -> str:
        return format_table(self)

    def to_json(self) -> dict:
        def row(r: Row):
            d = {**{k: v for k, v in asdict(r).items() if k not in ("setting",)},
                 "setting": asdict(r.setting), "flags": r.flags(), "qualifies": r.qualifies}
            return _jsonable(d)
        rec = self.recommendation
        return _jsonable({
            "scenario": self.scenario, "engine_model": self.engine_model,
            "tolerances": asdict(self.tolerances),
            "error_definition": ERROR_DEFINITION,
            "reference": row(self.reference), "rows": [row(r) for r in self.rows],
            "recommendation": None if rec.row is None else {"setting": asdict(rec.row.setting),
                                                            "overrides": rec.row.setting.overrides(),
                                                            "wall_s": rec.row.wall_s},
            "recommendation_reason": rec.reason, "total_wall_s": self.total_wall_s, "notes": self.notes})

    FILES = ("tune_table.txt", "tune.json", "tune.csv", "error_vs_cost.png")

    def save(self, out_dir: str | Path, force: bool = False) -> Path:
        """The tune folder (twin/outdir.py: files hevtwin did not write are never replaced)."""
        from twin import outdir
        out_dir = outdir.claim(out_dir, force=force, names=self.FILES)
        outdir.write_text(out_dir / "tune_table.txt", self.table() + "\n")
        outdir.write_text(out_dir / "tune.json", json.dumps(self.to_json(), indent=2) + "\n")
        with outdir.replacing(out_dir / "tune.csv") as tmp, tmp.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["integrator", "step_s", "spectral_radius", "control_sample_s", "output_sample_s", "status",
                        "wall_s", "real_time_factor", "j_max", "t_start", "err_j_max_rel", "err_jerk_rel",
                        "err_accel_rel", "err_speed_rel", "err_t_start_s", "ecu_slips", "qualifies", "flags"])
            for r in [self.reference, *self.rows]:
                s = r.setting
                w.writerow([s.integrator, s.step_s, s.spectral_radius, s.control_sample_s, s.output_sample_s, r.status,
                            r.wall_s, r.rtf, r.j_max, r.t_start, *(r.errors.get(c) for c in
                                                                   ("j_max", "jerk", "accel", "speed", "t_start")),
                            r.ecu_slips, r.qualifies, r.flags()])
        with outdir.replacing(out_dir / "error_vs_cost.png") as tmp:
            plot_error_vs_cost(self, tmp)
        return out_dir


def tune(sc, ladder: list[Setting], reference: Setting, tol: Tolerances, repeat: int = 3,
         log: Callable[[str], None] | None = None, repeat_below_s: float = 0.6) -> TuneReport:
    """Run the reference and every ladder setting; compare, flag and recommend. Settings whose
    first run took less than `repeat_below_s` are run `repeat` times in all (min wall kept)."""
    log = log or (lambda s: None)
    t_wall0 = time.perf_counter()
    if tol.t_start is None:
        tol = replace(tol, t_start=sc["control.sample_time_s"])
    log(f"reference  {reference.label()} ...")
    try:
        ref_out, ref_walls = measure(sc, reference, repeat=1)
    except SimulationError as exc:
        raise SimulationError(f"the reference run ({reference.label()}) failed: {exc}") from None
    ref_row = _row_from_run(reference, ref_out, ref_walls, is_reference=True)
    ref_row.errors = {c: 0.0 for c in CRITERIA}
    notes = []
    if ref_row.ecu_slips:
        notes.append(f"the reference's ECU sampled {ref_row.ecu_slips} times a step late (float time round-off): "
                     "choose another --ref-step")
    rows = []
    for i, s in enumerate(ladder, 1):
        problems = validate_setting(s)
        if problems:
            rows.append(Row(setting=s, status="invalid", message="; ".join(problems)))
            continue
        try:
            out, walls = measure(sc, s, repeat=1)
        except SimulationError as exc:
            rows.append(Row(setting=s, status="diverged", message=one_line(exc)))
            log(f"[{i:2d}/{len(ladder)}] {s.label():60s} DIVERGED: {one_line(exc)}")
            continue
        except ScenarioError as exc:
            rows.append(Row(setting=s, status="invalid", message=one_line(exc)))
            continue
        row = _row_from_run(s, out, walls)
        errs, detail = compare(ref_out, out)
        row.errors = errs
        row.error_at_s = {k: d.t_at_s for k, d in detail.items()}
        row.growing = {k: d.growing for k, d in detail.items()}
        evaluate(row, tol, ref_row.status)
        rows.append(row)
        log(f"[{i:2d}/{len(ladder)}] {s.label():60s} wall {row.wall_s:.3f} s  {row.flags()}")
    # more timing samples, in passes over the ladder rather than back to back, so that a burst of
    # load on the machine does not hit every sample of one setting; only cheap settings (where
    # the ranking is decided) are repeated
    for k in range(repeat - 1):
        log(f"timing pass {k + 2}/{repeat} (settings under {repeat_below_s:g} s)")
        for row in rows:
            if row.ran and row.wall_s is not None and row.wall_s < repeat_below_s:
                w = run_once(sc, row.setting)["metrics"]["wall_s"]
                row.wall_all_s.append(w)
                row.wall_s = min(row.wall_all_s)
                row.rtf = row.sim_time_s / row.wall_s if row.wall_s > 0 else math.inf
    rec = recommend(rows, tol)
    if rec.row is not None:
        rec.row.recommended = True
    notes.extend(common_failures(rows))
    ignored = ref_out["metrics"].get("ignored_keys") or []
    if ignored:
        notes.append(f"engine.model = '{sc['engine.model']}' ignores " + ", ".join(ignored))
    return TuneReport(scenario=str(sc.source), engine_model=sc["engine.model"], reference=ref_row, rows=rows,
                      tolerances=tol, recommendation=rec, total_wall_s=time.perf_counter() - t_wall0, notes=notes)
