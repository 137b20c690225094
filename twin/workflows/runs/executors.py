"""Where a study's runs execute: in-process, a local process pool, or a Dask cluster.

Every backend calls the same worker function, :func:`run_tree`, on a fully
resolved scenario (a plain nested dict, so it pickles and needs no file on
the worker) and gets back a plain dict. The worker catches every exception,
so a failed run is an outcome, not a crash of the study. One model per
process: the pool runs one run per worker process at a time, and the serial
backend runs them one after the other in this process.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Callable, Iterable

# modules a pool worker needs; the forkserver imports them once, every worker inherits them
_PRELOAD = ["twin.api", "twin.simulate"]
# a Dask run whose worker dies (KilledWorker, lost connection) is submitted again this many times,
# then recorded as failed with the reason (--resume runs it again)
DASK_RETRIES = 1


def one_line(exc: BaseException) -> str:
    """`Type: message` on one line (the form the CLI prints and the table stores)."""
    text = " ".join(str(exc).split()) or "(no message)"
    return f"{type(exc).__name__}: {text}"[:400]


def load_evaluator(spec: str) -> Callable[[dict], dict]:
    """The function named by "package.module:function" (a stand-in for the twin, e.g. in tests)."""
    import importlib
    module, _, name = spec.partition(":")
    if not module or not name:
        raise ValueError(f"evaluator must be 'module:function', got {spec!r}")
    return getattr(importlib.import_module(module), name)


def run_tree(tree: dict, expected_hash: str | None = None, evaluator: str | None = None) -> dict:
    """Simulate one resolved scenario; ``{"metrics": dict | None, "error": str | None, "wall_s": float}``.

    Never raises (except KeyboardInterrupt): a diverged run, a value the
    scenario rejects at run time, or a bug is returned as its one-line error.
    ``evaluator`` ("module:function") replaces the twin: it gets the resolved
    scenario tree and returns the metrics dict (with ``status`` and the outputs).
    """
    t = time.perf_counter()
    try:
        from twin import api
        from twin.result import _jsonable
        sc = api.load_scenario(tree)
        if expected_hash is not None and sc.hash() != expected_hash:
            raise RuntimeError(f"scenario hash changed on the worker ({sc.hash()} != {expected_hash}); "
                               "is the worker running another hevtwin version?")
        if evaluator:
            metrics = load_evaluator(evaluator)(tree)
        else:
            metrics = api.run(sc).metrics
        out = {"metrics": _jsonable(metrics), "error": None}
    except Exception as exc:  # noqa: BLE001 - recorded, the study goes on
        out = {"metrics": None, "error": one_line(exc)}
    out["wall_s"] = time.perf_counter() - t
    return out


Task = tuple[str, dict]                       # (scenario hash, resolved scenario tree)
OnDone = Callable[[str, dict], None]          # (scenario hash, outcome of run_tree)


def default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def execute(tasks: Iterable[Task], on_done: OnDone, workers: int | None = None,
            scheduler: str | None = None, evaluator: str | None = None) -> None:
    """Run every task; call ``on_done(hash, outcome)`` in this process as each finishes.

    ``scheduler`` (a Dask scheduler address) wins over ``workers``;
    ``workers=1`` runs serially in this process; otherwise a local process
    pool with ``workers`` processes (default: every usable core). ``evaluator``:
    see :func:`run_tree`.
    """
    tasks = list(tasks)
    if not tasks:
        return
    if scheduler:
        _execute_dask(tasks, on_done, scheduler, evaluator)
        return
    workers = default_workers() if workers is None else workers
    if workers < 1:
        raise ValueError("workers must be >= 1")
    if workers == 1 or len(tasks) == 1:
        for h, tree in tasks:
            on_done(h, run_tree(tree, h, evaluator) if evaluator else run_tree(tree, h))
        return
    _execute_pool(tasks, on_done, min(workers, len(tasks)), evaluator)


def _mp_context():
    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(_PRELOAD)
        return ctx
    return mp.get_context("spawn")


def _execute_pool(tasks: list[Task], on_done: OnDone, workers: int, evaluator: str | None = None) -> None:
    from .lifeline import watch
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=_mp_context(), initializer=watch,
                               initargs=(os.getpid(),))
    try:
        futures = {pool.submit(run_tree, tree, h, evaluator): h for h, tree in tasks}
        for fut in as_completed(futures):
            h = futures[fut]
            try:
                out = fut.result()
            except Exception as exc:  # noqa: BLE001 - e.g. a worker process died (BrokenProcessPool)
                out = {"metrics": None, "error": one_line(exc), "wall_s": float("nan")}
            on_done(h, out)
    except BaseException:      # Ctrl-C, an error in on_done: stop the workers now, not after their run
        processes = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in processes:
            p.terminate()
        raise
    pool.shutdown(wait=True)


def _execute_dask(tasks: list[Task], on_done: OnDone, address: str, evaluator: str | None = None) -> None:
    from twin.errors import HevtwinError
    try:
        from dask.distributed import Client, as_completed as dask_completed
    except ImportError:
        raise HevtwinError("--scheduler needs Dask: pip install 'hevtwin[dask]'") from None
    try:
        client = Client(address, timeout=10)
    except (OSError, TimeoutError) as exc:
        raise HevtwinError(f"cannot reach the Dask scheduler at {address}: {one_line(exc)}") from None
    futures: dict = {}                  # future -> (hash, tree, attempt)
    try:
        for h, tree in tasks:
            futures[client.submit(run_tree, tree, h, evaluator, pure=False)] = (h, tree, 0)
        pending = dask_completed(list(futures))
        for fut in pending:
            h, tree, attempt = futures[fut]
            try:
                out = fut.result()
            except Exception as exc:  # noqa: BLE001 - run_tree never raises: the worker died or lost the task
                if attempt < DASK_RETRIES:
                    retry = client.submit(run_tree, tree, h, evaluator, pure=False)
                    futures[retry] = (h, tree, attempt + 1)
                    pending.add(retry)
                    continue
                out = {"metrics": None, "wall_s": float("nan"),
                       "error": f"worker lost ({attempt + 1} attempt{'s' if attempt else ''}): {one_line(exc)}"}
            on_done(h, out)
    except BaseException:
        for fut in futures:
            fut.cancel()
        raise
    finally:
        client.close()
