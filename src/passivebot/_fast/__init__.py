"""Optional compiled kernels (numba, the ``fast`` extra) with a pure-Python fallback.

Every kernel is plain Python over floats and small arrays, written once: with numba installed
it is compiled (``numba.njit``, no fastmath, so the floating-point operations and their order
are those of the source), without it the very same function runs interpreted. The callers use
a kernel only when :data:`ENABLED` (numba importable and ``PASSIVEBOT_NO_NUMBA`` unset) and
otherwise keep their vectorised numpy code, which is faster than an interpreted kernel; the
two agree to rounding (about 1e-15 relative: numpy's small matrix products sum in another
order), which ``tests/test_fast.py`` checks, and the kernels agree with their own interpreted
source bit for bit.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["DISABLE_ENV", "ENABLED", "HAVE_NUMBA", "jit"]

F = TypeVar("F", bound=Callable[..., Any])

#: Set this environment variable (to anything but "" or "0") to ignore numba.
DISABLE_ENV = "PASSIVEBOT_NO_NUMBA"

try:
    import numba as _numba

    HAVE_NUMBA = True
except ImportError:  # the `fast` extra is not installed
    _numba = None  # type: ignore[assignment]
    HAVE_NUMBA = False

#: True if the compiled kernels are used.
ENABLED: bool = HAVE_NUMBA and os.environ.get(DISABLE_ENV, "") in ("", "0")


def jit(fn: F) -> F:
    """Compile ``fn`` with numba (cached on disk) when enabled; else return it unchanged.

    The interpreted source stays reachable as ``fn.py_func`` in both cases.
    """
    if not ENABLED:
        fn.py_func = fn  # type: ignore[attr-defined]
        return fn
    compiled: Any = _numba.njit(cache=True, nogil=True)(fn)
    return compiled
