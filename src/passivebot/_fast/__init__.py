"""Optional compiled kernels (numba, the ``fast`` extra) with a pure-Python fallback.

Every kernel is plain Python over floats and small arrays, written once: with numba installed
it is compiled (``numba.njit``, no fastmath, so the floating-point operations and their order
are those of the source), without it the very same function runs interpreted. The callers use
a kernel only when :data:`ENABLED` (numba importable and ``PASSIVEBOT_NO_NUMBA`` unset) and
otherwise keep their vectorised numpy code, which is faster than an interpreted kernel; the
two agree to rounding (about 1e-15 relative: numpy's small matrix products sum in another
order), which ``tests/test_fast.py`` checks, and the kernels agree with their own interpreted
source bit for bit. Where there is no vectorised form to keep (one brake allocation), the
fallback is the interpreted kernel itself.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["DISABLE_ENV", "ENABLED", "HAVE_NUMBA", "entry_point", "jit", "jit_typed"]

F = TypeVar("F", bound=Callable[..., Any])

#: Set this environment variable (to anything but "" or "0") to ignore numba.
DISABLE_ENV = "PASSIVEBOT_NO_NUMBA"

#: True if numba is installed (whether or not it is used).
HAVE_NUMBA: bool = importlib.util.find_spec("numba") is not None

#: True if the compiled kernels are used.
ENABLED: bool = HAVE_NUMBA and os.environ.get(DISABLE_ENV, "") in ("", "0")

# Imported only when used: numba and llvmlite hold about 60 MB once loaded.
_numba: Any = importlib.import_module("numba") if ENABLED else None


def jit(fn: F) -> F:
    """Compile ``fn`` with numba (cached on disk) when enabled; else return it unchanged.

    The interpreted source stays reachable as ``fn.py_func`` in both cases.
    """
    if not ENABLED:
        fn.py_func = fn  # type: ignore[attr-defined]
        return fn
    compiled: Any = _numba.njit(cache=True, nogil=True)(fn)
    return compiled


def jit_typed(signature: Callable[[Any], Any]) -> Callable[[F], F]:
    """Like :func:`jit`, for the one signature ``signature(numba.types)``, compiled when decorated.

    Arguments that do not convert to it (another dtype, number of dimensions) raise
    ``TypeError`` instead of compiling another version; a writable or contiguous array converts
    to a read-only or any-layout parameter, so one compiled version (one cache entry, one
    first-call cost) serves every caller. Without numba, ``fn`` unchanged.
    """

    def decorate(fn: F) -> F:
        if not ENABLED:
            fn.py_func = fn  # type: ignore[attr-defined]
            return fn
        compiled: Any = _numba.njit([signature(_numba.types)], cache=True, nogil=True)(fn)
        return compiled

    return decorate


def entry_point(fn: F) -> F:
    """The compiled body of a :func:`jit_typed` kernel, called without numba's type dispatch.

    numba's dispatcher works out the types of the arguments on every call (about 60 ns an
    array); a caller that has already checked them (dtype and number of dimensions exactly
    those of the signature, arrays not subclasses) can skip that. The wrapper still unboxes
    each array with its own shape and strides, so any layout is read correctly. Without numba,
    or should numba's internals differ, ``fn`` itself.
    """
    try:
        return fn.overloads[fn.signatures[0]].entry_point  # type: ignore[attr-defined]
    except (AttributeError, IndexError, KeyError, TypeError):
        return fn
