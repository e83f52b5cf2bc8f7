"""Brake constraints, the feasible braking-force set and brake allocation (paper eqs. 1–10).

A servo brake can only resist the rotation of its wheel (eq. 1): ``tau_i * phi_dot_i <= 0``
and ``|tau_i| <= tau_max``. The free joint passes no moment, so the brakes must not spin the
robot: of the wrench ``J_w^T tau = (F_x, F_y, N)`` (eq. 2) only the force may be non-zero.
The set of forces the brakes can make is then a convex polygon in the robot frame, the
zero-moment slice of the paper's ``A(U_j)`` (eqs. 3–6). The brake force for a virtual force is
the point of that polygon nearest to it; the rest, ``F_a = F_v - F_w``, is what the human
must add (eq. 10).

Everything here is exact: the polygon comes from the vertices of the torque box sliced by the
zero-moment plane, and the projection enumerates the polygon's faces (no iterative solver, no
tolerance beyond rounding). Results in the robot frame.

Speed: for three wheels the polygon depends on the wheel speeds only through their signs, so
the 27 polygons of a robot are computed once and kept on it; an allocation is then one pass of
:mod:`passivebot._fast.alloc_kernels` per problem, compiled by numba when it is installed (a
whole batch in one compiled loop) and interpreted otherwise. Other wheel counts use the
general exact code below.
"""

from __future__ import annotations

import functools
import itertools
import operator
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from passivebot.errors import check_array
from passivebot.kinematics import OmniRobot

__all__ = [
    "Allocation",
    "allocate_brakes",
    "brake_force_from_torques",
    "feasible_force_polygon",
    "motion_type",
    "torque_bounds",
    "zero_moment_torques",
]

FloatArray = NDArray[np.float64]
_F64 = np.dtype(np.float64)
_new = object.__new__
_ndarray = np.ndarray
_empty = np.empty
#: ``force, assist, torques, commands`` of one problem: four views of its output buffer, made
#: in one C call.
_VIEWS = operator.itemgetter(slice(0, 2), slice(2, 4), slice(4, 7), slice(7, 10))
#: ``feasible`` of one problem, indexed by the kernel's code (0 or 1): read-only 0-d arrays,
#: shared rather than allocated per call.
_FEASIBLE = (np.array(False), np.array(True))
for _a in _FEASIBLE:
    _a.setflags(write=False)

# Feasibility slack, relative to tau_max, for candidates that sit on a constraint up to rounding.
# Torques are clipped to the exact bounds afterwards, so the guarantees of eq. 1 hold exactly.
_REL_TOL = 1e-12


def _check_robot(robot: object) -> OmniRobot:
    if not isinstance(robot, OmniRobot):
        raise TypeError(f"robot: must be an OmniRobot, got {type(robot).__name__}")
    return robot


def _check_speeds(robot: OmniRobot, wheel_speeds: ArrayLike) -> FloatArray:
    return check_array("wheel_speeds", wheel_speeds, last=(robot.n_wheels,))


def torque_bounds(robot: OmniRobot, wheel_speeds: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Per-wheel bounds ``lo <= tau <= hi`` allowed by the brake constraint (eqs. 1 and 3).

    A wheel turning forward (``phi_dot > speed_eps``) can only take ``tau in [-tau_max, 0]``,
    one turning backward ``[0, tau_max]``; a wheel at rest (``|phi_dot| <= speed_eps``) is held
    by static friction and may take either sign, ``[-tau_max, tau_max]``.

    Parameters
    ----------
    robot : OmniRobot
    wheel_speeds : array-like, shape (..., k)
        Wheel angular velocities ``phi_dot``, rad/s.

    Returns
    -------
    lo, hi : ndarray, shape (..., k)
        Bounds in N m, with ``lo <= 0 <= hi``.
    """
    robot = _check_robot(robot)
    w = _check_speeds(robot, wheel_speeds)
    tmax = robot.max_brake_torque
    lo = np.where(w > robot.speed_eps, -tmax, np.where(w < -robot.speed_eps, 0.0, -tmax))
    hi = np.where(w > robot.speed_eps, 0.0, tmax)
    return lo.astype(float), hi.astype(float)


def motion_type(robot: OmniRobot, wheel_speeds: ArrayLike) -> int:
    """The motion type number ``j`` of the paper's Table I (1–8) for a three-wheel robot.

    Table I orders the sign patterns of wheels (1, 2, 3) as ``+++`` = 1, ``++-`` = 2,
    ``+-+`` = 3, ``+--`` = 4, ``-++`` = 5, … , ``---`` = 8. The paper's table has no entry for
    a wheel at rest; we return 0 then (its torque set is the union of both signs).

    Parameters
    ----------
    robot : OmniRobot
        Must have three wheels.
    wheel_speeds : array-like, shape (3,)
    """
    robot = _check_robot(robot)
    if robot.n_wheels != 3:
        raise ValueError(f"robot: Table I motion types are defined for 3 wheels, got {robot.n_wheels}")
    w = check_array("wheel_speeds", wheel_speeds, last=(3,))
    if w.ndim != 1:
        raise ValueError(f"wheel_speeds: must have shape (3,), got shape {w.shape}")
    if np.any(np.abs(w) <= robot.speed_eps):
        return 0
    neg = w < 0
    return int(1 + 4 * neg[0] + 2 * neg[1] + neg[2])


def brake_force_from_torques(robot: OmniRobot, torques: ArrayLike) -> FloatArray:
    """Force part ``(F_x, F_y)`` of the braking wrench ``J_w^T tau`` (eqs. 2, 5–6), robot frame."""
    robot = _check_robot(robot)
    tau = check_array("torques", torques, last=(robot.n_wheels,))
    return np.asarray(tau @ robot.wheel_jacobian[:, :2], dtype=float)


@lru_cache(maxsize=64)
def _force_map(robot: OmniRobot) -> tuple[FloatArray, FloatArray]:
    """``(A, m)``: force rows (2, k) and moment row (k,) of ``J_w^T``."""
    jt = robot.wheel_jacobian.T
    return np.ascontiguousarray(jt[:2]), np.ascontiguousarray(jt[2])


@lru_cache(maxsize=64)
def _zero_moment_map(robot: OmniRobot) -> FloatArray:
    """``G`` (3, 2) with ``tau = G F`` the unique torques of wrench ``(F, 0)``; three wheels only."""
    g = np.asarray(np.linalg.inv(robot.wheel_jacobian.T)[:, :2], dtype=float)
    g.setflags(write=False)
    return g


def zero_moment_torques(robot: OmniRobot, force: ArrayLike) -> FloatArray:
    """Torques ``tau = (J_w^T)^{-1} (F, 0)`` of a pure force (eq. 2 inverted), three wheels.

    These are the only torques that make force ``F`` with zero moment; they satisfy the brake
    constraint exactly when ``F`` lies in the feasible polygon.

    Parameters
    ----------
    force : array-like, shape (..., 2)
        Robot-frame force, N.

    Returns
    -------
    ndarray, shape (..., 3)
    """
    robot = _check_robot(robot)
    if robot.n_wheels != 3:
        raise ValueError(f"robot: torques of a force are unique only for 3 wheels, got {robot.n_wheels}")
    f = check_array("force", force, last=(2,))
    return np.asarray(f @ _zero_moment_map(robot).T)


# --------------------------------------------------------------------------- polygon (eqs. 3–6)


def _slice_vertices(robot: OmniRobot, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Vertices (torques) of the box ``[lo, hi]`` cut by the zero-moment plane ``m . tau = 0``.

    Every vertex of the slice lies on an edge of the box: one coordinate ``j`` free, the others
    at a bound. On that edge the plane fixes ``tau_j``; the edge contributes when ``tau_j`` is in
    its range. ``m_j = L_j / r_j > 0``, so the plane crosses every edge direction.
    """
    _, m = _force_map(robot)
    k = robot.n_wheels
    out = []
    for j in range(k):
        others = [i for i in range(k) if i != j]
        for corner in itertools.product((0, 1), repeat=k - 1):
            tau = np.empty(k)
            for i, c in zip(others, corner, strict=True):
                tau[i] = hi[i] if c else lo[i]
            tau[j] = -sum(m[i] * tau[i] for i in others) / m[j]
            slack = _REL_TOL * robot.max_brake_torque
            if lo[j] - slack <= tau[j] <= hi[j] + slack:
                tau[j] = min(max(tau[j], lo[j]), hi[j])
                out.append(tau)
    return np.asarray(out).reshape(-1, k)


def _convex_hull(points: FloatArray, scale: float) -> FloatArray:
    """Counter-clockwise hull of 2-D points (Andrew's monotone chain), keeping degenerate cases.

    Written by hand rather than with ``scipy.spatial.ConvexHull`` because qhull rejects the
    degenerate inputs that occur here on purpose (a segment, a single point).
    """
    tol = 1e-12 * scale
    pts = points[np.lexsort((points[:, 1], points[:, 0]))]
    if len(pts) > 1:  # drop near-duplicates (the same vertex reached from several box edges)
        keep = [0]
        for i in range(1, len(pts)):
            if np.min(np.max(np.abs(pts[keep] - pts[i]), axis=1)) > tol:
                keep.append(i)
        pts = pts[keep]
    if len(pts) <= 2:
        return pts

    def half(seq: FloatArray) -> list[FloatArray]:
        chain: list[FloatArray] = []
        for p in seq:
            while len(chain) >= 2:
                a, b = chain[-2], chain[-1]
                if (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) <= tol * scale:
                    chain.pop()
                else:
                    break
            chain.append(p)
        return chain

    lower = half(pts)
    upper = half(pts[::-1])
    hull = np.asarray(lower[:-1] + upper[:-1])
    if len(hull) < 2:  # all points collinear: keep the two extremes
        return np.asarray([pts[0], pts[-1]])
    return hull


def feasible_force_polygon(robot: OmniRobot, wheel_speeds: ArrayLike) -> FloatArray:
    """Zero-moment feasible braking-force set ``A(U_j)`` of the current motion (eqs. 3–6).

    ``U_j`` (eq. 3) is the box of torques allowed by eq. 1 for the current wheel speeds, in the
    unit-torque basis ``[e_1 e_2 e_3] = diag(1, 1, 1)`` (eq. 4);
    ``A(U_j)`` (eq. 5) its image under ``[v_1 v_2 v_3] = (J^T)^{-1}`` (eq. 6, our ``J_w^T``).
    We keep the slice with zero moment (the free joint passes none) and return its force part.

    Parameters
    ----------
    robot : OmniRobot
    wheel_speeds : array-like, shape (k,)

    Returns
    -------
    ndarray, shape (m, 2)
        Counter-clockwise vertices, robot frame, N. The set always contains 0; it may degenerate
        to a segment (m = 2) or to the single point 0 (m = 1), e.g. when all wheels turn the
        same way.
    """
    robot = _check_robot(robot)
    w = _check_speeds(robot, wheel_speeds)
    if w.ndim != 1:
        raise ValueError(f"wheel_speeds: must have shape ({robot.n_wheels},), got shape {w.shape}")
    lo, hi = torque_bounds(robot, w)
    verts = _slice_vertices(robot, lo, hi)
    a, _ = _force_map(robot)
    scale = robot.max_brake_torque * float(np.max(np.abs(a)))
    return _convex_hull(verts @ a.T, scale)


# --------------------------------------------------------------------------- allocation (eq. 10)


@dataclass(frozen=True)
class Allocation:
    """Brake allocation for a virtual force (eq. 10), robot frame.

    Attributes
    ----------
    force : ndarray, shape (..., 2)
        ``F_w``: the point of the feasible polygon nearest to the virtual force, N.
    assist : ndarray, shape (..., 2)
        ``F_a = F_v - F_w``: what the human must add, N.
    torques : ndarray, shape (..., k)
        Signed brake torques producing ``force`` with zero moment; ``tau_i phi_dot_i <= 0`` and
        ``|tau_i| <= tau_max`` hold exactly.
    commands : ndarray, shape (..., k)
        ``|torques|``, what a brake is sent (the MR brake current sets a magnitude).
    feasible : ndarray of bool, shape (...)
        True where the virtual force lies in the polygon (``assist`` is then zero). For one
        problem a shared read-only 0-d array.
    """

    force: FloatArray
    assist: FloatArray
    torques: FloatArray
    commands: FloatArray
    feasible: NDArray[np.bool_]


def _nearest_in_polygon(poly: FloatArray, p: FloatArray, scale: float) -> tuple[FloatArray, bool]:
    """Nearest point of a convex polygon (CCW vertices, possibly degenerate) to ``p``."""
    if len(poly) == 1:
        return poly[0].copy(), bool(np.allclose(p, poly[0], atol=1e-12 * scale, rtol=0))
    if len(poly) >= 3:
        e = np.roll(poly, -1, axis=0) - poly
        cr = e[:, 0] * (p[1] - poly[:, 1]) - e[:, 1] * (p[0] - poly[:, 0])
        if np.all(cr >= -1e-12 * scale * np.linalg.norm(e, axis=1)):
            return p.copy(), True
    a = poly
    b = np.roll(poly, -1, axis=0) if len(poly) >= 3 else poly[::-1]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0, 1)
    q = a + t[:, None] * ab
    # The nearest candidate by the difference of squared distances, (q - f) . (q + f - 2 p),
    # not by the distances themselves, which far from the polygon agree to every bit for
    # points 1e-5 N apart (passivebot._fast.alloc_kernels.closer).
    i = 0
    for j in range(1, len(q)):
        if float(np.dot(q[j] - q[i], q[j] + q[i] - 2.0 * p)) < 0.0:
            i = j
    return q[i], bool(np.sum((q[i] - p) ** 2) <= (1e-12 * scale) ** 2)


@lru_cache(maxsize=64)
def _active_patterns(k: int) -> NDArray[np.int8]:
    """Every assignment of each wheel to ``free`` (0), ``lo`` (1) or ``hi`` (2): shape (3^k, k)."""
    return np.asarray(list(itertools.product((0, 1, 2), repeat=k)), dtype=np.int8)


def _min_norm_torques(robot: OmniRobot, wrench: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Minimum-norm torques with ``J_w^T tau = wrench`` and ``lo <= tau <= hi`` (k > 3).

    Our documented rule for redundant layouts, where many torque vectors make the same force.
    Exact by enumeration of active sets: at the optimum each wheel is either at a bound or free,
    and the free part is then the minimum-norm solution ``E_F^+ (w - E_S tau_S)`` of the reduced
    equations (the KKT conditions put it in the row space of ``E_F``). The feasible candidate of
    least norm is the optimum. Cost 3^k small solves, fine for the few wheels of a real robot.
    """
    e = robot.wheel_jacobian.T  # (3, k)
    pats = _active_patterns(robot.n_wheels)
    tau = np.where(pats == 1, lo, np.where(pats == 2, hi, 0.0))  # fixed part
    free = pats == 0
    ef = e[None, :, :] * free[:, None, :]  # (P, 3, k) with fixed columns zeroed
    rhs = wrench[None, :] - np.einsum("ij,pj->pi", e, tau)
    sol = np.einsum("pki,pi->pk", np.linalg.pinv(ef), rhs)  # (P, k), zero on fixed wheels
    tau = tau + sol * free
    slack = _REL_TOL * robot.max_brake_torque
    resid = np.max(np.abs(np.einsum("ij,pj->pi", e, tau) - wrench[None, :]), axis=1)
    scale = max(float(np.max(np.abs(e))) * robot.max_brake_torque, float(np.max(np.abs(wrench))))
    ok = (resid <= 1e-10 * scale) & np.all((tau >= lo - slack) & (tau <= hi + slack), axis=1)
    if not np.any(ok):  # cannot happen for a wrench of a polygon point; guard against misuse
        raise ValueError("wrench: no feasible brake torques produce it")
    norms = np.where(ok, np.sum(tau**2, axis=1), np.inf)
    return np.clip(tau[int(np.argmin(norms))], lo, hi)


@dataclass(frozen=True)
class _Face:
    """Precomputed polygon of one wheel-sign pattern (three wheels): vertices and edges."""

    vertices: tuple[tuple[float, float], ...]
    lo: tuple[float, ...]
    hi: tuple[float, ...]


@lru_cache(maxsize=64)
def _pattern_table(robot: OmniRobot) -> tuple[_Face, ...]:
    """The polygon of each of the 3^k sign patterns (0 rest, 1 forward, 2 backward) of a robot.

    The polygon depends on the wheel speeds only through their signs, so a control loop needs
    no geometry at run time: it looks its polygon up.
    """
    a, _ = _force_map(robot)
    tmax = robot.max_brake_torque
    scale = tmax * float(np.max(np.abs(a)))
    table = []
    for pat in itertools.product((0, 1, 2), repeat=robot.n_wheels):
        p = np.asarray(pat)
        lo = np.where(p == 2, 0.0, -tmax)
        hi = np.where(p == 1, 0.0, tmax)
        poly = _convex_hull(_slice_vertices(robot, lo, hi) @ a.T, scale)
        table.append(_Face(tuple((float(x), float(y)) for x, y in poly), tuple(lo), tuple(hi)))
    return tuple(table)


#: A three-wheel robot's kernels: ``(one, table, batch)``, see :func:`_one_problem`.
_Kernels = tuple[Callable[..., int], object, Callable[[FloatArray, FloatArray], tuple[Any, ...]]]


def _one_problem(robot: OmniRobot) -> _Kernels | None:
    """``(one, table, batch)``: the robot's allocation kernels, built once and kept on the robot.

    ``one(table, w, fv, out)`` is :func:`passivebot._fast.alloc_kernels.allocate_into`, compiled
    (its body, called without type dispatch: the callers pass float64 1-D arrays only) or
    interpreted; ``batch(w, fv)`` (B, 3), (B, 2) returns ``(force, assist, torques, commands,
    feasible)`` by the compiled batch kernel, or without numba by its vectorised numpy twin
    (faster than an interpreted loop; the same bits). None for other wheel counts. The kernel
    module (and so numba) is imported on the first allocation, not with the package: importing
    :mod:`passivebot` stays light.
    """
    try:
        return robot._brakes_one  # type: ignore[attr-defined]
    except AttributeError:
        pass
    one: _Kernels | None = None
    if robot.n_wheels == 3:
        from passivebot._fast import ENABLED, alloc_kernels, entry_point

        table = _packed_table(robot)
        if ENABLED:
            one = (entry_point(alloc_kernels.allocate_into), table,
                   functools.partial(_batch_compiled, alloc_kernels.allocate_batch, table))
        else:
            one = (alloc_kernels.interpreted_into, table.tolist(),
                   functools.partial(alloc_kernels.allocate_vectorised, table))
    robot.__dict__["_brakes_one"] = one  # the robot is frozen and immutable: a derived constant
    return one


def _packed_table(robot: OmniRobot) -> FloatArray:
    """The 27 polygons of :func:`_pattern_table` and the force maps in the kernels' flat layout.

    See :mod:`passivebot._fast.alloc_kernels` for the layout.
    """
    from passivebot._fast import alloc_kernels as ak

    a, _ = _force_map(robot)
    c = np.zeros(ak.TABLE_SIZE)
    c[0:6] = _zero_moment_map(robot).ravel()
    c[6:12] = a.ravel()
    c[12] = robot.speed_eps
    c[13] = 1e-12 * robot.max_brake_torque / min(robot.radii)
    for p, face in enumerate(_pattern_table(robot)):
        base = ak.FACES + ak.FACE_SIZE * p
        m = len(face.vertices)
        if not 1 <= m <= ak.MAX_VERTICES:  # a plane cuts a box in at most a hexagon
            raise AssertionError(f"polygon with {m} vertices")
        c[base] = m
        c[base + 1 : base + 1 + 2 * m] = np.ravel(face.vertices)
        lo = base + 1 + 2 * ak.MAX_VERTICES
        c[lo : lo + 3] = face.lo
        c[lo + 3 : lo + 6] = face.hi
    c.setflags(write=False)
    return c


def _batch_compiled(kernel: Callable[..., int], table: FloatArray, wb: FloatArray,
                    fb: FloatArray) -> tuple[Any, ...]:
    """Problems ``wb`` (B, 3), ``fb`` (B, 2) (checked finite) by the compiled batch kernel.

    One loop over the problems running the one-problem code, so each row equals the single
    call bit for bit; no temporaries beyond the outputs.
    """
    n = len(wb)
    out = (np.empty((n, 2)), np.empty((n, 2)), np.empty((n, 3)), np.empty((n, 3)), np.empty(n, dtype=bool))
    kernel(table, wb, fb, *out)
    return out


def _solve_one(kernels: _Kernels, w: FloatArray, fv: FloatArray) -> Allocation | None:
    """One three-wheel problem by the robot's kernel; None if ``w``, ``fv`` are not 3 and 2 finite floats.

    ``w`` and ``fv`` must be float64 1-D ndarrays. The control loop's path, where Python
    overhead is most of the cost: the four float outputs are views of one buffer (one
    allocation instead of four, :data:`_VIEWS`), ``feasible`` is one of two shared read-only
    0-d arrays, and the frozen dataclass is filled without its five ``object.__setattr__``.
    """
    kernel, table, _ = kernels
    out = _empty(10)
    code = kernel(table, w, fv, out)
    if code < 0:
        return None
    alloc = _new(Allocation)
    d = alloc.__dict__
    d["force"], d["assist"], d["torques"], d["commands"] = _VIEWS(out)
    d["feasible"] = _FEASIBLE[code]
    return alloc


def allocate_brakes(robot: OmniRobot, wheel_speeds: ArrayLike, virtual_force: ArrayLike) -> Allocation:
    """Brake torques for a virtual force, as close to it as the brakes allow (eq. 10).

    ``F_w`` is the point of the feasible polygon ``A(U_j)`` (eqs. 3–6) nearest to the virtual
    force ``F_v``, so that the assistive force ``F_a = F_v - F_w`` the human must add is as
    small as possible (Section II-D). The torques follow from ``F_w`` by eq. 2 with zero moment:
    uniquely for three wheels; for more, the minimum-norm torques (our documented rule).

    Three wheels take the fast path: the robot's precomputed polygons and one kernel pass per
    problem (:mod:`passivebot._fast.alloc_kernels`), compiled with numba (a batch is one
    compiled loop) and interpreted without it. More wheels take the general exact code (the
    polygon by slicing, the torques by enumerating active sets), the same with or without
    numba. The results do not depend on numba: one problem gives the same bits either way; a
    batch without numba is the vectorised candidate enumeration, equal to rounding (1e-12).
    The first call in a process with numba loads the compiled kernels (about 20 ms from
    numba's cache, plus numba's own start-up if nothing compiled ran before).

    Parameters
    ----------
    robot : OmniRobot
    wheel_speeds : array-like, shape (..., k)
        Current wheel speeds, rad/s; they fix the motion type and so the polygon.
    virtual_force : array-like, shape (..., 2)
        Desired force ``F_v`` on the robot, robot frame, N. Leading dimensions broadcast with
        those of ``wheel_speeds``.

    Returns
    -------
    Allocation

    Examples
    --------
    >>> import numpy as np
    >>> import passivebot as pb
    >>> prp = pb.OmniRobot()
    >>> a = pb.allocate_brakes(prp, [-10.0, 5.0, 5.0], [50.0, 0.0])  # moving +x, asked to speed up
    >>> (np.round(a.force, 9) + 0.0).tolist(), (np.round(a.assist, 9) + 0.0).tolist()  # brakes cannot push
    ([0.0, 0.0], [50.0, 0.0])
    """
    if (
        type(wheel_speeds) is _ndarray
        and type(virtual_force) is _ndarray
        and wheel_speeds.dtype == _F64
        and virtual_force.dtype == _F64
        and wheel_speeds.ndim == 1
        and virtual_force.ndim == 1
    ):
        # The control loop's call (one robot, one force): the kernel checks the lengths and
        # finiteness; anything else falls through to the checks below, which name the argument.
        try:
            kernels = robot._brakes_one  # type: ignore[attr-defined]
        except AttributeError:  # not built yet, or not a robot (refused below)
            kernels = _one_problem(robot) if isinstance(robot, OmniRobot) else None
        if kernels is not None:
            alloc = _solve_one(kernels, wheel_speeds, virtual_force)
            if alloc is not None:
                return alloc
    robot = _check_robot(robot)
    w = _check_speeds(robot, wheel_speeds)
    fv = check_array("virtual_force", virtual_force, last=(2,))
    try:
        shape = np.broadcast_shapes(w.shape[:-1], fv.shape[:-1])
    except ValueError:
        raise ValueError(
            f"virtual_force: leading shape {fv.shape[:-1]} does not broadcast with "
            f"wheel_speeds' {w.shape[:-1]}"
        ) from None
    k = robot.n_wheels
    kernels = _one_problem(robot)
    if kernels is not None and shape == ():
        alloc = _solve_one(kernels, w, fv)
        assert alloc is not None  # checked above
        return alloc
    wb = np.broadcast_to(w, (*shape, k)).reshape(-1, k)
    fb = np.broadcast_to(fv, (*shape, 2)).reshape(-1, 2)
    if kernels is not None:
        force, assist, tau, cmd, feasible = kernels[2](wb, fb)
    else:  # more than three wheels: the general exact code
        lo, hi = torque_bounds(robot, wb)
        a, _ = _force_map(robot)
        scale = robot.max_brake_torque * float(np.max(np.abs(a)))
        tau = np.empty_like(lo)
        feasible = np.empty(len(fb), dtype=bool)
        for i in range(len(fb)):
            poly = _convex_hull(_slice_vertices(robot, lo[i], hi[i]) @ a.T, scale)
            f_i, feasible[i] = _nearest_in_polygon(poly, fb[i], scale)
            tau[i] = _min_norm_torques(robot, np.array([f_i[0], f_i[1], 0.0]), lo[i], hi[i])
        # The force is recomputed from the clipped torques so that force and torques agree exactly.
        force = tau @ a.T
        tau = tau + 0.0  # normalise -0.0 to 0.0 for clean output
        assist, cmd = fb - force, np.abs(tau)
    return Allocation(
        force=force.reshape(*shape, 2),
        assist=assist.reshape(*shape, 2),
        torques=tau.reshape(*shape, k),
        commands=cmd.reshape(*shape, k),
        feasible=feasible.reshape(shape),
    )
