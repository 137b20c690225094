"""The Optuna side of a search: its storage (SQLite in WAL mode), the sampler, the known settings
enqueued as the first trials, interrupted trials proposed again, and each trial's evaluation told
back. ``spec`` is an optimize.OptimizeSpec and ``ev`` an optimize.Evaluation (not imported: that
module imports this one)."""
from __future__ import annotations

import math
from typing import Any

from twin.workflows.runs.factors import Factor

from .trials import result


def _distribution(f: Factor):
    import optuna
    if f.discrete:
        return optuna.distributions.CategoricalDistribution(list(f.values))
    return optuna.distributions.FloatDistribution(f.lo, f.hi, log=f.log)


def _sqlite_pragmas() -> None:
    """SQLite in WAL mode with synchronous=NORMAL: a commit is a log append, not an fsync (a
    trial writes a dozen); still safe for several processes on one disk, and a crash of a
    process loses nothing (a power cut may lose the last commits)."""
    import sqlite3

    from sqlalchemy import event
    from sqlalchemy.engine import Engine
    if getattr(_sqlite_pragmas, "done", False):
        return

    @event.listens_for(Engine, "connect")
    def _on_connect(dbapi_conn, _record):
        if isinstance(dbapi_conn, sqlite3.Connection):
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.close()
    _sqlite_pragmas.done = True


def make_study(spec, storage: str, fresh: bool):
    """The Optuna study in ``storage`` (the constrained mode's bound: Trial.set_constraint, see tell)."""
    import optuna
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    if storage.startswith("sqlite:"):
        _sqlite_pragmas()
    if spec.sampler == "nsga2":
        sampler = optuna.samplers.NSGAIISampler(population_size=spec.batch, seed=spec.seed)
    elif spec.sampler == "tpe":
        sampler = optuna.samplers.TPESampler(seed=spec.seed, constant_liar=True,
                                             n_startup_trials=min(spec.batch * 2, max(spec.trials // 4, 1)))
    else:
        sampler = optuna.samplers.RandomSampler(seed=spec.seed)
    directions = ["minimize"] if spec.mode == "constrained" else ["minimize", "minimize"]
    if fresh:
        try:
            optuna.delete_study(study_name=spec.name, storage=storage)
        except KeyError:
            pass
    return optuna.create_study(storage=storage, study_name=spec.name, directions=directions, sampler=sampler,
                               load_if_exists=True)


def seed_params(spec) -> dict[str, dict[str, Any]]:
    """The [compare] settings as trials of the search: each variable at the setting's value, or the
    base scenario's where the setting leaves it; a setting with a value outside a variable's range
    (or values) is left out."""
    out = {}
    for name, settings in spec.compare.items():
        params, ok = {}, True
        for f in spec.variables:
            v = settings.get(f.key, spec.base[f.key])
            if f.discrete:
                if v is None and "none" in f.values:
                    v = "none"
                ok = ok and v in f.values
            else:
                ok = ok and isinstance(v, (int, float)) and not isinstance(v, bool) and f.lo <= v <= f.hi
                v = float(v) if ok else v
            params[f.key] = v
        if ok:
            out[name] = params
    return out


def seed(study, spec) -> list[str]:
    """Enqueue the known settings (seed_params) as the first trials of a new search; their names."""
    if study.trials:
        return list(study.user_attrs.get("seeded", []))
    seeds = seed_params(spec)
    for params in seeds.values():
        study.enqueue_trial(params)
    study.set_user_attr("seeded", list(seeds))
    return list(seeds)


def place_in_generation(study, trials) -> None:
    """A genetic sampler (NSGA-II) numbers its generations only for the trials it samples: an
    enqueued trial (the seeds) gets no generation, so it never joins a population and is never a
    parent. Ask the sampler for each trial's generation now, which assigns one where it is missing."""
    gen = getattr(study.sampler, "get_trial_generation", None)
    if gen is None:
        return
    for t in trials:
        gen(study, study._storage.get_trial(t._trial_id))


def _requeue_interrupted(study) -> int:
    """Trials left RUNNING by an interrupted process: marked failed and proposed again."""
    from optuna.trial import TrialState
    n = 0
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        study._storage.set_trial_user_attr(t._trial_id, "result", {"error": "interrupted (proposed again on --resume)",
                                                                   "interrupted": True})
        study._storage.set_trial_state_values(t._trial_id, state=TrialState.FAIL)
        study.enqueue_trial(t.params, skip_if_exists=False)
        n += 1
    return n


def _finished(study) -> int:
    """Trials that count towards the spec's number: complete or failed (not the interrupted ones,
    which are proposed again)."""
    from optuna.trial import TrialState
    return sum(1 for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.FAIL))
               if not result(t).get("interrupted"))


def tell(study, trial, ev, spec) -> None:
    """Report a trial's evaluation to Optuna (one user attribute "result": per point, worst point, the
    points where a run did not start (its t_start is the censored end time), error)."""
    from optuna.trial import TrialState
    end = float(spec.base["simulation.end_time_s"])
    j, t = ev.worst(end)
    ok = math.isfinite(j) and math.isfinite(t)
    trial.set_user_attr("result", {"per_point": {p: list(v) for p, v in ev.per_point(end).items()},
                                   "no_start": [p for p in spec.points if p in ev.no_start()],
                                   "worst_point": ev.worst_point(end) if ok else "",
                                   "error": "" if ok else (ev.error() or "a run gave no j_max or t_start")})
    if not ok:
        study.tell(trial, state=TrialState.FAIL)
        return
    if spec.mode == "constrained":
        trial.set_constraint("t_start", t - spec.t_start_max)
    study.tell(trial, j if spec.mode == "constrained" else [j, t])
