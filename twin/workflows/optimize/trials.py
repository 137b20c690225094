"""The search's trials: feasibility, worst-case values, the Pareto front, the optimum, the trial table."""
from __future__ import annotations

import csv
import json
from pathlib import Path

from twin import outdir

TRIALS_TABLE, COMPARE_TABLE, BEST_SCENARIO, STORAGE = "trials.csv", "points.csv", "best.toml", "optuna.db"
OPTIMUM = "optimum"


def result(trial) -> dict:
    """What the search recorded on a trial: per_point {point: [j_max, t_start]}, no_start [points whose
    start did not happen], worst_point, error (a study written before no_start has no such key)."""
    return trial.user_attrs.get("result", {})


def finished(study) -> list:
    """The trials that ran (complete or failed): not the seeds still waiting for a budget to reach them."""
    return [t for t in study.trials if t.state.name != "WAITING"]


def feasible(trial, spec) -> bool:
    """The worst-case t_start meets the spec's bound (always, without one)."""
    return spec.t_start_max is None or trial_values(trial)[1] <= spec.t_start_max


def completed(study) -> list:
    from optuna.trial import TrialState
    return study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))


def trial_values(trial) -> tuple[float, float]:
    """(worst j_max, worst t_start) of a finished trial."""
    pp = result(trial)["per_point"].values()
    return max(v[0] for v in pp), max(v[1] for v in pp)


def pareto_front(study, spec) -> list:
    """The trials no other beats in both worst j_max and worst t_start: among all complete trials in
    the pareto mode (the whole trade-off), among the feasible ones in the constrained mode."""
    ok = [t for t in completed(study) if spec.mode == "pareto" or feasible(t, spec)]
    vals = {t.number: trial_values(t) for t in ok}
    front = [t for t in ok if not any(
        vals[o.number][0] <= vals[t.number][0] and vals[o.number][1] <= vals[t.number][1]
        and vals[o.number] != vals[t.number] for o in ok)]
    return sorted(front, key=lambda t: vals[t.number][1])


def choose_optimum(study, spec):
    """The feasible trial with the least worst-case j_max (both modes); None if none is feasible."""
    ok = [t for t in completed(study) if feasible(t, spec)]
    return min(ok, key=lambda t: (trial_values(t)[0], t.number)) if ok else None


def write_trials(path: Path, study, spec) -> None:
    keys = [f.key for f in spec.variables]
    front = {t.number for t in pareto_front(study, spec)}
    with outdir.replacing(path) as tmp, tmp.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["trial", "state", "j_max_worst", "t_start_worst", "feasible", "pareto", "worst_point", *keys,
                    "error", "per_point", "no_start"])
        for t in finished(study):
            r, done = result(t), t.state.name == "COMPLETE"
            j, ts = trial_values(t) if done else ("", "")
            w.writerow([t.number, t.state.name, j, ts, feasible(t, spec) if done else "", t.number in front,
                        r.get("worst_point", ""), *(json.dumps(t.params.get(k)) for k in keys), r.get("error", ""),
                        json.dumps(r.get("per_point", {})), json.dumps(r.get("no_start", []))])
