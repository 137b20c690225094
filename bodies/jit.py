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
import warnings


def reference_requested(env_var: str) -> bool:
    """True when ``env_var`` is set to anything but empty or "0"."""
    return os.environ.get(env_var, "") not in ("", "0")


def compile_kernels(env_var: str, build, what: str) -> bool:
    """Run ``build()`` unless ``env_var`` selects the reference; True when it compiled."""
    if reference_requested(env_var):
        return False
    try:
        build()
        return True
    except Exception as exc:  # pragma: no cover - no or unusable numba: the Python functions run
        warnings.warn(f"{what}: numba unavailable ({exc}); running interpreted")
        return False
