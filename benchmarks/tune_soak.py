"""Soak of the live tuning page: RSS of the server process over N page changes.

    python benchmarks/tune_soak.py [--changes 200]

Starts the tune server on 127.0.0.1 (mean engine), posts N page changes (alternating solver
steps and spectral radii, as a user clicking through the form), waits for each job to finish,
and prints the server's RSS after 10 and after N changes. Loopback only; bounded in count.
"""
from __future__ import annotations

import argparse
import json
import time
import urllib.request

import psutil


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--changes", type=int, default=200)
    args = ap.parse_args()
    from twin.workflows.tune.server import TuneServer
    srv = TuneServer("scenarios/baseline.toml", {"engine.model": "mean", "simulation.end_time_s": 0.6},
                     port=0).start()
    me = psutil.Process()
    rss = {}
    try:
        steps = (1e-4, 2e-4, 2.5e-4, 5e-4)
        for k in range(args.changes):
            body = {"solver": {"step_s": steps[k % len(steps)], "spectral_radius": 0.6 + 0.1 * (k % 3)},
                    "scenario": {}}
            req = urllib.request.Request(srv.url + "api/run", data=json.dumps(body).encode(),
                                         headers={"Content-Type": "application/json"})
            job = json.loads(urllib.request.urlopen(req, timeout=30).read())["job"]
            t0 = time.time()
            while time.time() - t0 < 60:
                st = json.loads(urllib.request.urlopen(f"{srv.url}api/job/{job}", timeout=30).read())
                if st.get("state") not in ("running", None):
                    break
                time.sleep(0.05)
            if k + 1 in (10, args.changes):
                rss[k + 1] = me.memory_info().rss / 2**20
                print(f"after {k + 1} page changes: server RSS {rss[k + 1]:.1f} MB (last job {st.get('state')})",
                      flush=True)
    finally:
        srv.stop()
    print(f"growth {rss[args.changes] - rss[10]:+.1f} MB over {args.changes - 10} changes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
