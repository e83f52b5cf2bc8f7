"""The plant: object, passive robots on free joints, MR brakes, sensors (issue 3).

Public API: parameters (:class:`PlantParams`, :class:`ObjectParams`, :class:`RobotParams`,
:class:`SensorParams`, :class:`BrakeFailure`), the model (:class:`PlantModel`), the gym-like
:class:`Plant` with its immutable :class:`PlantState`, the velocity-level step and brake QP, and
the regularised-friction ODE used to cross-check them.

The scheme in one paragraph: coordinates ``q = (x_o, y_o, theta_o, psi_1..psi_n)``; each step
computes the free velocity ``v_f`` (human force, velocity-product terms, implicit viscous
losses), then the brake impulses of maximum dissipation (``|lambda_i| <= h c_i``, the box QP of
:mod:`passivebot.plant.brake_qp`, solved by daqp and polished to the exact ``v+``), then
``q+ = q + h v+``. The sign of every brake torque comes from the physics, so the brakes never
push; human work and dissipation are booked with ``v+`` so the energy balance closes to O(h).
For speed, run with ``OPENBLAS_NUM_THREADS=1``: the step is a chain of tiny dense operations.
"""

from passivebot.plant.brake_qp import REGULARISATION, BrakeImpulses, solve_brake_impulses
from passivebot.plant.model import Assembly, PlantModel
from passivebot.plant.ode import RegularisedSolution, regularised_dynamics, simulate_regularised
from passivebot.plant.params import BrakeFailure, ObjectParams, PlantParams, RobotParams, SensorParams
from passivebot.plant.plant import Plant, PlantState
from passivebot.plant.sensors import OdometryModel, quantise
from passivebot.plant.stepper import StepOutput, brake_levels, velocity_step

__all__ = [
    "REGULARISATION",
    "Assembly",
    "BrakeFailure",
    "BrakeImpulses",
    "ObjectParams",
    "OdometryModel",
    "Plant",
    "PlantModel",
    "PlantParams",
    "PlantState",
    "RegularisedSolution",
    "RobotParams",
    "SensorParams",
    "StepOutput",
    "brake_levels",
    "quantise",
    "regularised_dynamics",
    "simulate_regularised",
    "solve_brake_impulses",
    "velocity_step",
]
