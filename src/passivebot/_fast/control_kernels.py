"""One robot's whole control step in one pass (see :mod:`passivebot.control.fast_step`).

:func:`control_step` mirrors, line for line, the reference Python of one
:meth:`~passivebot.control.controllers.RobotController.step` of the ``distributed`` and
``capacity`` controllers on a path of lines and arcs:

* the estimate (:func:`passivebot.control.estimation.estimate_object` and the joint rate of
  :class:`~passivebot.control.estimation.ObjectEstimator`);
* the reference (:meth:`passivebot.control.plan.Plan.reference`; the hinted nearest point
  :meth:`passivebot.path.Path._nearest_near1` with the closed forms of ``Line`` and ``Arc`` and
  ``CompositePath``'s piece search, then the point, tangent, heading and curvature);
* every robot's virtual force (eq. 16), the compensation (eqs. 17–29: the paper's for
  ``distributed``, :func:`passivebot.control.ours.signed_compensation` for ``capacity``), the
  final force (eq. 30), the speed limit;
* for ``capacity`` :func:`passivebot.control.ours.moment_weighted_projection` on the robot's own
  polygon, then the allocation (eq. 10) by :func:`passivebot._fast.alloc_kernels.project_one`.

It is the same mathematics in the same floating-point order as the reference (no fastmath;
the sums over robots follow numpy's pairwise summation, :func:`pairwise_sum`), so it agrees
with the reference bit for bit except where the reference multiplies small matrices
(``@``: BLAS may fuse a multiply and an add): measured within 1e-13 relative; ``tests/test_fast_control.py``
checks both. Constants that depend on the plan only (lever angles, moment arms, norms) are
computed once by the reference's own numpy code (:mod:`passivebot.control.fast_step`) and
packed into ``consts``.

Layouts (float64, 1-D): ``consts`` (:data:`C_*` header, then per-robot blocks at
:data:`C_ROBOTS`), ``path`` (:data:`P_*` header, offsets, shifts, 7 floats a piece), ``grid``
(the path's search grid), ``table`` (the robot's allocation table,
:mod:`passivebot._fast.alloc_kernels`), ``scratch`` (the estimate and reference,
:data:`E_*`, then 4 (n, 2) blocks and 2 n terms), ``res`` (commands (3), virtual force (2),
brake force (2), assist (2), world frame).
"""

from __future__ import annotations

import math
from typing import Any

from passivebot._fast import jit_bare, jit_inline, jit_typed
from passivebot._fast.alloc_kernels import FACE_SIZE, FACES, project_one

__all__ = ["control_step", "pairwise_sum"]

TWO_PI = 2.0 * math.pi

# consts header
C_N, C_INDEX, C_MODE, C_VEPS = 0, 1, 2, 3
C_KP, C_KD, C_PINV = 4, 8, 12  # (2, 2), (2, 2), (3, 3) row-major
C_LIMIT, C_LIMIT_SPEED, C_LIMIT_NEGC = 21, 22, 23
C_PRIORITY, C_HEADING_OFFSET, C_HAS_OFFSET, C_WINDOW = 24, 25, 26, 27
C_ARM = 28  # moment arm p_k of this robot (2)
C_ROBOTS = 32  # then attachments (2n), |r_re| (n), cos|theta_re| (n), sin|theta_re| (n), p/|p| (2n)

# path header
P_LENGTH, P_CLOSED, P_TURNING, P_NSEG, P_COMPOSITE, P_OFFSETS = 0, 1, 2, 3, 4, 5
SEG_SIZE = 7  # kind (0 line, 1 arc), then line: ax ay tx ty heading length / arc: cx cy r sign a0 length

# scratch header: estimate, reference
E_POS, E_HEADING, E_VEL, E_RATE, E_YAW, E_NU = 0, 2, 3, 5, 6, 7
E_S, E_POINT, E_REF_HEADING, E_SDOT, E_REF_RATE = 10, 11, 13, 14, 15
E_ROBOTS = 16

#: Return codes besides 0 (infeasible) and 1 (feasible).
NONFINITE_FORCE, FALLBACK, UNUSABLE = 2, 3, 4


def scratch_size(n: int) -> int:
    """Length of the scratch buffer for ``n`` robots."""
    return E_ROBOTS + 10 * n


@jit_bare
def pairwise_sum(a: Any, lo: int, n: int) -> float:
    """``np.sum(a[lo:lo + n])`` in numpy's order (pairwise, 8 accumulators) for ``n <= 128``."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@jit_bare
def _pymax(a: float, b: float) -> float:
    """Python's ``max(a, b)``: ``a`` unless ``b > a`` (signed zeros as Python)."""
    return b if b > a else a


@jit_bare
def _pymin(a: float, b: float) -> float:
    """Python's ``min(a, b)``."""
    return b if b < a else a


@jit_bare
def _clamp(x: float, lo: float, hi: float) -> float:
    """Python's ``min(max(x, lo), hi)``."""
    return _pymin(_pymax(x, lo), hi)


# The path search's pieces below (bisection, a piece's nearest point, a cell, the choice among
# minima) are inlined into their callers: each call passed the path table as about seven
# values, and the hinted search makes a few dozen of them a control step (0.982 of the paper run).
@jit_inline
def _bisect_right(a: Any, x: float, lo: int, hi: int) -> int:
    while lo < hi:
        mid = (lo + hi) // 2
        if x < a[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@jit_inline
def _bisect_left(a: Any, x: float, lo: int, hi: int) -> int:
    while lo < hi:
        mid = (lo + hi) // 2
        if a[mid] < x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@jit_inline
def _mod_two_pi(x: float) -> float:
    """Python's ``x % TWO_PI`` bit for bit, without numba's call to its ``divmod`` helper.

    That helper (``numba_fmod``, which also forms the quotient) was 1.6 % of the paper run. For
    ``|x| < 2 pi`` C's ``fmod`` is ``x`` itself (it is exact), so Python's remainder is ``x`` when
    positive and ``x + 2 pi`` (its sign fix-up) when negative; zeros (+0.0 as Python gives) and
    everything else, NaN included, go to ``%``.
    """
    if 0.0 < x < TWO_PI:
        return x
    if -TWO_PI < x < 0.0:
        return x + TWO_PI
    return x % TWO_PI


@jit_inline
def _arc_d2(P: Any, b: int, px: float, py: float, s: float) -> float:
    phi = P[b + 5] + P[b + 4] * s / P[b + 3]
    dx, dy = px - (P[b + 1] + P[b + 3] * math.cos(phi)), py - (P[b + 2] + P[b + 3] * math.sin(phi))
    return dx * dx + dy * dy


@jit_inline
def _seg_nearest(P: Any, b: int, px: float, py: float, lo: float, hi: float) -> tuple[float, float]:
    """``Line._nearest_on_scalar`` / ``Arc._nearest_on_scalar`` of the piece at ``P[b]``."""
    if P[b] == 0.0:
        ax, ay, tx, ty = P[b + 1], P[b + 2], P[b + 3], P[b + 4]
        s = _clamp((px - ax) * tx + (py - ay) * ty, lo, hi)
        dx, dy = px - (ax + s * tx), py - (ay + s * ty)
        return s, dx * dx + dy * dy
    r, sign, a0 = P[b + 3], P[b + 4], P[b + 5]
    s_star = r * _mod_two_pi(sign * (math.atan2(py - P[b + 2], px - P[b + 1]) - a0))
    if lo <= s_star <= hi:
        return s_star, _arc_d2(P, b, px, py, s_star)
    d_lo, d_hi = _arc_d2(P, b, px, py, lo), _arc_d2(P, b, px, py, hi)
    return (hi, d_hi) if d_hi < d_lo else (lo, d_lo)


@jit_inline
def _path_nearest_on(P: Any, px: float, py: float, lo: float, hi: float) -> tuple[float, float]:
    """``_nearest_on_scalar`` of the whole path (``CompositePath``'s piece search)."""
    nseg = int(P[P_NSEG])
    segs = P_OFFSETS + 2 * nseg + 1
    if P[P_COMPOSITE] == 0.0:
        return _seg_nearest(P, segs, px, py, lo, hi)
    off = P_OFFSETS
    first = min(max(_bisect_right(P, lo, off, off + nseg + 1) - off - 1, 0), nseg - 1)
    last = min(_bisect_left(P, hi, off, off + nseg + 1) - off, nseg) - 1
    best_s, best_d = _clamp(lo, 0.0, P[P_LENGTH]), math.inf
    for i in range(first, max(first, last) + 1):
        a, b = P[off + i], P[off + i + 1]
        if lo > b or hi < a:
            continue
        s, d2 = _seg_nearest(P, segs + SEG_SIZE * i, px, py, _clamp(lo, a, b) - a, _clamp(hi, a, b) - a)
        if d2 < best_d:
            best_s, best_d = s + a, d2
    return best_s, best_d


@jit_bare
def _seg_nearest_global(P: Any, b: int, px: float, py: float, lo: float, hi: float) -> tuple[float, float]:
    """``Line._nearest_on`` / ``Arc._nearest_on`` (the vectorised hooks) for one point, and the
    squared distance there as ``CompositePath._nearest_on`` sums it."""
    if P[b] == 0.0:
        ax, ay, tx, ty = P[b + 1], P[b + 2], P[b + 3], P[b + 4]
        s = _clamp((px - ax) * tx + (py - ay) * ty, lo, hi)
        dx, dy = ax + s * tx - px, ay + s * ty - py
        return s, dx * dx + dy * dy
    r, sign, a0 = P[b + 3], P[b + 4], P[b + 5]
    s_star = r * _mod_two_pi(sign * (math.atan2(py - P[b + 2], px - P[b + 1]) - a0))
    d_lo, d_hi = _arc_d2(P, b, px, py, lo), _arc_d2(P, b, px, py, hi)
    s = s_star if s_star >= lo and s_star <= hi else (hi if d_hi < d_lo else lo)
    return s, _arc_d2(P, b, px, py, s)


@jit_bare
def _nearest_global(P: Any, px: float, py: float) -> float:
    """``Path.nearest(p)`` without a hint: the nearest point of the whole path (first step)."""
    L = P[P_LENGTH]
    nseg = int(P[P_NSEG])
    segs = P_OFFSETS + 2 * nseg + 1
    if P[P_COMPOSITE] == 0.0:
        s, _ = _seg_nearest_global(P, segs, px, py, 0.0, L)
    else:
        s, best_d = _clamp(0.0, 0.0, L), math.inf
        for i in range(nseg):  # every piece meets [0, L]
            a, b = P[P_OFFSETS + i], P[P_OFFSETS + i + 1]
            s_loc, d = _seg_nearest_global(P, segs + SEG_SIZE * i, px, py, _clamp(0.0, a, b) - a,
                                           _clamp(L, a, b) - a)
            if d < best_d:
                s, best_d = s_loc + a, d
    return 0.0 if P[P_CLOSED] != 0.0 and s >= L else s


@jit_inline
def _cell(P: Any, px: float, py: float, c_lo: float, c_hi: float) -> tuple[float, float]:
    """One cell of :func:`_nearest_near`: its nearest arc length (unwrapped) and squared distance."""
    L = P[P_LENGTH]
    lap = math.floor(0.5 * (c_lo + c_hi) / L) * L if P[P_CLOSED] != 0.0 else 0.0
    s, d = _path_nearest_on(P, px, py, _clamp(c_lo - lap, 0.0, L), _clamp(c_hi - lap, 0.0, L))
    return s + lap, d


@jit_inline
def _consider(is_min: bool, found: bool, best_k: float, best_d: float, best_s: float, s: float, d: float,
              hint: float) -> tuple[bool, float, float, float]:
    """The reference's choice among local minima: nearest to the hint (to 1e-12), then nearer to p."""
    if not is_min:
        return found, best_k, best_d, best_s
    key = _round12(abs(s - hint))
    if not found or key < best_k or (key == best_k and d < best_d):
        return True, key, d, s
    return found, best_k, best_d, best_s


@jit_bare
def _nearest_near(P: Any, grid: Any, px: float, py: float, hint: float, w: float) -> float:
    """``Path._nearest_near1``: the local minimum of the distance nearest to the hint.

    The cells between consecutive nodes are visited in the reference's order without storing
    them: a cell's minimum is judged when the next cell is known (the reference's ``is_min``).
    """
    L = P[P_LENGTH]
    closed = P[P_CLOSED] != 0.0
    if closed:
        w = _pymin(w, 0.5 * L)
        lo, hi = hint - w, hint + w
        k0, k1 = math.floor(lo / L), math.floor(hi / L)
        ng = len(grid) - 1
    else:
        hint = _clamp(hint, 0.0, L)
        lo, hi = _pymax(0.0, hint - w), _pymin(L, hint + w)
        k0, k1, ng = 0, 0, len(grid)
    eps = 1e-12 * _pymax(1.0, L)
    found, best_k, best_d, best_s = False, 0.0, 0.0, 0.0
    any_k, any_d, any_s = 0.0, 0.0, 0.0  # the fallback: the best of all cells
    c_lo = lo
    c = 0
    p_s = p_d = 0.0
    p_lo = p_hi = False
    total = (k1 - k0 + 1) * ng
    # Node idx is grid[j] of lap k, k = k0 + idx // ng, j = idx % ng, kept as counters: an
    # integer division costs tens of cycles, and this loop runs at every control step.
    k, j = k0, -1
    for idx in range(total + 1):
        if idx < total:
            j += 1
            if j == ng:
                k, j = k + 1, 0
            c_hi = grid[j] + k * L if closed else grid[j]
            if not lo < c_hi < hi:
                continue
        else:
            c_hi = hi
        s, d = _cell(P, px, py, c_lo, c_hi)
        at_lo, at_hi = s <= c_lo + eps, s >= c_hi - eps
        if c > 0:  # the previous cell, now that its neighbour is known
            is_min = (not p_lo and not p_hi) or (p_hi and at_lo) or (c == 1 and p_lo)
            found, best_k, best_d, best_s = _consider(is_min, found, best_k, best_d, best_s, p_s, p_d, hint)
        _, any_k, any_d, any_s = _consider(True, c > 0, any_k, any_d, any_s, s, d, hint)
        p_s, p_d, p_lo, p_hi = s, d, at_lo, at_hi
        c_lo = c_hi
        c += 1
    is_min = (not p_lo and not p_hi) or (c == 1 and p_lo) or p_hi  # the last cell
    found, best_k, best_d, best_s = _consider(is_min, found, best_k, best_d, best_s, p_s, p_d, hint)
    return best_s if found else any_s  # no local minimum cannot happen for a continuous distance


@jit_inline
def _round12(x: float) -> float:
    """``np.round(x, 12)`` (Python's ``round(x * 1e12) / 1e12``, both half to even)."""
    y = x * 1e12
    r = float(math.floor(y))
    diff = y - r
    if diff > 0.5 or (diff == 0.5 and r % 2.0 == 1.0):
        r += 1.0
    return r / 1e12


@jit_bare
def _path_at(P: Any, s: float) -> tuple[float, float, float, float, float, float]:
    """``point``, ``tangent``, ``heading`` and ``curvature`` at ``s``: (x, y, t_x, t_y, heading, kappa)."""
    L = P[P_LENGTH]
    nseg = int(P[P_NSEG])
    laps = 0.0
    if P[P_CLOSED] != 0.0:  # Path._wrap1
        laps = float(math.floor(s / L))
        inside = s - laps * L
        if inside >= L:
            laps, inside = laps + 1.0, inside - L
        s = _clamp(inside, 0.0, L)
    else:
        s = _clamp(s, 0.0, L)
    i = 0
    if P[P_COMPOSITE] != 0.0:  # CompositePath._piece1
        i = _bisect_right(P, s, P_OFFSETS + 1, P_OFFSETS + nseg) - P_OFFSETS - 1
    b = P_OFFSETS + 2 * nseg + 1 + SEG_SIZE * i
    if P[P_COMPOSITE] != 0.0:
        s = _clamp(s - P[P_OFFSETS + i], 0.0, P[b + 6])
    if P[b] == 0.0:
        tx, ty = P[b + 3], P[b + 4]
        x, y, h, kappa = P[b + 1] + s * tx, P[b + 2] + s * ty, P[b + 5], 0.0
    else:
        r, sign, a0 = P[b + 3], P[b + 4], P[b + 5]
        phi = a0 + sign * s / r
        x, y = P[b + 1] + r * math.cos(phi), P[b + 2] + r * math.sin(phi)
        tx, ty = sign * -math.sin(phi), sign * math.cos(phi)
        h = a0 + sign * s / r + sign * 0.5 * math.pi
        kappa = sign / r
    if P[P_COMPOSITE] != 0.0:
        h = h + P[P_OFFSETS + nseg + 1 + i]
    if P[P_CLOSED] != 0.0:
        h = h + laps * P[P_TURNING]
    return x, y, tx, ty, h, kappa


@jit_bare
def _rotate(c: float, s: float, x: float, y: float, sign: float) -> tuple[float, float]:
    """``kinematics._rotate`` of one vector by the angle of cosine ``c`` and sine ``s``:
    ``R(theta) v`` (sign > 0) or ``R(theta)^T v``.

    The caller computes ``cos`` and ``sin`` of each of its angles once (a control step rotates
    by the object's heading and by the robot's yaw three or four times each).
    """
    if sign > 0:
        return c * x - s * y, s * x + c * y
    return c * x + s * y, -s * x + c * y


@jit_bare
def _sign(x: float) -> float:
    """``np.sign``: 0.0 for either zero."""
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@jit_bare
def _edge_point(c: Any, v: int, i: int, S: Any) -> tuple[float, float]:
    """Vertex ``i`` of the polygon at ``c[v]``, mapped by ``S`` (``poly @ S.T``) unless S is None."""
    x, y = c[v + 2 * i], c[v + 2 * i + 1]
    if S is None:
        return x, y
    return x * S[0] + y * S[1], x * S[2] + y * S[3]


@jit_bare
def _nearest_on_polygon(c: Any, v: int, m: int, S: Any, tx: float, ty: float) -> tuple[float, float]:
    """``ours._nearest_on_polygon`` of the polygon of ``m`` vertices at ``c[v]`` (mapped by ``S``)."""
    if m == 1:
        return _edge_point(c, v, 0, S)
    if m >= 3:
        inside = True
        for i in range(m):
            ax, ay = _edge_point(c, v, i, S)
            bx, by = _edge_point(c, v, i + 1 if i + 1 < m else 0, S)
            if not (bx - ax) * (ty - ay) - (by - ay) * (tx - ax) >= 0.0:
                inside = False
                break
        if inside:
            return tx, ty
    best_x, best_y = _edge_point(c, v, 0, S)
    best_d = math.inf
    for i in range(m):
        ax, ay = _edge_point(c, v, i, S)
        bx, by = _edge_point(c, v, i + 1 if i + 1 < m else 0, S)
        ex, ey = bx - ax, by - ay
        ee = ex * ex + ey * ey
        t = 0.0 if ee == 0.0 else _clamp(((tx - ax) * ex + (ty - ay) * ey) / ee, 0.0, 1.0)
        qx, qy = ax + t * ex, ay + t * ey
        dx, dy = tx - qx, ty - qy
        dist = dx * dx + dy * dy
        if dist < best_d:
            best_x, best_y, best_d = qx, qy, dist
    return best_x, best_y


@jit_bare
def _weighted_projection(C: Any, c: Any, v: int, m: int, arm_x: float, arm_y: float, tx: float,
                         ty: float) -> tuple[float, float]:
    """``ours._moment_weighted_projection`` for a finite priority ``C[C_PRIORITY]``."""
    priority = C[C_PRIORITY]
    pn = math.hypot(arm_x, arm_y)
    if pn == 0.0 or priority == 0.0:
        return _nearest_on_polygon(c, v, m, None, tx, ty)
    u0, u1 = arm_x / pn, arm_y / pn
    g = math.sqrt(1.0 + priority) - 1.0
    S = (1.0 + g * (u0 * u0), 0.0 + g * (u0 * u1), 0.0 + g * (u1 * u0), 1.0 + g * (u1 * u1))
    h = 1.0 / (1.0 + g) - 1.0
    Si = (1.0 + h * (u0 * u0), 0.0 + h * (u0 * u1), 0.0 + h * (u1 * u0), 1.0 + h * (u1 * u1))
    qx, qy = _nearest_on_polygon(c, v, m, S, S[0] * tx + S[1] * ty, S[2] * tx + S[3] * ty)
    return Si[0] * qx + Si[1] * qy, Si[2] * qx + Si[3] * qy


def _signature(t: Any) -> Any:
    ro = t.Array(t.float64, 1, "C", readonly=True)
    any_ro = t.Array(t.float64, 1, "A", readonly=True)
    rw = t.Array(t.float64, 1, "C")
    # consts, path, grid, table, odometry, wheel speeds, joint, t, last_t, last_joint, has_last,
    # hint, scratch, res
    return t.int64(ro, ro, ro, ro, any_ro, any_ro, t.float64, t.float64, t.float64, t.float64, t.boolean,
                   t.float64, rw, rw)


@jit_typed(_signature, nrt=False)
def control_step(C: Any, P: Any, grid: Any, table: Any, od: Any, w: Any, joint: float, t: float, last_t: float,
                 last_joint: float, has_last: bool, hint: float, E: Any, res: Any) -> int:
    """One control step of robot ``C[C_INDEX]`` (module docstring); returns a code.

    0 or 1: ``res`` holds the output (1: the virtual force is feasible) and ``E`` the estimate
    and reference. :data:`UNUSABLE`: a non-finite reading (safe output);
    :data:`NONFINITE_FORCE`: the force is not finite (safe output); :data:`FALLBACK`: the
    reference code must run this step (a non-finite estimate, which the path search leaves to
    its general code).
    """
    if len(od) != 3 or len(w) != 3:
        return FALLBACK
    if not (math.isfinite(joint) and math.isfinite(t) and math.isfinite(od[0]) and math.isfinite(od[1])
            and math.isfinite(od[2]) and math.isfinite(w[0]) and math.isfinite(w[1]) and math.isfinite(w[2])):
        return UNUSABLE
    n, k = int(C[C_N]), int(C[C_INDEX])
    att = C_ROBOTS
    rnorm, cth, sth, unit = att + 2 * n, att + 3 * n, att + 4 * n, att + 5 * n
    q_est, v_est, q_ref, v_ref = E_ROBOTS, E_ROBOTS + 2 * n, E_ROBOTS + 4 * n, E_ROBOTS + 6 * n
    terms, arms = E_ROBOTS + 8 * n, E_ROBOTS + 9 * n
    # ObjectEstimator.update: the joint rate by a backward difference.
    joint_rate = 0.0
    if has_last and t > last_t:
        joint_rate = ((joint - last_joint + math.pi) % (2.0 * math.pi) - math.pi) / (t - last_t)
    # estimate_object
    x, y, psi = od[0], od[1], od[2]
    theta = psi - joint
    sx, sy = C[att + 2 * k], C[att + 2 * k + 1]
    ce, se = math.cos(theta), math.sin(theta)  # each angle's cos and sin once (_rotate)
    cp, sp = math.cos(psi), math.sin(psi)
    ce2, se2 = math.cos(theta + 0.5 * math.pi), math.sin(theta + 0.5 * math.pi)
    rx, ry = _rotate(ce, se, sx, sy, 1.0)
    pox, poy = x - rx, y - ry
    nu0 = w[0] * C[C_PINV] + w[1] * C[C_PINV + 1] + w[2] * C[C_PINV + 2]
    nu1 = w[0] * C[C_PINV + 3] + w[1] * C[C_PINV + 4] + w[2] * C[C_PINV + 5]
    nu2 = w[0] * C[C_PINV + 6] + w[1] * C[C_PINV + 7] + w[2] * C[C_PINV + 8]
    vkx, vky = _rotate(cp, sp, nu0, nu1, 1.0)
    rate = nu2 - joint_rate
    ux, uy = _rotate(ce2, se2, sx, sy, 1.0)
    vox, voy = vkx - rate * ux, vky - rate * uy
    if not (math.isfinite(pox) and math.isfinite(poy) and math.isfinite(vox) and math.isfinite(voy)):
        return FALLBACK
    E[E_POS], E[E_POS + 1], E[E_HEADING], E[E_VEL], E[E_VEL + 1] = pox, poy, theta, vox, voy
    E[E_RATE], E[E_YAW], E[E_NU], E[E_NU + 1], E[E_NU + 2] = rate, psi, nu0, nu1, nu2
    # Plan.reference
    if math.isnan(hint):  # no hint (the first step after a reset): the global search
        s = _nearest_global(P, pox, poy)
    else:
        s = _nearest_near(P, grid, pox, poy, hint, C[C_WINDOW])
    px, py, tx, ty, heading, slope = _path_at(P, s)
    s_dot = vox * tx + voy * ty
    L = P[P_LENGTH]
    if P[P_CLOSED] == 0.0 and ((s <= 0.0 and s_dot < 0.0) or (s >= L and s_dot > 0.0)):
        s_dot = 0.0
    if C[C_HAS_OFFSET] != 0.0:
        heading = heading + C[C_HEADING_OFFSET]
    ref_rate = slope * s_dot
    E[E_S], E[E_POINT], E[E_POINT + 1], E[E_REF_HEADING] = s, px, py, heading
    E[E_SDOT], E[E_REF_RATE] = s_dot, ref_rate
    # Every robot (eqs. 16–21), then the share (eqs. 22–23).
    cr, sr = math.cos(heading), math.sin(heading)
    cr2, sr2 = math.cos(heading + 0.5 * math.pi), math.sin(heading + 0.5 * math.pi)
    vdx, vdy = s_dot * tx, s_dot * ty
    Kp, Kd = C_KP, C_KD
    fkx = fky = fk_ox = fk_oy = 0.0
    unable_k = False
    for i in range(n):
        ax, ay = C[att + 2 * i], C[att + 2 * i + 1]
        qx, qy = pox + (ce * ax - se * ay), poy + (se * ax + ce * ay)
        qdx, qdy = vox + rate * (ce2 * ax - se2 * ay), voy + rate * (se2 * ax + ce2 * ay)
        dx, dy = px + (cr * ax - sr * ay), py + (sr * ax + cr * ay)
        ddx, ddy = vdx + ref_rate * (cr2 * ax - sr2 * ay), vdy + ref_rate * (sr2 * ax + cr2 * ay)
        E[q_est + 2 * i], E[q_est + 2 * i + 1], E[v_est + 2 * i], E[v_est + 2 * i + 1] = qx, qy, qdx, qdy
        E[q_ref + 2 * i], E[q_ref + 2 * i + 1], E[v_ref + 2 * i], E[v_ref + 2 * i + 1] = dx, dy, ddx, ddy
        ex, ey, edx, edy = dx - qx, dy - qy, ddx - qdx, ddy - qdy
        fx = (ex * C[Kp] + ey * C[Kp + 1]) + (edx * C[Kd] + edy * C[Kd + 1])
        fy = (ex * C[Kp + 2] + ey * C[Kp + 3]) + (edx * C[Kd + 2] + edy * C[Kd + 3])
        # eq. 17, then eq. 18 (with DESIGN.md's rest speed) and eqs. 20–21
        vx_o, vy_o = ce * qdx + se * qdy, -se * qdx + ce * qdy
        fx_o, fy_o = ce * fx + se * fy, -se * fx + ce * fy
        unable = math.sqrt(vx_o * vx_o + vy_o * vy_o) > C[C_VEPS] and vx_o * fx_o + vy_o * fy_o > 0.0
        ux_o, uy_o = (fx_o, fy_o) if unable else (0.0, 0.0)
        r_x, r_y = -ax, -ay
        E[terms + i] = -(r_x * uy_o - r_y * ux_o)
        E[arms + i] = 0.0 if unable else C[rnorm + i]
        if i == k:
            fkx, fky, fk_ox, fk_oy, unable_k = fx, fy, fx_o, fy_o, unable
    n_un = pairwise_sum(E, terms, n)
    den = pairwise_sum(E, arms, n)
    share = abs(n_un) / den if den > 0.0 else 0.0
    # This robot's compensation (eqs. 24–28, or ours), eq. 29 and eq. 30.
    comp_x = comp_y = 0.0
    if C[C_MODE] == 0.0:
        if not unable_k and C[rnorm + k] > 0.0:
            comp_x, comp_y = share * (C[cth + k] * _sign(fk_ox)), share * (C[sth + k] * _sign(fk_oy))
    elif not unable_k and C[rnorm + k] > 0.0:
        mag = share * math.copysign(1.0, n_un) if n_un else 0.0
        comp_x, comp_y = mag * C[unit + 2 * k], mag * C[unit + 2 * k + 1]
    cwx, cwy = _rotate(ce, se, comp_x, comp_y, 1.0)
    fwx, fwy = fkx + cwx, fky + cwy
    if not (math.isfinite(fwx) and math.isfinite(fwy)):
        return NONFINITE_FORCE
    if C[C_LIMIT] != 0.0:  # SpeedLimit.braking_force
        speed = math.hypot(vox, voy)
        if speed > C[C_LIMIT_SPEED]:
            fwx, fwy = C[C_LIMIT_NEGC] * vox / speed, C[C_LIMIT_NEGC] * voy / speed
    # RobotController._allocate (with CapacityController.brake_target), eq. 10.
    bx, by = _rotate(cp, sp, fwx, fwy, -1.0)
    w0, w1, w2 = w[0], w[1], w[2]
    if C[C_MODE] != 0.0:
        awx, awy = _rotate(ce, se, C[C_ARM], C[C_ARM + 1], 1.0)
        arx, ary = _rotate(cp, sp, awx, awy, -1.0)
        eps = table[12]
        idx = 0
        for x_ in (w0, w1, w2):
            idx = 3 * idx + (1 if x_ > eps else 2 if x_ < -eps else 0)
        base = FACES + FACE_SIZE * idx
        bx, by = _weighted_projection(C, table, base + 1, int(table[base]), arx, ary, bx, by)
    _inside, f0, f1, t0, t1, t2 = project_one(table, w0, w1, w2, bx, by)
    gx, gy = _rotate(cp, sp, f0, f1, 1.0)
    res[0], res[1], res[2] = abs(t0), abs(t1), abs(t2)
    res[3], res[4], res[5], res[6] = fwx, fwy, gx, gy
    ax_, ay_ = fwx - gx, fwy - gy
    res[7], res[8] = ax_, ay_
    return 1 if abs(ax_) <= 1e-9 * (1.0 + abs(fwx)) and abs(ay_) <= 1e-9 * (1.0 + abs(fwy)) else 0

