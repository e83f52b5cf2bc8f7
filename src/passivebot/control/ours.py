"""Our controller: capacity-weighted, moment-signed compensation realised on the exact polygon.

What it changes in the paper's Section IV, and why (each point is measured in the tests and the
report):

1. **What is missing.** The paper counts a robot's whole virtual force as missing when
   ``theta_i < 90°`` and nothing otherwise (eqs. 18–20), although the robot still brakes for the
   part of it that opposes nothing. We count the part a brake cannot give under the same
   information (the robot's velocity only; its yaw, hence its exact polygon, is unknown to the
   others): the component along the motion, ``F - max(0, F . v_hat) v_hat``
   (:func:`braking_part`, the projection onto the half-plane ``F . v <= 0``, which holds every
   braking force since its power ``F . v`` is never positive).
2. **The sign of the compensation.** Eqs. 26–27 take each component's sign from the receiving
   robot's own virtual force, so the compensation can add moment of the wrong sign. We push in
   the direction that gives the missing moment's sign, perpendicular to the lever arm, turned
   into the braking half-plane when needed (:func:`compensation_direction`).
3. **The share.** Eq. 22 splits by lever arm only. We split by each robot's remaining moment
   capacity under the model (the lever arm times the part of its best direction a brake can
   give), the paper's own future work, so a robot that can only give moment by speeding up
   takes no share.
4. **Realisation.** The robot knows its own exact polygon (its own wheel speeds): instead of
   the nearest point (eq. 10), which trades moment for force, it picks the polygon point that
   keeps its planned moment about the representative point (or comes closest to it), nearest
   to the planned force on that line (:func:`moment_preserving_projection`).
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from passivebot.brakes import feasible_force_polygon
from passivebot.control.controllers import RobotController
from passivebot.control.estimation import ObjectEstimate
from passivebot.control.plan import Plan, Reference
from passivebot.control.virtual import object_frame, world_frame
from passivebot.errors import check_array, check_positive
from passivebot.kinematics import body_from_world, world_from_body
from passivebot.observation import RobotObservation

__all__ = [
    "CapacityController",
    "braking_part",
    "capacity_compensation",
    "compensation_direction",
    "moment_arm",
    "moment_preserving_projection",
    "moment_weighted_projection",
]

FloatArray = NDArray[np.float64]


def moment_arm(r_re: ArrayLike) -> FloatArray:
    """``p_i = (r_y, -r_x)``: the moment of ``F`` at robot ``i`` is ``F . p_i = -r_re x F`` (eq. 14).

    Parameters
    ----------
    r_re : array-like, shape (..., 2)
        From each robot to the representative point, m.

    Returns
    -------
    ndarray, shape (..., 2)
        ``p_i`` in the same frame, m.
    """
    r = np.asarray(r_re, dtype=float)
    return np.stack([r[..., 1], -r[..., 0]], axis=-1)


def _unit_velocity(velocities: FloatArray, v_eps: float) -> FloatArray:
    speed = np.linalg.norm(velocities, axis=-1, keepdims=True)
    return np.where(speed > v_eps, velocities / np.where(speed > 0.0, speed, 1.0), 0.0)


def braking_part(velocities: ArrayLike, forces: ArrayLike, *, v_eps: float = 0.0) -> FloatArray:
    """The part of each force a brake can give, knowing only the velocity (point 1 above).

    ``F - max(0, F . v_hat) v_hat``: the projection onto the braking half-plane ``F . v <= 0``;
    a robot at rest (``|v| <= v_eps``) keeps its whole force (static friction holds it).

    Parameters
    ----------
    velocities, forces : array-like, shape (..., 2)
        Robot velocities (m/s) and forces (N), in one common frame.
    v_eps : float, keyword-only
        Rest speed, m/s.

    Returns
    -------
    ndarray, shape (..., 2)
        The achievable part, N.
    """
    v = np.asarray(velocities, dtype=float)
    f = np.asarray(forces, dtype=float)
    u = _unit_velocity(v, v_eps)
    along = np.maximum(np.sum(f * u, axis=-1, keepdims=True), 0.0)
    return np.asarray(f - along * u)


def compensation_direction(
    r_re: ArrayLike, velocities: ArrayLike, sign: float, *, v_eps: float = 0.0
) -> tuple[FloatArray, FloatArray]:
    """Each robot's best braking direction for a moment of sign ``sign``, and its capacity.

    The unit vector ``d_i`` maximising ``sign * d_i . p_i`` over the braking half-plane
    ``d . v_i <= 0`` (:func:`moment_arm`): ``sign p_i / |p_i|`` when that already brakes (or the
    robot is at rest), else the part of ``sign p_i`` across the motion. The capacity
    ``c_i = sign d_i . p_i >= 0`` (m) is the moment per newton the robot can add.

    Parameters
    ----------
    r_re : array-like, shape (n, 2)
        Lever arms, m.
    velocities : array-like, shape (n, 2)
        Robot velocities, same frame, m/s.
    sign : float
        Sign of the moment wanted (+1 counter-clockwise, -1 clockwise, 0 none).
    v_eps : float, keyword-only
        Rest speed, m/s.

    Returns
    -------
    directions : ndarray, shape (n, 2)
        ``d_i`` (zero rows where the capacity is 0).
    capacity : ndarray, shape (n,)
        ``c_i``, m.
    """
    s = float(np.sign(sign))
    g = s * moment_arm(r_re)
    u = _unit_velocity(np.asarray(velocities, dtype=float), v_eps)
    along = np.maximum(np.sum(g * u, axis=-1, keepdims=True), 0.0)
    g = g - along * u
    norm = np.linalg.norm(g, axis=-1)
    # Below this the direction is rounding noise (a lever arm parallel to the wrong-way motion).
    ok = norm > 1e-12 * (1.0 + np.linalg.norm(np.asarray(r_re, dtype=float), axis=-1))
    d = np.where(ok[..., None], g / np.where(ok, norm, 1.0)[..., None], 0.0)
    return np.asarray(d), np.asarray(np.where(ok, norm, 0.0))


def capacity_compensation(
    r_re: ArrayLike, velocities: ArrayLike, virtual_forces: ArrayLike, *, v_eps: float = 0.0
) -> tuple[FloatArray, float]:
    """Every robot's planned force: its achievable part plus its share of the missing moment.

    With ``B_i`` the braking part (:func:`braking_part`) of ``F_i``, the missing moment is
    ``N = sum_i p_i . (F_i - B_i)``; every robot with capacity ``c_i > 0`` adds the same force
    magnitude ``|N| / sum_j c_j`` along its direction ``d_i`` (:func:`compensation_direction`),
    so the planned forces ``G_i = B_i + |N| d_i / sum_j c_j`` stay in their braking half-planes
    and give exactly the moment of the virtual forces, ``sum_i p_i . G_i = sum_i p_i . F_i``,
    whenever some robot has capacity.

    Parameters
    ----------
    r_re, velocities, virtual_forces : array-like, shape (n, 2)
        Lever arms (m), velocities (m/s) and virtual forces of eq. 16 (N), in one frame.
    v_eps : float, keyword-only
        Rest speed, m/s.

    Returns
    -------
    planned : ndarray, shape (n, 2)
        ``G_i``, N.
    missing : float
        ``N``, N m.
    """
    r = check_array("r_re", r_re, last=(2,))
    v = check_array("velocities", velocities, last=(2,))
    f = check_array("virtual_forces", virtual_forces, last=(2,))
    if r.ndim != 2 or v.shape != r.shape or f.shape != r.shape:
        raise ValueError(
            f"r_re, velocities, virtual_forces: must all have shape (n, 2), got {r.shape}, {v.shape}, {f.shape}"
        )
    check_positive("v_eps", v_eps, allow_zero=True)
    base = braking_part(v, f, v_eps=v_eps)
    missing = float(np.sum((f - base) * moment_arm(r)))
    d, cap = compensation_direction(r, v, missing, v_eps=v_eps)
    total = float(np.sum(cap))
    if total <= 0.0 or missing == 0.0:
        return base, missing
    return np.asarray(base + (abs(missing) / total) * d), missing


def _nearest_on_polygon(poly: FloatArray, target: FloatArray) -> FloatArray:
    """Nearest point of a convex CCW polygon (m >= 1 vertices) to ``target``."""
    m = len(poly)
    if m == 1:
        return poly[0].copy()
    if m >= 3:
        edges = np.roll(poly, -1, axis=0) - poly
        if np.all(edges[:, 0] * (target[1] - poly[:, 1]) - edges[:, 1] * (target[0] - poly[:, 0]) >= 0.0):
            return target.copy()
    best, best_d = poly[0].copy(), math.inf
    for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        e = b - a
        ee = float(e @ e)
        t = 0.0 if ee == 0.0 else min(max(float((target - a) @ e) / ee, 0.0), 1.0)
        q = a + t * e
        dist = float((target - q) @ (target - q))
        if dist < best_d:
            best, best_d = q, dist
    return best


def moment_preserving_projection(polygon: ArrayLike, target: ArrayLike, arm: ArrayLike) -> FloatArray:
    """The point of a convex polygon that keeps the target's moment ``target . arm``.

    Among the polygon's points ``F`` with ``F . arm`` closest to ``target . arm`` (equal when
    the polygon reaches that moment), the one nearest to ``target``. With a zero arm it is the
    plain nearest point (eq. 10's rule).

    Parameters
    ----------
    polygon : array-like, shape (m, 2)
        Convex polygon, counter-clockwise vertices (m = 1 point, m = 2 segment allowed), N.
    target : array-like, shape (2,)
        Planned force, N.
    arm : array-like, shape (2,)
        Moment arm ``p`` (:func:`moment_arm`) in the polygon's frame, m.

    Returns
    -------
    ndarray, shape (2,)
        A point of the polygon, N.
    """
    poly = np.asarray(polygon, dtype=float).reshape(-1, 2)
    x = np.asarray(target, dtype=float)
    p = np.asarray(arm, dtype=float)
    pn = float(np.hypot(p[0], p[1]))
    if len(poly) == 1 or pn == 0.0:
        return _nearest_on_polygon(poly, x)
    u = p / pn
    w = np.array([-u[1], u[0]])
    vals = poly @ u
    level = min(max(float(x @ u), float(vals.min())), float(vals.max()))
    lams: list[float] = []
    nxt = np.roll(poly, -1, axis=0)
    for a, b, fa, fb in zip(poly, nxt, vals - level, np.roll(vals, -1) - level, strict=True):
        if fa == 0.0:
            lams.append(float(a @ w))
        elif fa * fb < 0.0:
            lams.append(float((a + (b - a) * (fa / (fa - fb))) @ w))
    lam = min(max(float(x @ w), min(lams)), max(lams))
    return np.asarray(level * u + lam * w)


def moment_weighted_projection(polygon: ArrayLike, target: ArrayLike, arm: ArrayLike, priority: float) -> FloatArray:
    """The polygon point nearest to ``target`` in the metric ``I + priority u u^T``, ``u = arm/|arm|``.

    The force error along the moment arm (the part that changes the moment about the
    representative point) counts ``1 + priority`` times: ``priority = 0`` is eq. 10's nearest
    point, ``priority = inf`` is :func:`moment_preserving_projection`.

    Parameters
    ----------
    polygon : array-like, shape (m, 2)
        Convex polygon, counter-clockwise vertices, N.
    target : array-like, shape (2,)
        Planned force, N.
    arm : array-like, shape (2,)
        Moment arm (:func:`moment_arm`) in the polygon's frame, m.
    priority : float
        ``>= 0``, dimensionless.

    Returns
    -------
    ndarray, shape (2,)
    """
    p = np.asarray(arm, dtype=float)
    pn = float(np.hypot(p[0], p[1]))
    if math.isinf(priority):
        return moment_preserving_projection(polygon, target, arm)
    poly = np.asarray(polygon, dtype=float).reshape(-1, 2)
    x = np.asarray(target, dtype=float)
    if pn == 0.0 or priority == 0.0:
        return _nearest_on_polygon(poly, x)
    u = p / pn
    # S = (I + priority u u^T)^(1/2) maps the metric to the Euclidean one; a linear map with
    # det > 0 keeps the polygon convex and counter-clockwise.
    g = math.sqrt(1.0 + priority) - 1.0
    S = np.eye(2) + g * np.outer(u, u)
    S_inv = np.eye(2) + (1.0 / (1.0 + g) - 1.0) * np.outer(u, u)
    return np.asarray(S_inv @ _nearest_on_polygon(poly @ S.T, S @ x))


class CapacityController(RobotController):
    """Ours: :func:`capacity_compensation` planned from this robot's estimate, realised on its
    exact polygon by :func:`moment_weighted_projection` with :attr:`moment_priority`."""

    name = "capacity"
    #: Weight of the moment in the realisation (0: eq. 10's nearest point, inf: exact moment).
    moment_priority: ClassVar[float] = math.inf

    def __init__(self, plan: Plan, index: int) -> None:
        super().__init__(plan, index)
        # The polygon depends on the wheel speeds only through their sign pattern (rest,
        # forward, backward per wheel), so it is computed once per pattern met.
        self._polygons: dict[tuple[int, ...], FloatArray] = {}

    def _polygon(self, wheel_speeds: FloatArray) -> FloatArray:
        eps = self.robot.speed_eps
        key = tuple(0 if abs(w) <= eps else (1 if w > 0 else 2) for w in wheel_speeds.tolist())
        poly = self._polygons.get(key)
        if poly is None:
            poly = feasible_force_polygon(self.robot, wheel_speeds)
            self._polygons[key] = poly
        return poly

    def virtual_force_world(self, est: ObjectEstimate, ref: Reference, obs: RobotObservation) -> FloatArray:
        """This robot's planned force ``G_k``, world frame."""
        forces = self.all_virtual_forces(est, ref)
        planned, _ = capacity_compensation(
            self.plan.r_re,
            object_frame(est.heading, est.robot_velocities),
            object_frame(est.heading, forces),
            v_eps=self.plan.v_eps,
        )
        return world_frame(est.heading, planned[self.index])

    def brake_target(self, force_robot: FloatArray, obs: RobotObservation, est: ObjectEstimate) -> FloatArray:
        """Keep the planned moment on the exact polygon of this robot's current motion."""
        arm_world = world_from_body(est.heading, moment_arm(self.plan.r_re[self.index]))
        arm_robot = body_from_world(est.own_yaw, arm_world)
        poly = self._polygon(np.asarray(obs.wheel_speeds, dtype=float))
        return moment_weighted_projection(poly, force_robot, arm_robot, self.moment_priority)
