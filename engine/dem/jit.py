"""The one place that sets the numba compilation policy for every engine kernel.

``cache=True`` stores compiled kernels on disk (``NUMBA_CACHE_DIR`` or ``__pycache__``) so a
worker's first job does not pay the compile. ``fastmath`` stays off: it would let LLVM reorder
floating-point sums, and the engine promises bit-identical repeats on one machine. Kernels take
model ids as arguments and never read tunables from module globals (a closure over a global would
be frozen into the cached machine code).
"""

from __future__ import annotations

import numba

JIT_OPTIONS = {"cache": True, "fastmath": False, "nogil": True, "error_model": "numpy"}


def njit(func):
    """Compile ``func`` with the engine's policy."""
    return numba.njit(**JIT_OPTIONS)(func)
