"""The tuning page's runs, each in its own worker process: a :class:`Slot` holds at most one
(starting a new run terminates the old one), the worker sends ("progress", t, t_end) messages and
then ("done", out) or ("error", text). Workers are forked from a forkserver that has Exudyn and the
twin already imported, so a new one starts in a few ms."""
from __future__ import annotations

import multiprocessing as mp
import threading
import time

from twin.errors import HevtwinError

from .ladder import Setting
from .measures import ecu_slips
from .report import one_line

#: the series a run hands to the page
PAGE_SERIES = ("t_s", "jerk_m_s3", "w_engine_rad_s", "T_mg1_Nm", "T_mg2_Nm", "a_vehicle_m_s2")

_ctx = None


def _context():
    """A forkserver context that preloads the twin (fast, clean worker processes)."""
    global _ctx
    if _ctx is None:
        method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        ctx = mp.get_context(method)
        if method == "forkserver":
            ctx.set_forkserver_preload(["twin.workflows.tune.jobs", "twin.api", "twin.simulate"])
        _ctx = ctx
    return _ctx


def _job_main(conn, payload: dict) -> None:
    """Worker process: one run, messages ("progress", t) ... then ("done", out) or ("error", text)."""
    try:
        import exudyn
        exudyn.config.suppressWarnings = True
        from twin import api
        sc = api.load_scenario(payload["scenario_path"], payload["overrides"])
        setting = Setting(**payload["setting"])
        last = [0.0]

        def progress(t, t_end):
            now = time.perf_counter()
            if now - last[0] > 0.1:
                last[0] = now
                conn.send(("progress", float(t), float(t_end)))

        res = api.run(sc, setting.run_overrides(), progress=progress)
        m = res.metrics
        out = {"metrics": {k: m.get(k) for k in ("j_max", "t_start", "t0", "tf", "t_release", "status", "message",
                                                   "wall_s", "sim_time_s", "real_time_factor", "ignored_keys")},
               "series": {k: [float(v) for v in res.series[k]] for k in PAGE_SERIES},
               "ecu_slips": ecu_slips(res.ecu_log["t"], setting.control_sample_s, setting.step_s)}
        conn.send(("done", out))
    except HevtwinError as exc:
        _send_quietly(conn, ("error", one_line(exc, 400)))
    except BaseException as exc:  # noqa: BLE001 - anything else is still reported to the page
        _send_quietly(conn, ("error", one_line(f"internal error: {type(exc).__name__}: {exc}", 400)))
    finally:
        try:
            conn.close()
        except OSError:
            pass


def _send_quietly(conn, msg) -> None:
    try:
        conn.send(msg)
    except OSError:
        pass                # the server is gone (or dropped this run): nobody to tell


class Slot:
    """At most one running worker process; starting a new run terminates the old one."""

    def __init__(self, name: str):
        self.name = name
        self.proc = None
        self.tag = None
        self._lock = threading.Lock()

    def start(self, tag, payload: dict, on_message) -> None:
        ctx = _context()
        parent, child = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_job_main, args=(child, payload), daemon=True, name=f"tune-{self.name}")
        with self._lock:
            old = self.proc
            self.proc, self.tag = proc, tag
        if old is not None:
            _stop(old)
        proc.start()
        child.close()
        threading.Thread(target=self._read, args=(proc, parent, tag, on_message), daemon=True).start()

    def busy_with(self):
        with self._lock:
            return self.tag if self.proc is not None and self.proc.is_alive() else None

    def cancel(self) -> None:
        with self._lock:
            old, self.proc, self.tag = self.proc, None, None
        if old is not None:
            _stop(old)

    def _read(self, proc, conn, tag, on_message) -> None:
        try:
            while True:
                try:
                    msg = conn.recv()
                except (EOFError, OSError):
                    if proc.exitcode not in (None, 0) and self.tag == tag:
                        on_message(tag, ("error", f"worker process ended (exit code {proc.exitcode})"))
                    break
                on_message(tag, msg)
                if msg[0] in ("done", "error"):
                    break
        finally:
            conn.close()
            proc.join(timeout=5)
            with self._lock:
                if self.proc is proc:
                    self.proc = None


def _stop(proc) -> None:
    if proc.is_alive():
        proc.terminate()
        proc.join(timeout=2)
        if proc.is_alive():
            proc.kill()
            proc.join(timeout=2)
