"""Control layer: eqs. 15–30 and the per-robot controllers (imports no plant, no plotting).

``CONTROLLERS`` maps a name to a controller class; :func:`make_controller` builds one robot's
controller from the shared plan.
"""

from __future__ import annotations

from passivebot.control.controllers import (
    ControlOutput,
    DistributedController,
    FreeController,
    NonDistributedController,
    RobotController,
)
from passivebot.control.estimation import ObjectEstimate, ObjectEstimator, estimate_object
from passivebot.control.ours import (
    CapacityController,
    fault_compensation,
    moment_arm,
    moment_preserving_projection,
    moment_weighted_projection,
    signed_compensation,
)
from passivebot.control.paper import (
    cannot_generate,
    compensation_components,
    feasibility_angle,
    final_virtual_force,
    lever_angle,
    missing_moment,
    paper_compensation,
    share_magnitude,
    unachievable_force,
    world_compensation,
)
from passivebot.control.plan import DiagnosedFault, Plan, Reference, SpeedLimit
from passivebot.control.virtual import object_frame, virtual_force, world_frame

__all__ = [
    "CONTROLLERS",
    "CapacityController",
    "ControlOutput",
    "DiagnosedFault",
    "DistributedController",
    "FreeController",
    "NonDistributedController",
    "ObjectEstimate",
    "ObjectEstimator",
    "Plan",
    "Reference",
    "RobotController",
    "SpeedLimit",
    "cannot_generate",
    "compensation_components",
    "estimate_object",
    "fault_compensation",
    "feasibility_angle",
    "final_virtual_force",
    "lever_angle",
    "make_controller",
    "missing_moment",
    "moment_arm",
    "moment_preserving_projection",
    "moment_weighted_projection",
    "object_frame",
    "paper_compensation",
    "share_magnitude",
    "signed_compensation",
    "unachievable_force",
    "virtual_force",
    "world_compensation",
    "world_frame",
]

#: Every controller by name; each runs on one robot.
CONTROLLERS: dict[str, type[RobotController]] = {
    cls.name: cls
    for cls in (FreeController, NonDistributedController, DistributedController, CapacityController)
}


def make_controller(name: str, plan: Plan, index: int) -> RobotController:
    """Build robot ``index``'s controller ``name`` from the shared plan.

    Raises
    ------
    ValueError
        If ``name`` is not in :data:`CONTROLLERS` (the message lists the valid names).
    """
    try:
        cls = CONTROLLERS[name]
    except (KeyError, TypeError):
        raise ValueError(f"name: unknown controller {name!r}; valid names: {', '.join(sorted(CONTROLLERS))}") from None
    return cls(plan, index)
