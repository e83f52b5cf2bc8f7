"""Argument checking shared by every public entry point.

Errors are built-in subclasses so callers can catch ``ValueError`` as usual; each message
names the argument and the bad value.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["check_array", "check_finite_array", "check_mask", "check_positive", "check_scalar", "check_vectors"]


def _short(value: Any) -> str:
    text = np.array2string(np.asarray(value), threshold=8, precision=6) if not isinstance(value, str) else value
    return text if len(text) <= 120 else text[:117] + "..."


def check_finite_array(name: str, arr: NDArray[Any]) -> None:
    """Raise ``ValueError`` naming ``name`` if ``arr`` holds NaN or inf."""
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite, got {_short(arr)}")


def check_array(name: str, value: Any, *, last: tuple[int, ...] | None = None) -> NDArray[np.float64]:
    """Convert ``value`` to a finite float array whose trailing shape is ``last``.

    Parameters
    ----------
    name : str
        Argument name used in the error message.
    value : array-like
    last : tuple of int, optional
        Required trailing dimensions, e.g. ``(2,)`` for (..., 2).
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be an array of numbers, got {_short(repr(value))}") from None
    if last is not None and (arr.ndim < len(last) or arr.shape[arr.ndim - len(last) :] != last):
        want = "(..., " + ", ".join(str(d) for d in last) + ")"
        raise ValueError(f"{name}: must have shape {want}, got shape {arr.shape}")
    check_finite_array(name, arr)
    return arr


def check_positive(name: str, value: Any, *, allow_zero: bool = False) -> float:
    """A finite positive (or non-negative) float, else ``ValueError`` naming ``name``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be a number, got {value!r}") from None
    if not np.isfinite(v) or (v < 0 if allow_zero else v <= 0):
        raise ValueError(f"{name}: must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")
    return v


def check_scalar(name: str, value: Any) -> float:
    """A finite real number (not an array with more than one element), else ``ValueError``."""
    if type(value) is float and math.isfinite(value):  # the common case, no numpy call
        return value
    if isinstance(value, str | bytes) or np.ndim(value) != 0:
        raise ValueError(f"{name}: must be a number, got {_short(repr(value))}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be a number, got {_short(repr(value))}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name}: must be finite, got {v!r}")
    return v


def check_vectors(names: tuple[str, ...], *values: Any) -> tuple[NDArray[np.float64], ...]:
    """Finite float arrays of shape (..., 2) whose leading dimensions broadcast together.

    Parameters
    ----------
    names : tuple of str
        One argument name per value, used in the error messages.
    *values : array-like, shape (..., 2)
    """
    arrays = tuple(check_array(name, value, last=(2,)) for name, value in zip(names, values, strict=True))
    if len(arrays) > 1:
        try:
            np.broadcast_shapes(*(a.shape[:-1] for a in arrays))
        except ValueError:
            shapes = ", ".join(str(a.shape) for a in arrays)
            raise ValueError(f"{', '.join(names)}: leading dimensions must broadcast, got shapes {shapes}") from None
    return arrays


def check_mask(name: str, value: Any, shape: tuple[int, ...]) -> NDArray[np.bool_]:
    """A boolean array of exactly ``shape``, else ``ValueError`` naming ``name``."""
    mask = np.asarray(value)
    if mask.dtype != np.bool_ or mask.shape != shape:
        raise ValueError(f"{name}: must be a bool array of shape {shape}, got {mask.dtype} of shape {mask.shape}")
    return mask
