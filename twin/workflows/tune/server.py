"""Live solver-tuning page: ``hevtwin tune SCENARIO --serve [--port N]``.

A plain-stdlib HTTP server (``http.server``, bound to 127.0.0.1 only) serves one
hand-written page (``twin/workflows/tune/static/index.html``, inline SVG plots, no
dependency) and a small JSON API:

    GET  /                 the page
    GET  /api/config       scenario, form defaults and choices, reference setting, tolerances
    POST /api/run          {"solver": {...}, "scenario": {...}} -> {"job": id}
    GET  /api/job/<id>?have=cand,ref
                           state of a job: candidate run, reference run, errors
                           (blocks the page already holds are left out)

Every run happens in its own worker process (one model per process; processes are
forked from a forkserver that has Exudyn and the twin already imported, so a new
one starts in a few ms). A new request supersedes the older one: the running
candidate process is terminated and its job reported ``superseded``. The
reference (the tune reference setting at the page's scenario parameters) runs in
a second worker at the same time and is cached per set of scenario parameters,
so changing only solver settings never re-runs it.
"""
from __future__ import annotations

import itertools
import json
import math
import sys
import threading
import time
from dataclasses import asdict, replace
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, urlparse

from twin.errors import HevtwinError, ScenarioError
from twin.result import jsonable as _jsonable

from .jobs import Slot, _context
from .ladder import Setting, base_setting, reference_setting, validate_setting
from .measures import ERROR_DEFINITION, compare
from .recommend import Row, Tolerances, evaluate
from .report import one_line

STATIC = Path(__file__).resolve().parent / "static"

#: scenario keys the page may change, with their form control
PAGE_KEYS = {
    "engine.initial_crank_angle_deg": "ICA [deg]",
    "engine.ivc_deg": "IVC [deg after BDC]",
    "control.scurve_a": "S-curve a [1/s]",
    "control.scurve_b": "S-curve b [rad/s²]",
    "control.scurve_c": "S-curve c [s]",
    "control.compensation": "torque compensation",
    "operating_point.name": "operating point",
}
MAX_JOBS_KEPT = 50
MAX_REFS_KEPT = 16

# --- jobs ------------------------------------------------------------------------------------


class Runner:
    """Jobs (candidate runs) and cached references; thread-safe."""

    def __init__(self, scenario_path: str, base_overrides: dict, reference: Setting,
                 tolerances: Tolerances):
        from twin import api
        self.scenario_path = str(scenario_path)
        self.base_overrides = dict(base_overrides)
        self.sc = api.load_scenario(self.scenario_path, self.base_overrides)
        self.reference = reference
        tol = tolerances
        if tol.t_start is None:
            tol = replace(tol, t_start=self.sc["control.sample_time_s"])
        self.tol = tol
        self.lock = threading.RLock()
        self.submit_lock = threading.Lock()
        self.jobs: dict[int, dict] = {}
        self.refs: dict[str, dict] = {}      # physics key -> {"state", "out"/"error", "progress"}
        self.ids = itertools.count(1)
        self.latest = 0
        self.cand = Slot("candidate")
        self.ref_slot = Slot("reference")

    # -- the page's defaults --
    def config(self) -> dict:
        sc = self.sc
        base = base_setting(sc)
        from twin.scenario import SCHEMA
        return _jsonable({
            "scenario": self.scenario_path, "engine_model": sc["engine.model"],
            "solver": asdict(base),
            "scenario_values": {k: sc[k] for k in PAGE_KEYS},
            "labels": PAGE_KEYS,
            "integrators": list(SCHEMA["solver.integrator"].choices),
            "operating_points": list(SCHEMA["operating_point.name"].choices),
            "reference": asdict(self.reference), "reference_label": self.reference.label(),
            "tolerances": asdict(self.tol),
            "error_definition": ERROR_DEFINITION,
        })

    # -- submitting --
    def parse(self, body: dict) -> tuple[Setting, dict, list[str]]:
        """(setting, scenario overrides, warnings); raises ScenarioError for bad input."""
        sv = body.get("solver") or {}
        base = base_setting(self.sc)
        try:
            setting = Setting(
                integrator=str(sv.get("integrator", base.integrator)),
                step_s=float(sv.get("step_s", base.step_s)),
                spectral_radius=float(sv.get("spectral_radius", base.spectral_radius)),
                control_sample_s=float(sv.get("control_sample_s", base.control_sample_s)),
                output_sample_s=float(sv.get("output_sample_s", base.output_sample_s)))
        except (TypeError, ValueError) as exc:
            raise ScenarioError(f"solver settings: {exc}") from None
        scen = body.get("scenario") or {}
        unknown = sorted(set(scen) - set(PAGE_KEYS))
        if unknown:
            raise ScenarioError(f"the page cannot change {', '.join(unknown)}")
        overrides = {**self.base_overrides, **scen}
        self.sc.with_overrides(scen).with_overrides(setting.overrides())   # names a bad key or value
        warnings = []
        if setting.output_sample_s < setting.step_s * (1 - 1e-6):
            # the solver records at most once per step anyway: say so and carry on
            warnings.append(f"output sample time raised from {setting.output_sample_s:g} s to the step "
                            f"{setting.step_s:g} s")
            setting = replace(setting, output_sample_s=setting.step_s)
        for p in validate_setting(setting):
            if "shorter than" in p or "unknown" in p or "outside" in p:
                raise ScenarioError(p)
            warnings.append(p + " (non-uniform sampling: the ladder never uses this)")
        return setting, overrides, warnings

    def physics_key(self, overrides: dict) -> str:
        return json.dumps({k: overrides[k] for k in sorted(overrides)}, sort_keys=True, default=str)

    def submit(self, body: dict) -> int:
        # one submission at a time (two tabs, two HTTP threads): the newest job is always the one
        # whose process is started last, so it is never the one terminated
        with self.submit_lock:
            return self._submit(body)

    def _submit(self, body: dict) -> int:
        with self.lock:
            job_id = next(self.ids)
            self.latest = job_id
            for old in self.jobs.values():
                if old["state"] == "running":
                    old["state"] = "superseded"
            job = {"id": job_id, "state": "running", "submitted": time.time(), "progress": 0.0,
                   "candidate": None, "error": None, "warnings": [], "errors": None, "setting": None}
            self.jobs[job_id] = job
            while len(self.jobs) > MAX_JOBS_KEPT:
                self.jobs.pop(min(self.jobs))
        try:
            setting, overrides, warnings = self.parse(body)
        except HevtwinError as exc:
            with self.lock:
                job.update(state="failed", error=one_line(exc, 400), ref_key=None)
            self.cand.cancel()
            return job_id
        key = self.physics_key(overrides)
        with self.lock:
            job.update(setting=asdict(setting), label=setting.label(), warnings=warnings, ref_key=key,
                       overrides={k: v for k, v in overrides.items() if k in PAGE_KEYS})
        self.cand.start(("cand", job_id), {"scenario_path": self.scenario_path, "overrides": overrides,
                                           "setting": asdict(setting)}, self._on_message)
        self._ensure_reference(key, overrides)
        return job_id

    def _ensure_reference(self, key: str, overrides: dict) -> None:
        with self.lock:
            ref = self.refs.get(key)
            if ref is not None and ref["state"] in ("done", "failed"):
                return
            if ref is not None and self.ref_slot.busy_with() == ("ref", key):
                return
            for k, r in list(self.refs.items()):     # a reference for older parameters is stale
                if r["state"] == "running" and k != key:
                    del self.refs[k]
            self.refs[key] = {"state": "running", "progress": 0.0}
            while len(self.refs) > MAX_REFS_KEPT:
                self.refs.pop(next(iter(self.refs)))
        self.ref_slot.start(("ref", key), {"scenario_path": self.scenario_path, "overrides": overrides,
                                           "setting": asdict(self.reference)}, self._on_message)

    def _on_message(self, tag, msg) -> None:
        kind, ident = tag
        with self.lock:
            if kind == "cand":
                job = self.jobs.get(ident)
                if job is None or job["state"] != "running":
                    return                      # superseded or forgotten: a stale result is dropped
                if msg[0] == "progress":
                    job["progress"] = msg[1]
                elif msg[0] == "done":
                    job.update(state="done", candidate=msg[1])
                else:
                    job.update(state="failed", error=msg[1])
            else:
                ref = self.refs.get(ident)
                if ref is None or ref["state"] != "running":
                    return
                if msg[0] == "progress":
                    ref["progress"] = msg[1]
                elif msg[0] == "done":
                    ref.update(state="done", out=msg[1])
                else:
                    ref.update(state="failed", error=msg[1])

    # -- reading --
    def status(self, job_id: int, have: set[str]) -> dict:
        with self.lock:
            job = self.jobs.get(job_id)
            if job is None:
                raise KeyError(job_id)
            ref = self.refs.get(job.get("ref_key")) if job.get("ref_key") else None
            out = {k: job[k] for k in ("id", "state", "progress", "error", "warnings", "setting") if k in job}
            out["label"] = job.get("label")
            out["latest"] = self.latest
            out["reference_state"] = None if ref is None else ref["state"]
            out["reference_progress"] = None if ref is None else ref.get("progress")
            out["reference_error"] = None if ref is None else ref.get("error")
            cand = job.get("candidate")
            ref_out = ref.get("out") if ref is not None else None
            if cand is not None:
                out["metrics"] = cand["metrics"]
                out["ecu_slips"] = cand["ecu_slips"]
                if "cand" not in have:
                    out["candidate"] = _page_series(cand["series"])
            if ref_out is not None:
                out["reference_metrics"] = ref_out["metrics"]
                if "ref" not in have:
                    out["reference"] = _page_series(ref_out["series"])
            if cand is not None and ref_out is not None:
                if job["errors"] is None:
                    job["errors"] = self._errors(Setting(**job["setting"]), cand, ref_out)
                out["errors"] = job["errors"]
        return _jsonable(out)

    def _errors(self, setting: Setting, cand: dict, ref: dict) -> dict:
        """The tune error figures of a candidate against its reference (same functions as the ladder)."""
        import numpy as np
        as_np = lambda o: {"metrics": o["metrics"], "series": {k: np.asarray(v) for k, v in o["series"].items()}}
        errs, detail = compare(as_np(ref), as_np(cand))
        row = Row(setting=setting, status=cand["metrics"]["status"], j_max=cand["metrics"]["j_max"], errors=errs,
                       growing={k: d.growing for k, d in detail.items()})
        evaluate(row, self.tol, ref["metrics"]["status"])
        return {"values": errs, "at_s": {k: d.t_at_s for k, d in detail.items()}, "failed": row.failed,
                "unstable": row.status == "unstable", "qualifies": not row.failed and row.status != "unstable",
                "tolerances": asdict(self.tol)}

    def close(self) -> None:
        self.cand.cancel()
        self.ref_slot.cancel()


def _page_series(series: dict, max_points: int = 3000) -> dict:
    """Series for drawing: every k-th point so that at most max_points remain, 6 significant digits."""
    n = len(series["t_s"])
    k = max(1, math.ceil(n / max_points))
    return {name: [float(f"{v:.6g}") for v in vals[::k]] for name, vals in series.items()}


# --- HTTP ------------------------------------------------------------------------------------


class _Handler(BaseHTTPRequestHandler):
    runner: Runner = None     # set on the subclass
    server_version = "hevtwin-tune/1"

    def log_message(self, fmt, *args):       # quiet: the page polls
        pass

    def _send(self, code: int, body: bytes, ctype: str) -> None:
        try:
            self.send_response(code)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)
        except (BrokenPipeError, ConnectionResetError):
            pass                      # the page went away (reload, closed tab): nothing to answer

    def _json(self, obj, code: int = 200) -> None:
        self._send(code, json.dumps(obj).encode(), "application/json")

    def do_GET(self):  # noqa: N802
        url = urlparse(self.path)
        try:
            if url.path in ("/", "/index.html"):
                self._send(200, (STATIC / "index.html").read_bytes(), "text/html; charset=utf-8")
            elif url.path == "/api/config":
                self._json(self.runner.config())
            elif url.path.startswith("/api/job/"):
                job_id = int(url.path.rsplit("/", 1)[1])
                have = set(",".join(parse_qs(url.query).get("have", [""])).split(",")) - {""}
                self._json(self.runner.status(job_id, have))
            else:
                self._json({"error": "not found"}, HTTPStatus.NOT_FOUND)
        except (KeyError, ValueError):
            self._json({"error": "no such job"}, HTTPStatus.NOT_FOUND)

    def do_POST(self):  # noqa: N802
        url = urlparse(self.path)
        if url.path != "/api/run":
            self._json({"error": "not found"}, HTTPStatus.NOT_FOUND)
            return
        try:
            n = int(self.headers.get("Content-Length") or 0)
            body = json.loads(self.rfile.read(n) or b"{}")
            if not isinstance(body, dict):
                raise ValueError("expected a JSON object")
        except ValueError as exc:
            self._json({"error": f"bad request: {exc}"}, HTTPStatus.BAD_REQUEST)
            return
        try:
            self._json({"job": self.runner.submit(body)})
        except Exception as exc:  # noqa: BLE001 - the page shows it; the server keeps serving
            print(f"hevtwin tune: internal error on /api/run: {type(exc).__name__}: {exc}", file=sys.stderr)
            self._json({"error": one_line(f"internal error: {type(exc).__name__}: {exc}")},
                       HTTPStatus.INTERNAL_SERVER_ERROR)


class TuneServer:
    """The page's server; ``start()`` runs it in a background thread (tests), ``serve_forever()``
    in the caller's thread (CLI)."""

    def __init__(self, scenario_path: str, overrides: dict | None = None, *, host: str = "127.0.0.1",
                 port: int = 0, tolerances: Tolerances | None = None, reference: Setting | None = None):
        if host not in ("127.0.0.1", "localhost", "::1"):
            raise ScenarioError("the tuning page binds to 127.0.0.1 only")
        from twin import api
        sc = api.load_scenario(scenario_path, overrides or {})
        reference = reference or reference_setting(base_setting(sc))
        self.runner = Runner(scenario_path, overrides or {}, reference, tolerances or Tolerances())
        handler = type("Handler", (_Handler,), {"runner": self.runner})
        try:
            self.httpd = ThreadingHTTPServer(("127.0.0.1", port), handler)
        except OSError as exc:
            raise ScenarioError(f"cannot listen on 127.0.0.1:{port} ({exc.strerror or exc}); try --port 0") from None
        self.httpd.daemon_threads = True
        self.port = self.httpd.server_address[1]
        self.url = f"http://127.0.0.1:{self.port}/"
        self._thread = None
        _context()

    def start(self) -> "TuneServer":
        self._thread = threading.Thread(target=self.httpd.serve_forever, daemon=True, name="tune-http")
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        self.httpd.serve_forever()

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        self.runner.close()
        if self._thread is not None:
            self._thread.join(timeout=5)


def serve(scenario_path: str, overrides: dict, port: int = 8765, tolerances=None, reference=None) -> int:
    import signal
    srv = TuneServer(scenario_path, overrides, port=port, tolerances=tolerances, reference=reference)

    def _terminate(signum, frame):
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, _terminate)       # stop the worker processes on `kill` too
    print(f"hevtwin tune: live page at {srv.url}  (127.0.0.1 only; Ctrl-C stops)", flush=True)
    try:
        srv.serve_forever()
    except KeyboardInterrupt:
        print("hevtwin tune: stopped", file=sys.stderr)
    finally:
        srv.httpd.server_close()
        srv.runner.close()
    return 0
