"""The whole velocity step of the plant in one compiled call (see :mod:`passivebot.plant.stepper`).

:func:`velocity_step_kernel` does what :func:`passivebot.plant.stepper.velocity_step` does with
numpy, scipy's LAPACK and daqp: the step matrices (:func:`~passivebot._fast.plant_kernels.step_matrices_into`),
the free velocity and ``A^-1 W^T`` by one Cholesky solve (``dposv``), the brake QP (D) of
:mod:`passivebot.plant.brake_qp` on ``H + 1e-9 max diag(H) I``, the exact recomputation of ``v+``
for the partition it finds (the ``A``-orthogonal projection ``_project_stuck``: pivoted
Cholesky ``dpstrf`` with the rank cut 1e-12 of the largest diagonal, ``dpotrs``, the 1e-14 noise
cut) and the energies (:func:`~passivebot._fast.plant_kernels.step_energies`).

Why hand-written: daqp and LAPACK cannot be called from numba, and at n = 2 the Python around
them (two dozen numpy calls, the daqp and LAPACK wrappers) costs 30 times the arithmetic.

The QP solver. brake_qp passes daqp the exact primal tolerance ``PRIMAL_TOL max b``
(``1e-7``; see its docstring), so the partition is the unique KKT partition of the regularised
QP (strictly convex), up to degenerate ties (a stuck wheel within the tolerance of its bound).
:func:`box_qp` first tries a *guessed* partition (the previous step's, kept by the caller in
``guess``): one Cholesky factorisation of its free block, kept iff the KKT conditions hold with
the tolerances of the exact path below (free entries inside their box up to ``PRIMAL_TOL max b``,
multipliers of active bounds of the right sign up to daqp's dual tolerance). A rejected guess
is *repaired* first: up to :data:`REPAIRS` more partitions, each moving every violator of the
last to the side its violation points to (a primal-dual active-set step), each kept only by the
same test. Otherwise it follows daqp's own dual active-set path (Goldfarb and Idnani's, on the least-distance form)
from scratch: from the unconstrained minimiser, add the bound with the largest *normalised*
violation ``s_j (|x_j| - b_j)``, ``s_j = (H^-1)_jj^-1/2`` (daqp's row normalisation), among
those violated by more than the primal tolerance; compute the constrained stationary point of
the working set; drop the blocking bound of a wrong-signed multiplier by daqp's ratio test;
stop when no bound qualifies. Its other tolerances and guards are daqp's defaults (dual
tolerance 1e-12, 1000 iterations) but for the cycling guard: no progress (1e-14 relative to
the objective, not daqp's absolute 1e-14) over 10 + m iterations, since with many wheels held
at rest the objective is ~1e-12 and long runs of degenerate adds are normal (16 robots: every
step went to daqp under daqp's own guard). Where daqp would do
something this mirror does not (a cycling repair, a singular working set, an iteration limit,
a Hessian that is not numerically positive definite) :func:`box_qp` returns a non-zero status
and the caller solves the step by the daqp reference instead. Measured on the bench's
stick-slip runs (400 steps) and the paper run (21 750 steps): no such step; the guess is kept in
99.5 % of the steps at n = 2, 99 % at n = 8, 96 % at n = 32, 98.6 % in the paper run; the
partition is the reference's on every step, warm or cold, ``v+`` within 2e-15 of it (relative
to ``max |v|``), and warm and cold starts give the same ``v+`` bit for bit. The arithmetic is
that of the x-space (a Cholesky factor of the free block), not daqp's least-distance form, so
the impulses of stuck wheels (daqp's ``x``, not polished by the reference) agree with daqp's to
the conditioning of the regularised QP (about 1e-7 relative); the partition, ``v+``, the wheel
speeds and the energies agree to rounding.

Speed (n = 2, from a compiled loop, one core of a loaded machine): about 2.1 us a step with the
guess, 3.8 us without. (Later, on an idle machine: 1.4 us with the guess, after the solves for
``A^-1 W^T`` ran side by side (:func:`cholesky_solve_columns`) and the damping sum skipped its
exact zeros, both bit for bit; on the 60 x 40 m loop the guess is rejected in 4.3 % of the
steps, which took 6.9 iterations of daqp's path each and now 2.0 partitions, repairs
included, with the same partitions and bits: a closed-loop step went from 2.5 to 2.1 us.)
The kernels are compiled without numba's reference counting
(:func:`~passivebot._fast.jit_bare`) and make their 2-d views with
:func:`~passivebot._fast.view2d`: the atomic reference-count updates of every view and numba's
reshape helper were half of the step's time.

Buffers: :func:`work_sizes` gives the float and integer workspace sizes for ``n`` robots with
``k`` wheels; the kernels write only into the buffers they are given and allocate nothing.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from passivebot._fast import jit_bare, jit_inline, jit_typed, specialise, view2d
from passivebot._fast.plant_kernels import step_energies, step_matrices_into

__all__ = [
    "BOX_QP_6_SIZE",
    "FALLBACK",
    "NOT_POSITIVE_DEFINITE",
    "NO_GUESS",
    "OK",
    "box_qp",
    "box_qp_6",
    "cholesky",
    "cholesky_solve",
    "cholesky_solve_columns",
    "pivoted_cholesky",
    "project_stuck",
    "velocity_step_counted",
    "velocity_step_kernel",
    "wheel_dot",
    "work_sizes",
]

FloatArray = NDArray[np.float64]

#: Status: the step is done, every output buffer is written.
OK = 0
#: Status: the brake QP needs the daqp reference (outputs not written).
FALLBACK = 1
#: Status: the step metric ``A`` is not positive definite (the reference raises LinAlgError).
NOT_POSITIVE_DEFINITE = 2

# brake_qp's constants (tests/test_fast_plant.py checks they are equal).
REGULARISATION = 1e-9
RANK_CUT = 1e-12
NOISE = 1e-14
# daqp's default settings, and its test for a diagonal Hessian (off-diagonals within 1e-12).
PRIMAL_TOL = 1e-7  # relative to max b, as brake_qp.PRIMAL_TOL (daqp's default is 1e-6 absolute)
DUAL_TOL = 1e-12
PROGRESS_TOL = 1e-14  # relative to the dual objective (daqp's is absolute, on its scaled form)
CYCLE_TOL = 10
ITER_LIMIT = 1000
DIAGONAL_TOL = 1e-12
#: ``guess`` entry meaning "no partition known" (any value outside -1, 0, 1 does).
NO_GUESS = 2
#: Partitions tried after a rejected guess before daqp's path from scratch (:func:`box_qp`).
REPAIRS = 4
#: The QP size :func:`box_qp` is compiled for (0: its ``m`` argument); :data:`box_qp_6` is the
#: same source compiled with 6 (:func:`passivebot._fast.specialise`), the QP of two robots of
#: three wheels with every brake applied (64 % of the paper run's steps): its loops over the
#: wheels have constant trip counts, which LLVM unrolls. The same operations, so the same
#: bits; the paper run took 0.971 of the time (median of 200 interleaved calls).
FIXED_M = 0
#: The size :data:`box_qp_6` is compiled for (used when the QP has exactly this many entries).
BOX_QP_6_SIZE = 6


@jit_bare
def work_sizes(n: int, kw: int) -> tuple[int, int]:
    """Float and integer workspace lengths of :func:`velocity_step_kernel` for ``n`` robots, ``kw`` wheels."""
    N = n + 3
    m = n * kw
    nf = 4 * N * N + 2 * m * N + N + (N + 9 * n + 24) + 3 * N + 5 * m * m + 12 * m
    return nf, 6 * m


@jit_inline
def cholesky(A: FloatArray, L: FloatArray, n: int) -> bool:
    """Cholesky factor ``A[:n, :n] = L L^T`` (lower; reads the lower triangle of ``A``).

    Column by column, each column scaled by the pivot's reciprocal (``dpotf2``'s ``DSCAL`` by
    ``1 / L_jj``: one division a column instead of one an entry, and off the chain of dependent
    operations). False if a pivot is not positive (or not finite): ``A`` is not numerically
    positive definite, ``L`` is then garbage.
    """
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:  # also catches NaN
            return False
        d = math.sqrt(d)
        L[j, j] = d
        inv = 1.0 / d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s * inv
    return True


@jit_inline
def cholesky_solve(L: FloatArray, n: int, x: FloatArray) -> None:
    """Overwrite ``x[:n]`` by ``(L L^T)^-1 x[:n]`` (forward, then back substitution; ``dpotrs``).

    Each row is multiplied by ``1 / L_ii``: that division does not wait for the substitution,
    so the CPU does it ahead, and the chain of dependent operations has a multiplication
    (4 cycles) where a division (13 or more) was.
    """
    for i in range(n):
        s = x[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s * (1.0 / L[i, i])
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s * (1.0 / L[i, i])


@jit_inline
def cholesky_solve_columns(L: FloatArray, n: int, X: FloatArray, cols: int) -> None:
    """:func:`cholesky_solve` of each column of ``X[:n, :cols]`` in place, the columns side by side.

    Every column sees exactly :func:`cholesky_solve`'s operations in its order (the results are
    bit-equal); running the columns in the innermost loop turns each substitution's chain of
    dependent divisions into ``cols`` independent ones, which the CPU overlaps.
    """
    for i in range(n):
        for k in range(i):
            lik = L[i, k]
            for c in range(cols):
                X[i, c] -= lik * X[k, c]
        d = 1.0 / L[i, i]
        for c in range(cols):
            X[i, c] = X[i, c] * d
    for i in range(n - 1, -1, -1):
        for k in range(i + 1, n):
            lki = L[k, i]
            for c in range(cols):
                X[i, c] -= lki * X[k, c]
        d = 1.0 / L[i, i]
        for c in range(cols):
            X[i, c] = X[i, c] * d


@jit_bare
def wheel_dot(W: FloatArray, r: int, y: int, x: FloatArray) -> float:
    """``W[r] . x`` for the wheel map ``W`` (m, N) of ``kw`` wheels a robot, summed as a loop over the columns.

    Row ``r`` is 0 outside the object's columns 0-2 and its robot's yaw ``y`` (``3 + r // kw``)
    (:func:`~passivebot._fast.plant_kernels.step_matrices_into` writes only those), so the
    other terms are exact zeros: skipping them leaves the loop's sum ``0.0 + t_0 + t_1 + ...``
    unchanged bit for bit (a finite ``x``), in O(1) instead of O(N).
    """
    return (((0.0 + W[r, 0] * x[0]) + W[r, 1] * x[1]) + W[r, 2] * x[2]) + W[r, y] * x[y]


@jit_inline
def _solve_partition(Hr: FloatArray, f: FloatArray, b: FloatArray, m: int, side: Any, x: FloatArray,
                     K: FloatArray, L: FloatArray, rhs: FloatArray, free: Any) -> bool:
    """Stationary point of ``½ x^T Hr x + f^T x`` with ``x_i = side_i b_i`` where ``side_i != 0``.

    ``x_F`` from one Cholesky factorisation of ``Hr_FF``; False if that block is not numerically
    positive definite (``x`` is then garbage). ``K``, ``L`` (>= m, >= m), ``rhs``, ``free`` (>= m,)
    are scratch.
    """
    nf = 0
    for i in range(m):
        if side[i] == 0:
            free[nf] = i
            nf += 1
        else:
            x[i] = side[i] * b[i]
    for a in range(nf):
        i = free[a]
        acc = f[i]
        for j in range(m):
            if side[j] != 0:
                acc += Hr[i, j] * x[j]
        rhs[a] = -acc
        for c in range(a + 1):
            K[a, c] = Hr[i, free[c]]
    if not cholesky(K, L, nf):
        return False
    cholesky_solve(L, nf, rhs)
    for a in range(nf):
        x[free[a]] = rhs[a]
    return True


@jit_bare
def _scaling(Hr: FloatArray, L: FloatArray, m: int, s: FloatArray, col: FloatArray) -> bool:
    """daqp's constraint scaling ``s_j = (Hr^-1)_jj^-1/2``; False if ``Hr`` is not positive definite.

    ``(Hr^-1)_jj = ||L^-1 e_j||²`` (column j of ``L^-1`` by forward substitution from row j).
    """
    if not cholesky(Hr, L, m):
        return False
    for j in range(m):
        acc = 0.0
        for i in range(j, m):
            t = 1.0 if i == j else 0.0
            for k in range(j, i):
                t -= L[i, k] * col[k]
            col[i] = t / L[i, i]
            acc += col[i] * col[i]
        s[j] = 1.0 / math.sqrt(acc)
    return True


@jit_bare
def box_qp(
    H: FloatArray,
    f: FloatArray,
    b: FloatArray,
    m: int,
    weight: float,
    x: FloatArray,
    side: Any,
    work: FloatArray,
    iwork: Any,
    warm: bool,
) -> tuple[int, int]:
    """The exact solution of ``min ½ x^T Hr x + f^T x, -b <= x <= b``, ``Hr = H + weight max diag(H) I``.

    brake_qp's problem (D) on the leading ``m`` entries (``H`` (m, m) symmetric, ``b > 0``), with
    its tolerances: primal ``PRIMAL_TOL max b``, dual ``DUAL_TOL`` (daqp's, on its normalised
    multipliers). With ``warm``, ``side`` on entry is a guessed partition: it is solved (one
    Cholesky factorisation of the free block) and kept iff it satisfies the KKT conditions with
    those tolerances; else it is repaired (up to :data:`REPAIRS` partitions, each kept by the
    same test); otherwise, and without ``warm``, daqp's dual active-set path from scratch
    (module docstring).

    Parameters
    ----------
    H : ndarray, shape (>= m, >= m)
    f, b : ndarray, shape (>= m,)
    m : int
    weight : float
        Relative regularisation (brake_qp's ``REGULARISATION``).
    x : ndarray, shape (>= m,)
        Output: the solution.
    side : ndarray of int64, shape (>= m,)
        In (with ``warm``): the guess. Out: the partition, 0 free (a stuck wheel), +1 at the
        upper bound, -1 at the lower.
    work : ndarray, float, length >= 3 m² + 6 m
    iwork : ndarray of int64, length >= 2 m
    warm : bool

    Returns
    -------
    status : int
        :data:`OK`, or :data:`FALLBACK` where daqp would leave this path (its outputs are then
        meaningless).
    iterations : int
        0 if the guess was kept, 1 to :data:`REPAIRS` if a repair of it was (the number of
        repairs); else daqp's iteration count for the same path (its ``info["iterations"]``).
    """
    if FIXED_M != 0:  # box_qp_6: the size is a compile-time constant
        m = FIXED_M
    Hr = view2d(work, 0, m, m)
    L = view2d(work, m * m, m, m)
    K = view2d(work, 2 * m * m, m, m)
    o = 3 * m * m
    s = work[o : o + m]
    lam = work[o + m : o + 2 * m]
    lam_star = work[o + 2 * m : o + 3 * m]
    rhs = work[o + 3 * m : o + 4 * m]
    WS = iwork[:m]
    free = iwork[m : 2 * m]
    # Hr exactly as brake_qp forms it: weight * max diag added to the diagonal.
    dmax = H[0, 0]
    bmax = b[0]
    for i in range(1, m):
        if H[i, i] > dmax:
            dmax = H[i, i]
        if b[i] > bmax:
            bmax = b[i]
    tol = PRIMAL_TOL * bmax
    delta = weight * dmax
    diagonal = True
    for i in range(m):
        for j in range(m):
            Hr[i, j] = H[i, j]
        Hr[i, i] += delta
    for i in range(m):
        for j in range(i + 1, m):
            if Hr[i, j] > DIAGONAL_TOL or Hr[i, j] < -DIAGONAL_TOL:
                diagonal = False
    if diagonal:  # daqp then uses the diagonal only
        for i in range(m):
            for j in range(m):
                if i != j:
                    Hr[i, j] = 0.0
    # The guess, then up to REPAIRS partitions each moving every violator of the last to the
    # side its violation points to (a primal-dual active-set step). Each is kept only by the
    # KKT test with the exact path's tolerances: free entries inside the box up to tol, active
    # ones with multipliers of the right sign up to DUAL_TOL (in daqp's normalised units,
    # -side_i g_i / s_i >= -DUAL_TOL; s is only needed for a wrong-signed one).
    scaled = False
    attempt = 0
    while warm and attempt <= REPAIRS:
        if not _solve_partition(Hr, f, b, m, side, x, K, L, rhs, free):
            break
        kkt = True
        for i in range(m):
            if side[i] == 0:
                if b[i] - x[i] < -tol:
                    kkt = False
                    side[i] = 1
                elif x[i] + b[i] < -tol:
                    kkt = False
                    side[i] = -1
                continue
            g = f[i]
            for j in range(m):
                g += Hr[i, j] * x[j]
            mult = -side[i] * g
            if mult >= 0.0:
                continue
            if not scaled:
                if not _scaling(Hr, L, m, s, rhs):
                    return FALLBACK, attempt
                scaled = True
            if mult < -DUAL_TOL * s[i]:
                kkt = False
                side[i] = 0
        if kkt:
            return OK, attempt
        attempt += 1
    if not _scaling(Hr, L, m, s, rhs):
        return FALLBACK, 0
    for i in range(m):
        side[i] = 0
    n_active = 0
    best = -math.inf
    cycles = 0
    for it in range(1, ITER_LIMIT):
        # Constrained stationary point of the working set: x_W at its bounds, x_F from Hr_FF.
        if not _solve_partition(Hr, f, b, m, side, x, K, L, rhs, free):
            return FALLBACK, it
        # Multipliers in daqp's (normalised) units: lambda_i = -g_i / s_i, >= 0 at an upper
        # bound, <= 0 at a lower one.
        for p in range(n_active):
            i = WS[p]
            g = f[i]
            for j in range(m):
                g += Hr[i, j] * x[j]
            lam_star[p] = -g / s[i]
        # Blocking bound: daqp's ratio test on the wrong-signed multipliers.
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
        # Dual feasible: the objective (daqp's fval less a constant) for its progress guard.
        fval = 0.0
        for i in range(m):
            acc = 0.0
            for j in range(m):
                acc += Hr[i, j] * x[j]
            fval += x[i] * (acc + 2.0 * f[i])
        # The most violated bound (normalised), among those violated by more than tol.
        add = -1
        upper = False
        min_val = 0.0
        for j in range(m):
            if side[j] != 0:
                continue
            slack = b[j] - x[j]
            cand = s[j] * slack
            if cand < min_val and slack < -tol:
                add, upper, min_val = j, True, cand
            else:
                slack = x[j] + b[j]
                cand = s[j] * slack
                if cand < min_val and slack < -tol:
                    add, upper, min_val = j, False, cand
        if add < 0:
            return OK, it  # optimal: no bound violated by more than tol
        for p in range(n_active):
            lam[p] = lam_star[p]
        WS[n_active] = add
        lam[n_active] = 1.0 if upper else -1.0
        side[add] = 1 if upper else -1
        n_active += 1
        # Progress relative to the objective (held at rest, it is ~1e-12: an absolute 1e-14 is
        # no test), and up to CYCLE_TOL + m adds without it: a degenerate add gains nothing, and
        # with many wheels held, dozens of them come in a row before the partition is found
        # (measured: 16 robots, all 48 wheels held, 17 iterations to daqp's own partition). The
        # answer does not depend on the path (it is kept only if it passes the KKT test), so
        # this guard only bounds the work of a real cycle.
        if best > -math.inf and fval - best <= PROGRESS_TOL * abs(best):
            cycles += 1
            if cycles > CYCLE_TOL + m:
                return FALLBACK, it  # daqp would reorder and refactorise here
        else:
            best = fval
            cycles = 0
    return FALLBACK, ITER_LIMIT


#: :func:`box_qp` compiled for six wheels (:data:`FIXED_M`).
box_qp_6 = specialise(box_qp, "box_qp_6", FIXED_M=BOX_QP_6_SIZE)


@jit_inline
def pivoted_cholesky(C: FloatArray, r: int, tol: float, piv: Any, dots: FloatArray) -> int:
    """LAPACK ``dpstf2`` (lower): ``P^T C P = L L^T`` with complete pivoting; returns the rank.

    Overwrites the lower triangle of ``C[:r, :r]`` with ``L`` (its leading ``rank`` columns are
    valid) and ``piv[:r]`` with the 0-based permutation. The pivot is the largest remaining
    diagonal (the first of equals); the factorisation stops, before step ``j >= 1``, when that
    pivot is ``<= tol`` (or NaN), and the rank is then ``j``. Step 0 only checks that the largest
    diagonal is positive (else rank 0), as ``dpstf2`` does. ``dots`` holds ``2 r`` floats.
    """
    for i in range(r):
        piv[i] = i
    pvt = 0
    ajj = C[0, 0]
    for i in range(1, r):
        if C[i, i] > ajj:
            pvt = i
            ajj = C[i, i]
    if not ajj > 0.0:
        return 0
    for i in range(r):
        dots[i] = 0.0
    for j in range(r):
        # Running sums of squares and the remaining diagonal (the candidate pivots).
        for i in range(j, r):
            if j > 0:
                dots[i] += C[i, j - 1] * C[i, j - 1]
            dots[r + i] = C[i, i] - dots[i]
        if j > 0:
            pvt = j
            ajj = dots[r + j]
            for i in range(j + 1, r):
                if dots[r + i] > ajj:
                    pvt = i
                    ajj = dots[r + i]
            if ajj <= tol or ajj != ajj:
                C[j, j] = ajj
                return j
        if j != pvt:
            C[pvt, pvt] = C[j, j]
            for k in range(j):
                C[j, k], C[pvt, k] = C[pvt, k], C[j, k]
            for i in range(pvt + 1, r):
                C[i, j], C[i, pvt] = C[i, pvt], C[i, j]
            for i in range(j + 1, pvt):
                C[i, j], C[pvt, i] = C[pvt, i], C[i, j]
            dots[j], dots[pvt] = dots[pvt], dots[j]
            piv[j], piv[pvt] = piv[pvt], piv[j]
        ajj = math.sqrt(ajj)
        C[j, j] = ajj
        inv = 1.0 / ajj
        for i in range(j + 1, r):
            acc = C[i, j]
            for k in range(j):
                acc -= C[i, k] * C[j, k]
            C[i, j] = acc * inv
    return r


@jit_inline
def project_stuck(
    H: FloatArray,
    W: FloatArray,
    X: FloatArray,
    on: Any,
    rows: Any,
    r: int,
    v: FloatArray,
    work: FloatArray,
    iwork: Any,
) -> None:
    """brake_qp's ``_project_stuck``: ``v`` (N,) becomes its ``A``-orthogonal projection on ``{W_S u = 0}``.

    The stuck wheels are ``S = on[rows[:r]]``: ``rows`` index ``H`` (the QP's Hessian
    ``W_a A^-1 W_a^T`` over the applied brakes, symmetrised, unregularised), ``on`` maps them
    to the rows of ``W`` (m, N) and the columns of ``X = A^-1 W^T`` (N, m). As the reference:
    pivoted Cholesky of ``H_SS`` (:func:`pivoted_cholesky`, rank cut ``1e-12 max diag(H_SS)``);
    rank 0 leaves ``v``; full rank ``N`` gives 0; otherwise ``v - X_P y`` with ``L L^T y = W_P v``
    on the pivoted independent rows ``P``; then components ``<= 1e-14 max |v|`` are set to 0.
    ``work`` holds ``r² + 3 r + N`` floats, ``iwork`` ``2 r`` integers.
    """
    N = v.shape[0]
    C = view2d(work, 0, r, r)
    dots = work[r * r : r * r + 2 * r]
    y = work[r * r + 2 * r : r * r + 3 * r]
    out = work[r * r + 3 * r : r * r + 3 * r + N]
    dmax = H[rows[0], rows[0]]
    for a in range(r):
        for c in range(r):
            C[a, c] = H[rows[a], rows[c]]
        if C[a, a] > dmax:
            dmax = C[a, a]
    rank = pivoted_cholesky(C, r, RANK_CUT * dmax, iwork, dots)
    if rank == 0:
        return
    if rank == N:
        for i in range(N):
            v[i] = 0.0
        return
    # The pivoted independent rows as rows of W and columns of X, gathered once: the solve's
    # two loops then load one index each instead of three (on[rows[piv[a]]]) per product.
    sel = iwork[r : r + rank]
    for a in range(rank):
        sel[a] = on[rows[iwork[a]]]
    for a in range(rank):
        i = sel[a]
        acc = 0.0
        for j in range(N):
            acc += W[i, j] * v[j]
        y[a] = acc
    cholesky_solve(C, rank, y)
    vmax = 0.0
    for j in range(N):
        acc = 0.0
        for a in range(rank):
            acc += X[j, sel[a]] * y[a]
        out[j] = v[j] - acc
        if abs(v[j]) > vmax:
            vmax = abs(v[j])
    # What is left of a locked direction is cancellation noise: exactly 0, as the reference.
    cut = NOISE * vmax
    for j in range(N):
        v[j] = 0.0 if abs(out[j]) <= cut else out[j]


@jit_inline
def velocity_step_counted(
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
    cos_theta: float = math.nan,
    sin_theta: float = math.nan,
    quadratic: bool = True,
    n: int = 0,
    kw: int = 0,
) -> tuple[int, int]:
    """:func:`velocity_step_kernel`, also returning :func:`box_qp`'s iteration count (0: the guess was kept).

    The closed loop passes ``cos q[2]``, ``sin q[2]`` (which it computes for the pusher; NaN,
    the default: computed here) and ``quadratic=False``: it does not use the two quadratic
    energies (``out_energies[:2]`` are then 0, :func:`~passivebot._fast.plant_kernels.step_energies`).
    ``n``, ``kw``: the robot and wheel counts, 0 (the default) to read them from
    ``attachments`` and ``wheel_jacobians``; a loop compiled for fixed counts passes constants,
    and this function, inlined, is then compiled for them
    (:data:`passivebot._fast.loop_kernels.FIXED_N`).
    """
    if n == 0:
        n, kw = attachments.shape[0], wheel_jacobians.shape[1]
    N = n + 3
    m = n * kw
    # Float workspace, in order: M, A, LA, W, X (N, m + 1), step_matrices scratch, rhs, Qh, then
    # the QP: H, f, bounds, x, and box_qp's / project_stuck's scratch.
    o = 0
    M = view2d(work, o, N, N)
    o += N * N
    A = view2d(work, o, N, N)
    o += N * N
    LA = view2d(work, o, N, N)
    o += N * N
    W = view2d(work, o, m, N)
    o += m * N
    X = view2d(work, o, N, m + 1)  # A^-1 W^T, then v_f in column m (solved with it)
    o += N * (m + 1)
    sm = work[o : o + N + 9 * n + 24]
    o += N + 9 * n + 24
    rhs = work[o : o + N]
    o += N
    Qh = work[o : o + N]
    o += N
    H = view2d(work, o, m, m)
    o += m * m
    f = work[o : o + m]
    o += m
    bnd = work[o : o + m]
    o += m
    x = work[o : o + m]
    o += m
    scratch = work[o:]
    on = iwork[:m]
    side = iwork[m : 2 * m]
    rows = iwork[2 * m : 3 * m]
    yaw = iwork[3 * m : 4 * m]  # each wheel's robot's yaw column, 3 + r // kw (no division in the loops)
    iscratch = iwork[4 * m :]
    for k in range(n):
        for w in range(kw):
            yaw[k * kw + w] = 3 + k

    ct = math.cos(q[2]) if math.isnan(cos_theta) else cos_theta
    st = math.sin(q[2]) if math.isnan(sin_theta) else sin_theta
    step_matrices_into(q, v, attachments, body_inertia, wheel_jacobians, object_mass, object_inertia, handles,
                       forces, rolling, joint_damping, dt, damped, M, A, W, Qh, rhs, sm, ct, st, n, kw)
    # v_f and X = A^-1 W^T from one Cholesky factor of A (the reference's dposv).
    if not cholesky(A, LA, N):
        _forget(guess)
        return NOT_POSITIVE_DEFINITE, 0
    for r in range(m):
        for i in range(N):
            X[i, r] = W[r, i]
    for i in range(N):
        X[i, m] = rhs[i]
    cholesky_solve_columns(LA, N, X, m + 1)
    for i in range(N):
        out_vfree[i] = X[i, m]
    # Released brakes (b_i = 0) carry no impulse: leave them out of the QP.
    ma = 0
    for r in range(m):
        out_stick[r] = False
        out_impulses[r] = 0.0
        b = dt * levels[r]
        if b > 0.0:
            on[ma] = r
            bnd[ma] = b
            ma += 1
    for i in range(N):
        out_v[i] = out_vfree[i]
    iterations = 0
    if ma > 0:
        # H = Wa Xa, f = Wa v_f (over the applied brakes only). H[a, c] is wheel_dot of W's row
        # on[a] with X's column on[c], written out (as a call it cost half as much again), for
        # c >= a and mirrored: H is symmetric, and its two triangles differ by rounding only
        # (the reference averages them: 0.5 (H + H^T); one triangle is as accurate and does
        # 21 of the 36 products at n = 2, with no second pass).
        if ma == m:
            # Every brake applied (64 % of the paper run's steps): on[a] is a itself, so the
            # same sums index W and X directly, robot by robot for the yaw column; a loop
            # compiled for fixed counts then unrolls them with constant offsets (the loads of
            # on[] and their negative-index checks were a tenth of the loop's own time).
            for k in range(n):
                ya = 3 + k
                for w in range(kw):
                    a = k * kw + w
                    for c in range(a, m):
                        h = (((0.0 + W[a, 0] * X[0, c]) + W[a, 1] * X[1, c]) + W[a, 2] * X[2, c]
                             + W[a, ya] * X[ya, c])
                        H[a, c] = h
                        H[c, a] = h
                    f[a] = wheel_dot(W, a, ya, out_vfree)
        else:
            for a in range(ma):
                ra = on[a]
                ya = yaw[ra]
                for c in range(a, ma):
                    rc = on[c]
                    h = (((0.0 + W[ra, 0] * X[0, rc]) + W[ra, 1] * X[1, rc]) + W[ra, 2] * X[2, rc]
                         + W[ra, ya] * X[ya, rc])
                    H[a, c] = h
                    H[c, a] = h
                f[a] = wheel_dot(W, ra, ya, out_vfree)
        # The guess, over the applied brakes (a wheel released since is simply left out).
        warm = True
        for r in range(m):
            if guess[r] < -1 or guess[r] > 1:
                warm = False
        if warm:
            for a in range(ma):
                side[a] = guess[on[a]]
        if ma == BOX_QP_6_SIZE:  # the same QP, compiled for its size (FIXED_M)
            status, iterations = box_qp_6(H, f, bnd, ma, REGULARISATION, x, side, scratch, iscratch, warm)
        else:
            status, iterations = box_qp(H, f, bnd, ma, REGULARISATION, x, side, scratch, iscratch, warm)
        if status != OK:
            _forget(guess)
            return FALLBACK, iterations
        # Slipping wheels carry exactly -b sgn(phi_dot): the side of their bound.
        nstuck = 0
        for i in range(N):
            acc = 0.0
            for a in range(ma):
                if side[a] != 0:
                    acc += X[i, a if ma == m else on[a]] * (side[a] * bnd[a])  # on[a] = a: as above
            out_v[i] = out_vfree[i] + acc
        for a in range(ma):
            r = on[a]
            if side[a] == 0:
                out_impulses[r] = min(max(x[a], -bnd[a]), bnd[a])
                out_stick[r] = True
                rows[nstuck] = a
                nstuck += 1
            else:
                out_impulses[r] = side[a] * bnd[a]
        if nstuck > 0:
            project_stuck(H, W, X, on, rows, nstuck, out_v, scratch, iscratch)
    for r in range(m):
        guess[r] = 0  # a released brake: no impulse, as a stuck wheel's that needs none
    for a in range(ma):
        guess[on[a]] = side[a]
    for r in range(m):
        out_ws[r] = wheel_dot(W, r, yaw[r], out_v)
    e = step_energies(A, out_vfree, out_v, Qh, out_impulses, out_ws, rolling, joint, dt, damped, quadratic, n, kw)
    for i in range(6):
        out_energies[i] = e[i]
    return OK, iterations


@jit_bare
def _forget(guess: Any) -> None:
    for r in range(guess.shape[0]):
        guess[r] = NO_GUESS


def _signature(t: Any) -> Any:
    f1 = t.Array(t.float64, 1, "A", readonly=True)
    f2 = t.Array(t.float64, 2, "A", readonly=True)
    f3 = t.Array(t.float64, 3, "A", readonly=True)
    o1 = t.Array(t.float64, 1, "C")
    b1 = t.Array(t.boolean, 1, "C")
    i1 = t.Array(t.int64, 1, "C")
    # q, v, levels, forces, dt, attachments, body_inertia, wheel_jacobians, object_mass,
    # object_inertia, handles, rolling, joint_damping, joint, damped, out_v, out_vfree,
    # out_impulses, out_ws, out_stick, out_energies, work, iwork, guess
    return t.int64(f1, f1, f1, f2, t.float64, f2, f3, f3, t.float64, t.float64, f2, f1, f2, f1, t.boolean,
                   o1, o1, o1, o1, b1, o1, o1, i1, i1)


@jit_typed(_signature, nrt=False)
def velocity_step_kernel(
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
) -> int:
    """One velocity step (:func:`passivebot.plant.stepper.velocity_step`) in one compiled call.

    Signature (float64 arrays of any layout for the inputs, C-contiguous writable outputs)::

        velocity_step_kernel(q (N,), v (N,), levels (m,), forces (H, 2), dt,
                             attachments (n, 2), body_inertia (n, 3, 3), wheel_jacobians (n, k, 3),
                             object_mass, object_inertia, handles (H, 2), rolling (m,),
                             joint_damping (N, N), joint (n,), damped: bool,
                             out_v (N,), out_vfree (N,), out_impulses (m,), out_ws (m,),
                             out_stick (m,) bool, out_energies (6,),
                             work (>= work_sizes(n, k)[0],) float64,
                             iwork (>= work_sizes(n, k)[1],) int64,
                             guess (m,) int64) -> int status

    with ``N = n + 3``, ``m = n k``, ``levels`` the brake levels ``c`` (N m, flattened
    row-major from (n, k)), the model constants those of :class:`~passivebot.plant.model.PlantModel`
    (``s``, ``body_inertia``, ``wheel_jacobians``, ``object_mass``, ``object_inertia``,
    ``handles``, ``rolling``, ``joint_damping``, ``joint``, ``has_damping``).

    Status :data:`OK`: ``out_v`` = ``v+``, ``out_vfree`` = ``v_f``, ``out_impulses`` = ``lambda``
    (N m s), ``out_ws`` = ``W(q) v+``, ``out_stick`` = sticking wheels, ``out_energies`` =
    ``(½ ||v_f||²_A, ½ ||v+||²_A, human work, brake, rolling, joint dissipation)`` (J), all as
    :class:`~passivebot.plant.stepper.StepOutput`. :data:`FALLBACK`: the brake QP left daqp's
    usual path (module docstring); solve this step by the reference. :data:`NOT_POSITIVE_DEFINITE`:
    ``A`` failed its Cholesky factorisation. On a non-OK status the outputs are unspecified.
    ``work`` and ``iwork`` are scratch (nothing is kept between calls).

    ``guess`` is the warm start, kept by the caller from one step to the next: on entry the
    previous step's partition per wheel (-1 at the lower impulse bound, 0 stuck, +1 at the upper
    bound) or :data:`NO_GUESS` anywhere in it for none (a cold start: fill it with ``NO_GUESS``
    before the first step); on return with :data:`OK` this step's partition (0 for released
    brakes), otherwise ``NO_GUESS`` everywhere. The guess only saves work: it is kept iff it is
    this step's KKT partition (:func:`box_qp`), so the result is that of a cold start except
    where the QP is degenerate (a stuck wheel exactly at its bound, within the primal
    tolerance), and there ``v+`` differs by the tolerance's order (module docstring).
    """
    status, _ = velocity_step_counted(
        q, v, levels, forces, dt, attachments, body_inertia, wheel_jacobians, object_mass, object_inertia, handles,
        rolling, joint_damping, joint, damped, out_v, out_vfree, out_impulses, out_ws, out_stick, out_energies, work,
        iwork, guess,
    )
    return status
