"""The gym-like plant: ``reset`` → state, ``step(state, brake_commands, human_forces)`` → state.

The state is an immutable record; ``step`` is a function of it (randomness only from the
plant's explicit ``rng``, and only when the sensors are imperfect). Any controller can drive
it: it takes brake magnitudes ``c in [0, tau_max]`` (n, k) and world forces (H, 2) at the
handle points; the physics decides the sign of every brake torque.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from passivebot.errors import check_array
from passivebot.observation import RobotObservation
from passivebot.plant.model import PlantModel
from passivebot.plant.params import PlantParams
from passivebot.plant.sensors import OdometryModel
from passivebot.plant.stepper import StepOutput, brake_levels, velocity_step

__all__ = ["Plant", "PlantState"]

FloatArray = NDArray[np.float64]


def _seal(a: FloatArray) -> FloatArray:
    """Make a freshly computed array read-only (no copy: nothing else refers to it)."""
    a.setflags(write=False)
    return a


def _frozen(a: ArrayLike) -> FloatArray:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class PlantState:
    """The plant at one instant (arrays are read-only).

    Attributes
    ----------
    t : float
        Time, s.
    q, v : ndarray, shape (N,)
        ``(x_o, y_o, theta_o, psi_1..psi_n)`` and its rate (m, rad; m/s, rad/s).
    brake_levels : ndarray, shape (n, k)
        Brake levels after lag and failures during the last step, N m.
    torques : ndarray, shape (n, k)
        Signed brake torques applied during the last step, ``lambda / h``, N m.
    wheel_angles : ndarray, shape (n, k)
        True wheel angles, rad.
    wheel_speeds : ndarray, shape (n, k)
        Wheel speeds over the last step, ``W(q_prev) v`` (``W(q) v`` after reset), rad/s.
    odometry : ndarray, shape (n, 3)
        Each robot's dead-reckoned world pose from its own encoders.
    human_work, brake_dissipation, rolling_dissipation, joint_dissipation : float
        Cumulative energies since reset, J.
    step_count : int
    """

    t: float
    q: FloatArray
    v: FloatArray
    brake_levels: FloatArray
    torques: FloatArray
    wheel_angles: FloatArray
    wheel_speeds: FloatArray
    odometry: FloatArray
    human_work: float = 0.0
    brake_dissipation: float = 0.0
    rolling_dissipation: float = 0.0
    joint_dissipation: float = 0.0
    step_count: int = 0

    @property
    def dissipation(self) -> float:
        """Total physical dissipation (brakes + rolling + joints) since reset, J."""
        return self.brake_dissipation + self.rolling_dissipation + self.joint_dissipation


class Plant:
    """Object, robots, free joints and MR brakes, stepped at ``params.dt``.

    Parameters
    ----------
    params : PlantParams
    rng : numpy.random.Generator, optional
        Source of sensor noise; required when ``params.sensors`` has noise.

    Examples
    --------
    >>> plant = Plant(PlantParams())
    >>> s = plant.reset(v0=[0.3, 0, 0, 0, 0])
    >>> s = plant.step(s, np.full((2, 3), 1.0), np.zeros((1, 2)))
    >>> bool(plant.kinetic_energy(s) < 0.5 * plant.params.total_mass * 0.3**2)
    True
    """

    def __init__(self, params: PlantParams, *, rng: np.random.Generator | None = None) -> None:
        if not isinstance(params, PlantParams):
            raise ValueError(f"params: must be a PlantParams, got {type(params).__name__}")
        needs_rng = (
            params.sensors.wheel_speed_noise > 0
            or params.sensors.joint_angle_noise > 0
            or params.sensors.odometry_increment_noise > 0
            or params.sensors.encoder_dropout > 0
        )
        if rng is not None and not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng: must be a numpy.random.Generator, got {rng!r}")
        if needs_rng and rng is None:
            raise ValueError("rng: sensor noise is on, pass an explicit np.random.Generator, got None")
        self.params = params
        self.model = PlantModel(params)
        self.rng = rng
        self._odo = OdometryModel(params)
        self._tau_max = params.max_brake_torques
        self._shape = (params.n_robots, params.n_wheels)

    # ------------------------------------------------------------------ gym-like API
    def reset(self, q0: ArrayLike | None = None, v0: ArrayLike | None = None) -> PlantState:
        """Initial state at ``t = 0`` (default: at rest at the origin, every yaw 0)."""
        N = self.model.N
        q = np.zeros(N) if q0 is None else self._vector("q0", q0)
        v = np.zeros(N) if v0 is None else self._vector("v0", v0)
        ws = (self.model.wheel_speed_map(q) @ v).reshape(self._shape)
        zeros = np.zeros(self._shape)
        return PlantState(
            t=0.0,
            q=_frozen(q),
            v=_frozen(v),
            brake_levels=_frozen(zeros),
            torques=_frozen(zeros),
            wheel_angles=_frozen(zeros),
            wheel_speeds=_seal(ws),
            odometry=_frozen(self.model.robot_poses(q)),
        )

    def step(self, state: PlantState, brake_commands: ArrayLike, human_forces: ArrayLike | None = None) -> PlantState:
        """Advance one step ``dt`` (semi-implicit Euler, :mod:`passivebot.plant.stepper`).

        Same as :meth:`step_detailed` without the step diagnostics.
        """
        return self.step_detailed(state, brake_commands, human_forces)[0]

    def step_detailed(
        self, state: PlantState, brake_commands: ArrayLike, human_forces: ArrayLike | None = None
    ) -> tuple[PlantState, StepOutput]:
        """Advance one step ``dt`` and also return the step's diagnostics (:class:`StepOutput`).

        Parameters
        ----------
        state : PlantState
        brake_commands : array-like, shape (n, k)
            Brake magnitudes ``c`` in ``[0, tau_max]``, N m (clipped only if
            ``params.clip_commands``).
        human_forces : array-like, shape (H, 2), optional
            World-frame forces at the handle points, N (default zero).

        Raises
        ------
        ValueError
            Wrong shape, non-finite values, or a command outside ``[0, tau_max]``.
        """
        p = self.params
        cmd = self.check_commands(brake_commands)
        if human_forces is None:
            f = np.zeros((len(p.handles), 2))
        else:
            f = check_array("human_forces", human_forces)
            if f.shape != (len(p.handles), 2):
                raise ValueError(f"human_forces: must have shape ({len(p.handles)}, 2), got shape {f.shape}")
        levels = brake_levels(np.array(state.brake_levels), cmd, state.t, p.dt, p.brake_time_constant, p.brake_failures)
        out = velocity_step(self.model, np.asarray(state.q), np.asarray(state.v), levels, f, p.dt)
        q_next = state.q + p.dt * out.velocity
        ws = out.wheel_speeds.reshape(self._shape)
        angles = state.wheel_angles + p.dt * ws
        odo = self._odo.update(np.asarray(state.odometry), np.asarray(state.wheel_angles), angles, self.rng)
        new = PlantState(
            t=p.dt * (state.step_count + 1),
            q=_seal(q_next),
            v=_seal(out.velocity),
            brake_levels=_seal(levels),
            torques=_seal(out.impulses.reshape(self._shape) / p.dt),
            wheel_angles=_seal(angles),
            wheel_speeds=_seal(ws),
            odometry=_seal(odo),
            human_work=state.human_work + out.human_work,
            brake_dissipation=state.brake_dissipation + out.brake_dissipation,
            rolling_dissipation=state.rolling_dissipation + out.rolling_dissipation,
            joint_dissipation=state.joint_dissipation + out.joint_dissipation,
            step_count=state.step_count + 1,
        )
        return new, out

    def observe(self, state: PlantState) -> tuple[RobotObservation, ...]:
        """One :class:`~passivebot.observation.RobotObservation` per robot, from its own sensors.

        With noisy sensors each call draws fresh noise from the plant's ``rng`` (so the same
        sequence of calls with the same seed gives the same readings).
        """
        angles, speeds = self._odo.read_wheels(np.asarray(state.wheel_angles), np.asarray(state.wheel_speeds), self.rng)
        joints = self._odo.read_joints(state.q[3:] - state.q[2], self.rng)
        drop = self.params.sensors.encoder_dropout
        if drop > 0.0:
            assert self.rng is not None
            valid = self.rng.random(self.model.n) >= drop
        else:
            valid = np.ones(self.model.n, dtype=bool)
        return tuple(
            RobotObservation(
                index=i,
                t=state.t,
                wheel_angles=_frozen(angles[i]),
                wheel_speeds=_frozen(speeds[i]),
                joint_angle=float(joints[i]),
                odometry=_frozen(state.odometry[i]),
                valid=bool(valid[i]),
            )
            for i in range(self.model.n)
        )

    # ------------------------------------------------------------------ checks
    def check_commands(self, brake_commands: ArrayLike) -> FloatArray:
        """Validated brake magnitudes (n, k); clipped to ``[0, tau_max]`` only if asked for."""
        if (
            type(brake_commands) is np.ndarray
            and brake_commands.shape == self._shape
            and brake_commands.dtype == np.float64
            and bool(np.all((brake_commands >= 0.0) & (brake_commands <= self._tau_max)))
        ):
            return brake_commands.copy()  # fast path: NaN fails the comparisons and goes below
        cmd = check_array("brake_commands", brake_commands)
        if cmd.shape != self._shape:
            raise ValueError(f"brake_commands: must have shape {self._shape}, got shape {cmd.shape}")
        if self.params.clip_commands:
            return np.asarray(np.clip(cmd, 0.0, self._tau_max))
        bad = (cmd < 0.0) | (cmd > self._tau_max)
        if np.any(bad):
            i, j = (int(x) for x in np.argwhere(bad)[0])
            raise ValueError(
                f"brake_commands: must lie in [0, tau_max={self._tau_max[i, j]}], got {float(cmd[i, j])!r} "
                f"at robot {i}, wheel {j} (set clip_commands=True to clip)"
            )
        return np.array(cmd)

    def _vector(self, name: str, value: Any) -> FloatArray:
        arr = check_array(name, value)
        if arr.shape != (self.model.N,):
            raise ValueError(f"{name}: must have shape ({self.model.N},), got shape {arr.shape}")
        return np.array(arr)

    # ------------------------------------------------------------------ helpers
    def kinetic_energy(self, state: PlantState) -> float:
        """Kinetic energy ``½ v^T M(q) v`` of the state, J."""
        return self.model.kinetic_energy(state.q, state.v)

    def momentum(self, state: PlantState) -> tuple[FloatArray, float]:
        """Total linear momentum (2,) and angular momentum about the world origin."""
        return self.model.momentum(state.q, state.v)

    def object_pose(self, state: PlantState) -> FloatArray:
        """Object pose ``(x_o, y_o, theta_o)`` (3,), world frame."""
        return np.array(state.q[:3])

    def object_velocity(self, state: PlantState) -> FloatArray:
        """Object velocity ``(x_dot_o, y_dot_o, theta_dot_o)`` (3,), world frame."""
        return np.array(state.v[:3])

    def robot_poses(self, state: PlantState) -> FloatArray:
        """True robot world poses ``(x, y, psi)``, shape (n, 3)."""
        return self.model.robot_poses(state.q)

    def robot_velocities(self, state: PlantState) -> FloatArray:
        """True robot world velocities ``(x_dot, y_dot, psi_dot)``, shape (n, 3)."""
        return self.model.robot_velocities(state.q, state.v)

    def wheel_speeds(self, state: PlantState) -> FloatArray:
        """True wheel speeds (n, k) at the state, ``W(q) v``, rad/s."""
        return (self.model.wheel_speed_map(state.q) @ state.v).reshape(self._shape)

    def energy_balance(self, state: PlantState, initial: PlantState) -> float:
        """``T(t) - T(0) + dissipation(t) - human work(t)`` (J); zero for exact integration."""
        return self.kinetic_energy(state) - self.kinetic_energy(initial) + state.dissipation - state.human_work
