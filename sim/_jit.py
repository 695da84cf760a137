"""Optional numba acceleration: ``njit`` compiles with numba when it is installed, else is a no-op.

The simulator's array core is written as plain scalar loops so that numba can compile it (cached on
disk, so the cost is paid once per machine); without numba the same code runs as ordinary, much
slower, Python, which keeps the package importable everywhere.
"""

from __future__ import annotations

from typing import Any, Callable

try:  # pragma: no cover - exercised implicitly
    import numba as _numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    _numba = None
    HAVE_NUMBA = False


def njit(*args: Any, **kwargs: Any) -> Callable:
    """``numba.njit`` with ``cache=True`` and IEEE-exact maths (no fastmath), or identity without numba.

    Exact maths matters: the single and the batched env must produce the same bits for the same seed.
    """
    opts = {"cache": True, "nogil": True, "error_model": "numpy"}
    opts.update(kwargs)

    def wrap(fn: Callable) -> Callable:
        if _numba is None:
            return fn
        return _numba.njit(**opts)(fn)

    if len(args) == 1 and callable(args[0]) and not kwargs:
        return wrap(args[0])
    return wrap
