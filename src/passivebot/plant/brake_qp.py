"""The brake impulses of one time step: maximum dissipation, solved exactly.

Given the free velocity ``v_f`` (every force but the brakes applied) and the step's metric
``A`` (the mass matrix, plus ``h D`` when viscous losses are implicit), the post-step velocity is

    v+ = argmin_v  ½ ||v - v_f||²_A + Σ_i b_i |W_i v|,      b_i = h c_i,          (P)

strictly convex, so ``v+`` is unique. Its dual is the box QP over the impulses ``lambda``

    min_lambda ½ lambda^T H lambda + lambda^T W v_f,   |lambda_i| <= b_i,   H = W A^-1 W^T,   (D)

with ``v+ = v_f + A^-1 W^T lambda``. KKT: a wheel with ``|lambda_i| < b_i`` sticks
(``W_i v+ = 0``); a wheel at its bound slips with ``lambda_i = -b_i sgn(W_i v+)``. That is
eq. 1 (``tau_i phi_dot_i <= 0``, ``|tau_i| <= c_i``) for the torque ``tau = lambda / h``.

How the singular case is solved. With 3n wheels and n + 3 DOF, ``H`` is singular for n >= 2:
``lambda`` is then not unique, but ``v+`` is. We (1) solve (D) with ``H + delta I``,
``delta = 1e-9 max diag(H)``, by the active-set solver daqp (finite termination, no iterative
tolerance); this only fixes the partition into stuck wheels and slipping wheels with their
signs, and picks the minimum-norm ``lambda`` among the optimal ones; then (2) recompute ``v+``
exactly for that partition: slipping wheels contribute their fixed impulses ``-b_i sgn``, and
``v+`` is the ``A``-orthogonal projection of the result onto ``{v : W_S v = 0}`` (S the stuck
wheels), through a null-space basis of ``W_S`` from its SVD, whose rank cut is 1e-10 of the
largest singular value (rounding level).
So stuck wheels have ``W_S v+ = 0`` to rounding, not a creep of order ``delta``.
"""

from __future__ import annotations

from dataclasses import dataclass

import daqp
import numpy as np
from numpy.typing import NDArray

__all__ = ["REGULARISATION", "BrakeImpulses", "solve_brake_impulses"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Relative Tikhonov weight ``delta / max diag(H)`` used only to identify the active set.
REGULARISATION = 1e-9
# Singular values below this fraction of the largest are rounding (rank cut of the projection).
_RANK_CUT = 1e-10


@dataclass(frozen=True)
class BrakeImpulses:
    """Solution of one brake step.

    Attributes
    ----------
    velocity : ndarray, shape (N,)
        Post-step velocity ``v+``.
    impulses : ndarray, shape (m,)
        Brake impulses ``lambda`` (N m s), ``|lambda_i| <= b_i``; torque is ``lambda / h``.
    wheel_speeds : ndarray, shape (m,)
        ``W v+``, rad/s.
    sticking : ndarray of bool, shape (m,)
        True for wheels held by their brake (strictly inside the impulse bound).
    """

    velocity: FloatArray
    impulses: FloatArray
    wheel_speeds: FloatArray
    sticking: BoolArray


def solve_brake_impulses(
    A: FloatArray, A_inv: FloatArray, W: FloatArray, v_free: FloatArray, bounds: FloatArray
) -> BrakeImpulses:
    """Maximum-dissipation brake impulses for one step (eq. 1 at the velocity level).

    Parameters
    ----------
    A : ndarray, shape (N, N)
        Step metric, symmetric positive definite.
    A_inv : ndarray, shape (N, N)
        Its inverse (N is small: an explicit inverse is the cheapest way to form ``H``).
    W : ndarray, shape (m, N)
        Wheel-speed map.
    v_free : ndarray, shape (N,)
        Free velocity ``v_f``.
    bounds : ndarray, shape (m,)
        Impulse bounds ``b_i = h c_i >= 0``, N m s.

    Returns
    -------
    BrakeImpulses

    Raises
    ------
    RuntimeError
        If daqp does not report an optimal solution (it cannot happen for a valid box QP).
    """
    m = W.shape[0]
    positive = bounds > 0.0
    if not positive.any():
        return BrakeImpulses(v_free.copy(), np.zeros(m), W @ v_free, np.zeros(m, dtype=bool))
    every = bool(positive.all())
    # Released brakes (b_i = 0) carry no impulse: leave them out of the QP.
    on = None if every else np.flatnonzero(positive)
    Wa = W if on is None else W[on]
    b = bounds if on is None else bounds[on]
    X = A_inv @ Wa.T  # A^-1 W_a^T, (N, m_a)
    H = Wa @ X
    H = 0.5 * (H + H.T)
    H.flat[:: H.shape[0] + 1] += REGULARISATION * H.diagonal().max()
    x, _, exitflag, info = daqp.solve(H, Wa @ v_free, np.zeros((0, b.size)), b.copy(), -b)
    if exitflag != 1:
        raise RuntimeError(f"brake QP: daqp exit flag {exitflag} (expected 1, optimal)")
    mult = info["lam"]
    at_bound = mult != 0.0
    # Slipping wheels carry exactly -b sgn(phi_dot); the sign is that of the box multiplier.
    la = np.where(at_bound, np.sign(mult) * b, np.clip(x, -b, b))
    stick = ~at_bound
    v = v_free + X @ np.where(at_bound, la, 0.0)
    if stick.any():
        v = _project_stuck(A, Wa[stick], v)
    if on is None:
        return BrakeImpulses(v, la, W @ v, stick)
    lam = np.zeros(m)
    lam[on] = la
    sticking = np.zeros(m, dtype=bool)
    sticking[on[stick]] = True
    ws = W @ v
    return BrakeImpulses(v, lam, ws, sticking)


def _project_stuck(A: FloatArray, Ws: FloatArray, v: FloatArray) -> FloatArray:
    """``A``-orthogonal projection of ``v`` onto ``{u : Ws u = 0}``, exact for rank-deficient ``Ws``.

    With an orthonormal basis ``Z`` (N, d) of the null space of ``Ws`` (from its SVD), the
    projection is ``Z (Z^T A Z)^-1 Z^T A v``; it is exactly 0 when the stuck wheels lock every
    degree of freedom (d = 0).
    """
    _, sv, Vt = np.linalg.svd(Ws, full_matrices=True)
    rank = int(np.sum(sv > _RANK_CUT * sv[0])) if sv.size and sv[0] > 0 else 0
    Z = Vt[rank:].T
    if Z.shape[1] == 0:
        return np.zeros_like(v)
    AZ = A @ Z
    return np.asarray(Z @ np.linalg.solve(Z.T @ AZ, AZ.T @ v))
