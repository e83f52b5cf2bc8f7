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

import hashlib
import importlib
import importlib.util
import os
import types
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["DISABLE_ENV", "ENABLED", "HAVE_NUMBA", "entry_point", "jit", "jit_bare", "jit_typed", "specialise"]

F = TypeVar("F", bound=Callable[..., Any])

#: Set this environment variable (to anything but "" or "0") to ignore numba.
DISABLE_ENV = "PASSIVEBOT_NO_NUMBA"

#: True if numba is installed (whether or not it is used).
HAVE_NUMBA: bool = importlib.util.find_spec("numba") is not None

#: True if the compiled kernels are used.
ENABLED: bool = HAVE_NUMBA and os.environ.get(DISABLE_ENV, "") in ("", "0")



def _cache_dir(here: str | None = None) -> str | None:
    """A numba cache directory named after the kernels' own sources, or None (numba's default).

    numba keys a cached function by its own file only: a kernel that calls kernels of another
    file (the closed loop calls the control, plant and allocation kernels) would load its old
    machine code after one of those files changed. One directory per version of all the kernel
    sources makes any change a fresh cache; older directories are left to ``make clean``.
    """
    here = here or os.path.dirname(os.path.abspath(__file__))
    digest = hashlib.sha256()
    for name in sorted(os.listdir(here)):
        if name.endswith(".py"):
            with open(os.path.join(here, name), "rb") as f:
                digest.update(name.encode() + b"\0" + f.read())
    path = os.path.join(here, "__pycache__", f"numba-{digest.hexdigest()[:16]}")
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return None  # a read-only install: numba's own choice of a cache directory
    return path if os.access(path, os.W_OK) else None


# Imported only when used: numba and llvmlite hold about 60 MB once loaded.
_numba: Any = importlib.import_module("numba") if ENABLED else None
if _numba is not None and not os.environ.get("NUMBA_CACHE_DIR"):  # the user's choice wins
    _dir = _cache_dir()
    if _dir is not None:
        _numba.config.CACHE_DIR = _dir  # read when a kernel's cache is first located


def jit(fn: F) -> F:
    """Compile ``fn`` with numba (cached on disk) when enabled; else return it unchanged.

    The interpreted source stays reachable as ``fn.py_func`` in both cases.
    """
    if not ENABLED:
        fn.py_func = fn  # type: ignore[attr-defined]
        return fn
    compiled: Any = _numba.njit(cache=True, nogil=True)(fn)
    return compiled


def jit_bare(fn: F) -> F:
    """:func:`jit` without numba's reference counting (``_nrt=False``): for kernels on caller buffers.

    Such a kernel allocates nothing (no ``np.empty``, no array expression, no whole-array copy;
    numba refuses to compile one that does) and returns no array. What it saves: every array
    view it makes or passes on (a slice, a row) otherwise costs an atomic increment and
    decrement of the buffer's reference count, about 20 ns each, which at n = 2 was half of
    the plant's velocity step. Callers may be compiled either way.
    """
    if not ENABLED:
        fn.py_func = fn  # type: ignore[attr-defined]
        return fn
    compiled: Any = _numba.njit(cache=True, nogil=True, _nrt=False)(fn)
    return compiled


def jit_inline(fn: F) -> F:
    """:func:`jit_bare`, and inlined into every compiled caller (numba's ``inline='always'``).

    For the closed loop's per-step kernels: a call passes every array as its data pointer,
    shape and strides (about ten values each, on the stack: one velocity step's call pushed
    about 30 of them, the step matrices' 20 more) and returns its tuple through memory, and
    LLVM inlines none of them across numba's function boundaries. Inlined, the same operations
    run in the same order (the same bits), and the paper run took 0.874 of the time (median of
    300 interleaved calls; quartiles 0.835 and 0.910), for the velocity step, the step
    matrices and energies, the Cholesky factor and solves, the integration and the pusher.
    Inlining the brake QP too gained about 3 % more but doubled the first compilation (1.5
    to 3.5 min), so it stays a call; the projection on the stuck wheels alone is inlined (2.2 %
    fewer instructions a paper run, about 10 s more compilation a version of the loop).
    Called from Python, a normal function.
    """
    if not ENABLED:
        fn.py_func = fn  # type: ignore[attr-defined]
        return fn
    compiled: Any = _numba.njit(cache=True, nogil=True, _nrt=False, inline="always")(fn)
    return compiled


def specialise(fn: F, name: str, **constants: Any) -> F:
    """A :func:`jit_bare` kernel compiled again, as ``name``, with module globals replaced by ``constants``.

    numba freezes the value of a global the kernel reads into its machine code, so a branch on
    it is decided when compiling and a loop bounded by it has a constant trip count (LLVM
    unrolls the short ones). The copy is the same code object with its own globals (a copy of
    the module's, taken now: call this after everything the kernel uses is defined) and its
    own name, so its own entry in numba's cache. Without numba, the copy runs interpreted.
    """
    py = getattr(fn, "py_func", fn)
    scope = dict(py.__globals__)
    scope.update(constants)
    copy = types.FunctionType(py.__code__, scope, name, py.__defaults__, py.__closure__)
    copy.__qualname__ = name
    copy.__module__ = py.__module__
    copy.__doc__ = py.__doc__
    copy.__annotations__ = dict(py.__annotations__)
    copy.__kwdefaults__ = py.__kwdefaults__
    compiled: Any = jit_bare(copy)
    return compiled


def jit_typed(signature: Callable[[Any], Any], *, nrt: bool = True) -> Callable[[F], F]:
    """Like :func:`jit`, for the one signature ``signature(numba.types)``, compiled when decorated.

    Arguments that do not convert to it (another dtype, number of dimensions) raise
    ``TypeError`` instead of compiling another version; a writable or contiguous array converts
    to a read-only or any-layout parameter, so one compiled version (one cache entry, one
    first-call cost) serves every caller. ``nrt=False``: as :func:`jit_bare`. Without numba,
    ``fn`` unchanged.
    """

    def decorate(fn: F) -> F:
        if not ENABLED:
            fn.py_func = fn  # type: ignore[attr-defined]
            return fn
        compiled: Any = _numba.njit([signature(_numba.types)], cache=True, nogil=True, _nrt=nrt)(fn)
        return compiled

    return decorate


def entry_point(fn: F) -> F:
    """The compiled body of a :func:`jit_typed` kernel, called without numba's type dispatch.

    numba's dispatcher works out the types of the arguments on every call (about 60 ns an
    array); a caller that has already checked them (dtype and number of dimensions exactly
    those of the signature, arrays not subclasses) can skip that. The wrapper still unboxes
    each array with its own shape and strides, so any layout is read correctly. Without numba,
    or should numba's internals differ, ``fn`` itself. Looked up once per kernel (numba's
    lookup hashes the signature's types: 80 us, a third of a paper run's set-up of its robots).
    """
    entry = _ENTRY_POINTS.get(id(fn))
    if entry is not None and entry[0] is fn:
        return entry[1]
    try:
        found = fn.overloads[fn.signatures[0]].entry_point  # type: ignore[attr-defined]
    except (AttributeError, IndexError, KeyError, TypeError):
        return fn
    _ENTRY_POINTS[id(fn)] = (fn, found)
    return found


#: entry_point's answers: id of the kernel -> (the kernel, kept alive so the id stays its own; its entry point).
_ENTRY_POINTS: dict[int, tuple[Any, Any]] = {}



def view2d(a: Any, offset: int, rows: int, cols: int) -> Any:
    """``a[offset : offset + rows * cols].reshape((rows, cols))`` for a C-contiguous 1-d ``a``.

    Compiled, a plain view (no call into numba's ``reshape`` helper, about 30 ns, no reference
    count: the view does not keep ``a`` alive, the caller does) without bounds checks: the caller
    guarantees ``0 <= offset`` and ``offset + rows * cols <= a.size``.
    """
    return a[offset : offset + rows * cols].reshape((rows, cols))


if ENABLED:
    from numba.core import types as _types
    from numba.core.imputils import impl_ret_untracked as _untracked
    from numba.extending import intrinsic as _intrinsic
    from numba.extending import overload as _overload
    from numba.np.arrayobj import make_array as _make_array
    from numba.np.arrayobj import populate_array as _populate_array

    @_intrinsic
    def _view2d(typingctx: Any, a: Any, offset: Any, rows: Any, cols: Any) -> Any:
        ret = _types.Array(a.dtype, 2, "C")

        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            src = _make_array(sig.args[0])(context, builder, value=args[0])
            out = _make_array(ret)(context, builder)
            off, r, c = (context.cast(builder, v, t, _types.intp) for v, t in zip(args[1:], sig.args[1:], strict=True))
            itemsize = context.get_constant(_types.intp, context.get_abi_sizeof(context.get_data_type(a.dtype)))
            _populate_array(out, data=builder.gep(src.data, [off]), shape=[r, c],
                            strides=[builder.mul(c, itemsize), itemsize], itemsize=itemsize,
                            meminfo=None, parent=None)
            return _untracked(context, builder, ret, out._getvalue())

        return ret(a, offset, rows, cols), codegen

    # The wrapper returns an array, which numba allows only with reference counting on (the view
    # itself is untracked, so callers compiled without it are served all the same).
    _options: Any = {"nogil": True, "_nrt": True}

    @_overload(view2d, jit_options=_options)
    def _view2d_overload(a: Any, offset: Any, rows: Any, cols: Any) -> Any:
        if not (isinstance(a, _types.Array) and a.ndim == 1 and a.layout == "C"):
            return None

        def impl(a: Any, offset: Any, rows: Any, cols: Any) -> Any:  # the overload's own signature
            return _view2d(a, offset, rows, cols)  # type: ignore[call-arg]

        return impl
