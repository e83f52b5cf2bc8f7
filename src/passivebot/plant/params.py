"""Parameters of the plant: object, robots, brakes, sensors (frozen, validated dataclasses).

Every dataclass checks its fields in ``__post_init__`` and raises ``ValueError`` naming the
field and the bad value; inner code trusts them. Derived quantities (the object's inertia from
its size, the robots' body-frame inertia with the wheels) are properties.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from passivebot.errors import check_array, check_positive
from passivebot.kinematics import OmniRobot

__all__ = [
    "BrakeFailure",
    "ObjectParams",
    "PlantParams",
    "RobotParams",
    "SensorParams",
]

FloatArray = NDArray[np.float64]


def _points(name: str, value: Any, *, min_count: int) -> tuple[tuple[float, float], ...]:
    """A sequence of 2-D points as a tuple of float pairs, shape (m, 2) with m >= min_count."""
    arr = check_array(name, value, last=(2,))
    if arr.ndim != 2 or arr.shape[0] < min_count:
        raise ValueError(f"{name}: must have shape (m, 2) with m >= {min_count}, got shape {arr.shape}")
    return tuple((float(p[0]), float(p[1])) for p in arr)


def _nonneg(name: str, value: Any) -> float:
    return check_positive(name, value, allow_zero=True)


@dataclass(frozen=True)
class ObjectParams:
    """The carried object, a rigid planar body.

    Its representative point is its centre of mass (eq. 11), the origin of the object frame.

    Parameters
    ----------
    mass : float
        Object mass ``m_o``, kg (> 0).
    inertia : float, optional
        Yaw inertia about the centre of mass, kg m² (> 0). Give either ``inertia`` or ``size``.
    size : tuple of float, optional
        ``(length, width)`` of a uniform rectangle, m; then ``inertia = m (l² + w²) / 12``.
    """

    mass: float = 20.0
    inertia: float | None = None
    size: tuple[float, float] | None = (1.6, 0.6)

    def __post_init__(self) -> None:
        object.__setattr__(self, "mass", check_positive("mass", self.mass))
        if self.inertia is not None and self.size is not None:
            raise ValueError(
                f"inertia: give either inertia or size, not both (inertia={self.inertia!r}, size={self.size!r})"
            )
        if self.inertia is None and self.size is None:
            raise ValueError("inertia: give either inertia or size, got neither")
        if self.inertia is not None:
            object.__setattr__(self, "inertia", check_positive("inertia", self.inertia))
        if self.size is not None:
            arr = check_array("size", self.size)
            if arr.shape != (2,) or np.any(arr <= 0):
                raise ValueError(f"size: must be (length, width) with both > 0, got {self.size!r}")
            object.__setattr__(self, "size", (float(arr[0]), float(arr[1])))

    @property
    def yaw_inertia(self) -> float:
        """Yaw inertia about the centre of mass, kg m² (given, or from the rectangle's size)."""
        if self.inertia is not None:
            return float(self.inertia)
        assert self.size is not None
        length, width = self.size
        return self.mass * (length**2 + width**2) / 12.0


@dataclass(frozen=True)
class RobotParams:
    """One passive robot: wheel layout, mass properties and passive losses.

    Parameters
    ----------
    robot : OmniRobot
        Wheel layout and brakes (default: the paper's PRP).
    mass : float
        Robot mass, kg (> 0), wheels included; its centre of mass is the robot centre.
    inertia : float
        Robot yaw inertia about its centre, kg m² (> 0), wheels' yaw included.
    wheel_inertia : float
        Spin inertia of each wheel about its axle, kg m² (>= 0).
    rolling_resistance : float
        Viscous rolling resistance ``b`` per wheel: torque ``-b phi_dot``, N m s/rad (>= 0).
    joint_friction : float
        Viscous friction of the free joint on ``psi_k - theta_o``, N m s/rad (>= 0).
    """

    robot: OmniRobot = field(default_factory=OmniRobot)
    mass: float = 12.0
    inertia: float = 0.25
    wheel_inertia: float = 0.0
    rolling_resistance: float = 0.0
    joint_friction: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.robot, OmniRobot):
            raise ValueError(f"robot: must be an OmniRobot, got {self.robot!r}")
        object.__setattr__(self, "mass", check_positive("mass", self.mass))
        object.__setattr__(self, "inertia", check_positive("inertia", self.inertia))
        for name in ("wheel_inertia", "rolling_resistance", "joint_friction"):
            object.__setattr__(self, name, _nonneg(name, getattr(self, name)))

    @property
    def body_inertia(self) -> FloatArray:
        """Body-frame inertia ``M_b`` (3, 3) of robot and wheel spin, for ``nu = (v_x, v_y, omega)``.

        ``T = ½ nu^T M_b nu`` with ``M_b = diag(m, m, I) + I_w J_w^T J_w`` (the wheels spin at
        ``phi_dot = J_w nu``).
        """
        jw = self.robot.wheel_jacobian
        return np.diag([self.mass, self.mass, self.inertia]) + self.wheel_inertia * (jw.T @ jw)


@dataclass(frozen=True)
class BrakeFailure:
    """A failed brake: from ``start_time`` on, its level no longer follows the command.

    Parameters
    ----------
    robot, wheel : int
        Which brake (0-based indices).
    mode : {"stuck_zero", "stuck_value"}
        ``stuck_zero``: the brake gives no torque; ``stuck_value``: its level stays at ``value``.
    value : float
        Level of a ``stuck_value`` brake, N m (0 <= value <= tau_max, checked by PlantParams).
    start_time : float
        Time of failure, s (>= 0).
    """

    robot: int
    wheel: int
    mode: Literal["stuck_zero", "stuck_value"] = "stuck_zero"
    value: float = 0.0
    start_time: float = 0.0

    def __post_init__(self) -> None:
        for name in ("robot", "wheel"):
            v = getattr(self, name)
            if not isinstance(v, int | np.integer) or isinstance(v, bool) or v < 0:
                raise ValueError(f"{name}: must be an integer >= 0, got {v!r}")
        if self.mode not in ("stuck_zero", "stuck_value"):
            raise ValueError(f"mode: must be 'stuck_zero' or 'stuck_value', got {self.mode!r}")
        object.__setattr__(self, "value", _nonneg("value", self.value))
        object.__setattr__(self, "start_time", _nonneg("start_time", self.start_time))


@dataclass(frozen=True)
class SensorParams:
    """Imperfections of the robots' own sensors (all zero: ideal sensors).

    Parameters
    ----------
    encoder_counts : int
        Wheel encoder counts per revolution (0: continuous angle).
    joint_encoder_counts : int
        Free-joint encoder counts per revolution (0: continuous angle).
    wheel_speed_noise : float
        Standard deviation of white noise on the reported wheel speeds, rad/s.
    joint_angle_noise : float
        Standard deviation of white noise on the reported joint angle, rad.
    odometry_increment_noise : float
        Standard deviation of white noise on each wheel-angle increment that odometry
        integrates, rad (a random-walk drift).
    odometry_radius_error : float
        Relative error of the wheel radius odometry assumes, ``r_assumed = r (1 + e)``
        (a systematic drift); must be > -1.
    encoder_dropout : float
        Probability in [0, 1) that one robot's observation is lost at a call of
        ``Plant.observe`` (reported with ``valid = False``), drawn independently per robot.
    """

    encoder_counts: int = 0
    joint_encoder_counts: int = 0
    wheel_speed_noise: float = 0.0
    joint_angle_noise: float = 0.0
    odometry_increment_noise: float = 0.0
    odometry_radius_error: float = 0.0
    encoder_dropout: float = 0.0

    def __post_init__(self) -> None:
        for name in ("encoder_counts", "joint_encoder_counts"):
            v = getattr(self, name)
            if not isinstance(v, int | np.integer) or isinstance(v, bool) or v < 0:
                raise ValueError(f"{name}: must be an integer >= 0, got {v!r}")
        for name in ("wheel_speed_noise", "joint_angle_noise", "odometry_increment_noise"):
            object.__setattr__(self, name, _nonneg(name, getattr(self, name)))
        e = self.odometry_radius_error
        if not (isinstance(e, int | float) and math.isfinite(e) and e > -1.0):
            raise ValueError(f"odometry_radius_error: must be a finite number > -1, got {e!r}")
        d = self.encoder_dropout
        if not (isinstance(d, int | float) and not isinstance(d, bool) and 0.0 <= d < 1.0):
            raise ValueError(f"encoder_dropout: must be a number in [0, 1), got {d!r}")
        object.__setattr__(self, "encoder_dropout", float(d))

    @property
    def ideal(self) -> bool:
        """True when no imperfection is switched on (observations use no randomness)."""
        return (
            self.encoder_counts == 0
            and self.joint_encoder_counts == 0
            and self.wheel_speed_noise == 0.0
            and self.joint_angle_noise == 0.0
            and self.odometry_increment_noise == 0.0
            and self.odometry_radius_error == 0.0
            and self.encoder_dropout == 0.0
        )


def _default_robots() -> tuple[RobotParams, ...]:
    return (RobotParams(), RobotParams())


@dataclass(frozen=True)
class PlantParams:
    """Everything the plant needs: object, robots and where they sit, handles, time step.

    Parameters
    ----------
    object : ObjectParams
        The carried object.
    robots : tuple of RobotParams, length n >= 1
        The robots; all must have the same number of wheels ``k`` (commands are (n, k)).
    attachments : sequence of (x, y), shape (n, 2)
        Robot centres (free joints) ``s_k`` in the object frame, m.
    handles : sequence of (x, y), shape (H, 2)
        Human handle points in the object frame, m (H >= 1).
    dt : float
        Time step ``h``, s (> 0).
    brake_time_constant : float
        First-order lag of the brake levels behind the commands, s (0: no lag).
    brake_failures : tuple of BrakeFailure
        Failed brakes.
    sensors : SensorParams
        Sensor imperfections.
    clip_commands : bool
        If True, commands outside ``[0, tau_max]`` are clipped; if False (default) they raise.
    """

    object: ObjectParams = field(default_factory=ObjectParams)
    robots: tuple[RobotParams, ...] = field(default_factory=_default_robots)
    attachments: tuple[tuple[float, float], ...] = ((-0.6, 0.0), (0.6, 0.0))
    handles: tuple[tuple[float, float], ...] = ((-0.8, 0.0),)
    dt: float = 1e-3
    brake_time_constant: float = 0.0
    brake_failures: tuple[BrakeFailure, ...] = ()
    sensors: SensorParams = field(default_factory=SensorParams)
    clip_commands: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.object, ObjectParams):
            raise ValueError(f"object: must be an ObjectParams, got {self.object!r}")
        robots = tuple(self.robots)
        if len(robots) < 1 or not all(isinstance(r, RobotParams) for r in robots):
            raise ValueError(f"robots: must be a non-empty sequence of RobotParams, got {self.robots!r}")
        object.__setattr__(self, "robots", robots)
        wheels = {r.robot.n_wheels for r in robots}
        if len(wheels) != 1:
            raise ValueError(f"robots: all robots must have the same number of wheels, got {sorted(wheels)}")
        att = _points("attachments", self.attachments, min_count=1)
        if len(att) != len(robots):
            raise ValueError(f"attachments: need one point per robot ({len(robots)}), got {len(att)}")
        object.__setattr__(self, "attachments", att)
        object.__setattr__(self, "handles", _points("handles", self.handles, min_count=1))
        object.__setattr__(self, "dt", check_positive("dt", self.dt))
        object.__setattr__(self, "brake_time_constant", _nonneg("brake_time_constant", self.brake_time_constant))
        failures = tuple(self.brake_failures)
        for f in failures:
            if not isinstance(f, BrakeFailure):
                raise ValueError(f"brake_failures: must hold BrakeFailure items, got {f!r}")
            if f.robot >= len(robots) or f.wheel >= robots[f.robot].robot.n_wheels:
                raise ValueError(f"brake_failures: no brake (robot={f.robot}, wheel={f.wheel})")
            tmax = robots[f.robot].robot.max_brake_torque
            if f.mode == "stuck_value" and f.value > tmax:
                raise ValueError(f"brake_failures: value must be <= tau_max={tmax}, got {f.value!r}")
        object.__setattr__(self, "brake_failures", failures)
        if not isinstance(self.sensors, SensorParams):
            raise ValueError(f"sensors: must be a SensorParams, got {self.sensors!r}")
        if not isinstance(self.clip_commands, bool):
            raise ValueError(f"clip_commands: must be a bool, got {self.clip_commands!r}")

    @property
    def n_robots(self) -> int:
        """Number of robots ``n``."""
        return len(self.robots)

    @property
    def n_wheels(self) -> int:
        """Wheels per robot ``k``."""
        return self.robots[0].robot.n_wheels

    @property
    def n_dof(self) -> int:
        """Degrees of freedom ``n + 3`` of ``q = (x_o, y_o, theta_o, psi_1 ... psi_n)``."""
        return self.n_robots + 3

    @property
    def total_mass(self) -> float:
        """Object plus robot masses, kg."""
        return self.object.mass + sum(r.mass for r in self.robots)

    @property
    def max_brake_torques(self) -> FloatArray:
        """``tau_max`` of every brake, shape (n, k), N m."""
        return np.array([[r.robot.max_brake_torque] * self.n_wheels for r in self.robots])
