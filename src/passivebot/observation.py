"""What one robot's own sensors report: the only input of a robot controller.

This module sits below both the plant (which produces observations) and the controllers (which
consume them), so neither imports the other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["RobotObservation"]


@dataclass(frozen=True)
class RobotObservation:
    """One robot's sensor readings at one instant.

    It holds nothing about any other robot, nor the object's true state: a controller that
    receives it cannot read another robot's state.

    Attributes
    ----------
    index : int
        The robot's index ``k`` (0-based), so it can find itself in the shared plan.
    t : float
        Time stamp, s.
    wheel_angles : ndarray, shape (k_wheels,)
        Wheel encoder angles, rad.
    wheel_speeds : ndarray, shape (k_wheels,)
        Wheel encoder speeds ``phi_dot``, rad/s.
    joint_angle : float
        Free-joint encoder: the robot's yaw relative to the object, ``psi_k - theta_o``, rad.
    odometry : ndarray, shape (3,)
        The robot's pose ``(x, y, psi)`` in the world frame, integrated from its own wheel
        encoders from its known start pose (it drifts when the sensors are imperfect).
    valid : bool
        False when a sensor dropped out; the controller must then command a safe output.
    """

    index: int
    t: float
    wheel_angles: NDArray[np.float64]
    wheel_speeds: NDArray[np.float64]
    joint_angle: float
    odometry: NDArray[np.float64]
    valid: bool = True
