"""The plant-side watchdog: what a robot's brakes do when its controller's commands stop.

It sits where a real robot's brake driver sits (beside the plant, not in the controller), so it
still acts when the controller's process is dead, hung or cut off.

Safe state, chosen deliberately: **speed-proportional damping with a deceleration limit**,

.. math::  c_i = \\min(b\\,|\\dot\\phi_i|,\\; c_{max}),

as brake *magnitudes*; the plant's physics gives them the sign of a passive torque
``tau_i = -b phi_dot_i`` (capped), which always satisfies eq. 1 (``tau_i phi_dot_i <= 0``). Why not
the alternatives: locking every wheel (``c = tau_max``) stops the robot abruptly and can throw the
human who is pushing the object or jerk the other robots through the object; releasing every
wheel (``c = 0``) lets the object run away on a slope or after a push. Damping brings the robot to
rest smoothly, never harder than the deceleration limit, and fades to zero as it stops (a robot
at rest is not held against the human: they can still move the object away by hand).

The numbers, from the robot's own parameters (``m`` its mass plus its share of the object's,
``r`` the wheel radius, ``k`` the wheels):

* ``b = m r^2 / (k T_d)``: a free robot on its wheels then slows with time constant about ``T_d``;
* ``c_max = a_max m r / k``: even if every wheel brakes at ``c_max``, the brake force is at most
  ``k c_max / r = m a_max``, so the deceleration stays below ``a_max``.

State machine per robot (times are the plant's control times):

* ARMED: the last valid command is held (zero-order hold, as a brake driver does) for at most
  ``timeout``; when no fresh valid command came for longer, the robot goes SAFE.
* Any invalid command (wrong robot, wrong length, NaN or inf, outside ``[0, tau_max]``) sends it
  SAFE at once: a controller that emits garbage is not trusted to be right next time.
* At the start nothing is held and the safe law applies until the first valid command, which
  is taken at once.
* SAFE: safe commands at every control step; it returns to ARMED only after ``recover``
  consecutive fresh valid commands (fresh: answering the current control step in lockstep, or
  newer than the last one applied when free-running).

So the brakes are in the safe state at most ``timeout + control_period`` after the last valid
command (:attr:`Watchdog.bound`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from passivebot.control import ControlOutput
from passivebot.errors import check_positive
from passivebot.runtime.messages import CommandMsg, finite

__all__ = ["SafeBrake", "Watchdog", "WatchdogEvent", "WatchdogParams", "safe_brake_commands"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class WatchdogParams:
    """Watchdog settings.

    Attributes
    ----------
    timeout : float
        Longest time a valid command is held without a fresh one, s (> 0).
    recover : int
        Consecutive fresh valid commands needed to leave the safe state (>= 1).
    damping_time : float
        ``T_d``: time constant of the safe damping, s (> 0).
    max_decel : float
        ``a_max``: deceleration limit of the safe state, m/s^2 (> 0).
    """

    timeout: float = 0.05
    recover: int = 3
    damping_time: float = 1.0
    max_decel: float = 1.0

    def __post_init__(self) -> None:
        check_positive("timeout", self.timeout)
        check_positive("damping_time", self.damping_time)
        check_positive("max_decel", self.max_decel)
        if isinstance(self.recover, bool) or not isinstance(self.recover, int) or self.recover < 1:
            raise ValueError(f"recover: must be an int >= 1, got {self.recover!r}")


@dataclass(frozen=True)
class SafeBrake:
    """One robot's safe-state law ``c_i = min(b |phi_dot_i|, c_max)``.

    Attributes
    ----------
    damping : float
        ``b``, N m s/rad.
    max_command : float
        ``c_max``, N m (never above the brake's ``tau_max``).
    """

    damping: float
    max_command: float

    @classmethod
    def from_robot(
        cls,
        *,
        mass: float,
        wheel_radius: float,
        n_wheels: int,
        max_brake_torque: float,
        params: WatchdogParams,
    ) -> SafeBrake:
        """``b = m r^2 / (k T_d)``, ``c_max = min(a_max m r / k, tau_max)`` (module docstring)."""
        m = check_positive("mass", mass)
        r = check_positive("wheel_radius", wheel_radius)
        damping = m * r * r / (n_wheels * params.damping_time)
        c_max = min(params.max_decel * m * r / n_wheels, check_positive("max_brake_torque", max_brake_torque))
        return cls(damping=damping, max_command=c_max)

    def commands(self, wheel_speeds: ArrayLike) -> FloatArray:
        """Safe brake magnitudes for these wheel speeds (rad/s), shape (k,), N m."""
        return safe_brake_commands(wheel_speeds, self.damping, self.max_command)


def safe_brake_commands(wheel_speeds: ArrayLike, damping: float, max_command: float) -> FloatArray:
    """Damping brake magnitudes ``c_i = min(b |phi_dot_i|, c_max)``.

    As a magnitude, the plant applies it against the wheel's motion: the torque is
    ``tau_i = -min(b |phi_dot_i|, c_max) sgn(phi_dot_i)``, a passive torque (eq. 1 holds).

    Parameters
    ----------
    wheel_speeds : array-like, shape (..., k)
        ``phi_dot``, rad/s. A non-finite speed (a failed encoder) gives ``c_max``.
    damping : float
        ``b``, N m s/rad.
    max_command : float
        ``c_max``, N m.

    Returns
    -------
    ndarray, shape (..., k)
        N m, in ``[0, c_max]``.
    """
    w = np.abs(np.asarray(wheel_speeds, dtype=float))
    c = np.minimum(damping * w, max_command)
    return np.where(np.isfinite(c), c, max_command)


@dataclass(frozen=True)
class WatchdogEvent:
    """A change of a robot's watchdog state.

    Attributes
    ----------
    t : float
        Control time, s.
    robot : int
    state : {"safe", "armed"}
    reason : str
    """

    t: float
    robot: int
    state: str
    reason: str


class Watchdog:
    """Per-robot watchdog over the commands that reach the plant.

    Parameters
    ----------
    safe : sequence of SafeBrake
        One per robot.
    max_brake_torque : sequence of float
        Each robot's ``tau_max``, N m.
    n_wheels : int
        ``k``.
    params : WatchdogParams
    """

    def __init__(
        self, safe: Sequence[SafeBrake], max_brake_torque: Sequence[float], n_wheels: int, params: WatchdogParams
    ) -> None:
        self.safe_laws = tuple(safe)
        self.tau_max = tuple(float(x) for x in max_brake_torque)
        self.n_wheels = n_wheels
        self.params = params
        n = len(self.safe_laws)
        # ARMED with nothing held: the safe law applies until the first valid command, which is
        # taken at once (a start is not a recovery, so the lockstep run equals simulate()).
        self.is_safe = [False] * n
        self._streak = [0] * n
        # The timeout runs from the start of the run, so a robot still starting up is not a trip.
        self._last_ok: list[float] = [0.0] * n
        self._held: list[ControlOutput | None] = [None] * n
        self._last_step = [-1] * n
        self.events: list[WatchdogEvent] = []
        self.invalid = [0] * n
        self.stale = [0] * n
        self.safe_steps = [0] * n

    def bound(self, control_period: float) -> float:
        """Longest time from the last valid command to the safe state, s."""
        return self.params.timeout + control_period

    def check(self, msg: CommandMsg) -> str | None:
        """Why ``msg`` is not a valid command for the plant, or None when it is."""
        robot = msg.robot
        if not 0 <= robot < len(self.safe_laws):
            return f"robot {robot} does not exist"
        if len(msg.commands) != self.n_wheels:
            return f"commands: {len(msg.commands)} values for {self.n_wheels} wheels"
        if not finite(msg.commands):
            return "commands: not finite"
        tau_max = self.tau_max[robot]
        if any(not 0.0 <= c <= tau_max for c in msg.commands):
            return f"commands: outside [0, {tau_max:g}] N m"
        if not (finite(msg.virtual_force) and finite(msg.brake_force) and finite(msg.assist)):
            return "forces: not finite"
        return None

    def _go(self, t: float, robot: int, safe: bool, reason: str) -> None:
        if self.is_safe[robot] != safe:
            self.is_safe[robot] = safe
            self.events.append(WatchdogEvent(t, robot, "safe" if safe else "armed", reason))

    def offer(self, t: float, msg: CommandMsg | None, robot: int, *, fresh: bool) -> None:
        """Feed robot ``robot``'s command for the control step at time ``t`` (None: none came).

        Parameters
        ----------
        t : float
            Control time, s.
        msg : CommandMsg or None
            The newest command that arrived for this step.
        robot : int
        fresh : bool
            Whether ``msg`` answers this step (lockstep) or is newer than the last one applied.
        """
        if msg is not None and fresh:
            why = self.check(msg) if msg.robot == robot else f"robot {msg.robot} on robot {robot}'s key"
            if why is not None:
                self.invalid[robot] += 1
                self._streak[robot] = 0
                self._held[robot] = None
                self._go(t, robot, True, f"invalid command ({why})")
            else:
                self._last_ok[robot] = t
                self._held[robot] = msg.to_output()
                self._streak[robot] += 1
                if self.is_safe[robot] and self._streak[robot] >= self.params.recover:
                    self._go(t, robot, False, f"{self._streak[robot]} fresh valid commands")
        else:
            if msg is not None:
                self.stale[robot] += 1
            self._streak[robot] = 0
            # A small tolerance so a timeout equal to a whole number of periods is not lost to rounding.
            if t - self._last_ok[robot] > self.params.timeout + 1e-9:
                self._go(t, robot, True, "no fresh valid command within the timeout")

    def output(self, robot: int, wheel_speeds: ArrayLike) -> ControlOutput:
        """The decision applied to robot ``robot`` at this control step.

        Parameters
        ----------
        robot : int
        wheel_speeds : array-like, shape (k,)
            The robot's own encoder speeds (the driver reads its encoders), rad/s.
        """
        held = self._held[robot]
        if self.is_safe[robot] or held is None:
            self.safe_steps[robot] += 1
            z2 = np.zeros(2)
            return ControlOutput(self.safe_laws[robot].commands(wheel_speeds), z2, z2.copy(), z2.copy(), False)
        return held
