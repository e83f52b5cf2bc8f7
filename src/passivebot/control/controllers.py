"""Per-robot controllers: each one runs on ONE robot and reads only that robot's sensors.

A controller is built from the shared :class:`~passivebot.control.plan.Plan` and its robot
index; :meth:`RobotController.step` accepts a :class:`~passivebot.observation.RobotObservation`
and nothing else. From it the controller estimates the object and every robot
(:mod:`passivebot.control.estimation`), evaluates its virtual force, and allocates its brakes
in its own robot frame (eq. 10, :func:`passivebot.brakes.allocate_brakes`).

Fast path: with numba (the ``fast`` extra), the ``distributed`` and ``capacity`` controllers on
a path of lines and arcs run each step as one compiled call
(:mod:`passivebot.control.fast_step`), with the same results (``tests/test_fast_control.py``);
this Python code is the reference and runs whenever the fast path does not cover a case.

Safe output: when the observation is invalid (``valid=False``) or holds a non-finite number,
or the computed force is not finite, the robot releases its brakes (all commands 0) and
forgets its joint-rate history. A released passive robot is a free caster: it cannot move by
itself, the human keeps full control of the object, and no stale estimate is acted upon.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar, Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

from passivebot.brakes import allocate_brakes
from passivebot.control.estimation import ObjectEstimate, ObjectEstimator
from passivebot.control.paper import _final_virtual_force, _paper_compensation, _world_compensation
from passivebot.control.plan import Plan, Reference
from passivebot.control.virtual import _object_frame, _virtual_force
from passivebot.kinematics import _body_from_world, _world_from_body
from passivebot.observation import RobotObservation

__all__ = [
    "ControlOutput",
    "DistributedController",
    "FreeController",
    "NonDistributedController",
    "RobotController",
]

FloatArray = NDArray[np.float64]

#: ``RobotController._fast`` before the first step: the fast path is chosen then (numba loads
#: late). False, not a fresh object, so that it survives pickling.
_UNBUILT: Any = False


T = TypeVar("T")


class _LastStep(Generic[T]):
    """``last_estimate`` / ``last_reference``: what the fast step left in its buffer is built
    into the record when first read (most steps never read it)."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.attr = "_" + name

    def __get__(self, obj: RobotController | None, owner: type | None = None) -> T | None:
        if obj is None:
            return None
        obj._materialise()
        value: T | None = getattr(obj, self.attr)
        return value

    def __set__(self, obj: RobotController, value: T | None) -> None:
        obj._materialise()
        setattr(obj, self.attr, value)


def _readonly(a: NDArray[np.float64]) -> NDArray[np.float64]:
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class ControlOutput:
    """What one robot's controller decides at one step.

    Attributes
    ----------
    commands : ndarray, shape (k,)
        Brake magnitudes ``|tau_i|`` in ``[0, tau_max]``, N m.
    virtual_force : ndarray, shape (2,)
        The final virtual force the robot aims at (eq. 15 or 30), world frame, N.
    brake_force : ndarray, shape (2,)
        ``F_w`` the brakes are set to give at the current wheel speeds, world frame, N.
    assist : ndarray, shape (2,)
        ``F_a = F_v - F_w`` left to the human (eq. 10), world frame, N.
    feasible : bool
        True when the virtual force lies in the feasible polygon.
    """

    commands: FloatArray
    virtual_force: FloatArray
    brake_force: FloatArray
    assist: FloatArray
    feasible: bool


class RobotController(ABC):
    """Base class: one robot's controller, driven by its own observations only.

    Parameters
    ----------
    plan : Plan
        The shared plan.
    index : int
        The robot this controller runs on, ``0 <= index < plan.n_robots``.

    Raises
    ------
    TypeError
        If ``plan`` is not a :class:`Plan`.
    ValueError
        If ``index`` is not a valid robot index.
    """

    name: ClassVar[str] = ""
    #: Whether :mod:`passivebot.control.fast_step` may cover this algorithm (it still checks
    #: that a subclass changes nothing); the others never load the compiled kernel.
    _fast_capable: ClassVar[bool] = False

    def __init__(self, plan: Plan, index: int) -> None:
        if not isinstance(plan, Plan):
            raise TypeError(f"plan: must be a Plan, got {type(plan).__name__}")
        if isinstance(index, bool) or not isinstance(index, int | np.integer) or not 0 <= index < plan.n_robots:
            raise ValueError(f"index: must be an int in [0, {plan.n_robots}), got {index!r}")
        self.plan = plan
        self.index = int(index)
        self.robot = plan.robots[self.index]
        self._estimator = ObjectEstimator(plan, self.index)
        self._s_hint: float | None = None
        self._fast: Any = _UNBUILT
        # The fast step leaves its estimate and reference in its buffer (self._pending) and
        # they are built only when read: most steps never read them.
        self._pending: Any = None
        self._last_estimate: ObjectEstimate | None = None
        self._last_reference: Reference | None = None

    def __getstate__(self) -> dict[str, Any]:
        # The compiled fast step cannot be pickled: it is chosen again at the next step.
        self._materialise()
        return {**self.__dict__, "_fast": _UNBUILT}

    def _materialise(self) -> None:
        if self._pending is not None:
            self._last_estimate, self._last_reference = self._pending.estimate_and_reference()
            self._pending = None

    #: The estimate of the last step (None after a reset or a safe output).
    last_estimate = _LastStep[ObjectEstimate]()
    #: The reference of the last step (None after a reset or a safe output).
    last_reference = _LastStep[Reference]()

    def reset(self) -> None:
        """Forget all history (start of a run)."""
        self._estimator.reset()
        self._s_hint = None
        self._pending = self._last_estimate = self._last_reference = None

    def safe_output(self) -> ControlOutput:
        """Brakes released, no force: what the robot does when it cannot trust its sensors."""
        z2 = _readonly(np.zeros(2))
        return ControlOutput(
            commands=_readonly(np.zeros(self.robot.n_wheels)),
            virtual_force=z2,
            brake_force=z2,
            assist=z2,
            feasible=False,
        )

    def _usable(self, obs: RobotObservation) -> bool:
        k = self.robot.n_wheels
        try:
            w = np.asarray(obs.wheel_speeds, dtype=float)
            od = np.asarray(obs.odometry, dtype=float)
            scalars = np.array([obs.joint_angle, obs.t], dtype=float)
        except (TypeError, ValueError):
            return False
        return bool(
            obs.valid
            and w.shape == (k,)
            and od.shape == (3,)
            and np.all(np.isfinite(w))
            and np.all(np.isfinite(od))
            and np.all(np.isfinite(scalars))
        )

    def step(self, obs: RobotObservation) -> ControlOutput:
        """One control step from this robot's own observation.

        Parameters
        ----------
        obs : RobotObservation
            Must be this robot's (``obs.index == self.index``).

        Returns
        -------
        ControlOutput

        Raises
        ------
        TypeError
            If ``obs`` is not a :class:`RobotObservation` (a controller reads nothing else).
        ValueError
            If ``obs`` belongs to another robot.
        """
        if not isinstance(obs, RobotObservation):
            raise TypeError(f"obs: must be a RobotObservation, got {type(obs).__name__}")
        if obs.index != self.index:
            raise ValueError(f"obs.index: this controller runs on robot {self.index}, got {obs.index!r}")
        fast = self._fast
        if fast is False:  # _UNBUILT
            fast = self._fast = None
            if self._fast_capable:
                from passivebot.control.fast_step import build

                fast = self._fast = build(self)
        if fast is not None:
            out = fast(self, obs)
            if out is not None:
                return out
        if not self._usable(obs):
            self.reset()
            return self.safe_output()
        est = self._estimator.update(obs)
        ref = self.plan.reference(est.position, est.velocity, self._s_hint)
        self._s_hint = ref.s
        self.last_estimate, self.last_reference = est, ref
        force_world = np.asarray(self.virtual_force_world(est, ref, obs), dtype=float)
        if force_world.shape != (2,) or not np.all(np.isfinite(force_world)):
            self.reset()
            return self.safe_output()
        limit = self.plan.speed_limit
        if limit is not None:
            # Above the limit safety wins over tracking: brake against the estimated velocity.
            braking = limit.braking_force(est.velocity, self.plan.n_robots)
            if braking is not None:
                force_world = braking
        return self._allocate(force_world, est, obs)

    @abstractmethod
    def virtual_force_world(self, est: ObjectEstimate, ref: Reference, obs: RobotObservation) -> FloatArray:
        """This robot's final virtual force, world frame, shape (2,), N (the algorithm)."""

    def brake_target(self, force_robot: FloatArray, obs: RobotObservation, est: ObjectEstimate) -> FloatArray:
        """The force handed to the allocation, robot frame; the paper hands the virtual force itself."""
        return force_robot

    def _allocate(self, force_world: FloatArray, est: ObjectEstimate, obs: RobotObservation) -> ControlOutput:
        psi = est.own_yaw
        f_robot = _body_from_world(psi, force_world)
        alloc = allocate_brakes(self.robot, obs.wheel_speeds, self.brake_target(f_robot, obs, est))
        brake_world = _world_from_body(psi, alloc.force)
        return ControlOutput(
            commands=_readonly(alloc.commands),
            virtual_force=_readonly(force_world),
            brake_force=_readonly(brake_world),
            assist=_readonly(force_world - brake_world),
            feasible=bool(np.all(np.abs(force_world - brake_world) <= 1e-9 * (1.0 + np.abs(force_world)))),
        )

    def all_virtual_forces(self, est: ObjectEstimate, ref: Reference) -> FloatArray:
        """Every robot's PD virtual force as this robot estimates it (eq. 16), world, (n, 2), N."""
        return _virtual_force(
            self.plan.kp, self.plan.kd, ref.robot_positions, est.robot_positions, ref.robot_velocities,
            est.robot_velocities,
        )


class FreeController(RobotController):
    """Brakes always released: the object moves only as the human pushes it (the baseline)."""

    name = "free"

    def step(self, obs: RobotObservation) -> ControlOutput:
        """Release the brakes (after the same input checks as every controller)."""
        if not isinstance(obs, RobotObservation):
            raise TypeError(f"obs: must be a RobotObservation, got {type(obs).__name__}")
        if obs.index != self.index:
            raise ValueError(f"obs.index: this controller runs on robot {self.index}, got {obs.index!r}")
        out = self.safe_output()
        return ControlOutput(out.commands, out.virtual_force, out.brake_force, out.assist, feasible=True)

    def virtual_force_world(self, est: ObjectEstimate, ref: Reference, obs: RobotObservation) -> FloatArray:
        """Zero: the free robot asks for nothing."""
        return np.zeros(2)


class NonDistributedController(RobotController):
    """Section III: the robot's own PD virtual force (eq. 15), allocated to its brakes (eq. 10)."""

    name = "nondistributed"

    def virtual_force_world(self, est: ObjectEstimate, ref: Reference, obs: RobotObservation) -> FloatArray:
        """Eq. 15 for this robot only."""
        k = self.index
        return _virtual_force(
            self.plan.kp, self.plan.kd, ref.robot_positions[k], est.robot_positions[k], ref.robot_velocities[k],
            est.robot_velocities[k],
        )


class DistributedController(RobotController):
    """Section IV exactly as written: eqs. 16–30 from this robot's own estimate of the object.

    The robot computes every robot's virtual force (eq. 16), takes them and the robots'
    velocities to its estimate of the object frame (eq. 17), finds who cannot generate theirs
    (eqs. 18–20), the missing moment (eq. 21), its equal share (eqs. 22–28), and adds its own
    compensation in the world frame (eqs. 29–30).
    """

    name = "distributed"
    _fast_capable = True

    def virtual_force_world(self, est: ObjectEstimate, ref: Reference, obs: RobotObservation) -> FloatArray:
        """Eq. 30 for this robot."""
        forces = self.all_virtual_forces(est, ref)
        comp = _paper_compensation(
            self.plan.r_re,
            _object_frame(est.heading, est.robot_velocities),
            _object_frame(est.heading, forces),
            self.plan.v_eps,
        )
        return _final_virtual_force(forces[self.index], _world_compensation(est.heading, comp[self.index]))
