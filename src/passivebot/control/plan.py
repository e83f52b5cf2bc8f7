"""What every robot knows in advance (the plan) and the desired motion it implies.

The desired pose of the object is the path point nearest to the representative point, with the
tangent heading there (or an orientation profile). Robot ``i`` should then be at
``p_d + R(theta_d) s_i``.

Desired velocity (our choice, the paper does not print one): the desired point slides along the
path at the object's own speed along the tangent, ``s_dot = v_o . t(s)`` (0 at a path end when
moving outwards), so the derivative term of eq. 15 damps the lateral and rotational errors but
never brakes the human's progress along the path. The desired heading turns at
``theta_d_dot = (d theta_d / ds) s_dot`` (``kappa s_dot`` for the tangent), and robot ``i``'s
desired velocity is ``s_dot t + theta_d_dot R(theta_d + pi/2) s_i``, the rigid motion of the
desired pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from passivebot.control.virtual import as_gain
from passivebot.errors import check_array, check_positive
from passivebot.kinematics import OmniRobot, _world_from_body
from passivebot.path import OrientationProfile, Path

__all__ = ["DiagnosedFault", "HeadingProfile", "Plan", "Reference", "SpeedLimit", "rigid_points", "rigid_velocities"]

FloatArray = NDArray[np.float64]


@runtime_checkable
class HeadingProfile(Protocol):
    """Any desired-heading law: ``heading(s)`` (rad) and its slope ``rate(s)`` (rad/m)."""

    def heading(self, s: Any) -> Any: ...  # pragma: no cover - protocol

    def rate(self, s: Any) -> Any: ...  # pragma: no cover - protocol


def rigid_points(position: ArrayLike, heading: float, attachments: ArrayLike) -> FloatArray:
    """World positions of body-fixed points ``p + R(theta) s_i``, shape (n, 2), m.

    Parameters
    ----------
    position : array-like, shape (2,)
        Origin of the body frame (the representative point), world frame, m.
    heading : float
        Body heading, rad.
    attachments : array-like, shape (n, 2)
        Points ``s_i`` in the body frame, m.
    """
    return np.asarray(np.asarray(position, dtype=float) + _world_from_body(heading, attachments))


def rigid_velocities(velocity: ArrayLike, rate: float, heading: float, attachments: ArrayLike) -> FloatArray:
    """World velocities of body-fixed points ``v + omega R(theta + pi/2) s_i``, shape (n, 2), m/s.

    Parameters
    ----------
    velocity : array-like, shape (2,)
        Velocity of the body-frame origin, world frame, m/s.
    rate : float
        Body yaw rate ``omega``, rad/s.
    heading : float
        Body heading, rad.
    attachments : array-like, shape (n, 2)
        Points ``s_i`` in the body frame, m.
    """
    return np.asarray(
        np.asarray(velocity, dtype=float) + rate * _world_from_body(heading + 0.5 * math.pi, attachments)
    )


@dataclass(frozen=True)
class Reference:
    """The desired motion at one instant.

    Attributes
    ----------
    s : float
        Arc length of the desired point, m.
    point : ndarray, shape (2,)
        Desired position of the representative point ``p_d``, world frame, m.
    heading : float
        Desired object heading ``theta_d`` (``G theta_red``), rad.
    s_dot : float
        Speed of the desired point along the path, m/s.
    heading_rate : float
        ``theta_d_dot``, rad/s.
    robot_positions : ndarray, shape (n, 2)
        Desired robot positions ``G q_rd_i``, m.
    robot_velocities : ndarray, shape (n, 2)
        Desired robot velocities ``G qdot_rd_i``, m/s.
    """

    s: float
    point: FloatArray
    heading: float
    s_dot: float
    heading_rate: float
    robot_positions: FloatArray
    robot_velocities: FloatArray


def _readonly(a: NDArray[Any]) -> NDArray[Any]:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class SpeedLimit:
    """A speed limit the brakes enforce: above ``speed`` every robot brakes the object at a
    bounded deceleration instead of tracking the path (a passive robot can always slow down).

    Parameters
    ----------
    speed : float
        Limit on the representative point's speed, m/s (> 0).
    deceleration : float
        Deceleration the brakes aim for above the limit, m/s² (> 0); the robots together ask
        for ``mass * deceleration`` against the velocity, so they never brake harder.
    mass : float
        Moving mass (object and robots), kg (> 0), from the plan's geometry.
    """

    speed: float
    deceleration: float
    mass: float

    def __post_init__(self) -> None:
        for name in ("speed", "deceleration", "mass"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))

    def braking_force(self, velocity: ArrayLike, n_robots: int) -> FloatArray | None:
        """One robot's share of the limiting force, world frame (2,), N; None at or below the limit.

        ``-(mass * deceleration / n) v / |v|``: the n robots together decelerate the moving mass
        at ``deceleration`` (when every share is feasible).
        """
        v = np.asarray(velocity, dtype=float)
        speed = math.hypot(float(v[0]), float(v[1]))
        if not speed > self.speed:  # NaN-safe: no limit on a bad estimate
            return None
        return np.asarray(-(self.mass * self.deceleration / n_robots) * v / speed)

    def stop_distance(self, initial_speed: float, deceleration: float | None = None) -> float:
        """Closed form ``(v0² - v_lim²) / (2 a)``: the distance travelled from ``initial_speed``
        down to the limit at a constant deceleration ``a`` (default :attr:`deceleration`), m."""
        a = self.deceleration if deceleration is None else check_positive("deceleration", deceleration)
        v0 = check_positive("initial_speed", initial_speed, allow_zero=True)
        return max(0.0, (v0 * v0 - self.speed * self.speed) / (2.0 * a))


@dataclass(frozen=True)
class DiagnosedFault:
    """A brake failure declared in the shared plan (a diagnosed fault, known to every robot).

    Parameters
    ----------
    robot, wheel : int
        Which brake, indices (>= 0).
    level : float
        The magnitude it is stuck at, N m (0 = gives nothing).
    at : float
        From when, s (>= 0).
    """

    robot: int
    wheel: int
    level: float = 0.0
    at: float = 0.0

    def __post_init__(self) -> None:
        for name in ("robot", "wheel"):
            v = getattr(self, name)
            if not isinstance(v, int | np.integer) or isinstance(v, bool) or v < 0:
                raise ValueError(f"{name}: must be an integer >= 0, got {v!r}")
        object.__setattr__(self, "level", check_positive("level", self.level, allow_zero=True))
        object.__setattr__(self, "at", check_positive("at", self.at, allow_zero=True))


@dataclass(frozen=True, eq=False)
class Plan:
    """Shared plan: what every robot knows before the run (never another robot's state).

    Parameters
    ----------
    robots : tuple of OmniRobot, length n >= 1
        Wheel layout and brakes of every robot.
    attachments : array-like, shape (n, 2)
        Free-joint position ``s_i`` of each robot in the object frame, m; ``r_re_i = -s_i``.
    path : passivebot.path.Path
        Desired path of the representative point (e.g. :func:`passivebot.path.paper_path`).
    kp : float or array-like, shape (2, 2)
        ``K_p`` of eqs. 15–16, N/m (stored as a read-only (2, 2) array).
    kd : float or array-like, shape (2, 2)
        ``K_d`` of eqs. 15–16, N s/m.
    orientation : passivebot.path.OrientationProfile or HeadingProfile or None
        Desired heading along the path; None (the default) is the tangent, the paper's choice.
    control_period : float
        Controller period, s (> 0).
    v_eps : float
        Speed at or below which a robot counts as at rest for eq. 18, m/s (>= 0).
    speed_limit : SpeedLimit or None
        Enforced by every braking controller (:meth:`RobotController.step`); None: no limit.
    faults : tuple of DiagnosedFault
        Brake failures every robot knows of (our controller compensates them).

    Raises
    ------
    ValueError
        Naming the field and the bad value.
    """

    robots: tuple[OmniRobot, ...]
    attachments: FloatArray
    path: Path
    kp: FloatArray = field(default_factory=lambda: 400.0 * np.eye(2))
    kd: FloatArray = field(default_factory=lambda: 150.0 * np.eye(2))
    orientation: OrientationProfile | HeadingProfile | None = None
    control_period: float = 1e-3
    v_eps: float = 1e-3
    speed_limit: SpeedLimit | None = None
    faults: tuple[DiagnosedFault, ...] = ()

    def __post_init__(self) -> None:
        robots = tuple(self.robots) if isinstance(self.robots, list | tuple) else None
        if not robots or not all(isinstance(r, OmniRobot) for r in robots):
            raise ValueError(f"robots: must be a non-empty tuple of OmniRobot, got {self.robots!r}")
        object.__setattr__(self, "robots", robots)
        att = check_array("attachments", self.attachments, last=(2,))
        if att.shape != (len(robots), 2):
            raise ValueError(f"attachments: must have shape ({len(robots)}, 2) (one per robot), got shape {att.shape}")
        object.__setattr__(self, "attachments", _readonly(att))
        if not isinstance(self.path, Path):
            raise ValueError(f"path: must be a passivebot.path.Path, got {self.path!r}")
        if self.orientation is not None and not isinstance(self.orientation, OrientationProfile | HeadingProfile):
            raise ValueError(
                f"orientation: must be None, an OrientationProfile or have heading(s) and rate(s), "
                f"got {self.orientation!r}"
            )
        object.__setattr__(self, "kp", as_gain("kp", self.kp))
        object.__setattr__(self, "kd", as_gain("kd", self.kd))
        object.__setattr__(self, "control_period", check_positive("control_period", self.control_period))
        object.__setattr__(self, "v_eps", check_positive("v_eps", self.v_eps, allow_zero=True))
        if self.speed_limit is not None and not isinstance(self.speed_limit, SpeedLimit):
            raise ValueError(f"speed_limit: must be None or a SpeedLimit, got {self.speed_limit!r}")
        faults = tuple(self.faults) if isinstance(self.faults, list | tuple) else None
        if faults is None or not all(isinstance(f, DiagnosedFault) for f in faults):
            raise ValueError(f"faults: must be a tuple of DiagnosedFault, got {self.faults!r}")
        for f in faults:
            if f.robot >= len(robots) or f.wheel >= robots[f.robot].n_wheels:
                raise ValueError(f"faults: no brake (robot={f.robot}, wheel={f.wheel})")
            if f.level > robots[f.robot].max_brake_torque:
                tmax = robots[f.robot].max_brake_torque
                raise ValueError(f"faults: level must be <= tau_max={tmax}, got {f.level!r}")
        object.__setattr__(self, "faults", faults)

    @property
    def n_robots(self) -> int:
        """Number of robots ``n``."""
        return len(self.robots)

    @property
    def r_re(self) -> FloatArray:
        """``r_re_i = -s_i``, from each robot to the representative point, shape (n, 2), m."""
        return np.asarray(-self.attachments)

    def desired_heading(self, s: float) -> tuple[float, float]:
        """Desired object heading at ``s`` and its slope ``d theta_d / ds``, (rad, rad/m).

        The slope is the path curvature for the tangent (None) and offset profiles, ``rate(s)``
        for a :class:`HeadingProfile`, and for a table profile the central difference over
        ``2e-6`` m (the exact slope of its linear interpolation away from the nodes).
        """
        o = self.orientation
        if o is None:
            return float(self.path.heading(s)), float(self.path.curvature(s))
        if isinstance(o, OrientationProfile):
            heading = float(o.desired_heading(self.path, s))
            if o.mode in ("tangent", "offset"):
                return heading, float(self.path.curvature(s))
            ds = 1e-6
            ahead = float(o.desired_heading(self.path, s + ds))
            behind = float(o.desired_heading(self.path, s - ds))
            return heading, (ahead - behind) / (2.0 * ds)
        return float(o.heading(s)), float(o.rate(s))

    def reference(self, position: ArrayLike, velocity: ArrayLike, s_hint: float | None = None) -> Reference:
        """The desired motion for an object at ``position`` moving at ``velocity``.

        Parameters
        ----------
        position : array-like, shape (2,)
            (Estimated) representative point, world frame, m.
        velocity : array-like, shape (2,)
            (Estimated) velocity of the representative point, world frame, m/s.
        s_hint : float, optional
            Previous arc length, so a path that comes back near itself does not jump.

        Returns
        -------
        Reference
        """
        p = np.asarray(position, dtype=float)
        v = np.asarray(velocity, dtype=float)
        s = float(self.path.nearest(p, s_hint))
        point = np.asarray(self.path.point(s), dtype=float)
        t = np.asarray(self.path.tangent(s), dtype=float)
        s_dot = float(v @ t)
        # At an end the nearest point stays put while the object moves outwards.
        if not self.path.closed and (
            (s <= 0.0 and s_dot < 0.0) or (s >= float(self.path.length) and s_dot > 0.0)
        ):
            s_dot = 0.0
        heading, slope = self.desired_heading(s)
        rate = slope * s_dot
        return Reference(
            s=s,
            point=point,
            heading=heading,
            s_dot=s_dot,
            heading_rate=rate,
            robot_positions=rigid_points(point, heading, self.attachments),
            robot_velocities=rigid_velocities(s_dot * t, rate, heading, self.attachments),
        )
