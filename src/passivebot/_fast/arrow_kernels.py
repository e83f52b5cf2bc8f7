"""The plant's velocity step in O(n): the arrow structure of the step matrices, used by the compiled loop.

:func:`arrow_velocity_step` computes what :func:`passivebot._fast.brake_kernels.velocity_step_kernel`
(and the reference :func:`passivebot.plant.stepper.velocity_step`) computes, the same outputs
from the same inputs, without forming a dense matrix. Why: the dense step forms the brake
QP's Hessian ``H = W A^-1 W^T`` over all ``m = 3 n`` wheels and factorises its free block,
O(n³) a step (5 ms at n = 64), where the physics couples each wheel to four coordinates only.

The structure. The coordinates are the object's ``o = (x, y, theta)`` and one yaw per robot.
A robot's mass and inertia, its wheels' rolling damping and its joint's damping couple its
own yaw to ``o`` and to nothing else, so the step metric ``A`` is an *arrow*: a dense 3 x 3
block ``A_oo``, a column ``a_k`` (3,) and a diagonal entry ``d_k`` per robot; a wheel's row of
``W`` is ``(w_r, u_r)`` over ``(o, yaw_k)`` of its own robot. An arrow ``(X_oo, x_k, e_k)`` is
solved by its Schur complement ``T = X_oo - Σ x_k x_k^T / e_k`` (3 x 3), O(n)
(:func:`arrow_factor`, :func:`arrow_solve`).

The brake QP (D) of :mod:`passivebot.plant.brake_qp`, ``min ½ x^T Hr x + f^T x`` over ``|x| <= b``
with ``Hr = H + eps I``, ``eps = 1e-9 max diag H``, ``f = W v_f``, is solved on the same
partitions by the same tests as :func:`~passivebot._fast.brake_kernels.box_qp` (the warm start
from the last step's partition, else daqp's dual active-set path), with its linear algebra
rewritten by the push-through identity ``(eps I + W_F A^-1 W_F^T)^-1 W_F A^-1 =
W_F (eps A + W_F^T W_F)^-1``: for a partition with free (stuck) set ``F`` and ``x_C`` at the
bounds,

    x_F = -W_F y,   K y = rhs + W_C^T x_C,   K = eps A + W_F^T W_F   (an arrow),

and the post-impulse velocity is ``A^-1 (rhs + W^T x) = eps y``, so the gradient
``Hr x + f = eps x + W (eps y)`` costs O(m). ``diag H`` and daqp's scaling
``(Hr^-1)_jj = (1 - W_j K_all^-1 W_j^T) / eps`` come from the factors in O(1) a wheel. One
partition costs O(n). A rejected guess is first *repaired* (up to :data:`REPAIRS` partitions,
each moving every violator of the last to the side its violation points to, a primal-dual
active-set step), and only then does daqp's path start from scratch (one partition per
iteration, about 4 m iterations: O(n²)). Every partition is kept only by the KKT test, so the
path changes the work, not the answer. On the bench's stick-slip runs the guess is kept in
96-99 % of the steps and every other step but the first is repaired in one partition.

The impulses of the stuck wheels are computed from ``A (v_s - v+)``, not from ``A v_s``: the
two differ by ``A v+``, which ``W_F K^-1`` maps to ``W_F v+ / eps = 0``, but through ``K^-1`` it
is of order ``1 / eps`` and cost about 4 digits of the difference (5e-5 of the largest bound
against daqp); this way they agree with daqp to 3e-8 of it, as the dense kernel does.

The step's velocity is then, as in the reference, the exact one of the partition: ``v_s =
A^-1 (rhs + W_C^T x_C)`` (slipping impulses) projected ``A``-orthogonally on ``{W_S u = 0}``
(the stuck wheels), here by elimination (:func:`project_stuck_arrow`): a robot's stuck wheel
with the largest normalised yaw coefficient fixes its yaw from ``o`` (its other stuck wheels
become constraints on ``o``); a robot without one keeps its yaw free and is eliminated by its
Schur term; the constraints on ``o`` are reduced by pivoted Gram-Schmidt to an orthonormal
basis of rank ``r <= 3``, and the reduced quadratic is minimised on their null space. The rank
cut is 1e-6 on unit-normalised rows, the square root of the reference's 1e-12 on the pivots
of ``W_S A^-1 W_S^T`` (squared norms); the reference's noise cut (1e-14 of ``max |v_s|``)
follows. Where the reference finds the rank by its pivots and this by its rows, the two agree
on every partition whose rank is not within the cut of a tie.

Agreement with the dense kernel (``tests/test_arrow_kernels.py``, random states n = 1-24,
stick, slip, held at rest, released brakes, damping): the same partition; ``v+``, ``v_f``,
the wheel speeds and the energies to 1e-12 relative; the stuck wheels' impulses, which are
not unique (``H`` is singular) and are set by the regularisation, to about 1e-7 relative, as
the dense kernel agrees with daqp. What is not mirrored: daqp's special case for a diagonal
Hessian (off-diagonals within 1e-12 zeroed), which moves a solution by 1e-12 of it, and the
dense kernel's symmetrisation of ``H`` (never formed here).

Speed (one core, a stick-slip run of 300 steps, the kernel called from Python): 3.8 us a step
at n = 8 (dense 15 us), 5.6 at 16 (75), 9.4 at 32 (470), 29 at 64 (6 700). At n = 2 the dense
kernel is faster (3.4 against 4.1 us), hence the loop's ``ARROW_MIN_ROBOTS``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from passivebot._fast import jit_bare, view2d
from passivebot._fast.brake_kernels import (
    CYCLE_TOL,
    DUAL_TOL,
    FALLBACK,
    ITER_LIMIT,
    NO_GUESS,
    NOISE,
    NOT_POSITIVE_DEFINITE,
    OK,
    PRIMAL_TOL,
    PROGRESS_TOL,
    REGULARISATION,
    cholesky,
    cholesky_solve,
)

__all__ = ["PIVOT_CUT", "arrow_factor", "arrow_solve", "arrow_velocity_step", "arrow_work_sizes",
           "project_stuck_arrow"]

FloatArray = NDArray[np.float64]

#: Partitions tried after a rejected guess before daqp's path from scratch.
REPAIRS = 4
#: Rank cut of the stuck wheels' rows (unit-normalised): the square root of brake_qp's 1e-12.
PIVOT_CUT = 1e-6


def arrow_work_sizes(n: int, kw: int) -> tuple[int, int]:
    """Float and integer workspace lengths of :func:`arrow_velocity_step` (``n`` robots, ``kw`` wheels)."""
    m = n * kw
    return 200 + 24 * n + 16 * m, 5 * m + n + 8


@jit_bare
def arrow_factor(Xoo: FloatArray, xk: FloatArray, xd: FloatArray, n: int, T: FloatArray, L: FloatArray) -> bool:
    """Factor the arrow ``[[Xoo, x^T], [x, diag(xd)]]`` (``xk`` (n, 3) its columns): ``T = L L^T``.

    ``T = Xoo - Σ x_k x_k^T / xd_k`` (3 x 3, written), ``L`` its Cholesky factor. False if the
    arrow is not numerically positive definite (an ``xd_k <= 0`` or ``T`` fails Cholesky).
    """
    for i in range(3):
        for j in range(3):
            T[i, j] = Xoo[i, j]
    for k in range(n):
        d = xd[k]
        if not d > 0.0:
            return False
        for i in range(3):
            s = xk[k, i] / d
            for j in range(3):
                T[i, j] -= s * xk[k, j]
    return cholesky(T, L, 3)


@jit_bare
def arrow_solve(L: FloatArray, xk: FloatArray, xd: FloatArray, n: int, z: FloatArray) -> None:
    """Overwrite ``z`` (n + 3,) by the arrow's inverse times ``z`` (factored by :func:`arrow_factor`)."""
    t0, t1, t2 = z[0], z[1], z[2]
    for k in range(n):
        s = z[3 + k] / xd[k]
        t0 -= xk[k, 0] * s
        t1 -= xk[k, 1] * s
        t2 -= xk[k, 2] * s
    z[0], z[1], z[2] = t0, t1, t2
    cholesky_solve(L, 3, z)
    for k in range(n):
        z[3 + k] = (z[3 + k] - xk[k, 0] * z[0] - xk[k, 1] * z[1] - xk[k, 2] * z[2]) / xd[k]


@jit_bare
def _quad(L: FloatArray, xk: FloatArray, xd: FloatArray, w: FloatArray, u: float, k: int) -> float:
    """``(w, u) X^-1 (w, u)^T`` for a row over ``(o, yaw_k)`` of the factored arrow X, O(1)."""
    s = u / xd[k]
    e0 = w[0] - xk[k, 0] * s
    e1 = w[1] - xk[k, 1] * s
    e2 = w[2] - xk[k, 2] * s
    # ||L^-1 e||² by forward substitution.
    y0 = e0 / L[0, 0]
    y1 = (e1 - L[1, 0] * y0) / L[1, 1]
    y2 = (e2 - L[2, 0] * y0 - L[2, 1] * y1) / L[2, 2]
    return y0 * y0 + y1 * y1 + y2 * y2 + u * s


@jit_bare
def _arrow_quadratic(Xoo: FloatArray, xk: FloatArray, xd: FloatArray, n: int, v: FloatArray) -> float:
    """``v^T X v`` for the arrow X."""
    acc = 0.0
    for i in range(3):
        row = 0.0
        for j in range(3):
            row += Xoo[i, j] * v[j]
        acc += v[i] * row
    for k in range(n):
        yk = v[3 + k]
        acc += 2.0 * yk * (xk[k, 0] * v[0] + xk[k, 1] * v[1] + xk[k, 2] * v[2]) + xd[k] * yk * yk
    return acc


@jit_bare
def _step_arrow(q: FloatArray, v: FloatArray, attachments: FloatArray, body_inertia: FloatArray,
                wheel_jacobians: FloatArray, object_mass: float, object_inertia: float, handles: FloatArray,
                forces: FloatArray, rolling: FloatArray, joint_damping: FloatArray, dt: float, damped: bool,
                Aoo: FloatArray, ak: FloatArray, dk: FloatArray, Wc: FloatArray, Qh: FloatArray, rhs: FloatArray,
                Moo: FloatArray, mk: FloatArray, Mkk: FloatArray, c: FloatArray, Bk: FloatArray,
                IB: FloatArray) -> None:
    """:func:`~passivebot._fast.plant_kernels.step_matrices_into` in arrow form (same terms, same order per robot).

    Writes ``A`` as ``(Aoo, ak, dk)``, ``W`` as ``Wc`` (m, 4) = ``(w_r, u_r)``, ``Qh`` (3,),
    ``rhs`` (N,); ``Moo``, ``mk``, ``Mkk`` (the mass matrix's arrow), ``c``, ``Bk``, ``IB`` are scratch.
    The joints' damping is read from ``joint_damping``'s arrow entries (it is ``g^T diag(d) g``
    with the rows of ``g`` on ``(theta, yaw_k)``: nothing else is non-zero).
    """
    n = attachments.shape[0]
    kw = wheel_jacobians.shape[1]
    N = n + 3
    theta, thd = q[2], v[2]
    for i in range(3):
        for j in range(3):
            Moo[i, j] = 0.0
    Moo[0, 0] += object_mass
    Moo[1, 1] += object_mass
    Moo[2, 2] += object_inertia
    for i in range(N):
        c[i] = 0.0
    for k in range(n):
        psi = q[3 + k]
        cp, sp = math.cos(psi), math.sin(psi)
        cb, sb = math.cos(theta - psi), math.sin(theta - psi)
        jx, jy = -attachments[k, 1], attachments[k, 0]
        I = body_inertia[k]
        # B_k over the columns (o, yaw_k), as step_matrices_into.
        Bk[0, 0], Bk[0, 1], Bk[0, 2], Bk[0, 3] = cp, sp, cb * jx - sb * jy, 0.0
        Bk[1, 0], Bk[1, 1], Bk[1, 2], Bk[1, 3] = -sp, cp, sb * jx + cb * jy, 0.0
        Bk[2, 0], Bk[2, 1], Bk[2, 2], Bk[2, 3] = 0.0, 0.0, 0.0, 1.0
        for r in range(3):
            for j in range(4):
                acc = 0.0
                for mm in range(3):
                    acc += I[r, mm] * Bk[mm, j]
                IB[r, j] = acc
        for i in range(4):
            for j in range(4):
                acc = 0.0
                for mm in range(3):
                    acc += Bk[mm, i] * IB[mm, j]
                if i < 3 and j < 3:
                    Moo[i, j] += acc
                elif i < 3:
                    mk[k, i] = acc
                elif j == 3:
                    Mkk[k] = acc
        for w in range(kw):
            r = k * kw + w
            for j in range(4):
                acc = 0.0
                for mm in range(3):
                    acc += wheel_jacobians[k, w, mm] * Bk[mm, j]
                Wc[r, j] = acc
        pd = v[3 + k]
        nu0 = Bk[0, 0] * v[0] + Bk[0, 1] * v[1] + Bk[0, 2] * thd
        nu1 = Bk[1, 0] * v[0] + Bk[1, 1] * v[1] + Bk[1, 2] * thd
        nu2 = pd
        a0 = thd * thd * Bk[0, 2] - pd * nu0
        a1 = thd * thd * Bk[1, 2] - pd * nu1
        x0, x1, x2 = -a1, a0, 0.0
        p0 = I[0, 0] * nu0 + I[0, 1] * nu1 + I[0, 2] * nu2
        p1 = I[1, 0] * nu0 + I[1, 1] * nu1 + I[1, 2] * nu2
        g0 = I[0, 0] * x0 + I[0, 1] * x1 + I[0, 2] * x2 - pd * p1
        g1 = I[1, 0] * x0 + I[1, 1] * x1 + I[1, 2] * x2 + pd * p0
        g2 = I[2, 0] * x0 + I[2, 1] * x1 + I[2, 2] * x2 + (nu0 * p1 - nu1 * p0)
        for j in range(3):
            c[j] += Bk[0, j] * g0 + Bk[1, j] * g1 + Bk[2, j] * g2
        c[3 + k] += Bk[0, 3] * g0 + Bk[1, 3] * g1 + Bk[2, 3] * g2
    for i in range(3):
        for j in range(3):
            Aoo[i, j] = Moo[i, j]
    for k in range(n):
        for i in range(3):
            ak[k, i] = mk[k, i]
        dk[k] = Mkk[k]
    if damped:
        for i in range(3):
            for j in range(3):
                acc = 0.0
                for r in range(n * kw):
                    acc += Wc[r, i] * rolling[r] * Wc[r, j]
                Aoo[i, j] += dt * (acc + joint_damping[i, j])
        for k in range(n):
            for i in range(3):
                acc = 0.0
                for w in range(kw):
                    r = k * kw + w
                    acc += Wc[r, i] * rolling[r] * Wc[r, 3]
                ak[k, i] += dt * (acc + joint_damping[i, 3 + k])
            acc = 0.0
            for w in range(kw):
                r = k * kw + w
                acc += Wc[r, 3] * rolling[r] * Wc[r, 3]
            dk[k] += dt * (acc + joint_damping[3 + k, 3 + k])
    Qh[0] = Qh[1] = Qh[2] = 0.0
    ct, st = math.cos(theta), math.sin(theta)
    for h in range(handles.shape[0]):
        rx = ct * handles[h, 0] - st * handles[h, 1]
        ry = st * handles[h, 0] + ct * handles[h, 1]
        Qh[0] += forces[h, 0]
        Qh[1] += forces[h, 1]
        Qh[2] += rx * forces[h, 1] - ry * forces[h, 0]
    for i in range(3):
        acc = 0.0
        for j in range(3):
            acc += Moo[i, j] * v[j]
        for k in range(n):
            acc += mk[k, i] * v[3 + k]
        rhs[i] = acc + dt * (Qh[i] - c[i])
    for k in range(n):
        acc = mk[k, 0] * v[0] + mk[k, 1] * v[1] + mk[k, 2] * v[2] + Mkk[k] * v[3 + k]
        rhs[3 + k] = acc + dt * (0.0 - c[3 + k])


@jit_bare
def _arrow_product(Aoo: FloatArray, ak: FloatArray, dk: FloatArray, n: int, v: FloatArray, out: FloatArray) -> None:
    """``out = A v`` for the arrow ``A``."""
    for i in range(3):
        acc = Aoo[i, 0] * v[0] + Aoo[i, 1] * v[1] + Aoo[i, 2] * v[2]
        for k in range(n):
            acc += ak[k, i] * v[3 + k]
        out[i] = acc
    for k in range(n):
        out[3 + k] = ak[k, 0] * v[0] + ak[k, 1] * v[1] + ak[k, 2] * v[2] + dk[k] * v[3 + k]


@jit_bare
def _form_k(Aoo: FloatArray, ak: FloatArray, dk: FloatArray, Wc: FloatArray, n: int, kw: int, eps: float, on: Any,
            ma: int, side: Any, free_only: bool, Koo: FloatArray, kap: FloatArray, kd: FloatArray) -> None:
    """The arrow ``K = eps A + Σ W_r^T W_r`` over the applied brakes (only the free ones: ``free_only``)."""
    for i in range(3):
        for j in range(3):
            Koo[i, j] = eps * Aoo[i, j]
    for k in range(n):
        for i in range(3):
            kap[k, i] = eps * ak[k, i]
        kd[k] = eps * dk[k]
    for a in range(ma):
        if free_only and side[a] != 0:
            continue
        r = on[a]
        k = r // kw
        for i in range(3):
            wi = Wc[r, i]
            for j in range(3):
                Koo[i, j] += wi * Wc[r, j]
            kap[k, i] += Wc[r, 3] * wi
        kd[k] += Wc[r, 3] * Wc[r, 3]


@jit_bare
def _partition(Aoo: FloatArray, ak: FloatArray, dk: FloatArray, LA: FloatArray, Wc: FloatArray, rhs: FloatArray,
               n: int, kw: int, eps: float, on: Any, ma: int, side: Any, bnd: FloatArray, x: FloatArray,
               grad: FloatArray, vp: FloatArray, y: FloatArray, Koo: FloatArray, kap: FloatArray, kd: FloatArray,
               T: FloatArray, LK: FloatArray, held: Any, pwork: FloatArray, pivot: Any) -> bool:
    """The stationary point of a partition of the applied brakes (``side``: 0 free, +-1 at a bound).

    ``vp`` (written) is the partition's exact velocity: ``v_s = A^-1 (rhs + W_C^T x_C)``
    projected on ``{W_F u = 0}`` (:func:`project_stuck_arrow`). Then ``x_F = -W_F y`` with
    ``K y = A (v_s - vp)``: the regularised impulses (``K y = A v_s`` less ``K^-1 A vp = vp / eps``,
    which ``W_F`` annihilates and which would cost its digits in the difference), and the
    gradient ``Hr x + f = eps x + W (vp + eps y)``. Writes ``x`` (over the applied brakes),
    ``grad``, ``vp``; ``y``, ``held`` scratch. False if ``K`` or the projection is not
    numerically positive definite.
    """
    N = n + 3
    m = n * kw
    for r in range(m):
        held[r] = 0
    for i in range(N):
        vp[i] = rhs[i]
    nheld = 0
    for a in range(ma):
        r = on[a]
        if side[a] == 0:
            held[r] = 1
            nheld += 1
        else:
            xa = side[a] * bnd[a]
            x[a] = xa
            for i in range(3):
                vp[i] += Wc[r, i] * xa
            vp[3 + r // kw] += Wc[r, 3] * xa
    arrow_solve(LA, ak, dk, n, vp)
    for i in range(N):
        y[i] = vp[i]
    if nheld > 0:
        if not project_stuck_arrow(vp, Aoo, ak, dk, Wc, n, kw, held, pwork, pivot):
            return False
        for i in range(N):
            y[i] -= vp[i]
        _arrow_product(Aoo, ak, dk, n, y, pwork)
        for i in range(N):
            y[i] = pwork[i]
        _form_k(Aoo, ak, dk, Wc, n, kw, eps, on, ma, side, True, Koo, kap, kd)
        if not arrow_factor(Koo, kap, kd, n, T, LK):
            return False
        arrow_solve(LK, kap, kd, n, y)
    else:
        for i in range(N):
            y[i] = 0.0
    for a in range(ma):
        r = on[a]
        k = r // kw
        wy = Wc[r, 0] * y[0] + Wc[r, 1] * y[1] + Wc[r, 2] * y[2] + Wc[r, 3] * y[3 + k]
        wv = Wc[r, 0] * vp[0] + Wc[r, 1] * vp[1] + Wc[r, 2] * vp[2] + Wc[r, 3] * vp[3 + k]
        if side[a] == 0:
            x[a] = -wy
        grad[a] = eps * x[a] + wv + eps * wy
    return True


@jit_bare
def _box_qp_arrow(Aoo: FloatArray, ak: FloatArray, dk: FloatArray, LA: FloatArray, Wc: FloatArray,
                  rhs: FloatArray, n: int, kw: int, on: Any, ma: int, f: FloatArray, bnd: FloatArray,
                  hdiag: FloatArray, x: FloatArray, side: Any, warm: bool, grad: FloatArray, s: FloatArray,
                  lam: FloatArray, lam_star: FloatArray, WS: Any, vp: FloatArray, y: FloatArray, Koo: FloatArray,
                  kap: FloatArray, kd: FloatArray, T: FloatArray, LK: FloatArray, held: Any, pwork: FloatArray,
                  pivot: Any) -> tuple[int, int]:
    """:func:`~passivebot._fast.brake_kernels.box_qp` on the arrow form (module docstring), same tests and path.

    ``hdiag`` is ``diag H`` over the applied brakes. ``side`` in: the guess (with ``warm``);
    out: the partition. Returns ``(status, iterations)`` as ``box_qp``.
    """
    dmax = hdiag[0]
    bmax = bnd[0]
    for a in range(1, ma):
        if hdiag[a] > dmax:
            dmax = hdiag[a]
        if bnd[a] > bmax:
            bmax = bnd[a]
    tol = PRIMAL_TOL * bmax
    eps = REGULARISATION * dmax
    # The guess, then up to REPAIRS partitions each moving every violator of the last to the
    # side its violation points to (a primal-dual active-set step); kept only by the KKT test.
    scaled = False
    attempt = 0
    while warm and attempt <= REPAIRS:
        if not _partition(Aoo, ak, dk, LA, Wc, rhs, n, kw, eps, on, ma, side, bnd, x, grad, vp, y, Koo, kap, kd, T,
                          LK, held, pwork, pivot):
            break
        kkt = True
        for a in range(ma):
            if side[a] == 0:
                if bnd[a] - x[a] < -tol:
                    kkt = False
                    side[a] = 1
                elif x[a] + bnd[a] < -tol:
                    kkt = False
                    side[a] = -1
                continue
            mult = -side[a] * grad[a]
            if mult >= 0.0:
                continue
            if not scaled:
                if not _scaling_arrow(Aoo, ak, dk, Wc, n, kw, eps, on, ma, s, Koo, kap, kd, T, LK):
                    return FALLBACK, attempt
                scaled = True
            if mult < -DUAL_TOL * s[a]:
                kkt = False
                side[a] = 0
        if kkt:
            return OK, attempt
        attempt += 1
    if not _scaling_arrow(Aoo, ak, dk, Wc, n, kw, eps, on, ma, s, Koo, kap, kd, T, LK):
        return FALLBACK, 0
    for a in range(ma):
        side[a] = 0
    n_active = 0
    best = -math.inf
    cycles = 0
    for it in range(1, ITER_LIMIT):
        if not _partition(Aoo, ak, dk, LA, Wc, rhs, n, kw, eps, on, ma, side, bnd, x, grad, vp, y, Koo, kap, kd, T, LK,
                          held, pwork, pivot):
            return FALLBACK, it
        for p in range(n_active):
            lam_star[p] = -grad[WS[p]] / s[WS[p]]
        rm = -1
        alpha = math.inf
        for p in range(n_active):
            if side[WS[p]] < 0:
                if lam_star[p] < DUAL_TOL:
                    continue
            elif lam_star[p] > -DUAL_TOL:
                continue
            cand = -lam[p] / (lam_star[p] - lam[p])
            if cand < alpha:
                alpha = cand
                rm = p
        if rm >= 0:
            for p in range(n_active):
                lam[p] += alpha * (lam_star[p] - lam[p])
            side[WS[rm]] = 0
            n_active -= 1
            for p in range(rm, n_active):
                WS[p] = WS[p + 1]
                lam[p] = lam[p + 1]
            continue
        # x^T Hr x + 2 f^T x = x^T (grad + f).
        fval = 0.0
        for a in range(ma):
            fval += x[a] * (grad[a] + f[a])
        add = -1
        upper = False
        min_val = 0.0
        for j in range(ma):
            if side[j] != 0:
                continue
            slack = bnd[j] - x[j]
            cand = s[j] * slack
            if cand < min_val and slack < -tol:
                add, upper, min_val = j, True, cand
            else:
                slack = x[j] + bnd[j]
                cand = s[j] * slack
                if cand < min_val and slack < -tol:
                    add, upper, min_val = j, False, cand
        if add < 0:
            return OK, it
        for p in range(n_active):
            lam[p] = lam_star[p]
        WS[n_active] = add
        lam[n_active] = 1.0 if upper else -1.0
        side[add] = 1 if upper else -1
        n_active += 1
        if best > -math.inf and fval - best <= PROGRESS_TOL * abs(best):
            cycles += 1
            if cycles > CYCLE_TOL + ma:
                return FALLBACK, it
        else:
            best = fval
            cycles = 0
    return FALLBACK, ITER_LIMIT


@jit_bare
def _scaling_arrow(Aoo: FloatArray, ak: FloatArray, dk: FloatArray, Wc: FloatArray, n: int, kw: int, eps: float,
                   on: Any, ma: int, s: FloatArray, Koo: FloatArray, kap: FloatArray, kd: FloatArray, T: FloatArray,
                   LK: FloatArray) -> bool:
    """daqp's scaling ``s_j = (Hr^-1)_jj^-1/2`` with ``(Hr^-1)_jj = (1 - W_j K^-1 W_j^T) / eps``, K over all applied."""
    _form_k(Aoo, ak, dk, Wc, n, kw, eps, on, ma, on, False, Koo, kap, kd)
    if not arrow_factor(Koo, kap, kd, n, T, LK):
        return False
    for a in range(ma):
        r = on[a]
        qa = _quad(LK, kap, kd, Wc[r], Wc[r, 3], r // kw)
        # 1 - q is eps / (eps + sigma²) of a well-held wheel: small, but its rounding only
        # reorders the adds of the path (the answer is the KKT partition either way).
        s[a] = math.sqrt(eps / max(1.0 - qa, 1e-15))
    return True


@jit_bare
def project_stuck_arrow(v: FloatArray, Aoo: FloatArray, ak: FloatArray, dk: FloatArray, Wc: FloatArray, n: int,
                        kw: int, stuck: Any, work: FloatArray, pivot: Any) -> bool:
    """``v`` (N,) becomes its ``A``-orthogonal projection on ``{u : W_S u = 0}`` (``S``: ``stuck[r] != 0``, (m,)).

    The elimination of the module docstring; then components ``<= 1e-14 max |v|`` are 0 (the
    reference's noise cut). ``work`` holds ``3 m + 3 n + 48`` floats, ``pivot`` ``n`` integers.
    False if the reduced Hessian is not numerically positive definite (``v`` is then garbage).
    """
    m = n * kw
    cons = view2d(work, 0, m, 3)
    pk = view2d(work, 3 * m, n, 3)
    o = 3 * m + 3 * n
    Sh = view2d(work, o, 3, 3)
    Q = view2d(work, o + 9, 3, 3)  # rows: the orthonormal basis of the constraints on o, then its complement
    Mz = view2d(work, o + 18, 3, 3)
    Lz = view2d(work, o + 27, 3, 3)
    gh = work[o + 36 : o + 39]
    rz = work[o + 39 : o + 42]
    vo = work[o + 42 : o + 45]
    uo = work[o + 45 : o + 48]
    vmax = 0.0
    for i in range(n + 3):
        if abs(v[i]) > vmax:
            vmax = abs(v[i])
    nc = 0
    for k in range(n):
        best = -1
        best_ratio = 0.0
        for w in range(kw):
            r = k * kw + w
            if not stuck[r]:
                continue
            norm = math.sqrt(Wc[r, 0] ** 2 + Wc[r, 1] ** 2 + Wc[r, 2] ** 2 + Wc[r, 3] ** 2)
            ratio = abs(Wc[r, 3]) / norm if norm > 0.0 else 0.0
            if best < 0 or ratio > best_ratio:
                best, best_ratio = r, ratio
        pivot[k] = best if best >= 0 and best_ratio > PIVOT_CUT else -1
        if pivot[k] >= 0:
            p = pivot[k]
            for i in range(3):
                pk[k, i] = -Wc[p, i] / Wc[p, 3]
        for w in range(kw):
            r = k * kw + w
            if not stuck[r] or r == pivot[k]:
                continue
            norm = math.sqrt(Wc[r, 0] ** 2 + Wc[r, 1] ** 2 + Wc[r, 2] ** 2 + Wc[r, 3] ** 2)
            if norm == 0.0:
                continue
            for i in range(3):
                ci = Wc[r, i]
                if pivot[k] >= 0:
                    ci += Wc[r, 3] * pk[k, i]
                cons[nc, i] = ci / norm
            nc += 1
    # Pivoted Gram-Schmidt of the constraints on o: the largest residual first, cut at PIVOT_CUT.
    rank = 0
    while rank < 3:
        best = -1
        best_norm = PIVOT_CUT
        for c in range(nc):
            nrm = math.sqrt(cons[c, 0] ** 2 + cons[c, 1] ** 2 + cons[c, 2] ** 2)
            if nrm > best_norm:
                best, best_norm = c, nrm
        if best < 0:
            break
        for i in range(3):
            Q[rank, i] = cons[best, i] / best_norm
        for c in range(nc):
            dot = cons[c, 0] * Q[rank, 0] + cons[c, 1] * Q[rank, 1] + cons[c, 2] * Q[rank, 2]
            for i in range(3):
                cons[c, i] -= dot * Q[rank, i]
        rank += 1
    # Complete the basis: the unit vectors' residuals, largest first.
    for row in range(rank, 3):
        best = -1
        best_norm = 0.0
        for e in range(3):
            r0, r1, r2 = 1.0 if e == 0 else 0.0, 1.0 if e == 1 else 0.0, 1.0 if e == 2 else 0.0
            for b in range(row):
                dot = Q[b, e]
                r0 -= dot * Q[b, 0]
                r1 -= dot * Q[b, 1]
                r2 -= dot * Q[b, 2]
            nrm = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
            if nrm > best_norm:
                best, best_norm = e, nrm
                uo[0], uo[1], uo[2] = r0, r1, r2
        for i in range(3):
            Q[row, i] = uo[i] / best_norm
    for i in range(3):
        vo[i] = v[i]
    # The reduced quadratic in d = u_o - v_o: ½ d^T Sh d + gh^T d.
    for i in range(3):
        gh[i] = 0.0
        for j in range(3):
            Sh[i, j] = Aoo[i, j]
    for k in range(n):
        a0, a1, a2 = ak[k, 0], ak[k, 1], ak[k, 2]
        d = dk[k]
        if pivot[k] < 0:
            for i in range(3):
                s = ak[k, i] / d
                for j in range(3):
                    Sh[i, j] -= s * ak[k, j]
        else:
            beta = pk[k, 0] * vo[0] + pk[k, 1] * vo[1] + pk[k, 2] * vo[2] - v[3 + k]
            for i in range(3):
                for j in range(3):
                    Sh[i, j] += ak[k, i] * pk[k, j] + pk[k, i] * ak[k, j] + d * pk[k, i] * pk[k, j]
            gh[0] += beta * (a0 + d * pk[k, 0])
            gh[1] += beta * (a1 + d * pk[k, 1])
            gh[2] += beta * (a2 + d * pk[k, 2])
    # u_o = Z eta over the complement Z = Q[rank:], (Z^T Sh Z) eta = Z^T (Sh v_o - gh).
    nz = 3 - rank
    for i in range(3):
        uo[i] = 0.0
    if nz > 0:
        for a in range(nz):
            za = Q[rank + a]
            acc = 0.0
            for i in range(3):
                si = -gh[i]
                for j in range(3):
                    si += Sh[i, j] * vo[j]
                acc += za[i] * si
            rz[a] = acc
            for b in range(nz):
                zb = Q[rank + b]
                acc = 0.0
                for i in range(3):
                    for j in range(3):
                        acc += za[i] * Sh[i, j] * zb[j]
                Mz[a, b] = acc
        if not cholesky(Mz, Lz, nz):
            return False
        cholesky_solve(Lz, nz, rz)
        for a in range(nz):
            for i in range(3):
                uo[i] += Q[rank + a, i] * rz[a]
    for k in range(n):
        if pivot[k] >= 0:
            v[3 + k] = pk[k, 0] * uo[0] + pk[k, 1] * uo[1] + pk[k, 2] * uo[2]
        else:
            v[3 + k] -= (ak[k, 0] * (uo[0] - vo[0]) + ak[k, 1] * (uo[1] - vo[1]) + ak[k, 2] * (uo[2] - vo[2])) / dk[k]
    for i in range(3):
        v[i] = uo[i]
    cut = NOISE * vmax
    for i in range(n + 3):
        if abs(v[i]) <= cut:
            v[i] = 0.0
    return True


@jit_bare
def arrow_velocity_step(
    q: FloatArray,
    v: FloatArray,
    levels: FloatArray,
    forces: FloatArray,
    dt: float,
    attachments: FloatArray,
    body_inertia: FloatArray,
    wheel_jacobians: FloatArray,
    object_mass: float,
    object_inertia: float,
    handles: FloatArray,
    rolling: FloatArray,
    joint_damping: FloatArray,
    joint: FloatArray,
    damped: bool,
    out_v: FloatArray,
    out_vfree: FloatArray,
    out_impulses: FloatArray,
    out_ws: FloatArray,
    out_stick: Any,
    out_energies: FloatArray,
    work: FloatArray,
    iwork: Any,
    guess: Any,
) -> tuple[int, int]:
    """One velocity step in O(n): :func:`~passivebot._fast.brake_kernels.velocity_step_kernel`'s
    arguments, outputs, statuses and warm start (``work``, ``iwork`` at least
    :func:`arrow_work_sizes`; :data:`FALLBACK` if they are shorter). Returns ``(status, iterations)``
    (iterations of the brake QP, 0 where the guess was kept).
    """
    n = attachments.shape[0]
    kw = wheel_jacobians.shape[1]
    N = n + 3
    m = n * kw
    nf, ni = 200 + 24 * n + 16 * m, 5 * m + n + 8  # arrow_work_sizes
    if work.shape[0] < nf or iwork.shape[0] < ni:
        _forget(guess)
        return FALLBACK, 0
    o = 0
    Moo = view2d(work, o, 3, 3)
    Aoo = view2d(work, o + 9, 3, 3)
    T = view2d(work, o + 18, 3, 3)
    LA = view2d(work, o + 27, 3, 3)
    Koo = view2d(work, o + 36, 3, 3)
    LK = view2d(work, o + 45, 3, 3)
    Bk = view2d(work, o + 54, 3, 4)
    IB = view2d(work, o + 66, 3, 4)
    Qh = work[o + 78 : o + 81]
    o += 81
    mk = view2d(work, o, n, 3)
    ak = view2d(work, o + 3 * n, n, 3)
    kap = view2d(work, o + 6 * n, n, 3)
    o += 9 * n
    Mkk = work[o : o + n]
    dk = work[o + n : o + 2 * n]
    kd = work[o + 2 * n : o + 3 * n]
    o += 3 * n
    c = work[o : o + N]
    rhs = work[o + N : o + 2 * N]
    y = work[o + 2 * N : o + 3 * N]
    o += 3 * N
    Wc = view2d(work, o, m, 4)
    o += 4 * m
    f = work[o : o + m]
    bnd = work[o + m : o + 2 * m]
    x = work[o + 2 * m : o + 3 * m]
    grad = work[o + 3 * m : o + 4 * m]
    s = work[o + 4 * m : o + 5 * m]
    lam = work[o + 5 * m : o + 6 * m]
    lam_star = work[o + 6 * m : o + 7 * m]
    hdiag = work[o + 7 * m : o + 8 * m]
    o += 8 * m
    pwork = work[o:]  # project_stuck_arrow: 3 m + 3 n + 48
    on = iwork[:m]
    side = iwork[m : 2 * m]
    WS = iwork[2 * m : 3 * m]
    held = iwork[3 * m : 4 * m]
    pivot = iwork[4 * m : 4 * m + n]

    _step_arrow(q, v, attachments, body_inertia, wheel_jacobians, object_mass, object_inertia, handles, forces,
                rolling, joint_damping, dt, damped, Aoo, ak, dk, Wc, Qh, rhs, Moo, mk, Mkk, c, Bk, IB)
    if not arrow_factor(Aoo, ak, dk, n, T, LA):
        _forget(guess)
        return NOT_POSITIVE_DEFINITE, 0
    for i in range(N):
        out_vfree[i] = rhs[i]
    arrow_solve(LA, ak, dk, n, out_vfree)
    ma = 0
    for r in range(m):
        out_stick[r] = False
        out_impulses[r] = 0.0
        b = dt * levels[r]
        if b > 0.0:
            k = r // kw
            on[ma] = r
            bnd[ma] = b
            f[ma] = (Wc[r, 0] * out_vfree[0] + Wc[r, 1] * out_vfree[1] + Wc[r, 2] * out_vfree[2]
                     + Wc[r, 3] * out_vfree[3 + k])
            hdiag[ma] = _quad(LA, ak, dk, Wc[r], Wc[r, 3], k)
            ma += 1
    for i in range(N):
        out_v[i] = out_vfree[i]
    iterations = 0
    if ma > 0:
        warm = True
        for r in range(m):
            if guess[r] < -1 or guess[r] > 1:
                warm = False
        if warm:
            for a in range(ma):
                side[a] = guess[on[a]]
        status, iterations = _box_qp_arrow(Aoo, ak, dk, LA, Wc, rhs, n, kw, on, ma, f, bnd, hdiag, x, side, warm,
                                           grad, s, lam, lam_star, WS, out_v, y, Koo, kap, kd, T, LK, held, pwork,
                                           pivot)
        if status != OK:
            _forget(guess)
            return FALLBACK, iterations
        # out_v is the partition's exact velocity (_partition); the slipping wheels carry
        # exactly -b sgn(phi_dot), the stuck ones the regularised QP's impulse.
        for a in range(ma):
            r = on[a]
            if side[a] == 0:
                out_impulses[r] = min(max(x[a], -bnd[a]), bnd[a])
                out_stick[r] = True
            else:
                out_impulses[r] = side[a] * bnd[a]
    for r in range(m):
        guess[r] = 0
    for a in range(ma):
        guess[on[a]] = side[a]
    for r in range(m):
        k = r // kw
        out_ws[r] = Wc[r, 0] * out_v[0] + Wc[r, 1] * out_v[1] + Wc[r, 2] * out_v[2] + Wc[r, 3] * out_v[3 + k]
    work_h = 0.0
    for i in range(3):
        work_h += dt * Qh[i] * out_v[i]
    brake = 0.0
    for r in range(m):
        brake += out_impulses[r] * out_ws[r]
    rolling_d = 0.0
    joint_d = 0.0
    if damped:
        acc = 0.0
        for r in range(m):
            acc += rolling[r] * (out_ws[r] * out_ws[r])
        rolling_d = dt * acc
        acc = 0.0
        for k in range(n):
            jr = out_v[3 + k] - out_v[2]
            acc += joint[k] * (jr * jr)
        joint_d = dt * acc
    out_energies[0] = 0.5 * _arrow_quadratic(Aoo, ak, dk, n, out_vfree)
    out_energies[1] = 0.5 * _arrow_quadratic(Aoo, ak, dk, n, out_v)
    out_energies[2] = work_h
    out_energies[3] = -brake
    out_energies[4] = rolling_d
    out_energies[5] = joint_d
    return OK, iterations


@jit_bare
def _forget(guess: Any) -> None:
    for r in range(guess.shape[0]):
        guess[r] = NO_GUESS
