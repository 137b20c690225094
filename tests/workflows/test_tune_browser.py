"""End-to-end: the live tuning page in a real headless Chromium (Debian's /usr/bin/chromium).

The browser is driven over the Chrome DevTools Protocol with `websocket-client` (the `test`
extra): no driver binary and no browser download. Settings are changed with real mouse and
keyboard events where the control allows it. A screenshot is saved as
tests/artifacts/tune_page.png.
"""
from __future__ import annotations

import base64
import json
import os
import re
import shutil
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path

import pytest

CHROMIUM = "/usr/bin/chromium"
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"

pytestmark = pytest.mark.skipif(not os.path.exists(CHROMIUM),
                                reason=f"{CHROMIUM} is absent (Debian package 'chromium'; .ci/run installs it)")

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--remote-debugging-port=0", "--remote-debugging-address=127.0.0.1", "--window-size=1400,1250",
         "--hide-scrollbars"]


class CDP:
    """A minimal Chrome DevTools Protocol client over one page's websocket."""

    def __init__(self, ws_url: str):
        import websocket   # websocket-client
        self.ws = websocket.create_connection(ws_url, timeout=30, suppress_origin=True)
        self.n = 0
        self.console: list[str] = []

    def call(self, method: str, **params):
        self.n += 1
        my = self.n
        self.ws.send(json.dumps({"id": my, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == my:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            if msg.get("method") == "Runtime.exceptionThrown":
                self.console.append(json.dumps(msg["params"]["exceptionDetails"])[:500])
            elif msg.get("method") == "Runtime.consoleAPICalled":
                self.console.append(" ".join(str(a.get("value", a.get("description", ""))) for a in msg["params"]["args"]))

    def eval(self, expr: str):
        r = self.call("Runtime.evaluate", expression=expr, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"page error in {expr!r}: {r['exceptionDetails']}")
        return r["result"].get("value")

    def wait_for(self, expr: str, timeout: float = 30.0, what: str = ""):
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            try:
                v = self.eval(expr)
            except RuntimeError:          # e.g. the page is still loading: not there yet
                v = None
            if v:
                return v
            time.sleep(0.1)
        status = self.eval("document.getElementById('status').innerText")
        raise AssertionError(f"timed out waiting for {what or expr}; status: {status!r}; console: {self.console[-5:]}")

    def click(self, element_id: str):
        box = self.eval(f"(() => {{ const r = document.getElementById({element_id!r}).getBoundingClientRect();"
                        " return [r.left + r.width / 2, r.top + r.height / 2]; })()")
        for kind in ("mousePressed", "mouseReleased"):
            self.call("Input.dispatchMouseEvent", type=kind, x=box[0], y=box[1], button="left", clickCount=1)

    def type_into(self, element_id: str, text: str):
        """Click the field, select its content, type the text and press Enter (fires 'change')."""
        self.click(element_id)
        self.eval(f"document.getElementById({element_id!r}).select()")
        self.call("Input.insertText", text=text)
        for kind in ("keyDown", "keyUp"):
            self.call("Input.dispatchKeyEvent", type=kind, key="Enter", code="Enter", windowsVirtualKeyCode=13,
                      nativeVirtualKeyCode=13, **({"text": "\r"} if kind == "keyDown" else {}))

    def close(self):
        self.ws.close()


@pytest.fixture
def server():
    from twin.workflows.tune.server import TuneServer
    srv = TuneServer("scenarios/baseline.toml", {"engine.model": "mean"}, port=0).start()
    yield srv
    srv.stop()


@pytest.fixture
def browser():
    profile = tempfile.mkdtemp(prefix="hevtwin-chromium-")
    proc = subprocess.Popen([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", "about:blank"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        port = None
        t_end = time.monotonic() + 60
        lines = []
        while time.monotonic() < t_end and port is None:
            line = proc.stderr.readline()
            if not line:
                if proc.poll() is not None:
                    break
                continue
            lines.append(line)
            m = re.search(r"DevTools listening on ws://127\.0\.0\.1:(\d+)/", line)
            if m:
                port = int(m.group(1))
        assert port, f"chromium did not start its DevTools endpoint: {''.join(lines)[-2000:]}"
        # keep draining stderr so that chromium never blocks on a full pipe
        import threading
        threading.Thread(target=lambda: [None for _ in proc.stderr], daemon=True).start()
        pages = []
        for _ in range(100):
            pages = [t for t in json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list").read())
                     if t.get("type") == "page"]
            if pages:
                break
            time.sleep(0.1)
        cdp = CDP(pages[0]["webSocketDebuggerUrl"])
        cdp.call("Runtime.enable")
        cdp.call("Page.enable")
        yield cdp
        cdp.close()
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
        shutil.rmtree(profile, ignore_errors=True)


def _state(cdp):
    return cdp.eval("""(() => {
        const q = (s) => document.querySelector(s);
        const m = {};
        const r = {};
        for (const tr of document.querySelectorAll('#metrics tbody tr')) {
            m[tr.cells[0].innerText] = tr.cells[1].innerText; r[tr.cells[0].innerText] = tr.cells[2].innerText; }
        return {metrics_job: q('#metrics').dataset.job, errors_job: q('#errors').dataset.job,
                plot_job: q('#plot-jerk').dataset.job, points: +q('#plot-jerk').dataset.points,
                cand_path: (q('#plot-jerk path.cand') || {getAttribute: () => ''}).getAttribute('d'),
                ref_path: (q('#plot-jerk path.ref') || {getAttribute: () => ''}).getAttribute('d'),
                speed_cand: !!q('#plot-speed path.cand'), torque_cand: q('#plot-torque').querySelectorAll('path.cand').length,
                status: q('#status').innerText, state: q('#status').dataset.state, metrics: m, reference: r,
                verdict: q('#verdict').innerText,
                errors: [...document.querySelectorAll('#errors tbody tr')].map(tr => tr.cells[1].innerText)};
    })()""")


def _wait_job_done(cdp, job: int, with_errors: bool = True):
    cond = (f"document.getElementById('metrics').dataset.job === '{job}' && "
            f"document.getElementById('plot-jerk').dataset.job === '{job}'")
    if with_errors:
        cond += f" && document.getElementById('errors').dataset.job === '{job}'"
    cdp.wait_for(cond, timeout=45, what=f"run #{job} on the page")
    return _state(cdp)


def test_live_page_reruns_on_change_and_redraws(server, browser):
    cdp = browser
    cdp.call("Page.navigate", url=server.url)
    cdp.wait_for(f"location.href === {server.url!r} && document.readyState === 'complete'", timeout=30,
                 what="the page to load")
    first = _wait_job_done(cdp, 1)
    assert first["state"] == "done"
    assert first["points"] > 1000 and first["cand_path"] and first["ref_path"]
    assert first["torque_cand"] == 2 and first["speed_cand"]
    assert float(first["metrics"]["j_max [m/s³]"]) > 1.0
    assert "%" in first["errors"][0]

    # 1) a scenario parameter: torque compensation on (a real mouse click on the checkbox)
    cdp.click("control.compensation")
    second = _wait_job_done(cdp, 2)
    assert cdp.eval("document.getElementById('control.compensation').checked") is True
    assert second["metrics"]["j_max [m/s³]"] != first["metrics"]["j_max [m/s³]"]
    assert second["cand_path"] != first["cand_path"]          # the plot was redrawn with new data
    assert second["reference"]["j_max [m/s³]"] != first["reference"]["j_max [m/s³]"]   # new parameters, new reference

    # 2) a solver setting typed into the step field: h = 2.5e-4 s (the default is 5e-4)
    cdp.type_into("step_s", "2.5e-4")
    third = _wait_job_done(cdp, 3)
    assert "h=0.00025" in third["status"]
    assert third["cand_path"] != second["cand_path"]
    assert third["reference"] == second["reference"]          # same parameters: the cached reference
    assert third["metrics"]["solver wall [s]"] != second["metrics"]["solver wall [s]"]

    ARTIFACTS.mkdir(exist_ok=True)
    shot = cdp.call("Page.captureScreenshot", format="png", captureBeyondViewport=True)
    (ARTIFACTS / "tune_page.png").write_bytes(base64.b64decode(shot["data"]))
    assert (ARTIFACTS / "tune_page.png").stat().st_size > 20_000

    # 3) a run that diverges shows its error in the page
    cdp.eval("(() => { const s = document.getElementById('integrator'); s.value = 'rk44';"
             " s.dispatchEvent(new Event('change')); })()")
    cdp.type_into("step_s", "5e-5")
    cdp.wait_for("document.getElementById('status').dataset.state === 'failed'", timeout=45,
                 what="the failed run's error")
    st = _state(cdp)
    assert "diverged" in st["status"] and "t = " in st["status"]
    assert st["plot_job"] == ""                               # no candidate trace is drawn for it
    assert cdp.console == [] or not any("Error" in c for c in cdp.console), cdp.console
    shot = cdp.call("Page.captureScreenshot", format="png")
    (ARTIFACTS / "tune_page_failed.png").write_bytes(base64.b64decode(shot["data"]))
