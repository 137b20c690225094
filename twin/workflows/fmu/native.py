"""What the slave does for pythonfmu's native wrapper (the FMU's binaries/*/<model>.so, the same
C++ in pythonfmu 0.7.0 and pythonfmu3 0.3.4), so that the FMU never corrupts its host's memory.

1. No Python exception may reach the wrapper. On one, its ``handle_py_exception`` releases the
   slave class, the slave and its log queue, without forgetting them, and returns fmi2Fatal; the
   wrapper's destructor (fmi2FreeInstance) releases them again. Two such calls free the class while
   the script module still holds it: the next instantiation runs on freed memory (a segfault in
   garbage collection, or "'_FuncPtr' object has no attribute '_get_log_queue'"). ``guard`` turns
   an exception into one log line at Error status and a harmless value.

2. At process exit the wrapper's ``onLibraryUnload`` (an ``__attribute__((destructor))``) resets
   its static ``std::shared_ptr<PyState>`` after exit() has already destroyed it: the library is
   never unmapped by dlclose (its STB_GNU_UNIQUE symbols from <regex> make it NODELETE), so
   exit's static destructors run before it. The reset decrements a word of the freed 128-byte
   control block; when that chunk lies in malloc's unsorted bin the word is its ``bk`` pointer,
   and a later free aborts ("corrupted double-linked list", SIGABRT) - PythonFMU issue #229.
   ``release_at_exit`` calls the library's exported ``finalizePythonInterpreter`` (the same
   reset) from Python's atexit, while the pointer is still alive: it empties the shared_ptr, so
   the destructor and the late reset find nothing to release.

3. A host thread that is not Python's (a C host) gets a new Python thread state from the
   wrapper's PyGILState_Ensure for each call, deleted again at its PyGILState_Release. pybind11
   (Exudyn) caches the thread state of the thread that first imported it; in the next call it
   takes that dead one to re-acquire the GIL in the solver's user functions, and waits forever.
   ``keep_thread_state`` holds one PyGILState_Ensure for each thread that calls the slave, so
   its thread state lives on between calls.

4. pythonfmu 0.7.0's findClass (FMI 2.0 instantiation) runs the script's code once more, with the
   script module's dict as globals and a fresh dict as locals, then releases that dict once though
   it only borrowed it (``PyModule_GetDict``). ``hold_module_dict(globals())`` in the script pays
   for that release: in that second run (not at the import) it adds one reference that no one owns,
   which findClass's release takes back. Held in a list instead, the references would be released
   a second time when the list is, at Python's exit, freeing the dict while the list still had
   entries for it.
"""
from __future__ import annotations

import atexit
import ctypes
import functools
import os
import sys
import threading
from pathlib import Path

_LIBRARIES: dict[str, ctypes.CDLL] = {}
_THREADS: set[int] = set()


def hold_module_dict(namespace: dict) -> None:
    """One reference to the script module's dict for findClass to release (item 4 above): from the
    script's second run, whose locals are not its globals; nothing at its import."""
    caller = sys._getframe(1)
    if caller.f_locals is not caller.f_globals:
        ctypes.pythonapi.Py_IncRef(ctypes.py_object(namespace))


def keep_thread_state() -> None:
    """Keep the calling thread's Python thread state alive between the wrapper's calls (item 3)."""
    ident = threading.get_ident()
    if ident not in _THREADS:
        _THREADS.add(ident)
        ctypes.pythonapi.PyGILState_Ensure()        # never released: one per thread


def guard(default):
    """Wrap a method the wrapper calls: an exception becomes an Error log line naming the call,
    and the method returns ``default(self, *args)`` instead (item 1 above)."""
    def wrap(method):
        @functools.wraps(method)
        def guarded(self, *args):
            try:
                keep_thread_state()
                return method(self, *args)
            except Exception as exc:        # noqa: BLE001 - anything, or the wrapper frees the class
                try:
                    self._error(f"{method.__name__}: {type(exc).__name__}: {' '.join(str(exc).split())}")
                    return default(self, *args)
                except Exception:           # noqa: BLE001
                    return None
        return guarded
    return wrap


def guard_static(default):
    """``guard`` for the static methods the wrapper calls on the class (no instance to log to)."""
    def wrap(function):
        @functools.wraps(function)
        def guarded(*args):
            try:
                return function(*args)
            except Exception:               # noqa: BLE001
                return default(*args)
        return guarded
    return wrap


def release_at_exit(resources: str | os.PathLike) -> None:
    """Have this FMU's library release its Python state at Python's exit (item 2 above). Only on
    Linux (on Windows the wrapper's DllMain runs before the DLL's static destructors)."""
    if not sys.platform.startswith("linux"):
        return
    binaries = Path(resources).parent / "binaries"
    for path in sorted(binaries.glob("*/*.so")):
        key = str(path)
        if key in _LIBRARIES:
            continue
        try:             # only a library already loaded in this process: RTLD_NOLOAD loads nothing
            lib = ctypes.CDLL(key, mode=os.RTLD_NOLOAD | os.RTLD_LAZY)
            lib.finalizePythonInterpreter.restype = None
        except (OSError, AttributeError):
            continue
        _LIBRARIES[key] = lib
        if len(_LIBRARIES) == 1:
            atexit.register(_release_all)


def _release_all() -> None:
    for lib in _LIBRARIES.values():
        lib.finalizePythonInterpreter()


keep_thread_state()          # the thread that imports the slave (the first instantiation's)
