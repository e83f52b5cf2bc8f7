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
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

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
        True where the virtual force lies in the polygon (``assist`` is then zero).
    """

    force: FloatArray
    assist: FloatArray
    torques: FloatArray
    commands: FloatArray
    feasible: NDArray[np.bool_]


def _project_three_wheels(
    g: FloatArray, lo: FloatArray, hi: FloatArray, fv: FloatArray, tol: float
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Nearest point of ``{F : lo_i <= g_i . F <= hi_i}`` to ``fv``, for a batch (B, ...).

    The projection lies in the interior (it is ``fv``), in the relative interior of one edge (the
    projection onto that edge's line), or at a vertex (two lines of different wheels meet). All
    candidates are formed and the nearest feasible one wins: exact up to rounding, and vectorised.
    """
    nb = fv.shape[0]
    bounds = np.stack([lo, hi], axis=-1)  # (B, 3, 2)
    # Candidates: fv itself (1), its projection on each of the 6 lines (6), and the 12 vertices.
    gg = np.einsum("ij,ij->i", g, g)  # (3,)
    gf = fv @ g.T  # (B, 3)
    cand = [fv[:, None, :]]
    lines = (gf[:, :, None] - bounds) / gg[None, :, None]  # (B, 3, 2)
    cand.append((fv[:, None, None, :] - lines[..., None] * g[None, :, None, :]).reshape(nb, 6, 2))
    for i, j in ((0, 1), (0, 2), (1, 2)):
        mat = np.array([g[i], g[j]])
        det = mat[0, 0] * mat[1, 1] - mat[0, 1] * mat[1, 0]
        if abs(det) <= 1e-14 * np.linalg.norm(g[i]) * np.linalg.norm(g[j]):
            continue  # parallel constraint lines never meet at a vertex
        inv = np.array([[mat[1, 1], -mat[0, 1]], [-mat[1, 0], mat[0, 0]]]) / det
        bi = bounds[:, i, :]  # (B, 2)
        bj = bounds[:, j, :]
        rhs = np.stack(np.broadcast_arrays(bi[:, :, None], bj[:, None, :]), axis=-1).reshape(nb, 4, 2)
        cand.append(rhs @ inv.T)
    c = np.concatenate(cand, axis=1)  # (B, C, 2)
    s = c @ g.T  # (B, C, 3)
    ok = np.all((s >= lo[:, None, :] - tol) & (s <= hi[:, None, :] + tol), axis=-1)
    d2 = np.sum((c - fv[:, None, :]) ** 2, axis=-1)
    d2 = np.where(ok, d2, np.inf)
    best = np.argmin(d2, axis=1)
    force = c[np.arange(nb), best]
    return force, ok[:, 0]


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
    i = int(np.argmin(np.sum((q - p) ** 2, axis=1)))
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


def _robot_cache(robot: OmniRobot) -> dict[str, object]:
    """Per-robot constants, kept on the (immutable) robot: cheaper than hashing it per call."""
    cache = robot.__dict__.get("_brakes_cache")
    if cache is None:
        a, _ = _force_map(robot)
        cache = {
            "table": _pattern_table(robot),
            "g": _zero_moment_map(robot),
            "a": a,
            "scale": robot.max_brake_torque / min(robot.radii),
            "g_rows": tuple(tuple(float(x) for x in row) for row in _zero_moment_map(robot)),
            "a_rows": tuple(tuple(float(x) for x in row) for row in a),
        }
        robot.__dict__["_brakes_cache"] = cache
    return cache


def _allocate_one(robot: OmniRobot, w: Sequence[float], fv: Sequence[float]) -> Allocation:
    """One three-wheel problem in plain floats: the control-loop path (no array overhead).

    ``w`` (3 wheel speeds) and ``fv`` (2 force components) are finite floats. The torque and
    force products are summed in plain floats: they may differ from numpy's (FMA) matrix
    products in the last bit.
    """
    cache = _robot_cache(robot)
    eps = robot.speed_eps
    idx = 0
    for x in w:
        idx = 3 * idx + (1 if x > eps else 2 if x < -eps else 0)
    face = cache["table"][idx]  # type: ignore[index]
    px, py = float(fv[0]), float(fv[1])
    verts = face.vertices
    m = len(verts)
    tol = 1e-12 * cache["scale"]  # type: ignore[operator]
    inside = False
    if m >= 3:
        inside = True
        for i in range(m):
            ax, ay = verts[i]
            bx, by = verts[(i + 1) % m]
            ex, ey = bx - ax, by - ay
            if ex * (py - ay) - ey * (px - ax) < -tol * (abs(ex) + abs(ey)):
                inside = False
                break
    if inside:
        fx, fy = px, py
    elif m == 1:
        fx, fy = verts[0]
        inside = (fx - px) ** 2 + (fy - py) ** 2 <= tol * tol
    else:
        best = math.inf
        fx = fy = 0.0
        for i in range(m if m >= 3 else 1):
            ax, ay = verts[i]
            bx, by = verts[(i + 1) % m]
            ex, ey = bx - ax, by - ay
            t = ((px - ax) * ex + (py - ay) * ey) / (ex * ex + ey * ey)
            t = 0.0 if t < 0.0 else 1.0 if t > 1.0 else t
            qx, qy = ax + t * ex, ay + t * ey
            d = (qx - px) ** 2 + (qy - py) ** 2
            if d < best:
                best, fx, fy = d, qx, qy
        inside = best <= tol * tol
    g: tuple[tuple[float, float], ...] = cache["g_rows"]  # type: ignore[assignment]
    a: tuple[tuple[float, float, float], ...] = cache["a_rows"]  # type: ignore[assignment]
    tau = [min(max(gx * fx + gy * fy, lo), hi) + 0.0 for (gx, gy), lo, hi in zip(g, face.lo, face.hi, strict=True)]
    t0, t1, t2 = tau
    f0 = a[0][0] * t0 + a[0][1] * t1 + a[0][2] * t2
    f1 = a[1][0] * t0 + a[1][1] * t1 + a[1][2] * t2
    return Allocation(force=np.array([f0, f1]), assist=np.array([px - f0, py - f1]), torques=np.array(tau),
                      commands=np.array([abs(t0), abs(t1), abs(t2)]), feasible=np.asarray(inside))


def allocate_brakes(robot: OmniRobot, wheel_speeds: ArrayLike, virtual_force: ArrayLike) -> Allocation:
    """Brake torques for a virtual force, as close to it as the brakes allow (eq. 10).

    ``F_w`` is the point of the feasible polygon ``A(U_j)`` (eqs. 3–6) nearest to the virtual
    force ``F_v``, so that the assistive force ``F_a = F_v - F_w`` the human must add is as
    small as possible (Section II-D). The torques follow from ``F_w`` by eq. 2 with zero moment:
    uniquely for three wheels; for more, the minimum-norm torques (our documented rule).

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
        type(wheel_speeds) is np.ndarray
        and type(virtual_force) is np.ndarray
        and wheel_speeds.shape == (3,)
        and virtual_force.shape == (2,)
        and wheel_speeds.dtype == np.float64
        and virtual_force.dtype == np.float64
        and type(robot) is OmniRobot
        and robot.n_wheels == 3
    ):
        # The control loop's call (one robot, one force): checks and all in plain floats.
        wl, fl = wheel_speeds.tolist(), virtual_force.tolist()
        if all(math.isfinite(x) for x in wl) and math.isfinite(fl[0]) and math.isfinite(fl[1]):
            return _allocate_one(robot, wl, fl)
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
    if k == 3 and shape == ():
        return _allocate_one(robot, w.tolist(), fv.tolist())
    wb = np.broadcast_to(w, (*shape, k)).reshape(-1, k)
    fb = np.broadcast_to(fv, (*shape, 2)).reshape(-1, 2)
    lo, hi = torque_bounds(robot, wb)
    a, _ = _force_map(robot)
    if k == 3:
        g = _zero_moment_map(robot)
        force, feasible = _project_three_wheels(g, lo, hi, fb, _REL_TOL * robot.max_brake_torque)
        tau = np.clip(force @ g.T, lo, hi)
    else:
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
    return Allocation(
        force=force.reshape(*shape, 2),
        assist=(fb - force).reshape(*shape, 2),
        torques=tau.reshape(*shape, k),
        commands=np.abs(tau).reshape(*shape, k),
        feasible=feasible.reshape(shape),
    )
