"""Studies under kills and concurrency: workers die with their study, a lost Dask worker,
two studies on one folder (lock), resume on a damaged table."""
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from twin.outdir import MANIFEST

from twin.workflows.runs import executors
from twin.workflows.runs.table import read_table
from twin.workflows.study.study import run_study

psutil = pytest.importorskip("psutil")

ROOT = Path(__file__).resolve().parents[2]
BASE = json.dumps(str(ROOT / "scenarios" / "baseline.toml"))
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def sweep_study(tmp: Path, values, end_time_s: float = 1.0, name: str = "sweep.toml") -> Path:
    p = tmp / name
    p.write_text(f"""
base = {BASE}
[fixed]
"simulation.end_time_s" = {end_time_s}
"engine.model" = "mean"
[sweep]
"engine.coolant_temp_C" = {json.dumps(list(values))}
""")
    return p


def cli(*args) -> list[str]:
    return [sys.executable, "-m", "twin.workflows.cli", *map(str, args)]


def wait_for(cond, timeout_s: float, step_s: float = 0.05):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        v = cond()
        if v:
            return v
        time.sleep(step_s)
    return cond()


def test_sigkill_of_a_study_leaves_no_worker_behind(tmp_path):
    study = sweep_study(tmp_path, range(20, 100, 5), end_time_s=2.0)
    proc = subprocess.Popen(cli("study", study, "--workers", "2", "--out", tmp_path / "out"), env=ENV,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        parent = psutil.Process(proc.pid)
        # the pool's workers (children of the forkserver), the forkserver and the resource tracker
        kids = wait_for(lambda: (lambda c: c if len(c) >= 4 else None)(parent.children(recursive=True)), 60)
        assert kids, "the study did not start its worker processes"
        # at least one run finished: the workers are past their imports and simulating
        assert wait_for(lambda: len(read_table(tmp_path / "out" / "results.csv")) >= 1
                        if (tmp_path / "out" / "results.csv").is_file() else False, 60)
        kids = parent.children(recursive=True)
        for p in kids:
            p.info_name = " ".join(p.cmdline()[-2:])[-40:]
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    t0, last = time.monotonic(), {}

    def all_gone():
        for p in kids:
            if p.pid not in last and not (p.is_running() and p.status() != psutil.STATUS_ZOMBIE):
                last[p.pid] = (p.info_name, round(time.monotonic() - t0, 2))
        return len(last) == len(kids)
    wait_for(all_gone, 5, 0.01)
    alive = [p for p in kids if p.pid not in last]
    for p in alive:
        p.kill()
    assert not alive, f"{len(alive)} of {len(kids)} processes outlived the study: {[p.pid for p in alive]}"
    print(f"processes gone after SIGKILL of the study [s]: {sorted(last.values(), key=lambda x: x[1])}")


# --- a Dask worker dies mid-study -------------------------------------------------------------
def kill_a_busy_worker(cluster, killed: list, timeout_s: float = 60.0) -> None:
    """SIGKILL the first worker process the scheduler shows running a task (once)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            busy = [ws.pid for ws in list(cluster.scheduler.workers.values()) if ws.processing]
        except RuntimeError:          # the scheduler changed the dict meanwhile
            busy = []
        if busy:
            os.kill(busy[0], signal.SIGKILL)
            killed.append(busy[0])
            return
        time.sleep(0.005)


def run_with_a_kill(cluster, study, out, **kw):
    import threading
    killed: list = []
    killer = threading.Thread(target=kill_a_busy_worker, args=(cluster, killed))
    killer.start()
    try:
        summary = run_study(study, out=out, scheduler=cluster.scheduler_address, progress=io.StringIO(), **kw)
    finally:
        killer.join()
    assert killed, "no worker was seen running a task"
    return summary


def test_dask_worker_killed_mid_study_retry_or_failed_row_then_resume(tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    import dask
    study = sweep_study(tmp_path, [25, 45, 65, 85], end_time_s=2.0)
    # allowed-failures 0: the scheduler gives up on a task at its first worker death, so the
    # study's own handling (retry once, else a failed row) is what is tested
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}), \
            distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                     dashboard_address=None) as cluster:
        monkeypatch.setattr(executors, "DASK_RETRIES", 0)
        first = run_with_a_kill(cluster, study, tmp_path / "out")
        rows = read_table(first.table)
        failed = [r for r in rows if r["status"] == "error"]
        assert first.runs == 4 and 1 <= len(failed) < 4           # the study completed around the loss
        assert all(r["error"].startswith("worker lost (1 attempt): KilledWorker") for r in failed), failed
        assert all(r["scenario_hash"] for r in failed)
        monkeypatch.setattr(executors, "DASK_RETRIES", 1)
        again = run_study(study, out=tmp_path / "out", scheduler=cluster.scheduler_address, resume=True,
                          progress=io.StringIO())
        assert (again.executed, again.reused, again.ok) == (len(failed), 4 - len(failed), 4)
        retried = run_with_a_kill(cluster, study, tmp_path / "out2")      # with the retry: no row lost
        assert retried.ok == 4 and retried.errors == 0


# --- one study per output folder ------------------------------------------------------------
def test_second_study_on_a_busy_folder_refuses_in_one_line(tmp_path):
    """The first study is another process holding the folder's lock as a running study does (and
    keeping it until the test ends, however slow the machine), so the second study meets it."""
    study, out = sweep_study(tmp_path, [20, 30]), tmp_path / "out"
    out.mkdir()
    (out / MANIFEST).write_text('{"written_by": "hevtwin", "files": []}\n')
    hold = ("import sys, time; from pathlib import Path; from twin.workflows.runs.lock import FolderLock\n"
            "with FolderLock(Path(sys.argv[1])):\n    print('held', flush=True); time.sleep(600)\n")
    first = subprocess.Popen([sys.executable, "-c", hold, str(out)], env=ENV, stdout=subprocess.PIPE, text=True)
    try:
        assert first.stdout.readline().strip() == "held"
        second = subprocess.run(cli("study", study, "--workers", "1", "--out", out), env=ENV,
                                capture_output=True, text=True, timeout=300)
        assert first.poll() is None
    finally:
        first.kill()
        first.wait()
    assert second.returncode == 2
    # (a fresh checkout's first process also says once that it compiles the numba kernels)
    err = "\n".join(ln for ln in second.stderr.strip().splitlines() if "compiling the numba kernels" not in ln)
    assert "\n" not in err and "Traceback" not in err
    assert f"is in use by another study (PID {first.pid}" in err and ".study.lock" in err


def test_a_stale_lock_is_taken_over(tmp_path):
    from twin.workflows.runs.lock import FolderLock
    out = tmp_path / "out"
    out.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (out / ".study.lock").write_text(f"{dead.pid} {__import__('socket').gethostname()}\n")
    log = io.StringIO()
    summary = run_study(sweep_study(tmp_path, [85], end_time_s=0.3), out=out, workers=1, progress=log, report=False)
    assert summary.runs == 1 and summary.errors == 0
    assert f"took over the stale lock of PID {dead.pid}" in log.getvalue()
    assert not (out / ".study.lock").exists()                   # released at the end
    with FolderLock(out) as lock:                               # and this process's own lock is busy for others
        assert (out / ".study.lock").read_text().split()[0] == str(os.getpid())
        assert lock.taken_over is None


# --- resume on a damaged table ---------------------------------------------------------------
def test_resume_on_a_truncated_and_corrupted_table_keeps_every_complete_row(tmp_path, monkeypatch):
    calls = []
    real = executors.run_tree
    monkeypatch.setattr(executors, "run_tree", lambda tree, h=None: (calls.append(h), real(tree, h))[1])
    study, out = sweep_study(tmp_path, [25, 45, 65, 85, 105], end_time_s=0.3), tmp_path / "out"
    fresh = read_table(run_study(study, out=out, workers=1, progress=io.StringIO(), report=False).table)
    table = out / "results.csv"
    lines = table.read_text().splitlines(keepends=True)          # header + 5 rows
    assert len(lines) == 6
    lines[2] = lines[2][:40] + "\x00\x00garbage\n"               # a garbled row in the middle
    original = "".join(lines[:-1]) + lines[-1][:-25]             # and the last row cut off mid-write
    table.write_text(original)
    calls.clear()
    log = io.StringIO()
    summary = run_study(study, out=out, workers=1, resume=True, progress=log, report=False)
    notes = [ln for ln in log.getvalue().splitlines() if "damaged" in ln]
    assert len(notes) == 1 and "2 damaged lines" in notes[0] and "line 3" in notes[0] and "line 6" in notes[0]
    assert (out / "results.csv.damaged").read_text() == original       # nothing is lost
    assert (summary.executed, summary.reused) == (2, 3)
    assert sorted(calls) == sorted([fresh[1]["scenario_hash"], fresh[4]["scenario_hash"]])
    timing = ("wall_s", "sim_wall_s", "real_time_factor")
    strip = lambda rows: [{k: v for k, v in r.items() if k not in timing} for r in rows]  # noqa: E731
    assert strip(read_table(summary.table)) == strip(fresh)


def test_resume_on_a_table_cut_inside_its_header_reruns_everything(tmp_path):
    study, out = sweep_study(tmp_path, [85], end_time_s=0.3), tmp_path / "out"
    from twin import outdir
    outdir.claim(out)                            # a hevtwin folder whose table was cut inside the header
    outdir.adopt(out / "results.csv")
    (out / "results.csv").write_text("run,study,fac")
    log = io.StringIO()
    summary = run_study(study, out=out, workers=1, resume=True, progress=log, report=False)
    assert summary.executed == 1 and "1 damaged line (line 1: cut off" in log.getvalue()
