"""The paper's dynamics of Sections II-D and III: one function per equation (eqs. 4, 7–9, 11, 12).

These are the models the controllers are designed on, not the plant (which integrates the full
multibody dynamics, :mod:`passivebot.plant`). They are exposed so the paper's derivation can be
checked line by line: e.g. that eq. 12 follows from summing eq. 9 over the robots when eq. 11 holds.
All vectors in the object frame; ``r_re`` is from each robot to the representative point.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from passivebot.errors import check_array

__all__ = [
    "apparent_acceleration",
    "human_force_split",
    "object_apparent_dynamics",
    "representative_point_condition",
    "robot_acceleration",
    "torque_basis",
]

FloatArray = NDArray[np.float64]


def torque_basis(k: int = 3) -> FloatArray:
    """``[e_1 e_2 e_3] = diag(1, 1, 1)`` (eq. 4): the unit torque of each wheel, shape (k, k)."""
    if not isinstance(k, int) or k < 3:
        raise ValueError(f"k: must be an integer >= 3, got {k!r}")
    return np.eye(k)


def _matrix(name: str, value: ArrayLike) -> FloatArray:
    m = check_array(name, value)
    if m.ndim == 0:
        m = m * np.eye(2)
    if m.shape[-2:] != (2, 2):
        raise ValueError(f"{name}: must be a number or have shape (..., 2, 2), got shape {m.shape}")
    return m


def robot_acceleration(
    mass: ArrayLike, damping: ArrayLike, velocity: ArrayLike, human_force: ArrayLike, brake_force: ArrayLike
) -> FloatArray:
    """``q_ddot = M^-1 (F_h + F_w - D q_dot)`` of robot k with its object share (eq. 7).

    Parameters
    ----------
    mass, damping : float or array-like, shape (2, 2)
        ``M_k`` (kg) and ``D_k`` (N s/m).
    velocity, human_force, brake_force : array-like, shape (2,)
        ``q_dot_r`` (m/s), ``F_h`` and ``F_w`` (N).
    """
    m, d = _matrix("mass", mass), _matrix("damping", damping)
    v = check_array("velocity", velocity, last=(2,))
    fh = check_array("human_force", human_force, last=(2,))
    fw = check_array("brake_force", brake_force, last=(2,))
    return np.asarray(np.linalg.solve(m, fh + fw - d @ v), dtype=float)


def human_force_split(human_force: ArrayLike, assist: ArrayLike) -> FloatArray:
    """The driving force ``F_t = F_h - F_a`` of ``F_h = F_t + F_a`` (eq. 8), shape (..., 2)."""
    fh = check_array("human_force", human_force, last=(2,))
    fa = check_array("assist", assist, last=(2,))
    return np.asarray(fh - fa)


def apparent_acceleration(
    mass: ArrayLike, damping: ArrayLike, velocity: ArrayLike, driving_force: ArrayLike, virtual_force: ArrayLike
) -> FloatArray:
    """``q_ddot = M^-1 (F_t + F_v - D q_dot)``: the apparent dynamics the controller shapes (eq. 9).

    With ``F_w = F_v - F_a`` (eq. 10) and ``F_h = F_t + F_a`` (eq. 8), eq. 7 gives the same
    acceleration, whatever the split: the human's assist makes up what the brakes cannot.
    """
    return robot_acceleration(mass, damping, velocity, driving_force, virtual_force)


def representative_point_condition(masses: ArrayLike, r_re: ArrayLike) -> FloatArray:
    """``sum_k M_k P_k^T`` with ``P_k = [r_y r_x]`` (eq. 11): zero at the representative point.

    The same function serves the damping condition with ``D_k`` in place of ``M_k``.

    Parameters
    ----------
    masses : array-like, shape (n, 2, 2)
    r_re : array-like, shape (n, 2)

    Returns
    -------
    ndarray, shape (2,)
    """
    m = _matrix("masses", masses)
    r = check_array("r_re", r_re, last=(2,))
    if m.ndim != 3 or r.ndim != 2 or m.shape[0] != r.shape[0]:
        raise ValueError(f"masses, r_re: need shapes (n, 2, 2) and (n, 2), got {m.shape} and {r.shape}")
    p = np.stack([r[:, 1], r[:, 0]], axis=-1)  # P_k = [r_y, r_x] as printed
    return np.asarray(np.einsum("kij,kj->i", m, p))


def object_apparent_dynamics(masses: ArrayLike, dampings: ArrayLike, r_re: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """The block-diagonal inertia and damping of the object about its representative point (eq. 12).

    ``diag(sum M_k, sum P'_k M_k P'_k^T)`` and the same for ``D``, with ``P'_k = [-r_y r_x]``;
    the right-hand side is ``(F_t + F_v, N_t + N_v)`` of eqs. 13–14.

    Parameters
    ----------
    masses, dampings : array-like, shape (n, 2, 2)
    r_re : array-like, shape (n, 2)

    Returns
    -------
    inertia, damping : ndarray, shape (3, 3)
    """
    r = check_array("r_re", r_re, last=(2,))
    out = []
    for name, value in (("masses", masses), ("dampings", dampings)):
        m = _matrix(name, value)
        if m.ndim != 3 or m.shape[0] != r.shape[0]:
            raise ValueError(f"{name}: must have shape ({r.shape[0]}, 2, 2), got shape {m.shape}")
        pp = np.stack([-r[:, 1], r[:, 0]], axis=-1)  # P'_k
        block = np.zeros((3, 3))
        block[:2, :2] = m.sum(axis=0)
        block[2, 2] = float(np.einsum("ki,kij,kj->", pp, m, pp))
        out.append(block)
    return out[0], out[1]
