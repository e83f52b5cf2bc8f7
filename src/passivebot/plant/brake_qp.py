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
wheels): ``v+ = v_s - A^-1 W_S^T y`` with ``H_SS y = W_S v_s`` solved on a maximal independent
subset of the stuck rows, found by a pivoted Cholesky factorisation of ``H_SS`` whose rank cut
is 1e-12 of its largest pivot (rounding level); velocity components below 1e-14 of the
largest are cancellation noise and set to 0.
So stuck wheels have ``W_S v+ = 0`` to rounding, not a creep of order ``delta``. The impulses
reported are daqp's, inside the box exactly, with slipping ones set to exactly ``-b_i sgn``;
``A (v+ - v_f) = W^T lambda`` then holds to about 1e-8 relative (the regularisation), which
only affects the stuck wheels' reported torques, never the motion or the energy bookkeeping
(stuck wheels do no work).

Feasibility tolerance (a physics fix). daqp stops when no bound is violated by more than its
primal tolerance; its default, 1e-6 in impulse units (N m s), is 1 % to 50 % of the bounds
``b = h c`` here (about 2e-6 ... 9e-5 N m s) and exceeds nearly released ones. A wheel could
thus be held stuck needing more impulse than its brake gives, ``|tau| <= c`` violated: by up to
1.3 % of the wheel's bound at n = 2 and 8, 9.6 % at n = 32 on the bench's stick-slip run, and up
to 91 times the bound (1.4 times the largest bound of the step) in the paper run, on brakes being
released. We pass ``primal_tol = PRIMAL_TOL max b`` with ``PRIMAL_TOL = 1e-7``: far below
physical significance, above rounding (daqp's ``x`` agrees with a long-double solution of the
same partition to 1.2e-8 max b at worst on those runs; every tolerance from 1e-8 to 1e-15 max b
gives the same partitions there). The partition is then the exact KKT partition of the
regularised QP: on the same runs every stuck wheel is strictly inside its bound (the closest at
-0.43 % of its bound at n = 2, -0.13 % at n = 8, -0.009 % at n = 32, -0.004 % in the paper run).
"""

from __future__ import annotations

from dataclasses import dataclass

import daqp
import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack

__all__ = ["PRIMAL_TOL", "REGULARISATION", "BrakeImpulses", "solve_brake_impulses", "spd_solve"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Relative Tikhonov weight ``delta / max diag(H)`` used only to identify the active set.
REGULARISATION = 1e-9
#: daqp's primal feasibility tolerance, relative to the largest impulse bound ``max b``: a wheel
#: is left stuck only if it needs at most ``b_i + PRIMAL_TOL max b`` (module docstring).
PRIMAL_TOL = 1e-7
# Retried once if daqp does not report optimality (e.g. cycling on a degenerate active set);
# still only the partition depends on it, the velocity is recomputed exactly.
_FALLBACK_REGULARISATION = 1e-6
# Pivots of H_SS below this fraction of its largest diagonal are rounding: rank cut of the
# projection (H_SS ~ squared singular values, so 1e-12 is a singular-value ratio of 1e-6).
_RANK_CUT = 1e-12
# Relative size below which a projected velocity component is rounding noise.
_NOISE = 1e-14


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
    A: FloatArray,
    W: FloatArray,
    v_free: FloatArray,
    bounds: FloatArray,
    *,
    A_inv_Wt: FloatArray | None = None,
) -> BrakeImpulses:
    """Maximum-dissipation brake impulses for one step (eq. 1 at the velocity level).

    Parameters
    ----------
    A : ndarray, shape (N, N)
        Step metric, symmetric positive definite.
    W : ndarray, shape (m, N)
        Wheel-speed map.
    v_free : ndarray, shape (N,)
        Free velocity ``v_f``.
    bounds : ndarray, shape (m,)
        Impulse bounds ``b_i = h c_i >= 0``, N m s.
    A_inv_Wt : ndarray, shape (N, m), optional
        ``A^-1 W^T`` if the caller has it already (the stepper gets it with ``v_f``).

    Returns
    -------
    BrakeImpulses

    Raises
    ------
    RuntimeError
        If daqp reports no optimal solution even with the fallback regularisation 1e-6.
    """
    m = W.shape[0]
    positive = bounds > 0.0
    if not positive.any():
        return BrakeImpulses(v_free.copy(), np.zeros(m), W @ v_free, np.zeros(m, dtype=bool))
    X = spd_solve(A, W.T) if A_inv_Wt is None else A_inv_Wt  # A^-1 W^T, (N, m)
    every = bool(positive.all())
    # Released brakes (b_i = 0) carry no impulse: leave them out of the QP.
    on = None if every else np.flatnonzero(positive)
    Wa, Xa, b = (W, X, bounds) if on is None else (W[on], X[:, on], bounds[on])
    H = Wa @ Xa
    H = 0.5 * (H + H.T)
    f = Wa @ v_free
    tol = PRIMAL_TOL * float(b.max())
    for weight in (REGULARISATION, _FALLBACK_REGULARISATION):
        Hr = H.copy()
        Hr.flat[:: H.shape[0] + 1] += weight * H.diagonal().max()
        x, _, exitflag, info = daqp.solve(Hr, f, np.zeros((0, b.size)), b.copy(), -b, primal_tol=tol)
        if exitflag == 1:
            break
    else:
        raise RuntimeError(f"brake QP: daqp exit flag {exitflag} (expected 1, optimal)")
    mult = info["lam"]
    stick = mult == 0.0
    # Slipping wheels carry exactly -b sgn(phi_dot); the sign is that of the box multiplier.
    slip_impulse = np.sign(mult) * b
    v = v_free + Xa @ slip_impulse
    if stick.any():
        la = np.where(stick, np.minimum(np.maximum(x, -b), b), slip_impulse)
        v = _project_stuck(H[stick][:, stick], Wa[stick], Xa[:, stick], v)
    else:
        la = slip_impulse
    if on is None:
        return BrakeImpulses(v, la, W @ v, stick)
    lam = np.zeros(m)
    lam[on] = la
    sticking = np.zeros(m, dtype=bool)
    sticking[on[stick]] = True
    return BrakeImpulses(v, lam, W @ v, sticking)


def spd_solve(A: FloatArray, B: FloatArray) -> FloatArray:
    """``A^-1 B`` for symmetric positive definite ``A`` (N, N) by LAPACK ``dposv`` (Cholesky)."""
    _, x, info = lapack.dposv(A, B, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"step metric is not positive definite (dposv info {info})")
    return np.asarray(x)


def _project_stuck(Hs: FloatArray, Ws: FloatArray, Xs: FloatArray, v: FloatArray) -> FloatArray:
    """``A``-orthogonal projection of ``v`` onto ``{u : Ws u = 0}``, exact for dependent rows.

    ``v - Xs y`` with ``Hs y = Ws v`` (``Hs = Ws A^-1 Ws^T``, ``Xs = A^-1 Ws^T``). Dependent
    stuck rows make ``Hs`` singular; a pivoted Cholesky factorisation (LAPACK ``dpstrf``) picks a
    maximal independent subset of them (same null space), on which the system is regular. The
    result is exactly 0 when the stuck wheels lock every degree of freedom; components below
    1e-14 of ``max |v|`` are cancellation noise and set to 0.
    """
    c, piv, rank, _ = lapack.dpstrf(Hs, tol=_RANK_CUT * Hs.diagonal().max(), lower=1)
    if rank == 0:
        return v
    if rank == v.size:
        return np.zeros_like(v)
    p = piv[:rank] - 1  # LAPACK pivots are 1-based
    y, _ = lapack.dpotrs(c[:rank, :rank], Ws[p] @ v, lower=1)
    out = v - Xs[:, p] @ y
    # What is left of a locked direction is cancellation noise (~1e-16 of v): drop it, so that
    # a held plant is exactly at rest instead of decaying through denormal numbers.
    out[np.abs(out) <= _NOISE * np.abs(v).max()] = 0.0
    return np.asarray(out)
