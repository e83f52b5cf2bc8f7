"""Human operator models: the only driving force on the object.

A model is asked, at each time step, for the world-frame force the human applies at a
handle point fixed on the object. It sees the object's pose and velocity (a human feels and
sees them) and may keep internal state: a tracked path position, an Ornstein–Uhlenbeck force
noise, a randomly changing preferred walking speed. All randomness comes from the generator
passed to :meth:`HumanModel.reset`, so a model is deterministic given that generator.

Conventions
-----------
* ``object_pose = (x, y, θ)`` (m, m, rad) of the representative point, world frame.
* ``object_velocity = (ẋ, ẏ, θ̇)`` world frame. The velocity of the handle ``h`` (object
  frame) is ``v_o + θ̇ × R(θ) h`` (planar cross product: ``θ̇ (-(R h)_y, (R h)_x)``).
* Times passed to :meth:`HumanModel.force` must not decrease between resets; calling twice
  at the same time returns the same force (sub-steps of an integrator are safe).
"""

from __future__ import annotations

import csv
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from os import PathLike
from typing import ClassVar, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from passivebot.errors import check_array, check_positive
from passivebot.kinematics import _rot2
from passivebot.path import Path

__all__ = [
    "ForceNoise",
    "HumanModel",
    "OUForceNoise",
    "PiecewiseSpeed",
    "Pusher",
    "RecordedForce",
    "SpeedVariation",
    "SteeringHuman",
]

FloatArray = NDArray[np.float64]


def _foot(path: Path, p: FloatArray, s_hint: float | None) -> tuple[float, FloatArray, float]:
    """Arc length, unit tangent (2,) and signed lateral error (m, left > 0) of ``p`` on ``path``."""
    s = float(path.nearest(p, s_hint))
    q = path.point(s)
    t = path.tangent(s)
    return s, t, float(t[0] * (p[1] - q[1]) - t[1] * (p[0] - q[0]))


# -- randomness --------------------------------------------------------------------------------
@dataclass(frozen=True)
class ForceNoise:
    """Parameters of the additive force noise, an Ornstein–Uhlenbeck process per world axis.

    Attributes
    ----------
    std : float
        Stationary standard deviation of each component, N, >= 0 (0: no noise at all).
    time_constant : float
        Correlation time ``τ``, s, > 0: the autocorrelation at lag ``Δ`` is ``exp(-Δ / τ)``.
    """

    std: float = 0.0
    time_constant: float = 0.5

    def __post_init__(self) -> None:
        object.__setattr__(self, "std", check_positive("std", self.std, allow_zero=True))
        object.__setattr__(self, "time_constant", check_positive("time_constant", self.time_constant))


@dataclass(frozen=True)
class SpeedVariation:
    """Parameters of a randomly changing preferred walking speed.

    The preferred speed is piecewise constant, ``speed (1 + fraction U)`` with ``U`` uniform
    in ``[-1, 1]``, redrawn at the events of a Poisson process of mean interval
    ``mean_interval``.

    Attributes
    ----------
    fraction : float
        Relative half-width of the speed range, in ``[0, 1)`` (0: constant speed).
    mean_interval : float
        Mean time between changes, s, > 0.
    """

    fraction: float = 0.0
    mean_interval: float = 3.0

    def __post_init__(self) -> None:
        f = check_positive("fraction", self.fraction, allow_zero=True)
        if f >= 1.0:
            raise ValueError(f"fraction: must be in [0, 1), got {self.fraction!r}")
        object.__setattr__(self, "fraction", f)
        object.__setattr__(self, "mean_interval", check_positive("mean_interval", self.mean_interval))


class OUForceNoise:
    """A 2-D Ornstein–Uhlenbeck process sampled at the times it is asked for.

    Between two requested times the exact transition is used, ``x ← a x + σ sqrt(1 - a²) ξ``
    with ``a = exp(-Δt / τ)`` and ``ξ ~ N(0, I)``, so no fixed time step is assumed and the
    statistics do not depend on the caller's step. The first sample is drawn from the
    stationary law ``N(0, σ² I)``.

    Parameters
    ----------
    params : ForceNoise
    """

    def __init__(self, params: ForceNoise) -> None:
        self.params = params
        self._rng: np.random.Generator | None = None
        self._t: float | None = None
        self._x = np.zeros(2)

    def reset(self, rng: np.random.Generator) -> None:
        """Restart the process; its future samples are drawn from ``rng``."""
        self._rng = rng
        self._t = None
        self._x = np.zeros(2)

    def sample(self, t: float) -> FloatArray:
        """The noise force (2,) in N at time ``t`` (s), not before the previous request."""
        sigma = self.params.std
        if sigma == 0.0:
            return np.zeros(2)
        if self._rng is None:
            raise RuntimeError("OUForceNoise: call reset(rng) before sampling")
        if self._t is None:
            self._x = sigma * self._rng.standard_normal(2)
        elif t > self._t:
            a = math.exp(-(t - self._t) / self.params.time_constant)
            self._x = a * self._x + sigma * math.sqrt(max(0.0, 1.0 - a * a)) * self._rng.standard_normal(2)
        self._t = t
        return self._x.copy()

    @property
    def rng(self) -> np.random.Generator | None:
        """The generator the samples are drawn from (None before :meth:`reset`)."""
        return self._rng

    def state(self) -> tuple[FloatArray, float | None]:
        """The last sample (2,) and its time (None: no sample yet), for a caller that advances
        the process itself (the compiled loop, :mod:`passivebot.sim_fast`)."""
        return self._x.copy(), self._t

    def set_state(self, x: ArrayLike, t: float | None) -> None:
        """Continue from sample ``x`` (2,) at time ``t`` (None: none yet); the generator is kept."""
        self._x = np.array(x, dtype=float).reshape(2)
        self._t = None if t is None else float(t)


class PiecewiseSpeed:
    """A piecewise-constant random factor on the preferred speed (see :class:`SpeedVariation`).

    The change times are an exponential renewal sequence from the first requested time; the
    value at a given time does not depend on how often it is asked for.

    Parameters
    ----------
    params : SpeedVariation
    """

    def __init__(self, params: SpeedVariation) -> None:
        self.params = params
        self._rng: np.random.Generator | None = None
        self._factor = 1.0
        self._next: float | None = None

    def reset(self, rng: np.random.Generator) -> None:
        """Restart; the speeds and change times are drawn from ``rng``."""
        self._rng = rng
        self._factor = 1.0
        self._next = None

    @property
    def rng(self) -> np.random.Generator | None:
        """The generator the speeds and change times are drawn from (None before :meth:`reset`)."""
        return self._rng

    def state(self) -> tuple[float, float | None]:
        """The current factor and the next change time (None: not started), as :meth:`OUForceNoise.state`."""
        return self._factor, self._next

    def set_state(self, factor: float, next_change: float | None) -> None:
        """Continue from ``factor`` with the next change at ``next_change``; the generator is kept."""
        self._factor = float(factor)
        self._next = None if next_change is None else float(next_change)

    def factor(self, t: float) -> float:
        """Ratio of the preferred to the nominal speed at time ``t`` (s), not before the previous request."""
        f = self.params.fraction
        if f == 0.0:
            return 1.0
        rng = self._rng
        if rng is None:
            raise RuntimeError("PiecewiseSpeed: call reset(rng) before use")
        if self._next is None:
            self._factor = 1.0 + f * rng.uniform(-1.0, 1.0)
            self._next = t + rng.exponential(self.params.mean_interval)
        while t >= self._next:
            self._factor = 1.0 + f * rng.uniform(-1.0, 1.0)
            self._next += rng.exponential(self.params.mean_interval)
        return self._factor


# -- models ------------------------------------------------------------------------------------
class HumanModel(ABC):
    """A human applying a force at a handle point on the object.

    Parameters
    ----------
    handle : array-like, shape (2,)
        Where the force is applied, object frame, m; (0, 0) is the representative point.
    """

    def __init__(self, *, handle: ArrayLike = (0.0, 0.0)) -> None:
        h = check_array("handle", handle, last=(2,))
        if h.shape != (2,):
            raise ValueError(f"handle: must have shape (2,), got shape {h.shape}")
        self._handle = h
        self._hx, self._hy = float(h[0]), float(h[1])
        self._t_last: float | None = None

    @property
    def handle(self) -> FloatArray:
        """Handle point, object frame, shape (2,), m."""
        return self._handle.copy()

    def reset(self, rng: np.random.Generator) -> None:
        """Start a new run: forget the internal state and take randomness from ``rng``."""
        self._t_last = None

    @abstractmethod
    def force(self, t: float, object_pose: ArrayLike, object_velocity: ArrayLike) -> FloatArray:
        """World-frame force (2,) in N applied at the handle at time ``t`` (s).

        Parameters
        ----------
        t : float
            Time, s; must not decrease between calls (until :meth:`reset`).
        object_pose : array-like, shape (3,)
            ``(x, y, θ)`` of the representative point, world frame (m, m, rad).
        object_velocity : array-like, shape (3,)
            ``(ẋ, ẏ, θ̇)``, world frame (m/s, m/s, rad/s).
        """

    def _rotated_handle(self, theta: float) -> tuple[float, float]:
        c, s = math.cos(theta), math.sin(theta)
        hx, hy = self._hx, self._hy
        return c * hx - s * hy, s * hx + c * hy

    def handle_position(self, object_pose: ArrayLike) -> FloatArray:
        """World position (2,) of the handle, m: ``p_o + R(θ) h``."""
        x, y, theta = (float(v) for v in np.asarray(object_pose, dtype=float).reshape(3))
        rx, ry = self._rotated_handle(theta)
        return np.array([x + rx, y + ry])

    def handle_velocity(self, object_pose: ArrayLike, object_velocity: ArrayLike) -> FloatArray:
        """World velocity (2,) of the handle, m/s: ``v_o + θ̇ × R(θ) h``."""
        theta = float(np.asarray(object_pose, dtype=float).reshape(3)[2])
        vx, vy, omega = (float(v) for v in np.asarray(object_velocity, dtype=float).reshape(3))
        rx, ry = self._rotated_handle(theta)
        return np.array([vx - omega * ry, vy + omega * rx])

    def _check_call(
        self, t: float, object_pose: ArrayLike, object_velocity: ArrayLike
    ) -> tuple[float, FloatArray, FloatArray]:
        tt = float(t)
        pose = np.asarray(object_pose, dtype=float)
        vel = np.asarray(object_velocity, dtype=float)
        if pose.shape != (3,) or vel.shape != (3,):
            raise ValueError(f"object_pose/object_velocity: must have shape (3,), got {pose.shape} and {vel.shape}")
        if not (math.isfinite(tt) and math.isfinite(float(pose @ pose + vel @ vel))):
            check_array("t", tt)
            check_array("object_pose", pose)
            check_array("object_velocity", vel)
        if self._t_last is not None and tt < self._t_last:
            raise ValueError(f"t: must not decrease between calls, got {tt!r} after {self._t_last!r}")
        self._t_last = tt
        return tt, pose, vel


class Pusher(HumanModel):
    """A human who pushes the object at a preferred walking speed.

    The push direction ``e`` is the object's heading turned by ``heading_offset``
    (``direction="heading"``), or the tangent of ``path`` at the point nearest to the object's
    representative point, turned by ``heading_offset`` (``direction="path"``). The path is
    that point's desired path, so it, not the handle, is projected (a handle at the rear
    would lag behind on every curve); the nearest point is tracked with a hint, so loops do
    not jump. A speed regulator sets the push magnitude

    ``F = clip(gain (v* - v_h · e) + f_ff, 0, max_force)``

    from the preferred speed ``v*`` and the handle's velocity ``v_h``; the force is ``F e``.
    The lower clip is the model's assumption that a human only pushes and never pulls back
    (a pusher who is too fast simply lets go). Optional :class:`ForceNoise` is added in the
    world frame; the noisy push then keeps no backward component along ``e`` (still never
    pulling) and is scaled down to ``max_force`` if larger. The force acts at the handle.

    Parameters
    ----------
    speed : float
        Preferred walking speed ``v*``, m/s, >= 0.
    gain : float
        Regulator gain, N s/m, > 0.
    max_force : float
        Largest force magnitude, N, > 0.
    direction : {"heading", "path"}
        Push along the object heading or along the path tangent.
    path : Path, optional
        Required for ``direction="path"``.
    heading_offset : float
        Angle of the push direction from the heading (or tangent), rad, left > 0.
    feedforward : float
        Constant push ``f_ff`` in N, >= 0, applied at the preferred speed (e.g. to balance
        rolling resistance).
    noise : ForceNoise, optional
        Additive force noise (default: none).
    speed_variation : SpeedVariation, optional
        Random changes of the preferred speed (default: none).
    handle : array-like, shape (2,)
        Handle point, object frame, m.
    """

    def __init__(
        self,
        speed: float,
        gain: float,
        max_force: float,
        *,
        direction: Literal["heading", "path"] = "heading",
        path: Path | None = None,
        heading_offset: float = 0.0,
        feedforward: float = 0.0,
        noise: ForceNoise | None = None,
        speed_variation: SpeedVariation | None = None,
        handle: ArrayLike = (0.0, 0.0),
    ) -> None:
        super().__init__(handle=handle)
        self.speed = check_positive("speed", speed, allow_zero=True)
        self.gain = check_positive("gain", gain)
        self.max_force = check_positive("max_force", max_force)
        if direction not in ("heading", "path"):
            raise ValueError(f"direction: must be 'heading' or 'path', got {direction!r}")
        if direction == "path" and path is None:
            raise ValueError("path: required when direction='path', got None")
        if path is not None and not isinstance(path, Path):
            raise ValueError(f"path: must be a Path, got {type(path).__name__}")
        self.direction = direction
        self.path = path
        self.heading_offset = float(check_array("heading_offset", heading_offset))
        self.feedforward = check_positive("feedforward", feedforward, allow_zero=True)
        if noise is not None and not isinstance(noise, ForceNoise):
            raise ValueError(f"noise: must be a ForceNoise, got {type(noise).__name__}")
        if speed_variation is not None and not isinstance(speed_variation, SpeedVariation):
            raise ValueError(f"speed_variation: must be a SpeedVariation, got {type(speed_variation).__name__}")
        self.noise = noise if noise is not None else ForceNoise()
        self.speed_variation = speed_variation if speed_variation is not None else SpeedVariation()
        self._ou = OUForceNoise(self.noise)
        self._speed = PiecewiseSpeed(self.speed_variation)
        self._s_hint: float | None = None

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        # Independent child streams: enabling one kind of variability leaves the other's
        # sequence unchanged.
        noise_rng, speed_rng = rng.spawn(2)
        self._ou.reset(noise_rng)
        self._speed.reset(speed_rng)
        self._s_hint = None

    @property
    def force_noise(self) -> OUForceNoise:
        """The force-noise process (its own child generator after :meth:`reset`)."""
        return self._ou

    @property
    def speed_process(self) -> PiecewiseSpeed:
        """The preferred-speed process (its own child generator after :meth:`reset`)."""
        return self._speed

    def preferred_speed(self, t: float) -> float:
        """Preferred speed ``v*`` in m/s at time ``t`` (s) (advances the random speed process)."""
        return self.speed * self._speed.factor(float(t))

    def _frame(self, pose: FloatArray) -> tuple[FloatArray, tuple[FloatArray, float] | None]:
        """Push direction ``e`` (2,) and, with a path, the tangent (2,) and lateral error (m) there."""
        if self.path is None or (self.direction != "path" and not self._steers):
            # Pushing along the heading needs no path point (the nearest-point search was a
            # quarter of a closed-loop step), unless a steering subclass pulls toward it.
            a = pose[2] + self.heading_offset
            return np.array([math.cos(a), math.sin(a)]), None
        self._s_hint, t, lateral_error = _foot(self.path, pose[:2], self._s_hint)
        if self.direction == "path":
            c, s = math.cos(self.heading_offset), math.sin(self.heading_offset)
            return np.array([c * t[0] - s * t[1], s * t[0] + c * t[1]]), (t, lateral_error)
        a = pose[2] + self.heading_offset
        return np.array([math.cos(a), math.sin(a)]), (t, lateral_error)

    #: Whether :meth:`_lateral` uses the path point (the plain pusher's does not).
    _steers: ClassVar[bool] = False

    def _lateral(self, pose: FloatArray, e: FloatArray, foot: tuple[FloatArray, float] | None) -> FloatArray:
        """Lateral (steering) force (2,), N; none for a plain pusher."""
        return np.zeros(2)

    def force(self, t: float, object_pose: ArrayLike, object_velocity: ArrayLike) -> FloatArray:
        tt, pose, vel = self._check_call(t, object_pose, object_velocity)
        e, foot = self._frame(pose)
        lateral = self._lateral(pose, e, foot)
        lat_mag = float(np.hypot(*lateral))
        push_limit = math.sqrt(max(0.0, self.max_force**2 - lat_mag**2))
        v_along = float(self.handle_velocity(pose, vel) @ e)
        push = self.gain * (self.preferred_speed(tt) - v_along) + self.feedforward
        f = min(max(push, 0.0), push_limit) * e
        if self.noise.std == 0.0:
            return f + lateral
        f = f + self._ou.sample(tt)
        back = float(f @ e)
        if back < 0.0:  # never pull, even with a shaky hand
            f = f - back * e
        f = f + lateral
        mag = float(np.hypot(*f))
        return f * (self.max_force / mag) if mag > self.max_force else f


class SteeringHuman(Pusher):
    """A pusher who also steers the object back to a path.

    As :class:`Pusher` (pushing along the path tangent by default), plus a lateral pull along
    the path's left normal ``n`` at the point nearest to the representative point,

    ``F_lat = -steer_gain · e_lat · n``, with ``|F_lat| <= steer_share · max_force``,

    where ``e_lat`` is the signed lateral error (positive left of the path) of the
    representative point, or with ``lookahead > 0`` of the point ``lookahead`` metres ahead of
    it along the object's heading (turned by ``heading_offset``): a human looks ahead, which
    also corrects a heading error before the object has drifted. A point left of the path is pulled to the
    right. The limit applies to the total: the pull is served first, the push gets at most
    ``sqrt(max_force² - |F_lat|²)``; with noise, the noisy sum is scaled down to ``max_force``.

    Parameters
    ----------
    speed, gain, max_force :
        As for :class:`Pusher`.
    path : Path
        The path steered to.
    steer_gain : float
        Lateral stiffness, N/m, >= 0.
    steer_share : float
        Fraction of ``max_force`` the pull may take, in ``[0, 1]``.
    lookahead : float
        Distance ahead of the representative point, along the object heading, at which the
        lateral error is measured, m, >= 0 (0: at the representative point).
    direction, heading_offset, feedforward, noise, speed_variation, handle :
        As for :class:`Pusher` (``direction`` defaults to ``"path"``).
    """

    def __init__(
        self,
        speed: float,
        gain: float,
        max_force: float,
        *,
        path: Path,
        steer_gain: float,
        steer_share: float = 0.5,
        lookahead: float = 0.0,
        direction: Literal["heading", "path"] = "path",
        heading_offset: float = 0.0,
        feedforward: float = 0.0,
        noise: ForceNoise | None = None,
        speed_variation: SpeedVariation | None = None,
        handle: ArrayLike = (0.0, 0.0),
    ) -> None:
        if path is None:
            raise ValueError("path: required for SteeringHuman, got None")
        super().__init__(
            speed,
            gain,
            max_force,
            direction=direction,
            path=path,
            heading_offset=heading_offset,
            feedforward=feedforward,
            noise=noise,
            speed_variation=speed_variation,
            handle=handle,
        )
        self.steer_gain = check_positive("steer_gain", steer_gain, allow_zero=True)
        share = check_positive("steer_share", steer_share, allow_zero=True)
        if share > 1.0:
            raise ValueError(f"steer_share: must be in [0, 1], got {steer_share!r}")
        self.steer_share = share
        self.lookahead = check_positive("lookahead", lookahead, allow_zero=True)
        self._s_hint_ahead: float | None = None

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self._s_hint_ahead = None

    _steers: ClassVar[bool] = True

    def _lateral(self, pose: FloatArray, e: FloatArray, foot: tuple[FloatArray, float] | None) -> FloatArray:
        assert foot is not None and self.path is not None  # a path is always set here
        t, error = foot
        normal = np.array([-t[1], t[0]])
        if self.lookahead > 0.0:
            a = pose[2] + self.heading_offset
            forward = np.array([math.cos(a), math.sin(a)])
            ahead = pose[:2] + self.lookahead * forward
            self._s_hint_ahead, _, error = _foot(self.path, ahead, self._s_hint_ahead)
        limit = self.steer_share * self.max_force
        return min(max(-self.steer_gain * error, -limit), limit) * normal


# -- recorded forces ---------------------------------------------------------------------------
_FRAMES = ("world", "object")


class RecordedForce(HumanModel):
    """A force played back from a record, linearly interpolated in time.

    Outside ``[t[0], t[-1]]`` the force is zero (nobody touches the handle before the record
    starts or after it ends). In the ``"object"`` frame the recorded vector is rotated by the
    object's current heading: ``F_world = R(θ) F_obj``.

    Parameters
    ----------
    t : array-like, shape (m,)
        Sample times, s, strictly increasing, at least 2.
    fx, fy : array-like, shape (m,)
        Force components, N, finite.
    frame : {"world", "object"}
        Frame of the recorded vectors.
    handle : array-like, shape (2,)
        Handle point, object frame, m.
    """

    def __init__(
        self,
        t: ArrayLike,
        fx: ArrayLike,
        fy: ArrayLike,
        *,
        frame: Literal["world", "object"] = "world",
        handle: ArrayLike = (0.0, 0.0),
    ) -> None:
        super().__init__(handle=handle)
        tt = check_array("t", t)
        if tt.ndim != 1 or tt.size < 2:
            raise ValueError(f"t: need a 1-D sequence of at least 2 times, got shape {tt.shape}")
        fxa = check_array("fx", fx)
        fya = check_array("fy", fy)
        for name, arr in (("fx", fxa), ("fy", fya)):
            if arr.shape != tt.shape:
                raise ValueError(f"{name}: must have the same length as t ({tt.size}), got shape {arr.shape}")
        bad = np.flatnonzero(np.diff(tt) <= 0)
        if bad.size:
            i = int(bad[0]) + 1
            raise ValueError(
                f"t: must be strictly increasing, got t[{i}] = {float(tt[i])!r} after {float(tt[i - 1])!r}"
            )
        if frame not in _FRAMES:
            raise ValueError(f"frame: must be 'world' or 'object', got {frame!r}")
        self.t = tt
        self.fx = fxa
        self.fy = fya
        self.frame = frame

    def force(self, t: float, object_pose: ArrayLike, object_velocity: ArrayLike) -> FloatArray:
        tt, pose, _ = self._check_call(t, object_pose, object_velocity)
        f = np.array(
            [np.interp(tt, self.t, self.fx, left=0.0, right=0.0), np.interp(tt, self.t, self.fy, left=0.0, right=0.0)]
        )
        if self.frame == "object":
            f = _rot2(pose[2]) @ f
        return np.asarray(f)

    def to_csv(self, file: str | PathLike[str]) -> None:
        """Write the record as CSV with header ``t,fx,fy,frame`` (full float precision)."""
        with open(file, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(["t", "fx", "fy", "frame"])
            for a, b, c in zip(self.t, self.fx, self.fy, strict=True):
                w.writerow([repr(float(a)), repr(float(b)), repr(float(c)), self.frame])

    @classmethod
    def from_csv(
        cls,
        file: str | PathLike[str],
        *,
        frame: Literal["world", "object"] | None = None,
        handle: ArrayLike = (0.0, 0.0),
    ) -> RecordedForce:
        """Read a record from CSV.

        The header (line 1) must name the columns ``t``, ``fx``, ``fy`` (any order) and may name
        ``frame`` (``world`` or ``object``, the same on every row). Without that column the
        ``frame`` keyword decides (default ``"world"``); with both they must agree. Blank lines
        are skipped.

        Raises
        ------
        ValueError
            Naming the file and the line number: a missing column, a wrong number of fields,
            a value that is not a finite number, times that do not increase, mixed frames.
        """
        name = str(file)
        with open(file, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
        if not rows:
            raise ValueError(f"{name}: line 1: empty file, expected a header t,fx,fy")
        header = [h.strip() for h in rows[0]]
        missing = [c for c in ("t", "fx", "fy") if c not in header]
        if missing or len(set(header)) != len(header):
            raise ValueError(f"{name}: line 1: header must name t, fx, fy once each, got {','.join(header)!r}")
        col = {h: i for i, h in enumerate(header)}
        values: dict[str, list[float]] = {"t": [], "fx": [], "fy": []}
        file_frame: str | None = None
        frame_line = 0
        for lineno, row in enumerate(rows[1:], start=2):
            if not row or all(not cell.strip() for cell in row):
                continue
            if len(row) != len(header):
                raise ValueError(f"{name}: line {lineno}: expected {len(header)} fields, got {len(row)}")
            for key in ("t", "fx", "fy"):
                text = row[col[key]].strip()
                try:
                    v = float(text)
                except ValueError:
                    raise ValueError(f"{name}: line {lineno}: {key}: not a number: {text!r}") from None
                if not math.isfinite(v):
                    raise ValueError(f"{name}: line {lineno}: {key}: must be finite, got {text!r}")
                values[key].append(v)
            if len(values["t"]) > 1 and values["t"][-1] <= values["t"][-2]:
                raise ValueError(
                    f"{name}: line {lineno}: t: must increase, got {values['t'][-1]!r} after {values['t'][-2]!r}"
                )
            if "frame" in col:
                fr = row[col["frame"]].strip()
                if fr not in _FRAMES:
                    raise ValueError(f"{name}: line {lineno}: frame: must be 'world' or 'object', got {fr!r}")
                if file_frame is None:
                    file_frame, frame_line = fr, lineno
                elif fr != file_frame:
                    raise ValueError(
                        f"{name}: line {lineno}: frame: {fr!r} differs from {file_frame!r} on line {frame_line}"
                    )
        if len(values["t"]) < 2:
            raise ValueError(f"{name}: need at least 2 samples, got {len(values['t'])}")
        if frame is not None and file_frame is not None and frame != file_frame:
            raise ValueError(f"frame: keyword {frame!r} contradicts the file's frame column {file_frame!r}")
        chosen = frame or file_frame or "world"
        if chosen not in _FRAMES:
            raise ValueError(f"frame: must be 'world' or 'object', got {chosen!r}")
        frame_of_record: Literal["world", "object"] = "object" if chosen == "object" else "world"
        return cls(values["t"], values["fx"], values["fy"], frame=frame_of_record, handle=handle)
