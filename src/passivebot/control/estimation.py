"""One robot's estimate of the object and of every robot, from its own sensors only.

Robot ``k`` reads its odometry pose ``(x_k, y_k, psi_k)``, its wheel speeds and its free-joint
angle ``joint = psi_k - theta_o``. Then

* ``theta_o = psi_k - joint`` and ``p_o = p_k - R(theta_o) s_k`` (rigid attachment);
* its body velocity ``(v_x, v_y, omega_k) = J_w^+ phi_dot`` (exact for three wheels) gives
  ``v_k = R(psi_k) (v_x, v_y)``;
* ``theta_o_dot = omega_k - joint_dot``, with ``joint_dot`` the backward difference of two
  consecutive joint readings (0 on the first reading after a reset). For a plant stepped by
  ``q+ = q + h v+`` and read every step this difference is the joint rate of the new state
  exactly, up to rounding; a noisy encoder makes it noisy, which is why the estimator keeps
  one previous sample only (no filter lag on the orientation loop);
* the object velocity ``v_o = v_k - theta_o_dot R(theta_o + pi/2) s_k`` and every robot's
  position and velocity from the rigid-object relation (the paper's assumption, Section IV).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from passivebot.control.plan import Plan, rigid_points, rigid_velocities
from passivebot.kinematics import _world_from_body
from passivebot.observation import RobotObservation

__all__ = ["ObjectEstimate", "ObjectEstimator", "estimate_object", "wrap_angle"]

FloatArray = NDArray[np.float64]


def wrap_angle(angle: float) -> float:
    """An angle in ``[-pi, pi)``, rad."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class ObjectEstimate:
    """Robot ``k``'s estimate of the object and of all robots, world frame.

    Attributes
    ----------
    position : ndarray, shape (2,)
        Representative point ``p_o``, m.
    heading : float
        Object heading ``theta_o``, rad.
    velocity : ndarray, shape (2,)
        ``dp_o/dt``, m/s.
    rate : float
        ``theta_o_dot``, rad/s.
    robot_positions : ndarray, shape (n, 2)
        ``G q_r_i`` of every robot, m.
    robot_velocities : ndarray, shape (n, 2)
        ``G qdot_r_i`` of every robot, m/s.
    own_yaw : float
        The estimating robot's yaw ``psi_k`` (from its odometry), rad.
    own_body_velocity : ndarray, shape (3,)
        Its body velocity ``(v_x, v_y, omega)`` from the wheel encoders.
    """

    position: FloatArray
    heading: float
    velocity: FloatArray
    rate: float
    robot_positions: FloatArray
    robot_velocities: FloatArray
    own_yaw: float
    own_body_velocity: FloatArray


def estimate_object(plan: Plan, obs: RobotObservation, joint_rate: float) -> ObjectEstimate:
    """The rigid-object estimate from one robot's observation and its joint rate.

    Parameters
    ----------
    plan : Plan
        Shared plan (attachments and robot layouts).
    obs : RobotObservation
        Robot ``obs.index``'s own readings.
    joint_rate : float
        ``d(joint_angle)/dt``, rad/s (see :class:`ObjectEstimator`).

    Returns
    -------
    ObjectEstimate

    Raises
    ------
    TypeError
        If ``plan`` is not a :class:`Plan` or ``obs`` not a :class:`RobotObservation`.
    """
    # Two isinstance checks (~0.1 us): a foreign object fails here, not as an AttributeError.
    if not isinstance(plan, Plan):
        raise TypeError(f"plan: must be a Plan, got {type(plan).__name__}")
    if not isinstance(obs, RobotObservation):
        raise TypeError(f"obs: must be a RobotObservation, got {type(obs).__name__}")
    k = obs.index
    robot = plan.robots[k]
    x, y, psi = (float(c) for c in obs.odometry)
    theta = psi - float(obs.joint_angle)
    s_k = plan.attachments[k]
    p_o = np.array([x, y]) - _world_from_body(theta, s_k)
    nu = robot.body_velocity(obs.wheel_speeds)
    v_k = _world_from_body(psi, nu[:2])
    rate = float(nu[2]) - joint_rate
    v_o = v_k - rate * _world_from_body(theta + 0.5 * math.pi, s_k)
    return ObjectEstimate(
        position=p_o,
        heading=theta,
        velocity=v_o,
        rate=rate,
        robot_positions=rigid_points(p_o, theta, plan.attachments),
        robot_velocities=rigid_velocities(v_o, rate, theta, plan.attachments),
        own_yaw=psi,
        own_body_velocity=nu,
    )


class ObjectEstimator:
    """Stateful estimator of robot ``index``: it remembers only its own previous joint reading.

    Parameters
    ----------
    plan : Plan
    index : int
        The robot it runs on.
    """

    def __init__(self, plan: Plan, index: int) -> None:
        self.plan = plan
        self.index = index
        self._last: tuple[float, float] | None = None

    def reset(self) -> None:
        """Forget the previous joint reading (after a start or a sensor dropout)."""
        self._last = None

    def update(self, obs: RobotObservation) -> ObjectEstimate:
        """Estimate from a new valid observation of this robot.

        The joint rate is the backward difference to the previous reading; it is 0 for the
        first reading and whenever the time stamp does not advance.
        """
        joint = float(obs.joint_angle)
        t = float(obs.t)
        rate = 0.0
        if self._last is not None and t > self._last[0]:
            rate = wrap_angle(joint - self._last[1]) / (t - self._last[0])
        self._last = (t, joint)
        return estimate_object(self.plan, obs, rate)
