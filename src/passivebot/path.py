"""Desired paths: straight lines, circular arcs, arc-length splines and their compositions.

Every path is parametrised by arc length ``s`` (m) from its start. It gives the point, the
unit tangent, the heading (the tangent's angle, continuous along the path) and the signed
curvature (left turn > 0) at any ``s``, and the arc length of the point nearest to a given
world point, with or without a hint (for tracking a moving point along a path that comes
back near itself).

Conventions
-----------
* World frame, SI units, radians. Points have shape (..., 2).
* ``s`` outside ``[0, length]``: an open path is clamped to its ends (``point(-1) ==
  point(0)``, the tangent is the end tangent); a closed path wraps around, and its heading
  keeps growing by the total turning per lap (``heading(s + length) = heading(s) + turning``)
  so the heading stays continuous over many laps.
* Progress on a closed path: without a hint, :meth:`Path.nearest` returns ``s`` in
  ``[0, length)``; with a hint it returns the unwrapped arc length near the hint, which may be
  negative or exceed ``length``. Passing the previous result as the next hint therefore counts
  progress beyond one lap (two laps = ``2 * length``).
* Lateral error: ``cross2(tangent, p - point)``, positive when ``p`` is left of the path.
"""

from __future__ import annotations

import bisect
import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from passivebot.errors import check_array, check_positive
from passivebot.kinematics import _cross2

__all__ = [
    "JOIN_TOL",
    "Arc",
    "CompositePath",
    "Line",
    "OrientationProfile",
    "Path",
    "PathProjection",
    "Spline",
    "from_waypoints",
    "loop_path",
    "paper_path",
    "slalom_path",
]

FloatArray = NDArray[np.float64]

#: Largest gap (m) allowed between the end of one piece and the start of the next.
JOIN_TOL = 1e-9

#: Default half-width (m) of the search window of :meth:`Path.nearest` with a hint.
DEFAULT_WINDOW = 1.0

_TWO_PI = 2.0 * math.pi


def _fmt(v: ArrayLike) -> str:
    return np.array2string(np.asarray(v, dtype=float), precision=6, separator=", ")


@dataclass(frozen=True)
class PathProjection:
    """The projection of world point(s) onto a path.

    Attributes
    ----------
    s : ndarray, shape (...)
        Arc length of the nearest point, m (unwrapped on a closed path when a hint was given).
    point : ndarray, shape (..., 2)
        The nearest point on the path, m.
    tangent : ndarray, shape (..., 2)
        Unit tangent there.
    heading : ndarray, shape (...)
        Tangent heading there, rad (continuous along the path).
    curvature : ndarray, shape (...)
        Signed curvature there, 1/m (left turn > 0).
    lateral_error : ndarray, shape (...)
        Signed lateral offset of the projected point, m: positive when it lies left of the
        path, ``cross2(tangent, p - point)``.
    distance : ndarray, shape (...)
        Euclidean distance from the projected point to the nearest point, m.
    """

    s: FloatArray
    point: FloatArray
    tangent: FloatArray
    heading: FloatArray
    curvature: FloatArray
    lateral_error: FloatArray
    distance: FloatArray


class Path(ABC):
    """A planar path parametrised by arc length.

    Subclasses implement the private hooks on ``s`` already inside ``[0, length]`` (flat
    arrays); this base class handles shapes, clamping or wrapping, the unwrapped heading over
    laps, and the nearest-point search.
    """

    # -- hooks ---------------------------------------------------------------------------------
    @property
    @abstractmethod
    def length(self) -> float:
        """Total arc length, m."""

    @property
    def closed(self) -> bool:
        """True if the path is a loop (its end joins its start and ``s`` wraps around)."""
        return False

    @abstractmethod
    def _point(self, s: FloatArray) -> FloatArray:
        """Points (N, 2) at ``s`` (N,) in ``[0, length]``."""

    @abstractmethod
    def _tangent(self, s: FloatArray) -> FloatArray:
        """Unit tangents (N, 2)."""

    @abstractmethod
    def _heading(self, s: FloatArray) -> FloatArray:
        """Headings (N,), continuous on ``[0, length]``."""

    @abstractmethod
    def _curvature(self, s: FloatArray) -> FloatArray:
        """Signed curvatures (N,)."""

    @abstractmethod
    def _nearest_on(self, p: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
        """Arc length (N,) of the point nearest to ``p[i]`` among ``s`` in ``[lo[i], hi[i]]``."""

    def _nearest_on_scalar(self, px: float, py: float, lo: float, hi: float) -> tuple[float, float]:
        """Scalar :meth:`_nearest_on` for one point: (arc length, squared distance).

        Lines and arcs override it with closed forms in plain floats (a tracking query then
        costs tens of microseconds); this default goes through the vectorised hook.
        """
        p = np.array([[px, py]])
        s = self._nearest_on(p, np.array([lo]), np.array([hi]))
        q = self._point(s)[0]
        return float(s[0]), float((q[0] - px) ** 2 + (q[1] - py) ** 2)

    @property
    def _has_scalar(self) -> bool:
        """True if :meth:`_nearest_on_scalar` is a fast closed form."""
        return False

    # Scalar twins of the hooks, for one ``s`` already inside ``[0, length]``: a tracking query
    # (one point per call, every plant step) then costs microseconds, not the tens of
    # microseconds of small-array numpy calls. Lines and arcs override them with the same
    # floating-point operations as their vectorised hooks (tests check bit-identical results);
    # these defaults go through the vectorised hooks.
    def _point1(self, s: float) -> tuple[float, float]:
        q = self._point(np.array([s]))[0]
        return float(q[0]), float(q[1])

    def _tangent1(self, s: float) -> tuple[float, float]:
        t = self._tangent(np.array([s]))[0]
        return float(t[0]), float(t[1])

    def _heading1(self, s: float) -> float:
        return float(self._heading(np.array([s]))[0])

    def _curvature1(self, s: float) -> float:
        return float(self._curvature(np.array([s]))[0])

    def _wrap1(self, s: float) -> tuple[float, float]:
        """Scalar :meth:`_wrap` of a finite ``s``: (inside, laps)."""
        L = self.length
        if self.closed:
            laps = float(math.floor(s / L))
            inside = s - laps * L
            if inside >= L:  # round-off: the start of the next lap
                laps, inside = laps + 1.0, inside - L
            return min(max(inside, 0.0), L), laps
        return min(max(s, 0.0), L), 0.0

    @abstractmethod
    def _grid(self) -> FloatArray:
        """Sorted arc lengths, from 0 to ``length``, that include every joint and cut the path into
        cells short enough that the distance to a point has at most one local minimum in each."""

    # -- evaluation ----------------------------------------------------------------------------
    def _wrap(self, s: ArrayLike) -> tuple[FloatArray, FloatArray, tuple[int, ...]]:
        arr = check_array("s", s)
        flat = arr.reshape(-1)
        L = self.length
        if self.closed:
            laps = np.floor(flat / L)
            inside = flat - laps * L
            # Round-off can leave inside == L; that point is the start of the next lap.
            over = inside >= L
            laps = laps + over
            inside = np.where(over, inside - L, inside)
            inside = np.clip(inside, 0.0, L)
        else:
            laps = np.zeros_like(flat)
            inside = np.clip(flat, 0.0, L)
        return inside, laps, arr.shape

    @property
    def turning(self) -> float:
        """Total turning ``heading(length) - heading(0)``, rad (2π for one CCW loop)."""
        h = self._heading(np.array([0.0, self.length]))
        return float(h[1] - h[0])

    def point(self, s: ArrayLike) -> FloatArray:
        """Point at arc length ``s``.

        Parameters
        ----------
        s : array-like, shape (...)
            Arc length, m.

        Returns
        -------
        ndarray, shape (..., 2)
            World position, m.
        """
        if type(s) is float or type(s) is np.float64:
            if math.isfinite(s):
                return np.array(self._point1(self._wrap1(s)[0]))
        inside, _, shape = self._wrap(s)
        return self._point(inside).reshape(*shape, 2)

    def tangent(self, s: ArrayLike) -> FloatArray:
        """Unit tangent (..., 2) at arc length ``s`` (...), in the direction of increasing ``s``."""
        if type(s) is float or type(s) is np.float64:
            if math.isfinite(s):
                return np.array(self._tangent1(self._wrap1(s)[0]))
        inside, _, shape = self._wrap(s)
        return self._tangent(inside).reshape(*shape, 2)

    def heading(self, s: ArrayLike) -> FloatArray:
        """Tangent heading (...) in rad at ``s`` (...), continuous (unwrapped) along the path."""
        if type(s) is float or type(s) is np.float64:
            if math.isfinite(s):
                inside1, laps1 = self._wrap1(s)
                h1 = self._heading1(inside1)
                return np.array(h1 + laps1 * self.turning if self.closed else h1)
        inside, laps, shape = self._wrap(s)
        h = self._heading(inside)
        if self.closed:
            h = h + laps * self.turning
        return h.reshape(shape)

    def curvature(self, s: ArrayLike) -> FloatArray:
        """Signed curvature (...) in 1/m at ``s`` (...); left turn > 0, 0 on straight pieces."""
        if type(s) is float or type(s) is np.float64:
            if math.isfinite(s):
                return np.array(self._curvature1(self._wrap1(s)[0]))
        inside, _, shape = self._wrap(s)
        return self._curvature(inside).reshape(shape)

    def sample_points(self, n: int) -> FloatArray:
        """``point(np.linspace(0, length, n))``: ``n`` points evenly spaced in arc length.

        Paths are immutable, so the points are computed once per ``n`` (a result stores them
        with every run, 0.2 ms of a paper run); each call returns a fresh, writable copy.
        """
        cache: dict[int, FloatArray] | None = getattr(self, "_samples_cache", None)
        if cache is None:
            cache = {}
            self._samples_cache = cache
        pts = cache.get(n)
        if pts is None:
            pts = np.asarray(self.point(np.linspace(0.0, self.length, n)), dtype=float)
            if len(cache) < 8:  # a few sizes; any other is computed afresh each time
                cache[n] = pts
        return pts.copy()

    @property
    def start(self) -> FloatArray:
        """First point, shape (2,)."""
        return self._point(np.array([0.0]))[0]

    @property
    def end(self) -> FloatArray:
        """Last point, shape (2,)."""
        return self._point(np.array([self.length]))[0]

    # -- nearest point -------------------------------------------------------------------------
    def nearest(self, p: ArrayLike, s_hint: ArrayLike | None = None, *, window: float | None = None) -> FloatArray:
        """Arc length of the path point nearest to ``p``.

        Parameters
        ----------
        p : array-like, shape (..., 2)
            World points, m.
        s_hint : array-like, shape (...) or scalar, optional
            Without it, the global nearest point is returned (``s`` in ``[0, length]``, or
            ``[0, length)`` on a closed path). With it, the local minimum of the distance that
            is nearest (in arc length) to the hint, among those within ``[s_hint - window,
            s_hint + window]`` (a window end counts when the distance still falls beyond it);
            so a point tracked along a loop or an S does not jump to another part of the path
            that passes close by. On a closed path the result is unwrapped (see module notes).
        window : float, optional
            Half-width of the search window, m; default 1 m (capped at half the length on a
            closed path).

        Returns
        -------
        ndarray, shape (...)
            Arc length, m.
        """
        if (
            type(p) is np.ndarray
            and p.shape == (2,)
            and (type(s_hint) is float or type(s_hint) is np.float64)
            and window is None
            and self._scalar_ok
        ):
            px, py, hint1 = float(p[0]), float(p[1]), float(s_hint)
            if math.isfinite(px) and math.isfinite(py) and math.isfinite(hint1):
                return np.array(self._nearest_near1(px, py, hint1, DEFAULT_WINDOW))
        P = check_array("p", p, last=(2,))
        shape = P.shape[:-1]
        flat = P.reshape(-1, 2)
        n = flat.shape[0]
        L = self.length
        if s_hint is None:
            s = self._nearest_on(flat, np.zeros(n), np.full(n, L))
            if self.closed:
                s = np.where(s >= L, 0.0, s)
            return s.reshape(shape)
        hint = check_array("s_hint", s_hint)
        try:
            hint = np.broadcast_to(hint, shape).reshape(-1)
        except ValueError:
            raise ValueError(f"s_hint: shape {hint.shape} does not match the points' shape {shape}") from None
        w = DEFAULT_WINDOW if window is None else check_positive("window", window)
        out = np.array([self._nearest_near(flat[i], float(hint[i]), w) for i in range(n)])
        return out.reshape(shape)

    def _cached_grid(self) -> FloatArray:
        # Paths are immutable: build the search grid once.
        grid: FloatArray | None = getattr(self, "_grid_cache", None)
        if grid is None:
            grid = self._grid()
            self._grid_cache = grid
        return grid

    def _unwrapped_nodes(self, lo: float, hi: float) -> FloatArray:
        grid = self._cached_grid()
        if self.closed:
            L = self.length
            k0, k1 = math.floor(lo / L), math.floor(hi / L)
            grid = np.concatenate([grid[:-1] + k * L for k in range(k0, k1 + 1)])
        inner = grid[(grid > lo) & (grid < hi)]
        return np.concatenate([[lo], inner, [hi]])

    @property
    def _scalar_ok(self) -> bool:
        # Cached: a composite path asks every piece.
        ok: bool | None = getattr(self, "_scalar_ok_cache", None)
        if ok is None:
            ok = self._has_scalar
            self._scalar_ok_cache = ok
        return ok

    def _nearest_near1(self, px: float, py: float, hint: float, w: float) -> float:
        """:meth:`_nearest_near` for one point in plain floats (same operations, same result)."""
        L = self.length
        closed = self.closed
        if closed:
            w = min(w, 0.5 * L)
            lo, hi = hint - w, hint + w
        else:
            hint = min(max(hint, 0.0), L)
            lo, hi = max(0.0, hint - w), min(L, hint + w)
        grid: list[float] | None = getattr(self, "_grid_list_cache", None)
        if grid is None:
            grid = self._cached_grid().tolist()
            self._grid_list_cache = grid
        if closed:
            k0, k1 = math.floor(lo / L), math.floor(hi / L)
            grid = [g + k * L for k in range(k0, k1 + 1) for g in grid[:-1]]
        nodes = [lo, *(g for g in grid if lo < g < hi), hi]
        eps = 1e-12 * max(1.0, L)
        m = len(nodes) - 1
        s_c: list[float] = []
        d2: list[float] = []
        at_lo: list[bool] = []
        at_hi: list[bool] = []
        for c in range(m):
            c_lo, c_hi = nodes[c], nodes[c + 1]
            lap = math.floor(0.5 * (c_lo + c_hi) / L) * L if closed else 0.0
            s, d = self._nearest_on_scalar(px, py, min(max(c_lo - lap, 0.0), L), min(max(c_hi - lap, 0.0), L))
            s += lap
            s_c.append(s)
            d2.append(d)
            at_lo.append(s <= c_lo + eps)
            at_hi.append(s >= c_hi - eps)
        best: tuple[float, float] | None = None
        best_s = 0.0
        for c in range(m):
            is_min = (
                (not at_lo[c] and not at_hi[c])
                or (c < m - 1 and at_hi[c] and at_lo[c + 1])
                or (c == 0 and at_lo[c])
                or (c == m - 1 and at_hi[c])
            )
            if not is_min:
                continue
            # np.round(x, 12) exactly: rint(x * 1e12) / 1e12 (Python's round is half-even too).
            key = (round(abs(s_c[c] - hint) * 1e12) / 1e12, d2[c])
            if best is None or key < best:
                best, best_s = key, s_c[c]
        if best is None:  # cannot happen for a continuous distance; stay safe
            keys = [(round(abs(s_c[c] - hint) * 1e12) / 1e12, d2[c]) for c in range(m)]
            best_s = s_c[min(range(m), key=keys.__getitem__)]
        return best_s

    def _nearest_near(self, p: FloatArray, hint: float, w: float) -> float:
        L = self.length
        if self.closed:
            w = min(w, 0.5 * L)
            lo, hi = hint - w, hint + w
        else:
            hint = min(max(hint, 0.0), L)
            lo, hi = max(0.0, hint - w), min(L, hint + w)
        nodes = self._unwrapped_nodes(lo, hi)
        c_lo, c_hi = nodes[:-1], nodes[1:]
        if self.closed:
            lap = np.floor(0.5 * (c_lo + c_hi) / L) * L
        else:
            lap = np.zeros_like(c_lo)
        b_lo = np.minimum(np.maximum(c_lo - lap, 0.0), L)
        b_hi = np.minimum(np.maximum(c_hi - lap, 0.0), L)
        m = c_lo.size
        if self._has_scalar:
            px, py = float(p[0]), float(p[1])
            found = [self._nearest_on_scalar(px, py, a, b) for a, b in zip(b_lo.tolist(), b_hi.tolist(), strict=True)]
            s_c = np.array([f[0] for f in found]) + lap
            d2 = np.array([f[1] for f in found])
        else:
            s_base = self._nearest_on(np.broadcast_to(p, (m, 2)).copy(), b_lo, b_hi)
            s_c = s_base + lap
            d2 = np.sum((self._point(s_base) - p) ** 2, axis=1)
        # A cell minimum is a local minimum of the distance along the path if it is inside the
        # cell, or sits on a node where the neighbouring cell's minimum sits too, or on the
        # window's ends (where the distance may keep falling beyond: the best we may return).
        eps = 1e-12 * max(1.0, L)
        at_lo = s_c <= c_lo + eps
        at_hi = s_c >= c_hi - eps
        is_min = ~at_lo & ~at_hi
        is_min[:-1] |= at_hi[:-1] & at_lo[1:]
        is_min[0] |= at_lo[0]
        is_min[-1] |= at_hi[-1]
        idx = np.flatnonzero(is_min)
        if idx.size == 0:  # cannot happen for a continuous distance; stay safe
            idx = np.arange(m)
        # Nearest to the hint first; between equally near candidates, the closer to p.
        order = np.lexsort((d2[idx], np.round(np.abs(s_c[idx] - hint), 12)))
        return float(s_c[idx[order[0]]])

    def project(self, p: ArrayLike, s_hint: ArrayLike | None = None, *, window: float | None = None) -> PathProjection:
        """Project world point(s) onto the path (see :meth:`nearest` for ``s_hint`` and ``window``).

        Parameters
        ----------
        p : array-like, shape (..., 2)
            World points, m.

        Returns
        -------
        PathProjection
            Arc length, nearest point, tangent, heading, curvature, signed lateral error
            (positive left of the path) and distance, each with the leading shape of ``p``.
        """
        P = check_array("p", p, last=(2,))
        s = self.nearest(P, s_hint, window=window)
        q = self.point(s)
        t = self.tangent(s)
        d = P - q
        return PathProjection(
            s=np.asarray(s),
            point=q,
            tangent=t,
            heading=self.heading(s),
            curvature=self.curvature(s),
            lateral_error=_cross2(t, d),
            distance=np.asarray(np.hypot(d[..., 0], d[..., 1])),
        )


# ----------------------------------------------------------------------------------------------
class Line(Path):
    """Straight segment from ``start`` to ``end``.

    Parameters
    ----------
    start, end : array-like, shape (2,)
        End points, m; they must differ.
    """

    def __init__(self, start: ArrayLike, end: ArrayLike) -> None:
        a = check_array("start", start, last=(2,))
        b = check_array("end", end, last=(2,))
        if a.shape != (2,) or b.shape != (2,):
            raise ValueError(f"start/end: must have shape (2,), got {a.shape} and {b.shape}")
        d = b - a
        L = float(np.hypot(*d))
        if L <= 0.0:
            raise ValueError(f"end: must differ from start (zero-length line), got {_fmt(b)}")
        self._a = a
        self._b = b
        self._L = L
        self._t = d / L
        self._ax, self._ay = float(a[0]), float(a[1])
        self._tx, self._ty = float(self._t[0]), float(self._t[1])

    def __repr__(self) -> str:
        return f"Line(start={_fmt(self._a)}, end={_fmt(self._b)})"

    @property
    def length(self) -> float:
        return self._L

    def _point(self, s: FloatArray) -> FloatArray:
        return self._a + s[:, None] * self._t

    def _tangent(self, s: FloatArray) -> FloatArray:
        return np.broadcast_to(self._t, (s.size, 2)).copy()

    def _heading(self, s: FloatArray) -> FloatArray:
        return np.full(s.size, math.atan2(self._t[1], self._t[0]))

    def _curvature(self, s: FloatArray) -> FloatArray:
        return np.zeros(s.size)

    def _point1(self, s: float) -> tuple[float, float]:
        return self._ax + s * self._tx, self._ay + s * self._ty

    def _tangent1(self, s: float) -> tuple[float, float]:
        return self._tx, self._ty

    def _heading1(self, s: float) -> float:
        return math.atan2(self._t[1], self._t[0])

    def _curvature1(self, s: float) -> float:
        return 0.0

    def _nearest_on(self, p: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
        # The squared distance is convex in s: the clamped projection is the minimiser.
        return np.clip((p - self._a) @ self._t, lo, hi)

    @property
    def _has_scalar(self) -> bool:
        return True

    def _nearest_on_scalar(self, px: float, py: float, lo: float, hi: float) -> tuple[float, float]:
        ax, ay = self._ax, self._ay
        tx, ty = self._tx, self._ty
        s = min(max((px - ax) * tx + (py - ay) * ty, lo), hi)
        dx, dy = px - (ax + s * tx), py - (ay + s * ty)
        return s, dx * dx + dy * dy

    def _grid(self) -> FloatArray:
        return np.array([0.0, self._L])


class Arc(Path):
    """Circular arc.

    ``point(s) = center + radius (cos φ, sin φ)`` with ``φ = start_angle + sign(sweep) s /
    radius``; the curvature is ``sign(sweep) / radius``.

    Parameters
    ----------
    center : array-like, shape (2,)
        Centre of the circle, m.
    radius : float
        Radius, m, > 0.
    start_angle : float
        Polar angle of the first point about the centre, rad.
    sweep : float
        Signed angle swept, rad, ``0 < |sweep| <= 2π``; > 0 turns left (counter-clockwise).
    """

    def __init__(self, center: ArrayLike, radius: float, start_angle: float, sweep: float) -> None:
        c = check_array("center", center, last=(2,))
        if c.shape != (2,):
            raise ValueError(f"center: must have shape (2,), got {c.shape}")
        r = check_positive("radius", radius)
        a0 = float(check_array("start_angle", start_angle))
        sw = float(check_array("sweep", sweep))
        if sw == 0.0 or abs(sw) > _TWO_PI + 1e-12:
            raise ValueError(f"sweep: must satisfy 0 < |sweep| <= 2*pi, got {sweep!r}")
        self._c = c
        self._r = r
        self._a0 = a0
        self._sweep = sw
        self._sign = 1.0 if sw > 0 else -1.0

    def __repr__(self) -> str:
        return f"Arc(center={_fmt(self._c)}, radius={self._r!r}, start_angle={self._a0!r}, sweep={self._sweep!r})"

    @property
    def radius(self) -> float:
        """Radius, m."""
        return self._r

    @property
    def center(self) -> FloatArray:
        """Centre, shape (2,), m."""
        return self._c.copy()

    @property
    def length(self) -> float:
        return self._r * abs(self._sweep)

    def _phi(self, s: FloatArray) -> FloatArray:
        return self._a0 + self._sign * s / self._r

    def _point(self, s: FloatArray) -> FloatArray:
        phi = self._phi(s)
        return self._c + self._r * np.stack([np.cos(phi), np.sin(phi)], axis=1)

    def _tangent(self, s: FloatArray) -> FloatArray:
        phi = self._phi(s)
        return self._sign * np.stack([-np.sin(phi), np.cos(phi)], axis=1)

    def _heading(self, s: FloatArray) -> FloatArray:
        return self._phi(s) + self._sign * 0.5 * math.pi

    def _curvature(self, s: FloatArray) -> FloatArray:
        return np.full(s.size, self._sign / self._r)

    # math.cos/sin agree bit for bit with numpy's here (tests/test_fast.py checks it).
    def _point1(self, s: float) -> tuple[float, float]:
        phi = self._a0 + self._sign * s / self._r
        return float(self._c[0]) + self._r * math.cos(phi), float(self._c[1]) + self._r * math.sin(phi)

    def _tangent1(self, s: float) -> tuple[float, float]:
        phi = self._a0 + self._sign * s / self._r
        return self._sign * -math.sin(phi), self._sign * math.cos(phi)

    def _heading1(self, s: float) -> float:
        return self._a0 + self._sign * s / self._r + self._sign * 0.5 * math.pi

    def _curvature1(self, s: float) -> float:
        return self._sign / self._r

    def _nearest_on(self, p: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
        # On the full circle the squared distance falls monotonically (both ways) towards the
        # point at p's polar angle: that point if it lies in [lo, hi], else the nearer end.
        d = p - self._c
        phi_p = np.arctan2(d[:, 1], d[:, 0])
        s_star = self._r * np.mod(self._sign * (phi_p - self._a0), _TWO_PI)
        inside = (s_star >= lo) & (s_star <= hi)
        d_lo = np.sum((self._point(lo) - p) ** 2, axis=1)
        d_hi = np.sum((self._point(hi) - p) ** 2, axis=1)
        end = np.where(d_hi < d_lo, hi, lo)
        return np.where(inside, s_star, end)

    @property
    def _has_scalar(self) -> bool:
        return True

    def _nearest_on_scalar(self, px: float, py: float, lo: float, hi: float) -> tuple[float, float]:
        cx, cy = float(self._c[0]), float(self._c[1])
        r, sign, a0 = self._r, self._sign, self._a0

        def d2_at(s: float) -> float:
            phi = a0 + sign * s / r
            dx, dy = px - (cx + r * math.cos(phi)), py - (cy + r * math.sin(phi))
            return dx * dx + dy * dy

        s_star = r * ((sign * (math.atan2(py - cy, px - cx) - a0)) % _TWO_PI)
        if lo <= s_star <= hi:
            return s_star, d2_at(s_star)
        d_lo, d_hi = d2_at(lo), d2_at(hi)
        return (hi, d_hi) if d_hi < d_lo else (lo, d_lo)

    def _grid(self) -> FloatArray:
        # Cells of at most π/4: the distance to a point has at most one local minimum per cell.
        n = max(1, math.ceil(abs(self._sweep) / (0.25 * math.pi)))
        return np.linspace(0.0, self.length, n + 1)


class Spline(Path):
    """C2 cubic spline through waypoints, parametrised by its true arc length.

    A :class:`scipy.interpolate.CubicSpline` ``c(u)`` is fitted through the waypoints with the
    chord-length parameter ``u``. Its arc length ``s(u) = ∫ |c'(u)| du`` is tabulated by 16-point
    Gauss–Legendre quadrature on each eighth of a knot interval and evaluated in between by the
    same rule; ``u(s)`` is its inverse by Newton's method. For waypoints spaced so that the
    spline does not nearly stop (``|c'|`` well away from 0, true of any chord-length spline
    through distinct, non-reversing points), the arc length is accurate to about 1e-12 m
    relative to the length and ``s(u(s)) = s`` to 1e-12 m, so ``|dpoint/ds| = 1`` to that level.

    Parameters
    ----------
    waypoints : array-like, shape (n, 2)
        At least 2 points, m; consecutive points must differ.
    bc_type : {"not-a-knot", "natural"}
        End conditions of an open spline (see CubicSpline).
    closed : bool
        If True, a periodic spline (C2 also where it closes) through the waypoints and back to
        the first one (appended unless the last waypoint already repeats it); needs at least
        3 distinct points. ``s`` then wraps around (see the module notes).
    """

    _SUB = 8  # sub-cells per knot interval (arc-length table and search cells)
    _gl_x, _gl_w = np.polynomial.legendre.leggauss(16)

    def __init__(
        self,
        waypoints: ArrayLike,
        *,
        bc_type: Literal["not-a-knot", "natural"] = "not-a-knot",
        closed: bool = False,
    ) -> None:
        w = _check_waypoints("waypoints", waypoints)
        if bc_type not in ("not-a-knot", "natural"):
            raise ValueError(f"bc_type: must be 'not-a-knot' or 'natural', got {bc_type!r}")
        self._waypoints = w
        self._closed = bool(closed)
        if self._closed:
            if np.hypot(*(w[-1] - w[0])) > JOIN_TOL:
                w = np.concatenate([w, w[:1]])
            else:
                w = np.concatenate([w[:-1], w[:1]])  # repeat the first point exactly
            if w.shape[0] < 4:
                raise ValueError(f"waypoints: a closed spline needs at least 3 distinct points, got {w.shape[0] - 1}")
        chords = np.hypot(*np.diff(w, axis=0).T)
        u = np.concatenate([[0.0], np.cumsum(chords)])
        # Imported here: scipy.interpolate costs ~50 MB of RSS and a spline path is rare.
        from scipy.interpolate import CubicSpline

        self._cs = CubicSpline(u, w, bc_type="periodic" if self._closed else bc_type, axis=0)
        self._d1 = self._cs.derivative(1)
        self._d2 = self._cs.derivative(2)
        sub = np.linspace(0.0, 1.0, self._SUB + 1)[:-1]
        self._u_nodes = np.concatenate([(u[:-1, None] + sub[None, :] * chords[:, None]).ravel(), [u[-1]]])
        a, b = self._u_nodes[:-1], self._u_nodes[1:]
        self._s_nodes = np.concatenate([[0.0], np.cumsum(self._gl_integral(a, b))])
        self._L = float(self._s_nodes[-1])
        t = self._d1(self._u_nodes)
        self._h_nodes = np.unwrap(np.arctan2(t[:, 1], t[:, 0]))
        self._inv_speed_nodes = 1.0 / np.hypot(t[:, 0], t[:, 1])

    def __repr__(self) -> str:
        return f"Spline(waypoints={_fmt(self._waypoints)}, closed={self._closed})"

    @property
    def waypoints(self) -> FloatArray:
        """The waypoints as given, shape (n, 2)."""
        return self._waypoints.copy()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def length(self) -> float:
        return self._L

    # arc length <-> spline parameter
    def _speed(self, u: FloatArray) -> FloatArray:
        d = self._d1(u)
        return np.asarray(np.hypot(d[..., 0], d[..., 1]))

    def _gl_integral(self, a: FloatArray, b: FloatArray) -> FloatArray:
        half = 0.5 * (b - a)
        x = 0.5 * (a + b)[:, None] + half[:, None] * self._gl_x[None, :]
        return np.asarray(half * (self._speed(x) @ self._gl_w))

    def _cell_of_u(self, u: FloatArray) -> FloatArray:
        return np.clip(np.searchsorted(self._u_nodes, u, side="right") - 1, 0, self._u_nodes.size - 2)

    def s_of_u(self, u: ArrayLike) -> FloatArray:
        """Arc length (...) at spline parameter ``u`` (...) (chord-length parameter, m)."""
        uu = np.clip(np.asarray(u, dtype=float), self._u_nodes[0], self._u_nodes[-1])
        flat = uu.reshape(-1)
        j = self._cell_of_u(flat)
        return (self._s_nodes[j] + self._gl_integral(self._u_nodes[j], flat)).reshape(uu.shape)

    def u_of_s(self, s: ArrayLike) -> FloatArray:
        """Spline parameter (...) at arc length ``s`` (...), clamped to the path."""
        ss = np.clip(np.asarray(s, dtype=float), 0.0, self._L)
        flat = ss.reshape(-1)
        j = np.clip(np.searchsorted(self._s_nodes, flat, side="right") - 1, 0, self._s_nodes.size - 2)
        u0, u1 = self._u_nodes[j], self._u_nodes[j + 1]
        s0, s1 = self._s_nodes[j], self._s_nodes[j + 1]
        # Cubic Hermite start from the tabulated du/ds = 1/|c'|, then Newton (quadratic: once
        # the error is below 1e-8 m, one more step leaves it far below 1e-12 m).
        h = s1 - s0
        x = (flat - s0) / h
        m0, m1 = h * self._inv_speed_nodes[j], h * self._inv_speed_nodes[j + 1]
        u = (
            (2 * x**3 - 3 * x**2 + 1) * u0
            + (x**3 - 2 * x**2 + x) * m0
            + (-2 * x**3 + 3 * x**2) * u1
            + (x**3 - x**2) * m1
        )
        u = np.clip(u, u0, u1)
        tol = 1e-8 * max(1.0, self._L)
        for _ in range(12):
            err = s0 + self._gl_integral(u0, u) - flat
            u = np.clip(u - err / self._speed(u), u0, u1)
            if np.max(np.abs(err), initial=0.0) < tol:
                break
        return u.reshape(ss.shape)

    # evaluation
    def _point(self, s: FloatArray) -> FloatArray:
        return np.asarray(self._cs(self.u_of_s(s)))

    def _tangent(self, s: FloatArray) -> FloatArray:
        d = self._d1(self.u_of_s(s))
        return np.asarray(d / np.hypot(d[:, 0], d[:, 1])[:, None])

    def _heading(self, s: FloatArray) -> FloatArray:
        t = self._tangent(s)
        raw = np.arctan2(t[:, 1], t[:, 0])
        # The tabulated unwrapped heading picks the right branch (it changes by far less
        # than π within a table cell).
        ref = np.interp(s, self._s_nodes, self._h_nodes)
        return np.asarray(raw + _TWO_PI * np.round((ref - raw) / _TWO_PI))

    def _curvature(self, s: FloatArray) -> FloatArray:
        u = self.u_of_s(s)
        d1, d2 = self._d1(u), self._d2(u)
        return np.asarray(_cross2(d1, d2) / np.hypot(d1[:, 0], d1[:, 1]) ** 3)

    def _nearest_on(self, p: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
        n = p.shape[0]
        ulo, uhi = self.u_of_s(lo), self.u_of_s(hi)
        # Candidates: the window ends and every table node inside; refine around the three best.
        cand = np.concatenate([ulo[:, None], uhi[:, None], np.broadcast_to(self._u_nodes, (n, self._u_nodes.size))], 1)
        # Nodes within round-off of a window end are that end, not inner nodes.
        eps = 1e-12 * max(1.0, float(self._u_nodes[-1]))
        inside = (cand > ulo[:, None] + eps) & (cand < uhi[:, None] - eps)
        inside[:, :2] = True
        cand = np.sort(np.where(inside, cand, np.inf), axis=1)
        valid = np.isfinite(cand)
        cand_eval = np.where(valid, cand, ulo[:, None])
        d2 = np.sum((self._cs(cand_eval) - p[:, None, :]) ** 2, axis=2)
        d2 = np.where(valid, d2, np.inf)
        n_valid = valid.sum(axis=1)
        rows = np.arange(n)
        best_u = np.full(n, np.nan)
        best_d = np.full(n, np.inf)
        # Rows without an inner node (a single search cell) need one refinement only.
        n_refine = 1 if np.all(n_valid <= 2) else min(3, cand.shape[1])
        for j in np.argsort(d2, axis=1)[:, :n_refine].T:
            a = cand_eval[rows, np.maximum(j - 1, 0)]
            b = cand_eval[rows, np.minimum(j + 1, n_valid - 1)]
            u = self._min_in_bracket(p, a, b)
            d = np.sum((self._cs(u) - p) ** 2, axis=1)
            better = d < best_d
            best_u = np.where(better, u, best_u)
            best_d = np.where(better, d, best_d)
        return np.clip(self.s_of_u(best_u), lo, hi)

    def _min_in_bracket(self, p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
        """Minimiser of ``|c(u) - p|^2`` on ``[a, b]`` (unimodal there).

        Safeguarded Newton on the slope ``g = (c - p) . c'``: a Newton step where it stays
        inside the bracket that holds the sign change of ``g``, a bisection otherwise.
        """

        def slope(u: FloatArray) -> FloatArray:
            return np.asarray(np.sum((self._cs(u) - p) * self._d1(u), axis=1))

        ga, gb = slope(a), slope(b)
        settled = (ga >= 0) | (gb <= 0)  # the minimum is an end: no search needed
        lo, hi = a.copy(), b.copy()
        x = 0.5 * (lo + hi)
        tol = 1e-15 * max(1.0, float(self._u_nodes[-1]))
        for _ in range(60):
            c, d1, d2 = self._cs(x), self._d1(x), self._d2(x)
            g = np.sum((c - p) * d1, axis=1)
            dg = np.sum(d1 * d1, axis=1) + np.sum((c - p) * d2, axis=1)
            lo = np.where(g < 0, x, lo)
            hi = np.where(g < 0, hi, x)
            with np.errstate(divide="ignore", invalid="ignore"):
                newton = x - g / dg
            ok = (dg > 0) & (newton > lo) & (newton < hi)
            x_new = np.where(ok, newton, 0.5 * (lo + hi))
            done = np.abs(x_new - x) <= tol
            x = x_new
            if np.all(done | settled | (hi - lo <= tol)):
                break
        x = np.where(ga >= 0, a, x)  # rising from a: a is the minimum
        return np.where((gb <= 0) & (ga < 0), b, x)  # falling until b: b is the minimum

    def _grid(self) -> FloatArray:
        return self._s_nodes.copy()


# ----------------------------------------------------------------------------------------------
class CompositePath(Path):
    """Pieces joined end to start, traversed in order.

    Parameters
    ----------
    segments : sequence of Path
        Open paths; the end of each must equal the start of the next within
        :data:`JOIN_TOL` (1e-9 m). The heading is made continuous across joints (a corner
        adds its turn angle in ``(-π, π]``).
    closed : bool
        If True the path is a loop: the last end must equal the first start within
        :data:`JOIN_TOL`, and ``s`` wraps around (see the module notes).

    Raises
    ------
    ValueError
        On an empty list, a closed piece, a gap at a joint (naming the segment index and the
        gap) or an open loop.
    """

    def __init__(self, segments: Sequence[Path], *, closed: bool = False) -> None:
        segs = tuple(segments)
        if not segs:
            raise ValueError("segments: need at least one segment, got none")
        for i, seg in enumerate(segs):
            if not isinstance(seg, Path):
                raise ValueError(f"segments[{i}]: must be a Path, got {type(seg).__name__}")
            if seg.closed:
                raise ValueError(f"segments[{i}]: must be an open path, got a closed {type(seg).__name__}")
        for i in range(1, len(segs)):
            gap = float(np.hypot(*(segs[i].start - segs[i - 1].end)))
            if gap > JOIN_TOL:
                raise ValueError(
                    f"segments[{i}]: start must join the end of segments[{i - 1}] "
                    f"within {JOIN_TOL:g} m, gap {gap:.3g} m"
                )
        if closed:
            gap = float(np.hypot(*(segs[0].start - segs[-1].end)))
            if gap > JOIN_TOL:
                raise ValueError(f"closed: the end must join the start within {JOIN_TOL:g} m, gap {gap:.3g} m")
        self._segs = segs
        self._closed = bool(closed)
        lengths = np.array([seg.length for seg in segs])
        self._offsets = np.concatenate([[0.0], np.cumsum(lengths)])
        self._L = float(self._offsets[-1])
        self._offsets_list = self._offsets.tolist()
        # 2π shifts that make the heading continuous across the joints.
        shift = np.zeros(len(segs))
        for i in range(1, len(segs)):
            prev_end = float(segs[i - 1]._heading(np.array([segs[i - 1].length]))[0]) + shift[i - 1]
            here = float(segs[i]._heading(np.array([0.0]))[0])
            shift[i] = _TWO_PI * math.floor((prev_end - here + math.pi) / _TWO_PI)
        self._shift = shift

    def __repr__(self) -> str:
        return f"CompositePath({list(self._segs)!r}, closed={self._closed})"

    @property
    def segments(self) -> tuple[Path, ...]:
        """The pieces, in order."""
        return self._segs

    @property
    def offsets(self) -> FloatArray:
        """Arc length at the start of each piece and the total, shape (n_segments + 1,)."""
        return self._offsets.copy()

    @property
    def length(self) -> float:
        return self._L

    @property
    def closed(self) -> bool:
        return self._closed

    def _index(self, s: FloatArray) -> NDArray[np.intp]:
        # A joint belongs to the piece that starts there (the last piece keeps the end).
        return np.searchsorted(self._offsets[1:-1], s, side="right")

    def _dispatch(self, s: FloatArray, name: str, width: int) -> FloatArray:
        idx = self._index(s)
        out = np.empty((s.size, 2)) if width == 2 else np.empty(s.size)
        for i in np.unique(idx):
            mask = idx == i
            seg = self._segs[i]
            local = np.clip(s[mask] - self._offsets[i], 0.0, seg.length)
            val = getattr(seg, name)(local)
            out[mask] = val + self._shift[i] if name == "_heading" else val
        return out

    def _point(self, s: FloatArray) -> FloatArray:
        return self._dispatch(s, "_point", 2)

    def _tangent(self, s: FloatArray) -> FloatArray:
        return self._dispatch(s, "_tangent", 2)

    def _heading(self, s: FloatArray) -> FloatArray:
        return self._dispatch(s, "_heading", 1)

    def _curvature(self, s: FloatArray) -> FloatArray:
        return self._dispatch(s, "_curvature", 1)

    def _piece1(self, s: float) -> tuple[Path, float, int]:
        # As _index/_dispatch: a joint belongs to the piece that starts there.
        off = self._offsets_list
        i = bisect.bisect_right(off, s, 1, len(off) - 1) - 1
        seg = self._segs[i]
        return seg, min(max(s - off[i], 0.0), seg.length), i

    def _point1(self, s: float) -> tuple[float, float]:
        seg, local, _ = self._piece1(s)
        return seg._point1(local)

    def _tangent1(self, s: float) -> tuple[float, float]:
        seg, local, _ = self._piece1(s)
        return seg._tangent1(local)

    def _heading1(self, s: float) -> float:
        seg, local, i = self._piece1(s)
        return seg._heading1(local) + float(self._shift[i])

    def _curvature1(self, s: float) -> float:
        seg, local, _ = self._piece1(s)
        return seg._curvature1(local)

    def _nearest_on(self, p: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
        best_s = np.minimum(np.maximum(lo, 0.0), self._L)
        best_d = np.full(lo.size, np.inf)
        # Only the pieces that meet [min lo, max hi] (a tracking query touches two or three).
        first = int(np.searchsorted(self._offsets, lo.min(), side="right")) - 1
        last = int(np.searchsorted(self._offsets, hi.max(), side="left"))
        for i in range(max(first, 0), min(last, len(self._segs) - 1) + 1):
            seg = self._segs[i]
            a, b = self._offsets[i], self._offsets[i + 1]
            rows = np.flatnonzero((lo <= b) & (hi >= a))
            if rows.size == 0:
                continue
            sub_lo = np.minimum(np.maximum(lo[rows], a), b) - a
            sub_hi = np.minimum(np.maximum(hi[rows], a), b) - a
            s_loc = seg._nearest_on(p[rows], sub_lo, sub_hi)
            d = np.sum((seg._point(s_loc) - p[rows]) ** 2, axis=1)
            better = d < best_d[rows]
            best_s[rows[better]] = s_loc[better] + a
            best_d[rows[better]] = d[better]
        return best_s

    @property
    def _has_scalar(self) -> bool:
        return all(seg._has_scalar for seg in self._segs)

    def _nearest_on_scalar(self, px: float, py: float, lo: float, hi: float) -> tuple[float, float]:
        off = self._offsets_list
        n = len(self._segs)
        first = min(max(bisect.bisect_right(off, lo) - 1, 0), n - 1)
        last = min(bisect.bisect_left(off, hi), n) - 1
        best = (min(max(lo, 0.0), self._L), math.inf)
        for i in range(first, max(first, last) + 1):
            a, b = off[i], off[i + 1]
            if lo > b or hi < a:
                continue
            s, d2 = self._segs[i]._nearest_on_scalar(px, py, min(max(lo, a), b) - a, min(max(hi, a), b) - a)
            if d2 < best[1]:
                best = (s + a, d2)
        return best

    def _grid(self) -> FloatArray:
        parts = [seg._grid()[:-1] + off for seg, off in zip(self._segs, self._offsets[:-1], strict=True)]
        return np.concatenate([*parts, [self._L]])


# ----------------------------------------------------------------------------------------------
def _check_waypoints(name: str, points: ArrayLike) -> FloatArray:
    w = check_array(name, points, last=(2,))
    if w.ndim != 2:
        raise ValueError(f"{name}: must have shape (n, 2), got shape {w.shape}")
    if w.shape[0] < 2:
        raise ValueError(f"{name}: need at least 2 points, got {w.shape[0]}")
    gaps = np.hypot(*np.diff(w, axis=0).T)
    dup = np.flatnonzero(gaps <= 1e-12)
    if dup.size:
        i = int(dup[0])
        raise ValueError(f"{name}: consecutive points {i} and {i + 1} coincide at {_fmt(w[i])}")
    return w


def from_waypoints(points: ArrayLike, corner_radius: float | None = None) -> CompositePath:
    """Polyline through waypoints, optionally with its corners rounded by tangent arcs.

    Parameters
    ----------
    points : array-like, shape (n, 2)
        At least 2 waypoints, m; consecutive points must differ.
    corner_radius : float, optional
        Radius (m) of the arc fitted tangent to both lines at each interior corner; the path
        then no longer passes through the corner waypoints but is C1. Collinear waypoints get
        no arc. None: a plain polyline (C0 at the corners).

    Raises
    ------
    ValueError
        On bad points, a non-positive radius, a U-turn corner, or a radius too large for the
        adjacent lines (naming the waypoint).
    """
    w = _check_waypoints("points", points)
    if corner_radius is None:
        return CompositePath([Line(w[i], w[i + 1]) for i in range(w.shape[0] - 1)])
    r = check_positive("corner_radius", corner_radius)
    d = np.diff(w, axis=0)
    seg_len = np.hypot(d[:, 0], d[:, 1])
    u = d / seg_len[:, None]
    n_c = w.shape[0] - 2
    turn = np.array([math.atan2(float(_cross2(u[i], u[i + 1])), float(u[i] @ u[i + 1])) for i in range(n_c)])
    if np.any(np.abs(turn) > math.pi - 1e-9):
        i = int(np.flatnonzero(np.abs(turn) > math.pi - 1e-9)[0]) + 1
        raise ValueError(f"points: the path reverses at waypoint {i} {_fmt(w[i])}; it cannot be rounded")
    cut = np.where(np.abs(turn) > 1e-12, r * np.tan(0.5 * np.abs(turn)), 0.0)  # tangent lengths
    used = np.zeros(w.shape[0] - 1)
    used[:-1] += cut
    used[1:] += cut
    tol = 1e-9
    bad = np.flatnonzero(used > seg_len + tol)
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"corner_radius: {r!r} is too large for the line from waypoint {i} to {i + 1} "
            f"(needs {used[i]:.6g} m, has {seg_len[i]:.6g} m)"
        )
    pieces: list[Path] = []
    cursor = w[0]
    for i in range(n_c):
        corner = w[i + 1]
        if cut[i] == 0.0:
            continue  # collinear: the line simply goes on
        p_in = corner - cut[i] * u[i]
        if np.hypot(*(p_in - cursor)) > tol:
            pieces.append(Line(cursor, p_in))
        sign = 1.0 if turn[i] > 0 else -1.0
        normal = sign * np.array([-u[i][1], u[i][0]])
        center = p_in + r * normal
        start_angle = math.atan2(p_in[1] - center[1], p_in[0] - center[0])
        arc = Arc(center, r, start_angle, float(turn[i]))
        pieces.append(arc)
        cursor = arc.end  # exactly on the outgoing line (within round-off)
    if np.hypot(*(w[-1] - cursor)) > tol:
        pieces.append(Line(cursor, w[-1]))
    return CompositePath(pieces)


def paper_path() -> CompositePath:
    """Our stand-in for the paper's Fig. 9 desired path of the representative point.

    The paper shows that path only as a picture; we use: 1.5 m straight along +x from (0, 0),
    a 90° left arc of radius 1.5 m (centre (1.5, 1.5)), then 1.5 m straight along +y, ending
    at (3, 3). Length ``3 + 0.75π`` m; C1 (tangent continuous), curvature 0 → 1/1.5 → 0.
    """
    return CompositePath(
        [
            Line((0.0, 0.0), (1.5, 0.0)),
            Arc((1.5, 1.5), 1.5, -0.5 * math.pi, 0.5 * math.pi),
            Line((3.0, 1.5), (3.0, 3.0)),
        ]
    )


def slalom_path(
    *, radius: float = 1.0, turn: float = math.pi / 4, n_bends: int = 4, lead: float = 0.6
) -> CompositePath:
    """An S-shaped (slalom) path of alternating tangent arcs between straight lead-in and lead-out.

    Starts at (0, 0) heading +x. The arcs turn ``+turn, -2 turn, +2 turn, ...`` and the last
    turns back by ``∓turn``, so the path weaves and ends heading +x: on the x-axis for an odd
    ``n_bends``, ``2 radius (1 - cos turn)`` to its left for an even one. With
    the defaults (radius 1 m, turn 45°, 4 bends, 0.6 m leads) the length is
    ``1.2 + 1.5π ≈ 5.91`` m.

    Parameters
    ----------
    radius : float
        Arc radius, m, > 0.
    turn : float
        Half the heading swing, rad, in ``(0, π/2]``.
    n_bends : int
        Number of arcs, >= 2.
    lead : float
        Length of the straight pieces at both ends, m, >= 0 (0: none).
    """
    r = check_positive("radius", radius)
    a = check_positive("turn", turn)
    if a > 0.5 * math.pi:
        raise ValueError(f"turn: must be in (0, pi/2], got {turn!r}")
    if not isinstance(n_bends, int) or n_bends < 2:
        raise ValueError(f"n_bends: must be an integer >= 2, got {n_bends!r}")
    lead = check_positive("lead", lead, allow_zero=True)
    sweeps = [a] + [(-1.0) ** i * 2.0 * a for i in range(1, n_bends - 1)] + [(-1.0) ** (n_bends - 1) * a]
    pieces: list[Path] = []
    pos = np.zeros(2)
    heading = 0.0
    if lead > 0:
        pieces.append(Line(pos, (lead, 0.0)))
        pos = np.array([lead, 0.0])
    for sw in sweeps:
        sign = 1.0 if sw > 0 else -1.0
        center = pos + r * sign * np.array([-math.sin(heading), math.cos(heading)])
        arc = Arc(center, r, math.atan2(pos[1] - center[1], pos[0] - center[0]), sw)
        pieces.append(arc)
        pos = arc.end
        heading += sw
    if lead > 0:
        pieces.append(Line(pos, pos + lead * np.array([math.cos(heading), math.sin(heading)])))
    return CompositePath(pieces)


def loop_path(*, width: float = 3.0, height: float = 2.0, corner_radius: float = 0.5) -> CompositePath:
    """A closed counter-clockwise rounded rectangle, for long runs (``closed=True``).

    Starts at (0, 0) heading +x along the bottom side; the rectangle spans ``[-r, width - r] x
    [0, height]`` with ``r = corner_radius``. Length ``2 (width + height) - (8 - 2π) r``.
    ``corner_radius = width / 2 = height / 2`` gives a circle.

    Parameters
    ----------
    width, height : float
        Outer size, m, > 0.
    corner_radius : float
        Corner radius, m, in ``(0, min(width, height) / 2]``.
    """
    wd = check_positive("width", width)
    ht = check_positive("height", height)
    r = check_positive("corner_radius", corner_radius)
    if r > 0.5 * min(wd, ht) + 1e-12:
        raise ValueError(f"corner_radius: must be <= min(width, height) / 2 = {0.5 * min(wd, ht)!r}, got {r!r}")
    straights = (wd - 2 * r, ht - 2 * r, wd - 2 * r, ht - 2 * r)
    pieces: list[Path] = []
    pos = np.zeros(2)
    heading = 0.0
    for ls in straights:
        direction = np.array([math.cos(heading), math.sin(heading)])
        if ls > 1e-12:
            end = pos + ls * direction
            pieces.append(Line(pos, end))
            pos = end
        center = pos + r * np.array([-direction[1], direction[0]])
        arc = Arc(center, r, heading - 0.5 * math.pi, 0.5 * math.pi)
        pieces.append(arc)
        pos = arc.end
        heading += 0.5 * math.pi
    return CompositePath(pieces, closed=True)


# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class OrientationProfile:
    """Desired object orientation along a path, ``θ_d(s)``.

    Modes
    -----
    ``"tangent"``
        The tangent heading at ``s`` (the paper: the desired orientation is the tangential
        direction of the desired path).
    ``"offset"``
        The tangent heading plus a constant ``offset`` (rad), e.g. an object carried sideways.
    ``"table"``
        Absolute headings ``theta`` (rad) at arc lengths ``s`` (m, strictly increasing),
        interpolated linearly in ``s`` and held constant beyond the table's ends. On a closed
        path, ``s`` is wrapped into ``[0, length)`` and the path's turning per lap is added,
        so the profile is continuous over laps when the table ends at its start value plus
        that turning.

    Use the constructors :meth:`tangent`, :meth:`constant_offset` and :meth:`table`.
    """

    mode: Literal["tangent", "offset", "table"] = "tangent"
    offset: float = 0.0
    s: tuple[float, ...] = ()
    theta: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.mode not in ("tangent", "offset", "table"):
            raise ValueError(f"mode: must be 'tangent', 'offset' or 'table', got {self.mode!r}")
        if not math.isfinite(self.offset):
            raise ValueError(f"offset: must be finite, got {self.offset!r}")
        if self.mode == "table":
            s = check_array("s", self.s)
            th = check_array("theta", self.theta)
            if s.ndim != 1 or s.size < 1:
                raise ValueError(f"s: need a 1-D table of at least 1 arc length, got {self.s!r}")
            if th.shape != s.shape:
                raise ValueError(f"theta: must have the same length as s ({s.size}), got {th.size}")
            bad = np.flatnonzero(np.diff(s) <= 0)
            if bad.size:
                i = int(bad[0]) + 1
                bad_s, prev_s = float(s[i]), float(s[i - 1])
                raise ValueError(f"s: must be strictly increasing, got s[{i}] = {bad_s!r} after {prev_s!r}")
            object.__setattr__(self, "s", tuple(float(x) for x in s))
            object.__setattr__(self, "theta", tuple(float(x) for x in th))

    @classmethod
    def tangent(cls) -> OrientationProfile:
        """The path's tangent heading (the paper's choice)."""
        return cls("tangent")

    @classmethod
    def constant_offset(cls, offset: float) -> OrientationProfile:
        """Tangent heading plus ``offset`` rad."""
        return cls("offset", offset=float(offset))

    @classmethod
    def table(cls, s: ArrayLike, theta: ArrayLike) -> OrientationProfile:
        """Linear interpolation of absolute headings ``theta`` (rad) at arc lengths ``s`` (m)."""
        s_arr = check_array("s", s).reshape(-1)
        th = check_array("theta", theta).reshape(-1)
        return cls("table", s=tuple(float(x) for x in s_arr), theta=tuple(float(x) for x in th))

    def desired_heading(self, path: Path, s: ArrayLike) -> FloatArray:
        """Desired orientation ``θ_d`` (...) in rad at arc length ``s`` (...) along ``path``."""
        if self.mode == "tangent":
            return path.heading(s)
        if self.mode == "offset":
            return path.heading(s) + self.offset
        arr = check_array("s", s)
        laps = np.zeros_like(arr)
        if path.closed:
            laps = np.floor(arr / path.length)
            arr = arr - laps * path.length
        return np.asarray(np.interp(arr, self.s, self.theta) + laps * (path.turning if path.closed else 0.0))
