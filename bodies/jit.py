"""Compile-or-fall-back for the numba kernels that sit beside a plain-Python reference.

    def _build():
        global f
        f = numba.njit("...", cache=True)(f)
    COMPILED = compile_kernels("HEVTWIN_PYTHON_ECU", _build, "battery tables")

``build`` compiles and rebinds the module's functions; it is skipped when the environment
variable asks for the Python reference, and any failure (no or unusable numba) leaves the
Python functions in place with one warning.
"""
from __future__ import annotations

import os
import sys
import warnings


def reference_requested(env_var: str) -> bool:
    """True when ``env_var`` is set to anything but empty or "0"."""
    return os.environ.get(env_var, "") not in ("", "0")


_ANNOUNCED = False


def announce_first_compile(module_file: str) -> None:
    """Say once per process, on stderr, that the kernels are being compiled when the module's
    numba cache (``__pycache__/<module>.*.nbi``) is missing: the first run after an install
    spends ~15 s here, and a silent terminal looks hung."""
    global _ANNOUNCED
    import sys
    from pathlib import Path
    f = Path(module_file)
    if _ANNOUNCED or any((f.parent / "__pycache__").glob(f"{f.stem}.*.nbi")):
        return
    _ANNOUNCED = True
    print("hevtwin: compiling the numba kernels (once after an install, ~15 s; cached after that) ...",
          file=sys.stderr, flush=True)


_KERNEL_SOURCES = ("bodies", "controllers", "twin/sample_kernel.py", "twin/butterworth.py")
_CHECKED = False


def drop_stale_caches() -> None:
    """Delete numba's on-disk caches of every kernel when any kernel source changed. numba keys a
    cached function on its own file only: a kernel that calls a law compiled from another file
    (the per-sample chain calls the ECU's sample, which calls the BC law) would otherwise keep the
    machine code of the law as it was. Once per process; a stamp of the sources' hash sits beside
    the caches."""
    global _CHECKED
    if _CHECKED:
        return
    _CHECKED = True
    import hashlib
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    files = []
    for name in _KERNEL_SOURCES:
        p = root / name
        files += sorted(p.rglob("*.py")) if p.is_dir() else [p]
    h = hashlib.sha256()
    for f in files:
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    stamp = root / "bodies" / "__pycache__" / "hevtwin-kernels.sha256"
    try:
        if stamp.exists() and stamp.read_text() == h.hexdigest():
            return
        for name in _KERNEL_SOURCES:
            p = root / name
            caches = p.rglob("__pycache__/*.nb[ic]") if p.is_dir() else \
                (p.parent / "__pycache__").glob(f"{p.stem}.*.nb[ic]")
            for c in caches:
                c.unlink(missing_ok=True)
        stamp.parent.mkdir(exist_ok=True)
        stamp.write_text(h.hexdigest())
    except OSError:          # a read-only install: numba cannot cache there either
        pass


def compile_kernels(env_var: str, build, what: str) -> bool:
    """Run ``build()`` unless ``env_var`` selects the reference; True when it compiled."""
    if reference_requested(env_var):
        return False
    drop_stale_caches()
    module = sys.modules.get(getattr(build, "__module__", ""), None)
    if getattr(module, "__file__", None):
        announce_first_compile(module.__file__)
    try:
        build()
        return True
    except Exception as exc:  # pragma: no cover - no or unusable numba: the Python functions run
        warnings.warn(f"{what}: numba unavailable ({exc}); running interpreted")
        return False


def pymax(a, b):
    """Python's max(a, b) for the kernels (the first of equal values, so the sign of a zero is
    kept as Python keeps it); compiled by each kernel's build."""
    return b if b > a else a


def pymin(a, b):
    """Python's min(a, b) for the kernels (the first of equal values)."""
    return b if b < a else a
