"""The progress bar of a batch of runs."""
from __future__ import annotations

import sys
import time
from typing import TextIO


def _hms(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


class Progress:
    """`[#####.....] 12/40 30% 0:05 elapsed, ETA 0:12` on stderr.

    Redrawn in place when the stream is a terminal; otherwise one line per
    10 % of the runs (logs stay short).
    """

    def __init__(self, total: int, stream: TextIO | None = None, label: str = "runs"):
        self.total, self.done, self.errors, self.label = total, 0, 0, label
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self._decile = 0

    def line(self) -> str:
        el = time.perf_counter() - self.t0
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(24 * frac)
        eta = _hms(el / self.done * (self.total - self.done)) if self.done else "?"
        err = f", {self.errors} failed" if self.errors else ""
        return (f"[{bar:<24}] {self.done}/{self.total} {self.label} {100 * frac:3.0f}%  "
                f"{_hms(el)} elapsed, ETA {eta}{err}")

    def update(self, failed: bool = False) -> None:
        self.done += 1
        self.errors += bool(failed)
        if self.tty:
            self.stream.write("\r" + self.line() + "\x1b[K")
            if self.done == self.total:
                self.stream.write("\n")
        else:
            decile = int(10 * self.done / self.total) if self.total else 10
            if decile > self._decile or self.done == self.total:
                self._decile = decile
                self.stream.write(self.line() + "\n")
        self.stream.flush()
