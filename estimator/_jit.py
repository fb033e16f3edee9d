"""numba's ``njit`` with on-disk caching, the one switch for every compiled kernel.

Set ``NUMBA_DISABLE_JIT=1`` to run the same code as plain Python (debugging, coverage).
"""

from __future__ import annotations

import numba


def njit(fn=None, **kw):
    kw.setdefault("cache", True)
    kw.setdefault("fastmath", False)
    if fn is None:
        return lambda f: numba.njit(**kw)(f)
    return numba.njit(**kw)(fn)
