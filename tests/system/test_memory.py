"""No memory growth from run to run in one process (issue 13): each run's Exudyn system is freed."""
import os

import numpy as np

from twin import api


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def test_rss_does_not_grow_per_run():
    sc = api.load_scenario("scenarios/baseline.toml", {"engine.model": "mean", "simulation.end_time_s": 0.3})
    rss = []
    for _ in range(30):
        api.run(sc)
        rss.append(_rss_mb())
    slope = np.polyfit(np.arange(10, 30), rss[10:], 1)[0]
    # before the fix: ~0.7 MB per run of this length (each run's system stayed alive)
    assert slope < 0.2, f"RSS grows {slope:.3f} MB/run: {[round(x, 1) for x in rss]}"
