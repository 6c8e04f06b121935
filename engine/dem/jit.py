"""The one place that sets the numba compilation policy for every engine kernel.

``cache=True`` stores compiled kernels on disk (``NUMBA_CACHE_DIR`` or ``__pycache__``) so a
worker's first job does not pay the compile. ``fastmath`` stays off: it would let LLVM reorder
floating-point sums, and the engine promises bit-identical repeats on one machine. Kernels take
model ids as arguments and never read tunables from module globals (a closure over a global would
be frozen into the cached machine code).

Reference counting: the kernels receive the state as records (tuples of arrays,
engine/dem/state.py). With numba's runtime (NRT) on, every read of an array out of a record
emits an atomic incref/decref pair, and in the contact loops those made the step 3 times slower
(measured). The records only borrow arrays that ``Simulation`` owns for the whole call, so the
kernels are compiled without NRT (``njit``); such a kernel cannot allocate an array. The one that
must (the neighbour-list rebuild, which sizes its scratch at run time) uses ``njit_alloc`` and
unpacks its records once, outside its loops. ``_nrt`` is set explicitly on both: numba lets a
callee inherit the caller's setting otherwise.

Cache freshness: numba keys a kernel's disk cache on its own source file only, but the cached
machine code of a kernel contains the kernels it calls, which live in the other modules of this
package (and the policy lives here). So every kernel of engine/dem is keyed on the contents of
all of the package's modules: editing any of them recompiles all kernels once, instead of
silently running stale code (``_PackageKeyed`` below).
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

import numba
from numba.core import caching

_PACKAGE = Path(__file__).resolve().parent


@functools.lru_cache(maxsize=8)
def _package_digest(stamps: tuple) -> bytes:
    h = hashlib.sha256()
    for name, _, _ in stamps:
        h.update(name.encode())
        h.update((_PACKAGE / name).read_bytes())
    return h.digest()


def package_stamp() -> bytes:
    """Digest of the contents of every module of engine/dem (re-read when one changes)."""
    stamps = tuple(sorted((p.name, p.stat().st_mtime_ns, p.stat().st_size)
                          for p in _PACKAGE.glob("*.py")))
    return _package_digest(stamps)


class _PackageKeyed:
    """Cache-locator mixin: for functions defined in engine/dem, the cache index's stamp is the
    file's own stamp plus the package digest; other functions are left to numba's locators."""

    def get_source_stamp(self):
        return super().get_source_stamp(), package_stamp()

    @classmethod
    def from_function(cls, py_func, py_file):
        if Path(py_file).resolve().parent != _PACKAGE:
            return None
        return super().from_function(py_func, py_file)


class _UserProvidedLocator(_PackageKeyed, caching.UserProvidedCacheLocator):
    pass


class _InTreeLocator(_PackageKeyed, caching.InTreeCacheLocator):
    pass


class _UserWideLocator(_PackageKeyed, caching.UserWideCacheLocator):
    pass


# numba's order (a user-given NUMBA_CACHE_DIR, the source tree, the user-wide directory),
# ahead of its own locators
if _UserProvidedLocator not in caching.CacheImpl._locator_classes:
    caching.CacheImpl._locator_classes[:0] = [_UserProvidedLocator, _InTreeLocator,
                                              _UserWideLocator]

JIT_OPTIONS = {"cache": True, "fastmath": False, "nogil": True, "error_model": "numpy"}


def njit(func):
    """Compile ``func`` with the engine's policy: no allocation, no reference counting."""
    return numba.njit(_nrt=False, **JIT_OPTIONS)(func)


def njit_inline(func):
    """As ``njit``, inlined into its callers by numba (``inline="always"``). For a kernel called
    inside another kernel's loop with the state records as arguments: LLVM leaves a large
    function such as ``contact.contact`` out of line, and a call then passes every array of
    every record (their pointers, shapes and strides: some 300 machine words), which cost
    about half of the pair forces' time (docs/engine.md, "Compilation"; the same forces to the
    bit)."""
    return numba.njit(_nrt=False, inline="always", **JIT_OPTIONS)(func)


def njit_alloc(func):
    """As ``njit`` but with numba's runtime, for a kernel that allocates arrays."""
    return numba.njit(_nrt=True, **JIT_OPTIONS)(func)
