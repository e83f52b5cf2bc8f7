"""The virtual force of the path-following law (eqs. 15–16) and the object frame (eq. 17).

Frames: ``G`` is the world frame; the ``ob`` frame of robot ``k`` is the object frame
translated to robot ``k`` (its axes turn with the object heading ``theta_o``), so a world vector
``v`` reads ``R(theta_o)^T v`` there (eq. 17) and ``R(theta_o) v`` maps it back (eq. 29).
"""

from __future__ import annotations

import weakref

import numpy as np
from numpy.typing import ArrayLike, NDArray

from passivebot.errors import check_array, check_vectors
from passivebot.kinematics import _body_from_world, _world_from_body, check_rotation

__all__ = ["as_gain", "object_frame", "virtual_force", "world_frame"]

FloatArray = NDArray[np.float64]

# The read-only gains as_gain returned (by id): a controller passes its plan's gains at every
# step, and re-checking them (an eigenvalue problem) cost a third of the PD law.
_VALIDATED: weakref.WeakValueDictionary[int, FloatArray] = weakref.WeakValueDictionary()


def as_gain(name: str, value: ArrayLike) -> FloatArray:
    """A PD gain as a read-only (2, 2) matrix: a scalar ``g`` becomes ``g I``.

    Parameters
    ----------
    name : str
        Field name used in the error message.
    value : float or array-like, shape (2, 2)
        Gain in N/m (``K_p``) or N s/m (``K_d``).

    Raises
    ------
    ValueError
        If the value is not finite, not a scalar or (2, 2) matrix, or has a negative
        eigenvalue in its symmetric part (the law would push away from the path).
    """
    if type(value) is np.ndarray and _VALIDATED.get(id(value)) is value and not value.flags.writeable:
        return value
    given = check_array(name, value)
    arr = given
    if arr.ndim == 0:
        arr = float(arr) * np.eye(2)
    if arr.shape != (2, 2):
        raise ValueError(f"{name}: must be a number or a (2, 2) matrix, got shape {arr.shape}")
    sym = 0.5 * (arr + arr.T)
    if np.min(np.linalg.eigvalsh(sym)) < 0.0:
        raise ValueError(f"{name}: must be positive semi-definite, got {given.tolist()!r}")
    out = np.array(arr, dtype=float)
    out.setflags(write=False)
    _VALIDATED[id(out)] = out
    return out


def virtual_force(
    kp: ArrayLike,
    kd: ArrayLike,
    q_desired: ArrayLike,
    q: ArrayLike,
    qdot_desired: ArrayLike,
    qdot: ArrayLike,
) -> FloatArray:
    """PD virtual force that pulls a robot to its desired point on the path (eqs. 15 and 16).

    .. math:: {}^G F_{v_i} = K_p ({}^G q_{rd_i} - {}^G q_{r_i})
              + K_d ({}^G \\dot q_{rd_i} - {}^G \\dot q_{r_i})

    Eq. 15 is robot ``k``'s own force; eq. 16 is the same law that robot ``k`` evaluates for
    every robot ``i`` from its own estimates. Broadcast over leading dimensions (robots).

    Parameters
    ----------
    kp, kd : float or array-like, shape (2, 2)
        Stiffness ``K_p`` (N/m) and damping ``K_d`` (N s/m); a scalar means ``g I``.
    q_desired, q : array-like, shape (..., 2)
        Desired and actual robot positions, world frame, m.
    qdot_desired, qdot : array-like, shape (..., 2)
        Desired and actual robot velocities, world frame, m/s.

    Returns
    -------
    ndarray, shape (..., 2)
        Virtual force, world frame, N.

    Raises
    ------
    ValueError
        On a gain that is not a positive semi-definite scalar or (2, 2) matrix (:func:`as_gain`),
        or positions and velocities that are not finite (..., 2) arrays whose leading
        dimensions broadcast.
    """
    Kp = as_gain("kp", kp)
    Kd = as_gain("kd", kd)
    vectors = check_vectors(("q_desired", "q", "qdot_desired", "qdot"), q_desired, q, qdot_desired, qdot)
    return _virtual_force(Kp, Kd, *vectors)


def _virtual_force(
    Kp: FloatArray, Kd: FloatArray, q_desired: ArrayLike, q: ArrayLike, qdot_desired: ArrayLike, qdot: ArrayLike
) -> FloatArray:
    """Unchecked :func:`virtual_force`; ``Kp``, ``Kd`` are (2, 2) matrices from :func:`as_gain`."""
    e = np.asarray(q_desired, dtype=float) - np.asarray(q, dtype=float)
    edot = np.asarray(qdot_desired, dtype=float) - np.asarray(qdot, dtype=float)
    return np.asarray(e @ Kp.T + edot @ Kd.T)


def object_frame(theta_o: ArrayLike, vec_world: ArrayLike) -> FloatArray:
    """World vectors in the ``ob`` frame: ``R(theta_o)^T v`` (eq. 17).

    Parameters
    ----------
    theta_o : float or array-like
        Object heading, rad (broadcast against the leading dimensions of ``vec_world``, at
        most ``vec_world.ndim`` dimensions).
    vec_world : array-like, shape (..., 2)
        Velocities (m/s) or forces (N) in the world frame.

    Returns
    -------
    ndarray, shape (..., 2)
        The same vectors in the object frame.

    Raises
    ------
    ValueError
        On a non-finite value or a shape that does not fit.
    """
    return _body_from_world(*check_rotation("theta_o", theta_o, "vec_world", vec_world))


def world_frame(theta_o: ArrayLike, vec_object: ArrayLike) -> FloatArray:
    """Object-frame vectors (..., 2) in the world frame: ``R(theta_o) v`` (inverse of eq. 17).

    Parameters and errors as :func:`object_frame`.
    """
    return _world_from_body(*check_rotation("theta_o", theta_o, "vec_object", vec_object))


#: Unchecked :func:`object_frame` and :func:`world_frame`, for callers whose inputs are valid.
_object_frame = _body_from_world
_world_frame = _world_from_body
