"""Draw a run's figures in forked processes.

Drawing the two PNGs of a results folder is most of ``hevtwin run``'s wall time (matplotlib's
import and its drawing, ~0.6 s and ~0.8 s a figure). :class:`FigureWorkers` forks its workers
when it is made, and each imports matplotlib then, so ``hevtwin run`` makes one *before* it
simulates: the workers' imports overlap the simulation, and the figures are drawn side by side.
Without fork the figures are drawn in this process, one after the other.
"""
from __future__ import annotations

import multiprocessing as mp
from pathlib import Path
from typing import Callable


def _warm() -> None:
    import twin.plotting  # noqa: F401  (matplotlib, while the parent simulates)


def _draw(function: str, result, path: str, kwargs: dict) -> str:
    from twin import plotting
    getattr(plotting, function)(result, path, **kwargs)
    return path


class FigureWorkers:
    """``with FigureWorkers() as fw: ... wait = fw.start([(function name in twin.plotting, result, path, kwargs)]); wait()``.

    Each worker is a forked process that imports matplotlib as it starts; ``add()`` forks one
    more (``hevtwin run`` forks one before its solver imports and one before it simulates, so
    neither import competes with the other for the two cores)."""

    def __init__(self, workers: int = 2):
        self._pools: list = []
        self._fork = "fork" in mp.get_all_start_methods()
        for _ in range(workers):
            self.add()

    def add(self) -> None:
        """Fork one more worker (nothing without fork: the figures are then drawn in this process)."""
        if self._fork:
            self._pools.append(mp.get_context("fork").Pool(1, initializer=_warm))

    def start(self, jobs: list[tuple[str, object, str | Path, dict]]) -> Callable[[], None]:
        """Start drawing every job (the slowest first, by its order); returns the function that
        waits until all are written (and raises a worker's exception). Without workers the jobs
        are drawn here, now."""
        if not self._pools:
            for fn, result, path, kw in jobs:
                _draw(fn, result, str(path), kw)
            return lambda: None
        pending = [self._pools[i % len(self._pools)].apply_async(_draw, (fn, result, str(path), kw))
                   for i, (fn, result, path, kw) in enumerate(jobs)]

        def wait() -> None:
            for job in pending:
                job.get()
        return wait

    def close(self) -> None:
        for pool in self._pools:
            pool.close()
            pool.join()
        self._pools = []

    def terminate(self) -> None:
        for pool in self._pools:
            pool.terminate()
            pool.join()
        self._pools = []

    def __enter__(self) -> "FigureWorkers":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.terminate()
