"""One study per output folder: a lock file holding the owner's PID and host.

``acquire(folder)`` creates ``folder/.study.lock`` exclusively (O_EXCL). If it
exists and its PID is alive on this host, the folder is busy: a one-line
:class:`HevtwinError`. A lock whose PID is dead (the study was killed) is
stale: it is taken over, and the caller is told so. A lock from another host
cannot be checked and is treated as busy (delete it by hand if that study is
gone).
"""
from __future__ import annotations

import os
import socket
from pathlib import Path

from twin.errors import HevtwinError

from .lifeline import alive

LOCK = ".study.lock"


class FolderLock:
    def __init__(self, folder: Path):
        self.path = Path(folder) / LOCK
        self.taken_over: int | None = None      # PID of a stale lock this one replaced

    def _owner(self) -> tuple[int | None, str]:
        try:
            pid, host = (self.path.read_text(encoding="utf-8").split() + ["", ""])[:2]
            return int(pid), host
        except (OSError, ValueError):
            return None, ""                     # vanished, or half-written by a dying owner

    def acquire(self) -> "FolderLock":
        me = f"{os.getpid()} {socket.gethostname()}\n"
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                pid, host = self._owner()
                if pid is not None and (host != socket.gethostname() or alive(pid)) and pid != os.getpid():
                    where = f" on {host}" if host != socket.gethostname() else ""
                    raise HevtwinError(f"{self.path.parent} is in use by another study (PID {pid}{where}, "
                                       f"lock file {self.path}); wait for it or choose another --out") from None
                self.taken_over = pid
                try:                            # stale: its owner is dead
                    self.path.unlink()
                except FileNotFoundError:
                    pass
                continue
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(me)
            return self
        raise HevtwinError(f"cannot take the lock {self.path} (another study keeps taking it)")

    def release(self) -> None:
        if self._owner()[0] == os.getpid():
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass

    def __enter__(self) -> "FolderLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
