"""Robot layouts, the wheel Jacobian and frame changes (DESIGN.md conventions).

Conventions
-----------
* Planar, SI units, angles in radians.
* ``cross2(a, b) = a_x b_y - a_y b_x``; ``rot2(theta)`` is the 2-D rotation matrix.
* Robot frame: origin at the free joint (robot centre), x along the body axis. Body velocity
  ``nu = (v_x, v_y, omega)``.
* Wheel ``i`` sits at angle ``alpha_i`` on a circle of radius ``L_i`` with wheel radius ``r_i``;
  it rolls along the tangent ``(-sin alpha_i, cos alpha_i)``. Wheel speed ``phi_dot = J_w nu``
  with row ``i`` of ``J_w`` equal to ``(1/r_i)(-sin alpha_i, cos alpha_i, L_i)``.
* The paper's ``J`` maps wheel speeds to body velocity, so its ``(J^T)^{-1}`` is our ``J_w^T``:
  the braking wrench of torques ``tau`` is ``J_w^T tau`` (eq. 2) and its power is
  ``(J_w^T tau) . nu = tau . phi_dot``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from passivebot.errors import check_array, check_finite_array, check_vectors

__all__ = [
    "PRP_WHEEL_ANGLES",
    "OmniRobot",
    "body_from_world",
    "cross2",
    "rot2",
    "world_from_body",
]

FloatArray = NDArray[np.float64]

#: The paper's PRP: three omni wheels at 90°, 210°, 330° (radians).
PRP_WHEEL_ANGLES: tuple[float, float, float] = (math.pi / 2, 7 * math.pi / 6, 11 * math.pi / 6)


def cross2(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """2-D cross product ``a_x b_y - a_y b_x``, broadcast over leading dimensions.

    Parameters
    ----------
    a, b : array-like, shape (..., 2)
        Finite; their leading dimensions must broadcast.

    Raises
    ------
    ValueError
        On a non-finite value, a last dimension other than 2, or leading dimensions that do
        not broadcast.
    """
    return _cross2(*check_vectors(("a", "b"), a, b))


def _cross2(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Unchecked :func:`cross2`, for callers whose inputs are already valid."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    return np.asarray(a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0])


def rot2(theta: ArrayLike) -> FloatArray:
    """Rotation matrix ``R(theta)``, shape (2, 2) for one angle, (n, 2, 2) for n angles.

    Parameters
    ----------
    theta : float or array-like, shape (n,)
        Finite angle(s), rad.

    Raises
    ------
    ValueError
        On a non-finite angle or an array of more than one dimension.
    """
    th = check_array("theta", theta)
    if th.ndim > 1:
        raise ValueError(f"theta: must be a number or a 1-D array of angles, got shape {th.shape}")
    return _rot2(th)


def _rot2(theta: ArrayLike) -> FloatArray:
    """Unchecked :func:`rot2`, for angles of any shape: (..., 2, 2)."""
    th = np.asarray(theta, dtype=float)
    c, s = np.cos(th), np.sin(th)
    return np.stack([np.stack([c, -s], axis=-1), np.stack([s, c], axis=-1)], axis=-2)


def check_rotation(theta_name: str, theta: Any, vec_name: str, vec: Any) -> tuple[Any, FloatArray]:
    """The angle(s) and vectors of a frame change, checked; the angle as given when a float.

    ``vec`` must be finite with shape (..., 2); ``theta`` a finite number or an array of at
    most ``vec.ndim`` dimensions that broadcasts against ``vec``'s leading dimensions.
    """
    v = check_array(vec_name, vec, last=(2,))
    if _scalar_angle(theta):  # the controllers' case: keep the float for the math fast path
        return theta, v
    th = check_array(theta_name, theta)
    if th.ndim:
        try:
            np.broadcast_shapes(th.shape, v.shape[:-1])
        except ValueError:
            ok = False
        else:
            ok = th.ndim <= v.ndim
        if not ok:
            raise ValueError(
                f"{theta_name}: must be a number or an array of at most {v.ndim} dimensions that broadcasts "
                f"against the leading shape {v.shape[:-1]} of {vec_name}, got shape {th.shape}"
            )
    return th, v


def _scalar_angle(theta: Any) -> bool:
    # A finite plain angle: the controllers rotate one vector per call at every control step,
    # where math.cos/sin on floats cost a fraction of numpy's small-array calls (same values:
    # tests/test_fast.py checks math against numpy bit for bit).
    return (type(theta) is float or type(theta) is np.float64) and math.isfinite(theta)


def _rotate(theta: ArrayLike, vec: ArrayLike, sign: float) -> FloatArray:
    """``R(sign theta) v`` for v (..., 2): the same products and sums as the stacked form."""
    v = np.asarray(vec, dtype=float)
    if _scalar_angle(theta) and v.shape == (2,):
        c, s = math.cos(theta), math.sin(theta)  # type: ignore[arg-type]
        x, y = float(v[0]), float(v[1])
        if sign > 0:
            return np.array([c * x - s * y, s * x + c * y])
        return np.array([c * x + s * y, -s * x + c * y])
    ca: Any
    sa: Any
    if _scalar_angle(theta):  # one angle for many vectors: plain floats broadcast the same
        ca, sa = math.cos(theta), math.sin(theta)  # type: ignore[arg-type]
    else:
        th = np.asarray(theta, dtype=float)
        ca, sa = np.cos(th), np.sin(th)
    vx, vy = v[..., 0], v[..., 1]
    if sign > 0:
        first, second = ca * vx - sa * vy, sa * vx + ca * vy
    else:
        first, second = ca * vx + sa * vy, -sa * vx + ca * vy
    out = np.empty((*first.shape, 2))
    out[..., 0] = first
    out[..., 1] = second
    return out


def world_from_body(theta: ArrayLike, vec_body: ArrayLike) -> FloatArray:
    """Rotate a body-frame vector (..., 2) into the world frame: ``R(theta) v``.

    Parameters
    ----------
    theta : float or array-like
        Body heading(s), rad, finite; an array broadcasts against the leading dimensions of
        ``vec_body`` and has at most ``vec_body.ndim`` dimensions.
    vec_body : array-like, shape (..., 2)
        Finite body-frame vectors.

    Raises
    ------
    ValueError
        On a non-finite value or a shape that does not fit (see :func:`check_rotation`).
    """
    return _world_from_body(*check_rotation("theta", theta, "vec_body", vec_body))


def body_from_world(theta: ArrayLike, vec_world: ArrayLike) -> FloatArray:
    """Rotate a world-frame vector (..., 2) into the body frame: ``R(theta)^T v`` (eq. 17).

    Parameters and errors as :func:`world_from_body`.
    """
    return _body_from_world(*check_rotation("theta", theta, "vec_world", vec_world))


def _world_from_body(theta: ArrayLike, vec_body: ArrayLike) -> FloatArray:
    """Unchecked :func:`world_from_body`."""
    return _rotate(theta, vec_body, 1.0)


def _body_from_world(theta: ArrayLike, vec_world: ArrayLike) -> FloatArray:
    """Unchecked :func:`body_from_world`."""
    return _rotate(theta, vec_world, -1.0)


def _per_wheel(name: str, value: Any, k: int) -> tuple[float, ...]:
    """A positive scalar or a length-k sequence of positive floats, as a tuple of k floats."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(k, float(arr))
    if arr.shape != (k,):
        raise ValueError(f"{name}: must be a number or a sequence of {k} numbers, got {value!r}")
    check_finite_array(name, arr)
    if np.any(arr <= 0):
        raise ValueError(f"{name}: must be > 0, got {value!r}")
    return tuple(float(x) for x in arr)


@dataclass(frozen=True)
class OmniRobot:
    """A passive robot with ``k >= 3`` braked omni wheels on a circle.

    The defaults are the paper's PRP (Section II-A): three wheels at 90°, 210°, 330°, wheel
    radius 0.05 m, wheel distance 0.2 m from the centre, and the MR brake MRB-2107-3 with
    5.6 N m maximum torque.

    Parameters
    ----------
    wheel_angles : sequence of float, shape (k,)
        Angle of each wheel on the circle, radians.
    wheel_radius : float or sequence of float, shape (k,)
        Wheel radius ``r_i`` in m.
    wheel_distance : float or sequence of float, shape (k,)
        Distance ``L_i`` of each wheel from the robot centre, m.
    max_brake_torque : float
        ``tau_max`` in N m, the same for every brake.
    speed_eps : float
        A wheel with ``|phi_dot| <= speed_eps`` (rad/s) counts as at rest: its brake may hold
        either way (static friction).

    Raises
    ------
    ValueError
        On a non-finite or non-positive size, fewer than three wheels, or a layout whose wheel
        Jacobian has not full column rank (the wheels could not stop every body motion).
    """

    wheel_angles: tuple[float, ...] = PRP_WHEEL_ANGLES
    wheel_radius: float | tuple[float, ...] = 0.05
    wheel_distance: float | tuple[float, ...] = 0.2
    max_brake_torque: float = 5.6
    speed_eps: float = 1e-6
    # Per-wheel views, filled in __post_init__ (derived, never passed).
    radii: tuple[float, ...] = field(init=False, repr=False, compare=False)
    distances: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        angles = np.asarray(self.wheel_angles, dtype=float)
        if angles.ndim != 1 or angles.size < 3:
            raise ValueError(f"wheel_angles: need a sequence of at least 3 angles, got {self.wheel_angles!r}")
        check_finite_array("wheel_angles", angles)
        k = angles.size
        object.__setattr__(self, "wheel_angles", tuple(float(a) for a in angles))
        object.__setattr__(self, "radii", _per_wheel("wheel_radius", self.wheel_radius, k))
        object.__setattr__(self, "distances", _per_wheel("wheel_distance", self.wheel_distance, k))
        for name in ("max_brake_torque",):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {v!r}")
        if not (isinstance(self.speed_eps, int | float) and math.isfinite(self.speed_eps) and self.speed_eps >= 0):
            raise ValueError(f"speed_eps: must be a finite number >= 0, got {self.speed_eps!r}")
        jw = self.wheel_jacobian
        sv = np.linalg.svd(jw, compute_uv=False)
        if sv[-1] <= 1e-9 * sv[0]:
            raise ValueError(
                f"wheel_angles: layout {self.wheel_angles!r} is singular (wheel Jacobian rank < 3): "
                "the brakes could not resist every body motion"
            )

    def __getstate__(self) -> dict[str, Any]:
        # Private keys hold caches that other modules derive from the robot (e.g. the compiled
        # brake-allocation kernels, which cannot be pickled): rebuilt on first use instead.
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_")}

    @property
    def n_wheels(self) -> int:
        """Number of wheels ``k``."""
        return len(self.wheel_angles)

    @cached_property
    def wheel_jacobian(self) -> FloatArray:
        """``J_w``, shape (k, 3): wheel speeds (rad/s) from body velocity ``(v_x, v_y, omega)``."""
        a = np.asarray(self.wheel_angles)
        r = np.asarray(self.radii)
        L = np.asarray(self.distances)
        jw = np.stack([-np.sin(a) / r, np.cos(a) / r, L / r], axis=1)
        jw.setflags(write=False)
        return jw

    @cached_property
    def wheel_positions(self) -> FloatArray:
        """Wheel centres in the robot frame, shape (k, 2), m."""
        a = np.asarray(self.wheel_angles)
        L = np.asarray(self.distances)
        p = np.stack([L * np.cos(a), L * np.sin(a)], axis=1)
        p.setflags(write=False)
        return p

    @cached_property
    def body_from_wheels(self) -> FloatArray:
        """``J_w^+``, shape (3, k): body velocity from wheel speeds (read-only, computed once a robot)."""
        pinv = np.asarray(np.linalg.pinv(self.wheel_jacobian), dtype=float)
        pinv.setflags(write=False)
        return pinv

    def wheel_speeds(self, body_velocity: ArrayLike) -> FloatArray:
        """Wheel speeds ``J_w nu``, shape (..., k), from body velocity (..., 3)."""
        nu = np.asarray(body_velocity, dtype=float)
        return np.asarray(nu @ self.wheel_jacobian.T)

    def body_velocity(self, wheel_speeds: ArrayLike) -> FloatArray:
        """Body velocity (..., 3) from wheel speeds (..., k).

        Exact inverse for three wheels; the least-squares estimate ``J_w^+ phi_dot`` for more
        (what odometry uses when the wheel readings disagree).
        """
        w = np.asarray(wheel_speeds, dtype=float)
        return np.asarray(w @ self.body_from_wheels.T)

    def wrench(self, torques: ArrayLike) -> FloatArray:
        """Braking wrench ``(F_x, F_y, N) = J_w^T tau`` on the robot, body frame (eq. 2).

        Parameters
        ----------
        torques : array-like, shape (..., k)
            Signed brake torques on the wheels, N m.
        """
        tau = np.asarray(torques, dtype=float)
        return np.asarray(tau @ self.wheel_jacobian, dtype=float)
