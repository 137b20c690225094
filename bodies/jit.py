"""Compiled or interpreted: the one selection of every numba kernel, made once per module.

A kernel module asks :data:`bodies.config.CONFIG` once whether its part is compiled (and whether
the kernels it calls are: compiled code calls compiled code only), then decorates its laws:

    COMPILED = CONFIG.compiled("ecu") and _bus.COMPILED     # the switch, and every callee
    _jit = kernel(COMPILED)

    @_jit
    def law(x, y): ...

``kernel(True)`` is ``numba.njit(cache=True)`` (with a signature: compiled at import, no other
types accepted); ``kernel(False)`` leaves the function as it is. Either way the module binds each
name once; the interpreted form of a compiled law is its ``py_func`` (:func:`interpreted`), the
same source. No module rebinds another's functions.

numba keys a cached function on its own file only, but a kernel's machine code also holds the
laws it calls from other files (the per-sample chain calls the ECU's sample, which calls the BC
law). So every kernel's cache carries one stamp of all the kernel sources (:func:`sources_stamp`)
in place of numba's own: a change to any kernel source makes every cached kernel stale, and numba
compiles it again (and overwrites the stale files; nothing is deleted).
"""
from __future__ import annotations

import hashlib
import sys
import warnings
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[1]
_KERNEL_SOURCES = ("bodies", "controllers", "twin/sample_kernel.py", "twin/butterworth.py")
_STAMP = None
_ANNOUNCED = False


def sources_stamp() -> str:
    """sha256 of every kernel source file (their paths and bytes), computed once per process."""
    global _STAMP
    if _STAMP is None:
        h = hashlib.sha256()
        for name in _KERNEL_SOURCES:
            p = _ROOT / name
            for f in (sorted(p.rglob("*.py")) if p.is_dir() else [p]):
                h.update(str(f.relative_to(_ROOT)).encode())
                h.update(f.read_bytes())
        _STAMP = h.hexdigest()
    return _STAMP


def _cached_stamp(module_file: str) -> str | None:
    """The stamp in one of a module's numba cache indexes (None: no index, or unreadable)."""
    import pickle
    f = Path(module_file)
    for nbi in sorted((f.parent / "__pycache__").glob(f"{f.stem}.*.nbi")):
        try:
            with open(nbi, "rb") as fh:
                pickle.load(fh)                       # numba's version
                return pickle.loads(fh.read())[0]
        except Exception:
            return None
    return None


def _announce(module_file: str) -> None:
    """Say once per process, on stderr, that the kernels are being compiled when a module's cache
    is missing or stale: the first run after an install or an edit spends ~15 s compiling, and a
    silent terminal looks hung."""
    global _ANNOUNCED
    if _ANNOUNCED or _cached_stamp(module_file) == sources_stamp():
        return
    _ANNOUNCED = True
    print("hevtwin: compiling the numba kernels (once after an install, ~15 s; cached after that) ...",
          file=sys.stderr, flush=True)


def _compile(f, signature, options):
    import numba
    disp = numba.njit(cache=True, **options)(f)
    cache_file = getattr(getattr(disp, "_cache", None), "_cache_file", None)
    if hasattr(cache_file, "_source_stamp"):
        cache_file._source_stamp = sources_stamp()
    else:  # pragma: no cover - another numba: its own per-file stamp (edit every kernel file to refresh)
        warnings.warn("bodies.jit: numba's cache layout changed; cached kernels are keyed on their own file")
    if signature is not None:
        disp.compile(signature)
        disp.disable_compile()
    return disp


def kernel(compiled: bool, signature: str | None = None, **options):
    """The decorator of a kernel module's laws: compiled with numba (cache=True; with ``signature``
    at once; numba's ``options``, e.g. ``inline="always"`` for a small law inlined into its callers)
    when ``compiled``, else the function itself."""
    def decorate(f):
        if not compiled:
            return f
        module = sys.modules.get(f.__module__)
        if getattr(module, "__file__", None):
            _announce(module.__file__)
        return _compile(f, signature, options)
    return decorate


def interpreted(f):
    """The plain-Python form of a law (a compiled one's ``py_func``; an interpreted one itself)."""
    return getattr(f, "py_func", f)


def pymax(a, b):
    """Python's max(a, b) for the kernels (the first of equal values, so the sign of a zero is
    kept as Python keeps it); each kernel module decorates its own."""
    return b if b > a else a


def pymin(a, b):
    """Python's min(a, b) for the kernels (the first of equal values)."""
    return b if b < a else a
