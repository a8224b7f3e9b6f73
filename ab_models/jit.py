"""Numba's disk cache for kernels that call code in other files.

Numba validates a cached kernel by the time stamp of the file that defines it only: a
kernel that inlines functions or intrinsics from another module would keep its stale
machine code after that module is edited. ``cached_njit`` keys the cache on the text of
the defining file and of every module the kernel depends on instead, so editing any of
them recompiles the kernel on the next run.
"""
import hashlib
import inspect

from numba import njit
from numba.core.caching import FunctionCache


def source_digest(paths):
    """sha256 hex digest of the bytes of the files ``paths``, in order."""
    h = hashlib.sha256()
    for p in paths:
        with open(p, "rb") as fh:
            h.update(fh.read())
        h.update(b"\0")
    return h.hexdigest()


class _SourceKeyedCache(FunctionCache):
    """A FunctionCache whose index is valid only for the exact source text of ``paths``."""

    def __init__(self, py_func, paths):
        super().__init__(py_func)
        self._cache_file._source_stamp = ("source sha256", source_digest(paths))


def cached_njit(py_func, depends, **options):
    """``numba.njit(**options)(py_func)`` with a disk cache keyed on the source of
    py_func's own file and of the modules ``depends`` (a tuple of modules)."""
    disp = njit(**options)(py_func)
    paths = [inspect.getsourcefile(py_func)] + [m.__file__ for m in depends]
    disp._cache = _SourceKeyedCache(py_func, paths)
    return disp
