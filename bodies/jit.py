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


def compile_kernels(env_var: str, build, what: str) -> bool:
    """Run ``build()`` unless ``env_var`` selects the reference; True when it compiled."""
    if reference_requested(env_var):
        return False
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
