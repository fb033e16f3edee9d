"""numba's ``njit`` with on-disk caching, the one switch for every compiled kernel.

Set ``NUMBA_DISABLE_JIT=1`` to run the same code as plain Python (debugging, coverage).

numba keys a cached kernel to its own source file only: a cached kernel that calls a kernel of
another file (the compiled cycle calls the IMM's, the plant the kinematics') loads the old callee
after that file changes, silently. The cache here is keyed to every source file of this package
and of the kernel's own folder instead, so an edit or an upgrade recompiles what it touches.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numba
from numba.core import caching

_PKG = Path(__file__).resolve().parent
_stamps: dict[Path, str] = {}


def _folder_hash(folder: Path) -> str:
    h = hashlib.sha1()
    for p in sorted(folder.rglob("*.py")):
        if "__pycache__" not in p.parts:
            h.update(str(p.relative_to(folder)).encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()


def source_stamp(py_file: str | os.PathLike) -> str:
    """The cache stamp of a kernel defined in ``py_file``: its folder's sources and this package's."""
    folder = Path(py_file).resolve().parent
    for d in {folder, _PKG}:
        if d not in _stamps:
            _stamps[d] = _folder_hash(d)
    return _stamps[_PKG] + ("" if folder == _PKG else _stamps[folder])


_MARK = "__haptics_njit__"  # set on the Python functions compiled through ``njit`` below


class _ProjectStamp:
    """Mixin for numba's source-file locators: the stamp of :func:`source_stamp`, for the kernels
    compiled through this module's ``njit`` only; any other numba user keeps numba's locators."""

    def get_source_stamp(self):
        return source_stamp(self._py_file)

    @classmethod
    def from_function(cls, py_func, py_file):
        if not getattr(py_func, _MARK, False):
            return None
        return super().from_function(py_func, py_file)


class _InTree(_ProjectStamp, caching.InTreeCacheLocator):
    pass


class _UserWide(_ProjectStamp, caching.UserWideCacheLocator):
    pass


class _UserProvided(_ProjectStamp, caching.UserProvidedCacheLocator):  # NUMBA_CACHE_DIR
    pass


# first in numba's list, in numba's own order (it takes the first locator that accepts a function)
caching.CacheImpl._locator_classes[:0] = [_UserProvided, _InTree, _UserWide]


def njit(fn=None, **kw):
    kw.setdefault("cache", True)
    kw.setdefault("fastmath", False)

    def compile_(f):
        setattr(f, _MARK, True)
        return numba.njit(**kw)(f)

    return compile_ if fn is None else compile_(fn)
