"""Brake allocation for three wheels (eq. 10) in one pass per problem (see :mod:`passivebot.brakes`).

The feasible force polygon of a three-wheel robot depends on the wheel speeds only through
their signs, so ``brakes`` precomputes the 27 polygons of a robot once (the torque box of each
sign pattern sliced by the zero-moment plane, eqs. 3–6) and packs them, with the force map, in
one flat table (layout below). A problem is then: find the pattern, test the virtual force
against the polygon's edges, else take the nearest point of its boundary, and map that force to
torques with zero moment (eq. 2 inverted). Exact up to rounding: no iteration, no tolerance but
the table's feasibility slack.

The same source serves three ways: compiled by numba (:func:`passivebot._fast.jit_typed`) for
one problem or a batch, and interpreted on plain lists of floats for one problem without numba
(list indexing is much cheaper than numpy's); a batch without numba runs
:func:`allocate_vectorised`, the same arithmetic elementwise in numpy. All agree bit for bit
(no fastmath, the same operations in the same order; ``tests/test_fast.py``).

Table layout (float64, length ``TABLE_SIZE``): ``[0:6]`` the zero-moment map ``G`` (3, 2) row by
row, ``[6:12]`` the force rows ``A`` (2, 3) of ``J_w^T``, ``[12]`` ``speed_eps``, ``[13]`` the
feasibility slack, then for each pattern ``p = sum 3^(2-i) s_i`` (``s_i`` = 0 at rest,
1 forward, 2 backward) a block of ``FACE_SIZE`` at ``FACES + FACE_SIZE * p``: the vertex count
``m`` (1..6), six vertex slots ``(x, y)`` (counter-clockwise, unused ones 0), ``lo`` (3) and
``hi`` (3).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from passivebot._fast import jit, jit_typed

__all__ = ["FACES", "FACE_SIZE", "MAX_VERTICES", "TABLE_SIZE", "allocate_batch", "allocate_into",
           "allocate_vectorised", "interpreted_into", "project_one"]

FloatArray = NDArray[np.float64]

#: A plane cuts a 3-D box in at most a hexagon.
MAX_VERTICES = 6
FACES = 14
FACE_SIZE = 1 + 2 * MAX_VERTICES + 6
TABLE_SIZE = FACES + 27 * FACE_SIZE


def _array(t: Any, ndim: int, *, dtype: str = "float64", readonly: bool = False, layout: str = "C") -> Any:
    return t.Array(getattr(t, dtype), ndim, layout, readonly=readonly)


def _one_signature(t: Any) -> Any:
    # table, w, fv (any layout, read-only or not), out
    return t.int64(_array(t, 1, readonly=True), _array(t, 1, readonly=True, layout="A"),
                   _array(t, 1, readonly=True, layout="A"), _array(t, 1))


def _batch_signature(t: Any) -> Any:
    # table, w, fv, force, assist, torques, commands, feasible
    return t.int64(_array(t, 1, readonly=True), _array(t, 2, readonly=True, layout="A"),
                   _array(t, 2, readonly=True, layout="A"), _array(t, 2), _array(t, 2), _array(t, 2), _array(t, 2),
                   _array(t, 1, dtype="boolean"))


@jit
def closer(qx: float, qy: float, fx: float, fy: float, px: float, py: float) -> bool:
    """Whether ``q`` is nearer ``p`` than ``f`` is: ``|q - p|² - |f - p|² = (q - f) . (q + f - 2 p) < 0``.

    The difference of the two squared distances, written without subtracting them: for a
    force far outside its polygon two boundary points 1e-5 N apart have squared distances of
    1e6 N² that agree to every bit, so comparing those picked the first edge's point, off by
    1e-5 N (a property test found it: speeds (1, 1, 0), virtual force (-1024, 1e-5) N). The
    product form keeps the small factor ``q - f`` exact. Equal points are not nearer (the first
    of equal candidates stays, as before).
    """
    return (qx - fx) * (qx + fx - 2.0 * px) + (qy - fy) * (qy + fy - 2.0 * py) < 0.0


@jit
def project_one(c: Any, w0: float, w1: float, w2: float, px: float, py: float) -> tuple[bool, float, float, float,
                                                                                      float, float]:
    """``(feasible, f_x, f_y, tau_0, tau_1, tau_2)`` of one finite problem, table ``c``.

    ``f`` is recomputed from the clipped torques, so force and torques agree exactly; the
    torques satisfy ``lo <= tau <= hi`` (eq. 1) exactly and carry no ``-0.0``.
    """
    eps = c[12]
    idx = 0
    for x in (w0, w1, w2):
        idx = 3 * idx + (1 if x > eps else 2 if x < -eps else 0)
    base = FACES + FACE_SIZE * idx
    m = int(c[base])
    v = base + 1
    tol = c[13]
    inside = False
    if m >= 3:
        inside = True
        for i in range(m):
            j = i + 1 if i + 1 < m else 0
            ax, ay = c[v + 2 * i], c[v + 2 * i + 1]
            ex, ey = c[v + 2 * j] - ax, c[v + 2 * j + 1] - ay
            if ex * (py - ay) - ey * (px - ax) < -tol * (abs(ex) + abs(ey)):
                inside = False
                break
    if inside:
        fx, fy = px, py
    elif m == 1:
        fx, fy = c[v], c[v + 1]
        dx, dy = fx - px, fy - py
        inside = dx * dx + dy * dy <= tol * tol
    else:  # nearest point of the boundary (of the segment when m == 2)
        fx = fy = 0.0
        for i in range(m if m >= 3 else 1):
            j = i + 1 if i + 1 < m else 0
            ax, ay = c[v + 2 * i], c[v + 2 * i + 1]
            ex, ey = c[v + 2 * j] - ax, c[v + 2 * j + 1] - ay
            t = ((px - ax) * ex + (py - ay) * ey) / (ex * ex + ey * ey)
            t = 0.0 if t < 0.0 else 1.0 if t > 1.0 else t
            qx, qy = ax + t * ex, ay + t * ey
            if i == 0 or closer(qx, qy, fx, fy, px, py):
                fx, fy = qx, qy
        dx, dy = fx - px, fy - py
        inside = dx * dx + dy * dy <= tol * tol
    lo = base + 1 + 2 * MAX_VERTICES
    t0 = c[0] * fx + c[1] * fy
    t1 = c[2] * fx + c[3] * fy
    t2 = c[4] * fx + c[5] * fy
    t0 = c[lo] if t0 < c[lo] else c[lo + 3] if t0 > c[lo + 3] else t0
    t1 = c[lo + 1] if t1 < c[lo + 1] else c[lo + 4] if t1 > c[lo + 4] else t1
    t2 = c[lo + 2] if t2 < c[lo + 2] else c[lo + 5] if t2 > c[lo + 5] else t2
    t0, t1, t2 = t0 + 0.0, t1 + 0.0, t2 + 0.0  # normalise -0.0 to 0.0
    f0 = c[6] * t0 + c[7] * t1 + c[8] * t2
    f1 = c[9] * t0 + c[10] * t1 + c[11] * t2
    return inside, f0, f1, t0, t1, t2


@jit_typed(_one_signature, nrt=False)
def allocate_into(c: Any, w: Any, fv: Any, out: Any) -> int:
    """One problem: ``out[0:10]`` = force (2), assist (2), torques (3), commands (3).

    ``w`` and ``fv`` are 1-D float arrays (or lists). Returns 1 if the virtual force is feasible,
    0 if not, and -1 with ``out`` untouched if ``w`` does not hold 3 finite numbers or ``fv`` 2.
    """
    if len(w) != 3 or len(fv) != 2:
        return -1
    w0, w1, w2, px, py = w[0], w[1], w[2], fv[0], fv[1]
    if not (math.isfinite(w0) and math.isfinite(w1) and math.isfinite(w2) and math.isfinite(px)
            and math.isfinite(py)):
        return -1
    inside, f0, f1, t0, t1, t2 = project_one(c, w0, w1, w2, px, py)
    out[0], out[1], out[2], out[3] = f0, f1, px - f0, py - f1
    out[4], out[5], out[6] = t0, t1, t2
    out[7], out[8], out[9] = abs(t0), abs(t1), abs(t2)
    return 1 if inside else 0


def interpreted_into(c: list[float], w: FloatArray, fv: FloatArray, out: FloatArray) -> int:
    """:func:`allocate_into`'s source, interpreted, for the same arguments (table as a list).

    The fallback without numba: it runs on plain floats, whose indexing costs a fraction of a
    numpy array's.
    """
    buf = [0.0] * 10
    code: int = allocate_into.py_func(c, w.tolist(), fv.tolist(), buf)  # type: ignore[attr-defined]
    if code >= 0:
        out[:] = buf
    return code


@jit_typed(_batch_signature, nrt=False)
def allocate_batch(
    c: FloatArray,
    w: FloatArray,
    fv: FloatArray,
    force: FloatArray,
    assist: FloatArray,
    torques: FloatArray,
    commands: FloatArray,
    feasible: NDArray[np.bool_],
) -> int:
    """Problems ``w`` (B, 3), ``fv`` (B, 2) into the preallocated outputs (B, ...).

    Returns 0, or -1 at the first problem with a non-finite input (the outputs are then
    partly written).
    """
    for b in range(w.shape[0]):
        w0, w1, w2, px, py = w[b, 0], w[b, 1], w[b, 2], fv[b, 0], fv[b, 1]
        if not (math.isfinite(w0) and math.isfinite(w1) and math.isfinite(w2) and math.isfinite(px)
                and math.isfinite(py)):
            return -1
        inside, f0, f1, t0, t1, t2 = project_one(c, w0, w1, w2, px, py)
        force[b, 0], force[b, 1] = f0, f1
        assist[b, 0], assist[b, 1] = px - f0, py - f1
        torques[b, 0], torques[b, 1], torques[b, 2] = t0, t1, t2
        commands[b, 0], commands[b, 1], commands[b, 2] = abs(t0), abs(t1), abs(t2)
        feasible[b] = inside
    return 0


def allocate_vectorised(c: FloatArray, w: FloatArray, fv: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray,
                                                                              FloatArray, NDArray[np.bool_]]:
    """:func:`allocate_batch` in numpy, for finite ``w`` (B, 3), ``fv`` (B, 2): the batch path without numba.

    Every edge of every polygon at once instead of a loop. The same elementwise operations in
    the same order as :func:`project_one` (numpy's elementwise float arithmetic rounds like
    Python's; no matrix products, which may fuse), so the result equals the kernel's bit for
    bit. Returns ``(force, assist, torques, commands, feasible)``.
    """
    n = w.shape[0]
    eps, tol = c[12], c[13]
    sign = np.where(w > eps, 1, np.where(w < -eps, 2, 0))
    faces = c[FACES:].reshape(27, FACE_SIZE)[(sign[:, 0] * 3 + sign[:, 1]) * 3 + sign[:, 2]]  # (B, FACE_SIZE)
    m = faces[:, 0].astype(np.int64)
    ax, ay = faces[:, 1 : 1 + 2 * MAX_VERTICES : 2], faces[:, 2 : 2 + 2 * MAX_VERTICES : 2]  # (B, 6)
    slot = np.arange(MAX_VERTICES)
    nxt = np.where(slot + 1 < m[:, None], slot + 1, 0)
    ex = np.take_along_axis(ax, nxt, axis=1) - ax
    ey = np.take_along_axis(ay, nxt, axis=1) - ay
    px, py = fv[:, :1], fv[:, 1:]
    edge = slot < m[:, None]  # the polygon's edges (m >= 3)
    outside = (ex * (py - ay) - ey * (px - ax) < -tol * (np.abs(ex) + np.abs(ey))) & edge
    interior = (m >= 3) & ~np.any(outside, axis=1)
    # Nearest boundary point: on the edges of a polygon, or on the one segment of m == 2.
    near = edge & (m[:, None] >= 3) | (slot == 0) & (m[:, None] == 2)
    t = ((px - ax) * ex + (py - ay) * ey) / np.where(near, ex * ex + ey * ey, 1.0)
    t = np.where(t < 0.0, 0.0, np.where(t > 1.0, 1.0, t))
    qx, qy = ax + t * ex, ay + t * ey
    # The kernel's choice, slot by slot: the first candidate, then any :func:`closer` one.
    bx, by = qx[:, 0], qy[:, 0]
    x0, y0 = px[:, 0], py[:, 0]
    for j in range(1, MAX_VERTICES):
        cx, cy = qx[:, j], qy[:, j]
        take = near[:, j] & ((cx - bx) * (cx + bx - 2.0 * x0) + (cy - by) * (cy + by - 2.0 * y0) < 0.0)
        bx, by = np.where(take, cx, bx), np.where(take, cy, by)
    bdx, bdy = bx - x0, by - y0
    point = m == 1
    pdx, pdy = ax[:, 0] - x0, ay[:, 0] - y0
    feasible = interior | np.where(point, pdx * pdx + pdy * pdy <= tol * tol, bdx * bdx + bdy * bdy <= tol * tol)
    fx = np.where(interior, x0, np.where(point, ax[:, 0], bx))
    fy = np.where(interior, y0, np.where(point, ay[:, 0], by))
    lo, hi = faces[:, 1 + 2 * MAX_VERTICES : 4 + 2 * MAX_VERTICES], faces[:, 4 + 2 * MAX_VERTICES :]
    tau = np.empty((n, 3))
    for i in range(3):
        ti = c[2 * i] * fx + c[2 * i + 1] * fy
        tau[:, i] = np.where(ti < lo[:, i], lo[:, i], np.where(ti > hi[:, i], hi[:, i], ti)) + 0.0
    force = np.empty((n, 2))
    for r in range(2):
        force[:, r] = c[6 + 3 * r] * tau[:, 0] + c[7 + 3 * r] * tau[:, 1] + c[8 + 3 * r] * tau[:, 2]
    return force, fv - force, tau, np.abs(tau), feasible
