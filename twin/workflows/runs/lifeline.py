"""Worker processes die with their study: a pool worker watches the study process.

Two independent guards, installed by :func:`watch` (the pool's initializer):

* Linux ``prctl(PR_SET_PDEATHSIG, SIGKILL)``: the kernel kills the worker as
  soon as its parent exits. A pool worker's parent is the multiprocessing
  forkserver, which itself exits when the study process dies (it watches an
  "alive" pipe from the study), so even a SIGKILL of the study takes the
  workers down; it works while a worker sits inside a long compiled call.
* A daemon thread polling the study's PID every ``period_s`` seconds (a dead
  or zombie study: ``os._exit``), which also covers the spawn start method
  and systems without prctl.
"""
from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time

PR_SET_PDEATHSIG = 1
PERIOD_S = 0.25


def alive(pid: int) -> bool:
    """True while process ``pid`` exists and is not a zombie (killed but not yet reaped)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:       # exists, owned by someone else
        return True
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            state = fh.read().rsplit(b")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True               # no /proc: os.kill is all we know
    return state not in (b"Z", b"X")


def die_with_parent() -> bool:
    """Ask the kernel to SIGKILL this process when its parent exits (Linux); False where unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def watch(study_pid: int, period_s: float = PERIOD_S) -> None:
    """Pool initializer: exit this worker as soon as the study process ``study_pid`` is gone."""
    parent = os.getppid()
    die_with_parent()
    if not alive(parent) or not alive(study_pid):      # died before the guard was in place
        os._exit(1)

    def poll() -> None:
        while alive(study_pid):
            time.sleep(period_s)
        os._exit(1)

    threading.Thread(target=poll, name="hevtwin-lifeline", daemon=True).start()
