"""Scenarios: the validated YAML description of one simulation run, and the built-ins.

A scenario file says everything a run needs: the robots (layout, masses, where they hold the
object), the object, the human, the desired path, the controller and its gains, the time steps,
sensor and brake imperfections, the seed and an initial error to correct. It is read with
PyYAML's safe loader (refusing a key given twice) and validated once, here, by a pydantic v2
schema; every problem found is reported as one line naming its key path and the bad value, e.g.
``robots[1].mass: must be > 0, got -3``, all of them together in one :class:`ScenarioError`.

Built-in scenarios ship with the package (``passivebot/scenarios/*.yaml``) and load by name:
``paper`` (two PRPs side by side across the direction of travel, the Fig. 8 situation),
``paper-inline`` (one behind the other), ``single`` (one PRP, Section II), ``three-robots``
(a longer object) and ``slalom`` (an S-shaped path).

Assumptions of the built-ins (numbers the paper does not give)
----------------------------------------------------------------
* PRP layout from the paper: three omni wheels at 90°, 210°, 330°, MR brake with 5.6 N m
  maximum torque (Section II-A); wheel radius 0.05 m and wheel distance 0.2 m from the
  centre are our choice.
* PRP mass 10 kg, yaw inertia 0.3 kg m² (a 0.25 m disc), wheel inertia 1e-4 kg m²,
  viscous rolling resistance 0.02 N m s/rad per wheel, free-joint viscous friction
  0.05 N m s/rad; a wheel slower than 0.01 rad/s counts as at rest for the controller.
* Object: 20 kg, 1.2 m × 0.6 m (inertia from the rectangle, 3.0 kg m²); three-robots
  carries a 2.4 m × 0.6 m, 35 kg object.
* Robots of ``paper`` at (0, ±0.25) m in the object frame (side by side, across the travel
  direction, object heading = travel direction); ``paper-inline`` at (±0.4, 0) m;
  ``three-robots`` at (0.9, 0), (0, 0), (-0.9, 0) m; ``single``: one robot at the centre of
  a 10 kg, 0.6 m × 0.6 m object.
* Human: pushes along the object's heading at the rear edge of the object, wants 0.3 m/s,
  speed-regulator gain 150 N s/m, at most 60 N (``three-robots``: 200 N s/m, 80 N;
  ``single``: 100 N s/m, 40 N, pushing at the free joint along the path, since one robot
  passes no moment and a push elsewhere would spin the object). With the brakes' drag the
  object then moves at about 0.25 m/s and the paper path takes about 22 s.
* Stand-in for Fig. 9: 1.5 m straight along +x, a 90° left arc of radius 1.5 m, 1.5 m
  straight (5.36 m). Desired orientation: the path tangent.
* Controller gains kp = 200 N/m, kd = 80 N s/m on both axes; a robot slower than 1 mm/s
  counts as able to give any force (eq. 18, held by static friction).
* Plant step 1 ms, control period 5 ms, recording 100 Hz, at most 30 s (40 s for
  ``slalom`` and ``three-robots``).
* Initial error: the object starts 0.05 m to the left of the path start and turned by 5°.
* Ideal sensors and brakes (no noise, lag or fault) unless a scenario says otherwise.
"""

from __future__ import annotations

import functools
import json
import math
import re
import types
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path as FsPath
from typing import TYPE_CHECKING, Annotated, Any, Literal, Union, get_args, get_origin

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

if TYPE_CHECKING:
    from passivebot.control import Plan
    from passivebot.human import HumanModel
    from passivebot.path import Path
    from passivebot.plant import PlantParams

__all__ = [
    "BrakeFault",
    "BrakesSpec",
    "ControllerSpec",
    "HumanSpec",
    "InitialOffset",
    "LayoutSpec",
    "ObjectSpec",
    "PathSpec",
    "RobotSpec",
    "Scenario",
    "ScenarioError",
    "SensorsSpec",
    "build_human",
    "build_path",
    "build_plan",
    "build_plant_params",
    "builtin_scenarios",
    "initial_object_pose",
    "load_scenario",
    "scenario_from_dict",
    "scenario_to_yaml",
]


class ScenarioError(ValueError):
    """A scenario that cannot be used; ``problems`` holds one line per problem.

    Parameters
    ----------
    problems : list of str
        Each names a key path and the bad value, e.g. ``robots[1].mass: must be > 0, got -3``.
    """

    def __init__(self, problems: Sequence[str]) -> None:
        self.problems: list[str] = list(problems)
        super().__init__("\n".join(self.problems))


# --- field types --------------------------------------------------------------------------
# strict=True: a YAML string "20" or a bool is not silently taken for a number.
Real = Annotated[float, Field(strict=True)]
Positive = Annotated[float, Field(strict=True, gt=0)]
NonNegative = Annotated[float, Field(strict=True, ge=0)]
Vec2 = Annotated[tuple[Real, ...], Field(min_length=2, max_length=2)]
PositiveVec2 = Annotated[tuple[Positive, ...], Field(min_length=2, max_length=2)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class LayoutSpec(_Model):
    """Wheel layout of one robot (becomes a :class:`passivebot.kinematics.OmniRobot`)."""

    wheel_angles_deg: tuple[Real, ...] = Field(default=(90.0, 210.0, 330.0), min_length=3)
    wheel_radius: Positive = 0.05
    wheel_distance: Positive = 0.2
    max_brake_torque: Positive = 5.6
    speed_eps: NonNegative = 0.01


class RobotSpec(_Model):
    """One robot: layout, inertia, where it holds the object, losses."""

    layout: LayoutSpec = LayoutSpec()
    mass: Positive = 10.0
    yaw_inertia: Positive = 0.3
    attachment: Vec2
    # Start yaw of the robot relative to the object (the free-joint angle), degrees.
    initial_yaw_deg: Real = 0.0
    wheel_inertia: NonNegative = 1e-4
    rolling_resistance: NonNegative = 0.02
    joint_friction: NonNegative = 0.05


class ObjectSpec(_Model):
    """The carried object: mass and either its size (a uniform rectangle) or its yaw inertia."""

    mass: Positive
    size: PositiveVec2 | None = None
    inertia: Positive | None = None

    @model_validator(mode="after")
    def _size_or_inertia(self) -> ObjectSpec:
        if (self.size is None) == (self.inertia is None):
            raise ValueError("give either size [l, w] or inertia, not both or neither")
        return self


class ForceNoiseSpec(_Model):
    """Ornstein–Uhlenbeck noise on the human's force: stationary std (N), correlation time (s)."""

    std: NonNegative = 0.0
    time_constant: Positive = 0.5


class SpeedVariationSpec(_Model):
    """Random changes of the preferred speed: ``speed (1 + fraction U)``, redrawn on average
    every ``mean_interval`` s."""

    fraction: Annotated[float, Field(strict=True, ge=0, lt=1)] = 0.0
    mean_interval: Positive = 3.0


class _HumanBase(_Model):
    # Handle point in the object frame, m.
    handle: Vec2 = (-0.6, 0.0)


class PusherSpec(_HumanBase):
    """A human who pushes toward a preferred speed (:class:`passivebot.human.Pusher`):
    ``F = clip(gain (speed - v_h . e) + feedforward, 0, max_force)`` along ``e``, the object
    heading (``direction: heading``) or the path tangent (``path``), turned by
    ``heading_offset_deg``."""

    model: Literal["pusher"]
    speed: NonNegative = 0.3
    gain: Positive = 60.0
    max_force: Positive = 60.0
    direction: Literal["heading", "path"] = "heading"
    heading_offset_deg: Real = 0.0
    feedforward: NonNegative = 0.0
    noise: ForceNoiseSpec = ForceNoiseSpec()
    speed_variation: SpeedVariationSpec = SpeedVariationSpec()


class SteeringSpec(PusherSpec):
    """A pusher who also pulls the handle back to the path (:class:`passivebot.human.SteeringHuman`):
    lateral stiffness ``steer_gain`` (N/m), at most ``steer_share`` of ``max_force``."""

    model: Literal["steering"]  # type: ignore[assignment]
    direction: Literal["heading", "path"] = "path"
    steer_gain: NonNegative = 100.0
    steer_share: Annotated[float, Field(strict=True, ge=0, le=1)] = 0.5


class RecordedSpec(_HumanBase):
    """A recorded force history (:class:`passivebot.human.RecordedForce`), linearly
    interpolated, zero outside the record: ``times`` (s) and ``forces`` ``[fx, fy]`` (N) in
    ``frame``."""

    model: Literal["recorded"]
    times: tuple[NonNegative, ...] = Field(min_length=2)
    forces: tuple[Vec2, ...] = Field(min_length=2)
    frame: Literal["world", "object"] = "world"

    @model_validator(mode="after")
    def _consistent(self) -> RecordedSpec:
        if len(self.times) != len(self.forces):
            raise ValueError(
                f"times and forces must have the same length, got {len(self.times)} and {len(self.forces)}"
            )
        if any(b <= a for a, b in zip(self.times, self.times[1:], strict=False)):
            raise ValueError(f"times must increase strictly, got {_fmt(list(self.times))}")
        return self


HumanSpec = Annotated[PusherSpec | SteeringSpec | RecordedSpec, Field(discriminator="model")]


class _PathBase(_Model):
    # Desired object heading: the path tangent (the paper's choice) plus a constant offset.
    orientation_offset_deg: Real = 0.0


class PaperPathSpec(_PathBase):
    """Our stand-in for Fig. 9 (:func:`passivebot.path.paper_path`): 1.5 m straight, 90° left
    arc of radius 1.5 m, 1.5 m straight."""

    kind: Literal["paper"]


class SlalomPathSpec(_PathBase):
    """An S-shaped path of alternating arcs (:func:`passivebot.path.slalom_path`)."""

    kind: Literal["slalom"]
    radius: Positive = 1.0
    turn_deg: Annotated[float, Field(strict=True, gt=0, le=90)] = 45.0
    n_bends: Annotated[int, Field(strict=True, ge=2)] = 4
    lead: NonNegative = 0.6


class LoopPathSpec(_PathBase):
    """A closed rounded rectangle (:func:`passivebot.path.loop_path`)."""

    kind: Literal["loop"]
    width: Positive = 3.0
    height: Positive = 2.0
    corner_radius: Positive = 0.5


class LinePathSpec(_PathBase):
    """A straight line from the origin."""

    kind: Literal["line"]
    length: Positive = 3.0
    heading_deg: Real = 0.0


class WaypointsPathSpec(_PathBase):
    """A polyline through waypoints (world frame, m), corners optionally rounded
    (:func:`passivebot.path.from_waypoints`)."""

    kind: Literal["waypoints"]
    points: tuple[Vec2, ...] = Field(min_length=2)
    corner_radius: Positive | None = None


PathSpec = Annotated[
    PaperPathSpec | SlalomPathSpec | LoopPathSpec | LinePathSpec | WaypointsPathSpec,
    Field(discriminator="kind"),
]


class ControllerSpec(_Model):
    """Controller name (a key of ``passivebot.control.CONTROLLERS``) and PD gains (eq. 15)."""

    name: str = "distributed"
    kp: Positive = 200.0
    kd: NonNegative = 80.0
    # A robot slower than this counts as at rest (able) in the feasibility test of eq. 18, m/s.
    v_eps: NonNegative = 0.001
    # Safety: above this speed of the representative point (m/s) the brakes slow the object at
    # max_deceleration (m/s²) instead of tracking (passivebot.control.SpeedLimit); null = none.
    speed_limit: Positive | None = None
    max_deceleration: Positive = 1.0


class SensorsSpec(_Model):
    """Sensor imperfections (all zero = ideal sensors).

    ``encoder_counts`` / ``joint_encoder_counts``: counts per revolution of the wheel and
    free-joint encoders (0 = continuous); ``*_noise_std``: white-noise standard deviations of
    the reported wheel speeds (rad/s), joint angle (rad) and each odometry wheel-angle
    increment (rad, a random-walk drift); ``odometry_radius_error``: relative error of the
    wheel radius odometry assumes (a systematic drift); ``encoder_dropout``: probability that
    a robot's observation at a control step is lost (``valid = False``; the controller then
    releases its brakes and restarts its estimate).
    """

    encoder_counts: Annotated[int, Field(strict=True, ge=0)] = 0
    joint_encoder_counts: Annotated[int, Field(strict=True, ge=0)] = 0
    wheel_speed_noise_std: NonNegative = 0.0
    joint_angle_noise_std: NonNegative = 0.0
    odometry_increment_noise_std: NonNegative = 0.0
    odometry_radius_error: Annotated[float, Field(strict=True, gt=-1)] = 0.0
    encoder_dropout: Annotated[float, Field(strict=True, ge=0, lt=1)] = 0.0


class BrakeFault(_Model):
    """A brake that fails at time ``at``: it then gives 0 or a fixed torque magnitude.

    ``diagnosed``: the fault is declared in the shared plan, so every robot knows it (our
    controller compensates it where that was measured to help, see
    :mod:`passivebot.control.ours`); false = an undiagnosed fault that only the plant knows.
    """

    robot: Annotated[int, Field(strict=True, ge=0)]
    wheel: Annotated[int, Field(strict=True, ge=0)]
    mode: Literal["stuck_zero", "stuck_value"]
    value: NonNegative = 0.0
    at: NonNegative = 0.0
    diagnosed: Annotated[bool, Field(strict=True)] = True


class BrakesSpec(_Model):
    """Brake imperfections: first-order lag (time constant, s) and faults."""

    lag: NonNegative = 0.0
    faults: tuple[BrakeFault, ...] = ()


class InitialOffset(_Model):
    """Start pose of the object relative to the path start.

    ``position`` is in the path-start frame (x along the start tangent, y to its left), m;
    ``heading_deg`` is added to the start heading.
    """

    position: Vec2 = (0.0, 0.0)
    heading_deg: Real = 0.0


class Scenario(_Model):
    """A complete, validated scenario. Build one with :func:`load_scenario` or
    :func:`scenario_from_dict`; it is immutable (use :meth:`with_overrides`)."""

    name: str = "unnamed"
    description: str = ""
    robots: tuple[RobotSpec, ...] = Field(min_length=1)
    object: ObjectSpec
    human: HumanSpec
    path: PathSpec
    controller: ControllerSpec = ControllerSpec()
    dt: Positive = 0.001
    control_period: Positive = 0.005
    duration: Positive = 30.0
    record_rate: Positive = 100.0
    sensors: SensorsSpec = SensorsSpec()
    brakes: BrakesSpec = BrakesSpec()
    seed: Annotated[int, Field(strict=True, ge=0)] = 0
    initial_offset: InitialOffset = InitialOffset()

    @model_validator(mode="after")
    def _cross_checks(self) -> Scenario:
        # Checks that need more than one field; each line carries its own key path (see
        # _problems_from_validation_error, which splits them again).
        problems: list[str] = []
        names = _controller_names()
        if self.controller.name not in names:
            problems.append(f"controller.name: must be one of {', '.join(names)}, got {self.controller.name!r}")
        # The loop counts plant steps: control and recording must fall on whole steps.
        ratio = self.control_period / self.dt
        if ratio < 1 - 1e-9:
            problems.append(f"control_period: must be >= dt ({self.dt!r}), got {self.control_period!r}")
        elif abs(ratio - round(ratio)) > 1e-6 * ratio:
            problems.append(
                f"control_period: must be a whole multiple of dt ({self.dt!r}), got {self.control_period!r}"
            )
        ratio = 1.0 / (self.record_rate * self.dt)
        if ratio < 1 - 1e-9:
            problems.append(f"record_rate: must be <= 1/dt ({1.0 / self.dt:g} Hz), got {self.record_rate!r}")
        elif abs(ratio - round(ratio)) > 1e-6 * ratio:
            problems.append(
                f"record_rate: 1/record_rate must be a whole multiple of dt ({self.dt!r}), got {self.record_rate!r}"
            )
        if self.duration < self.dt:
            problems.append(f"duration: must be >= dt ({self.dt!r}), got {self.duration!r}")
        n = len(self.robots)
        k0 = len(self.robots[0].layout.wheel_angles_deg)
        for i, r in enumerate(self.robots):
            if len(r.layout.wheel_angles_deg) != k0:
                problems.append(
                    f"robots[{i}].layout.wheel_angles_deg: every robot must have {k0} wheels like robots[0],"
                    f" got {len(r.layout.wheel_angles_deg)}"
                )
        for i, f in enumerate(self.brakes.faults):
            if f.robot >= n:
                problems.append(f"brakes.faults[{i}].robot: must be < {n} (the number of robots), got {f.robot}")
                continue
            k = len(self.robots[f.robot].layout.wheel_angles_deg)
            if f.wheel >= k:
                problems.append(f"brakes.faults[{i}].wheel: must be < {k} (wheels of robot {f.robot}), got {f.wheel}")
            tmax = self.robots[f.robot].layout.max_brake_torque
            if f.value > tmax:
                problems.append(
                    f"brakes.faults[{i}].value: must be <= max_brake_torque of robot {f.robot} ({tmax!r}),"
                    f" got {f.value!r}"
                )
        for i, r in enumerate(self.robots):
            try:
                _omni_robot(r.layout)
            except ValueError as e:
                problems.append(f"robots[{i}].layout.{e}")
        if problems:
            raise ValueError(_CROSS_MARK + "\n".join(problems))
        return self

    def with_overrides(self, overrides: Mapping[str, Any]) -> Scenario:
        """A copy with some values replaced, re-validated.

        Parameters
        ----------
        overrides : mapping of str to value
            Dotted key paths, with ``[i]`` for one list item or ``[*]`` for all of them:
            ``{"human.speed": 0.4, "robots[*].mass": 15, "robots[0].attachment": [0, 0.3]}``.

        Raises
        ------
        ScenarioError
            On a path that does not lead anywhere, or a value the schema rejects.
        """
        data = self.model_dump(mode="python")
        problems: list[str] = []
        for key, value in overrides.items():
            try:
                _set_path(data, _parse_key(key), _plain(value))
            except _OverrideError as e:
                problems.append(f"override {key!r}: {e}")
        if problems:
            raise ScenarioError(problems)
        return scenario_from_dict(data)


_CROSS_MARK = "\x00cross\x00"
_DISCRIMINATED = {"human": "model", "path": "kind"}


def _controller_names() -> list[str]:
    from passivebot.control import CONTROLLERS

    return sorted(CONTROLLERS)


def _exact(value: Any) -> Any:
    """A cache key that tells apart what ``==`` does not: ``1`` and ``1.0``, ``0.0`` and ``-0.0``."""
    if isinstance(value, tuple):
        return tuple(_exact(v) for v in value)
    if value is None or isinstance(value, str):
        return value
    return type(value).__name__, float(value).hex()


def _omni_robot(layout: LayoutSpec) -> Any:
    """The :class:`~passivebot.kinematics.OmniRobot` of ``layout``; one instance per layout.

    A run builds each robot four times (validation, the plant, the plan) and a sweep runs
    thousands of cases with the same robots; the robot is frozen, and the constants derived
    from it (its Jacobian pseudo-inverses, the brake allocation's polygon table, which
    :mod:`passivebot.brakes` keeps on the instance) are then computed once per layout instead
    of once per build: about a fifth of a paper run's set-up.
    """
    return _omni_robot_of(_exact((layout.wheel_angles_deg, layout.wheel_radius, layout.wheel_distance,
                                  layout.max_brake_torque, layout.speed_eps)), layout)


@functools.lru_cache(maxsize=256)
def _omni_robot_of(key: Any, layout: LayoutSpec) -> Any:
    # Keyed by ``key`` alone in effect: equal keys come from layouts of the same values.
    from passivebot.kinematics import OmniRobot

    return OmniRobot(
        wheel_angles=tuple(math.radians(a) for a in layout.wheel_angles_deg),
        wheel_radius=layout.wheel_radius,
        wheel_distance=layout.wheel_distance,
        max_brake_torque=layout.max_brake_torque,
        speed_eps=layout.speed_eps,
    )


# --- error formatting ---------------------------------------------------------------------


def _fmt(value: Any) -> str:
    """A bad value as it would be written in YAML, short."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif value is None:
        text = "null"
    elif isinstance(value, float | int):
        text = repr(value)
    elif isinstance(value, str):
        text = repr(value)
    else:
        try:
            text = json.dumps(value, default=repr)
        except (TypeError, ValueError):
            text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _key_path(loc: Sequence[int | str]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + part
    return out or "top level"


def _clean_loc(loc: tuple[int | str, ...]) -> tuple[int | str, ...]:
    # pydantic puts the tag of a discriminated union into loc ('human', 'pusher', 'speed'):
    # the user never wrote that level, so drop it.
    if len(loc) >= 2 and loc[0] in _DISCRIMINATED and isinstance(loc[1], str) and loc[1].islower():
        tags = {"human": ("pusher", "steering", "recorded"), "path": ("paper", "slalom", "loop", "line", "waypoints")}
        if loc[1] in tags[str(loc[0])]:
            return (loc[0], *loc[2:])
    return loc


def _model_class(tp: Any, part: int | str | None = None) -> Any:
    """The pydantic model class inside a field type (through Annotated, Optional, tuples and
    discriminated unions, whose member is picked by the tag ``part``)."""
    while True:
        origin = get_origin(tp)
        if origin is Annotated:
            tp = get_args(tp)[0]
        elif origin is tuple:
            tp = get_args(tp)[0]
        elif origin in (Union, types.UnionType):
            members = [a for a in get_args(tp) if a is not type(None)]
            if len(members) == 1:
                tp = members[0]
                continue
            for m in members:
                field = getattr(m, "model_fields", {}).get("model") or getattr(m, "model_fields", {}).get("kind")
                if field is not None and part in get_args(field.annotation):
                    return m
            return None
        else:
            return tp if isinstance(tp, type) and issubclass(tp, BaseModel) else None


def _valid_keys(loc: tuple[int | str, ...]) -> list[str]:
    """Keys allowed in the mapping at raw pydantic ``loc`` (empty if it cannot be told)."""
    cls: Any = Scenario
    pending: Any = None  # a field type waiting for a tag or an index
    for part in loc:
        if pending is not None:
            cls = _model_class(pending, part)
            pending = None
            if cls is not None:
                # The tag itself (a discriminated union) names no key: stay at the member.
                if isinstance(part, str) and part not in cls.model_fields:
                    continue
        if cls is None:
            return []
        if isinstance(part, int):
            continue
        if part not in cls.model_fields:
            return []
        tp = cls.model_fields[part].annotation
        inner = _model_class(tp)
        if inner is None:
            pending = tp
            cls = None
        else:
            cls = inner
    if pending is not None:
        return []
    return list(cls.model_fields) if cls is not None else []


def _message(err: Mapping[str, Any]) -> tuple[tuple[int | str, ...], str]:
    """(cleaned loc, message) for one pydantic error."""
    loc = _clean_loc(tuple(err["loc"]))
    kind = err["type"]
    ctx = err.get("ctx", {}) or {}
    got = _fmt(err.get("input"))
    if kind == "extra_forbidden":
        valid = _valid_keys(tuple(err["loc"])[:-1])
        return loc, "unknown key" + (f" (valid keys: {', '.join(valid)})" if valid else "")
    if kind == "missing":
        return loc, "required key is missing"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<", "less_than_equal": "<="}[kind]
        bound = next(iter(ctx.values()))
        return loc, f"must be {op} {_fmt(bound).removesuffix('.0')}, got {got}"
    if kind == "finite_number":
        return loc, f"must be finite, got {got}"
    if kind in ("float_type", "float_parsing"):
        return loc, f"must be a number, got {got}"
    if kind in ("int_type", "int_parsing", "int_from_float"):
        return loc, f"must be an integer, got {got}"
    if kind in ("string_type",):
        return loc, f"must be a string, got {got}"
    if kind in ("tuple_type", "list_type"):
        return loc, f"must be a list, got {got}"
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        return loc, f"must be a mapping, got {got}"
    if kind == "literal_error":
        return loc, f"must be one of {ctx.get('expected', '?')}, got {got}"
    if kind == "union_tag_invalid":
        disc = _DISCRIMINATED.get(str(loc[-1]), "kind") if loc else "kind"
        return (*loc, disc), f"must be one of {ctx.get('expected_tags', '?')}, got {_fmt(ctx.get('tag'))}"
    if kind == "union_tag_not_found":
        disc = _DISCRIMINATED.get(str(loc[-1]), "kind") if loc else "kind"
        return (*loc, disc), "required key is missing"
    if kind == "too_short":
        n = ctx.get("min_length")
        return loc, f"must have at least {n} item{'s' if n != 1 else ''}, got {got}"
    if kind == "too_long":
        n = ctx.get("max_length")
        return loc, f"must have at most {n} item{'s' if n != 1 else ''}, got {got}"
    if kind == "value_error":
        return loc, str(err["msg"]).removeprefix("Value error, ")
    msg = str(err["msg"])
    return loc, f"{msg[:1].lower()}{msg[1:]}, got {got}"


def _problems_from_validation_error(exc: ValidationError) -> list[str]:
    """One line per problem, ``key.path[i].name: message, got value``."""
    errors = exc.errors()
    messages = [_message(e) for e in errors]
    locs = [m[0] for m in messages]
    problems: list[str] = []
    for (loc, msg), err in zip(messages, errors, strict=True):
        if msg.startswith(_CROSS_MARK):
            problems.extend(msg.removeprefix(_CROSS_MARK).split("\n"))
            continue
        # A tuple whose item failed also reports "too short" (the item was dropped): once is enough.
        if err["type"] in ("too_short", "too_long") and any(len(o) > len(loc) and o[: len(loc)] == loc for o in locs):
            continue
        problems.append(f"{_key_path(loc)}: {msg}")
    return problems


# --- loading ------------------------------------------------------------------------------


def scenario_from_dict(data: Any) -> Scenario:
    """Validate a mapping (as read from YAML) into a :class:`Scenario`.

    Raises
    ------
    ScenarioError
        Listing every problem, one line each.
    """
    if not isinstance(data, Mapping):
        raise ScenarioError([f"top level: must be a mapping of keys, got {type(data).__name__} {_fmt(data)}"])
    try:
        return Scenario.model_validate(dict(data))
    except ValidationError as exc:
        raise ScenarioError(_problems_from_validation_error(exc)) from None


def _scenarios_dir() -> Any:
    return resources.files("passivebot").joinpath("scenarios")


def builtin_scenarios() -> list[str]:
    """Names of the scenarios shipped with the package, sorted."""
    return sorted(p.name.removesuffix(".yaml") for p in _scenarios_dir().iterdir() if p.name.endswith(".yaml"))


class _UniqueKeyLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses a key given twice in one mapping (PyYAML would
    silently keep the last one, hiding a typo'd copy-paste)."""


def _construct_unique_mapping(loader: _UniqueKeyLoader, node: yaml.MappingNode, deep: bool = False) -> Any:
    seen: set[Any] = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        try:
            duplicate = key in seen
        except TypeError:  # an unhashable key: let the normal constructor report it
            break
        if duplicate:
            raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
        seen.add(key)
    return loader.construct_mapping(node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_unique_mapping)


#: No scenario needs more; a deeper tree is refused before pydantic walks it recursively.
_MAX_DEPTH = 32


def _depth(node: Any) -> int:
    """Nesting depth of a YAML tree (a scalar is 0), without recursion."""
    deepest, stack = 0, [(node, 0)]
    while stack:
        item, d = stack.pop()
        deepest = max(deepest, d)
        if d > _MAX_DEPTH:
            break
        if isinstance(item, Mapping):
            stack.extend((v, d + 1) for v in item.values())
        elif isinstance(item, list | tuple):
            stack.extend((v, d + 1) for v in item)
    return deepest


def _parse_yaml(text: str, source: str) -> Any:
    if not text.strip():
        raise ScenarioError([f"{source}: file is empty"])
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)  # a SafeLoader subclass: still safe
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc)
        if isinstance(exc, yaml.reader.ReaderError):  # its str() spans lines: keep one
            problem = f"unacceptable character #x{exc.character:04x} at byte {exc.position}"
        problem = " ".join(str(problem).split())
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise ScenarioError([f"{source}: YAML syntax error{where}: {problem}"]) from None
    except RecursionError:  # PyYAML's composer recurses once per nesting level
        raise ScenarioError([f"{source}: nested too deeply (more than about {_MAX_DEPTH} levels)"]) from None
    if _depth(data) > _MAX_DEPTH:
        raise ScenarioError([f"{source}: nested too deeply (more than {_MAX_DEPTH} levels)"])
    if data is None:
        raise ScenarioError([f"{source}: file is empty"])
    if not isinstance(data, Mapping):
        raise ScenarioError([f"{source}: top level must be a mapping of keys, got {type(data).__name__}"])
    return data


def load_scenario(name_or_path: str | FsPath) -> Scenario:
    """Load a built-in scenario by name, or a YAML file by path.

    Parameters
    ----------
    name_or_path : str or pathlib.Path
        A built-in name (see :func:`builtin_scenarios`) or the path of a YAML file.

    Raises
    ------
    ScenarioError
        On an unknown name, an unreadable, binary, empty or malformed file, or invalid content.
    """
    path = FsPath(name_or_path)
    text: str
    source = str(name_or_path)
    looks_like_file = isinstance(name_or_path, FsPath) or path.suffix in (".yaml", ".yml") or "/" in source
    if looks_like_file or path.exists():
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise ScenarioError([f"{source}: cannot read: {exc.strerror or exc}"]) from None
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ScenarioError([f"{source}: not a text file (invalid UTF-8 at byte {exc.start})"]) from None
        if "\x00" in text:
            raise ScenarioError([f"{source}: not a text file (contains NUL bytes)"])
    else:
        names = builtin_scenarios()
        if source not in names:
            raise ScenarioError(
                [f"{source!r}: no such file and no such built-in scenario (built-ins: {', '.join(names)})"]
            )
        text = _scenarios_dir().joinpath(f"{source}.yaml").read_text(encoding="utf-8")
    return scenario_from_dict(_parse_yaml(text, source))


def scenario_to_yaml(scenario: Scenario) -> str:
    """The scenario as YAML text; ``load`` of it gives an equal scenario."""
    data = scenario.model_dump(mode="json")
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=None, allow_unicode=True)


# --- overrides ----------------------------------------------------------------------------


class _OverrideError(Exception):
    pass


def _plain(value: Any) -> Any:
    """numpy scalars and arrays as Python numbers and lists (what YAML would give), so a sweep
    may pass ``np.float64(0.4)`` or ``np.array([0, 0.3])``."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


_KEY_PART = re.compile(r"^(?P<name>[A-Za-z_][A-Za-z0-9_]*)(?P<idx>(\[(\d+|\*)\])*)$")


def _parse_key(key: str) -> list[str | int]:
    """``"robots[*].layout.mass"`` → ``["robots", "*", "layout", "mass"]`` ("*" = every item)."""
    parts: list[str | int] = []
    for token in key.split("."):
        m = _KEY_PART.match(token)
        if m is None:
            raise _OverrideError(f"not a key path (use name.name[i].name), bad part {token!r}")
        parts.append(m["name"])
        for idx in re.findall(r"\[(\d+|\*)\]", m["idx"]):
            parts.append("*" if idx == "*" else int(idx))
    return parts


def _set_path(node: Any, parts: Sequence[str | int], value: Any) -> None:
    head, rest = parts[0], parts[1:]
    if isinstance(head, int) or head == "*":
        if not isinstance(node, list | tuple):
            raise _OverrideError(f"[{head}] used on a value that is not a list")
        items = list(range(len(node))) if head == "*" else [head]
        for i in items:
            if not isinstance(i, int) or i >= len(node):
                raise _OverrideError(f"index {i} out of range (the list has {len(node)} items)")
            if isinstance(node, tuple):
                raise _OverrideError("cannot change an item of a fixed pair; set the whole list")
            if rest:
                _set_path(node[i], rest, value)
            else:
                node[i] = value
        return
    if not isinstance(node, dict):
        raise _OverrideError(f"{head!r} used on a value that is not a mapping")
    if not rest:
        node[head] = value
        return
    if head not in node or node[head] is None:
        raise _OverrideError(f"no key {head!r} here")
    child = node[head]
    if isinstance(child, tuple) and child and isinstance(child[0], dict):
        child = list(child)  # lists of mappings (robots, faults) dump as tuples
        node[head] = child
    _set_path(child, rest, value)


# --- builders -----------------------------------------------------------------------------


def initial_object_pose(scenario: Scenario, path: Path) -> np.ndarray:
    """Start pose ``(x, y, theta)`` of the object, world frame: path start plus the offset.

    Parameters
    ----------
    scenario : Scenario
    path : passivebot.path.Path
        The path built by :func:`build_path`.

    Returns
    -------
    ndarray, shape (3,)
        m, m, rad.
    """
    p0 = np.asarray(path.point(0.0), dtype=float)
    h0 = float(path.heading(0.0))
    off = np.asarray(scenario.initial_offset.position, dtype=float)
    c, s = math.cos(h0), math.sin(h0)
    p = p0 + np.array([c * off[0] - s * off[1], s * off[0] + c * off[1]])
    return np.array([p[0], p[1], h0 + math.radians(scenario.initial_offset.heading_deg)])


def build_plant_params(scenario: Scenario) -> PlantParams:
    """The plant's parameters for a scenario (robots, object, the human's handle, imperfections).

    Returns
    -------
    passivebot.plant.PlantParams
    """
    from passivebot.plant import BrakeFailure, ObjectParams, PlantParams, RobotParams, SensorParams

    s = scenario
    robots = tuple(
        RobotParams(
            robot=_omni_robot(r.layout),
            mass=r.mass,
            inertia=r.yaw_inertia,
            wheel_inertia=r.wheel_inertia,
            rolling_resistance=r.rolling_resistance,
            joint_friction=r.joint_friction,
        )
        for r in s.robots
    )
    obj = ObjectParams(mass=s.object.mass, inertia=s.object.inertia, size=s.object.size)  # type: ignore[arg-type]
    sensors = SensorParams(
        encoder_counts=s.sensors.encoder_counts,
        joint_encoder_counts=s.sensors.joint_encoder_counts,
        wheel_speed_noise=s.sensors.wheel_speed_noise_std,
        joint_angle_noise=s.sensors.joint_angle_noise_std,
        odometry_increment_noise=s.sensors.odometry_increment_noise_std,
        odometry_radius_error=s.sensors.odometry_radius_error,
        encoder_dropout=s.sensors.encoder_dropout,
    )
    failures = tuple(
        BrakeFailure(robot=f.robot, wheel=f.wheel, mode=f.mode, value=f.value, start_time=f.at) for f in s.brakes.faults
    )
    return PlantParams(
        object=obj,
        robots=robots,
        attachments=tuple((float(r.attachment[0]), float(r.attachment[1])) for r in s.robots),
        handles=(tuple(s.human.handle),),  # type: ignore[arg-type]
        dt=s.dt,
        brake_time_constant=s.brakes.lag,
        brake_failures=failures,
        sensors=sensors,
    )


def build_path(scenario: Scenario) -> Path:
    """The desired path of the representative point.

    Returns
    -------
    passivebot.path.Path
    """
    spec = scenario.path
    # The path is what its spec's shape fields make (the heading offset is the plan's), so
    # equal shapes share one path: a path is immutable and keeps its search grid, and a
    # sweep's worker runs case after case on the same path (0.2 ms a paper run).
    key = tuple((k, _exact(v)) for k, v in spec if k != "orientation_offset_deg")
    path = _PATHS.get(key)
    if path is None:
        if len(_PATHS) >= _PATHS_KEPT:
            del _PATHS[next(iter(_PATHS))]  # the oldest
        path = _PATHS[key] = _new_path(spec)
    return path


#: build_path's paths by shape (kind and shape values, exactly), at most :data:`_PATHS_KEPT`.
_PATHS: dict[Any, Path] = {}
_PATHS_KEPT = 64


def _new_path(spec: PathSpec) -> Path:
    from passivebot import path as pth

    if isinstance(spec, PaperPathSpec):
        return pth.paper_path()
    if isinstance(spec, SlalomPathSpec):
        return pth.slalom_path(
            radius=spec.radius, turn=math.radians(spec.turn_deg), n_bends=spec.n_bends, lead=spec.lead
        )
    if isinstance(spec, LoopPathSpec):
        return pth.loop_path(width=spec.width, height=spec.height, corner_radius=spec.corner_radius)
    if isinstance(spec, LinePathSpec):
        h = math.radians(spec.heading_deg)
        return pth.Line((0.0, 0.0), (spec.length * math.cos(h), spec.length * math.sin(h)))
    return pth.from_waypoints(np.asarray(spec.points, dtype=float), corner_radius=spec.corner_radius)


def build_plan(scenario: Scenario, controller_name: str | None = None, *, path: Path | None = None) -> Plan:
    """The plan every robot knows in advance: layouts, attachments, path, gains, period.

    Parameters
    ----------
    scenario : Scenario
    controller_name : str, optional
        Unused by the plan itself (every controller shares it); accepted so the call reads
        like the run it prepares, and checked against the registry.
    path : passivebot.path.Path, optional
        The scenario's path if already built (default: :func:`build_path`).

    Returns
    -------
    passivebot.control.Plan
    """
    from passivebot import control
    from passivebot.path import OrientationProfile

    CONTROLLERS = control.CONTROLLERS
    if controller_name is not None and controller_name not in CONTROLLERS:
        raise ValueError(f"controller: must be one of {', '.join(sorted(CONTROLLERS))}, got {controller_name!r}")
    p = build_path(scenario) if path is None else path
    offset = math.radians(scenario.path.orientation_offset_deg)
    c = scenario.controller
    limit = None
    if c.speed_limit is not None:
        mass = scenario.object.mass + sum(r.mass for r in scenario.robots)
        limit = control.SpeedLimit(speed=c.speed_limit, deceleration=c.max_deceleration, mass=mass)
    faults = tuple(
        control.DiagnosedFault(robot=f.robot, wheel=f.wheel, level=f.value if f.mode == "stuck_value" else 0.0, at=f.at)
        for f in scenario.brakes.faults
        if f.diagnosed
    )
    return control.Plan(
        robots=tuple(_omni_robot(r.layout) for r in scenario.robots),
        attachments=np.array([r.attachment for r in scenario.robots], dtype=float),
        path=p,
        kp=c.kp * np.eye(2),
        kd=c.kd * np.eye(2),
        orientation=None if offset == 0.0 else OrientationProfile.constant_offset(offset),
        control_period=scenario.control_period,
        v_eps=c.v_eps,
        speed_limit=limit,
        faults=faults,
    )


def build_human(scenario: Scenario, path: Path) -> HumanModel:
    """The human operator model, with its handle on the object.

    Parameters
    ----------
    scenario : Scenario
    path : passivebot.path.Path
        The desired path (a steering human steers to it; a pusher may push along it).

    Returns
    -------
    passivebot.human.HumanModel
        Not yet reset: call ``reset(rng)`` before the run.
    """
    from passivebot import human as hm

    spec = scenario.human
    if isinstance(spec, RecordedSpec):
        f = np.asarray(spec.forces, dtype=float)
        return hm.RecordedForce(spec.times, f[:, 0], f[:, 1], frame=spec.frame, handle=spec.handle)
    common: dict[str, Any] = {
        "direction": spec.direction,
        "path": path,
        "heading_offset": math.radians(spec.heading_offset_deg),
        "feedforward": spec.feedforward,
        "noise": hm.ForceNoise(std=spec.noise.std, time_constant=spec.noise.time_constant),
        "speed_variation": hm.SpeedVariation(
            fraction=spec.speed_variation.fraction, mean_interval=spec.speed_variation.mean_interval
        ),
        "handle": spec.handle,
    }
    if isinstance(spec, SteeringSpec):
        return hm.SteeringHuman(
            spec.speed, spec.gain, spec.max_force, steer_gain=spec.steer_gain, steer_share=spec.steer_share, **common
        )
    return hm.Pusher(spec.speed, spec.gain, spec.max_force, **common)
