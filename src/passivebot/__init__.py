"""passivebot: reference software for passive, brake-controlled mobile robots.

Import as ``import passivebot as pb``. The math layers (kinematics, brakes, control, plant)
import no plotting, CLI or middleware.
"""

from passivebot.brakes import (
    Allocation,
    allocate_brakes,
    feasible_force_polygon,
    motion_type,
    torque_bounds,
    zero_moment_torques,
)
from passivebot.kinematics import PRP_WHEEL_ANGLES, OmniRobot, body_from_world, cross2, rot2, world_from_body
from passivebot.observation import RobotObservation

__version__ = "0.1.0"

__all__ = [
    "PRP_WHEEL_ANGLES",
    "Allocation",
    "OmniRobot",
    "RobotObservation",
    "__version__",
    "allocate_brakes",
    "body_from_world",
    "cross2",
    "feasible_force_polygon",
    "motion_type",
    "rot2",
    "torque_bounds",
    "world_from_body",
    "zero_moment_torques",
]
