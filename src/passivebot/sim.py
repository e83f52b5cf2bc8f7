"""Simulation runs: a scenario in, a :class:`passivebot.result.Result` out.

The loop is thin; the physics lives in :mod:`passivebot.plant`, the decisions in
:mod:`passivebot.control`:

* the plant advances at ``dt``;
* every ``control_period`` each robot's controller gets only its own observation
  (``plant.observe``) and returns its brake magnitudes, held (zero-order hold) until the next
  control step;
* the human model gives its force at the handle from the true object state, at every plant step;
* samples are recorded at ``record_rate``;
* the run stops when the representative point's progress along the path reaches
  ``length - 0.02 m`` (``completed``; checked at every control step) or at ``duration``.

Errors recorded (and summarised by :func:`passivebot.result.compute_metrics`): position error =
distance from the representative point to its nearest path point (nearest point tracked from the
previous one, so a path that comes back near itself does not jump), signed lateral error
(positive to the left), orientation error = ``theta_o`` minus the desired heading, wrapped to
(-pi, pi].

Randomness: one ``numpy.random.SeedSequence(seed)`` spawns independent streams for the plant's
sensors and for the human, so the same seed gives identical arrays.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from passivebot.control import CONTROLLERS, ControlOutput, make_controller
from passivebot.kinematics import cross2
from passivebot.plant import Plant
from passivebot.result import Result, compute_metrics
from passivebot.scenario import (
    Scenario,
    build_human,
    build_path,
    build_plan,
    build_plant_params,
    initial_object_pose,
)

__all__ = ["FINISH_TOLERANCE", "path_errors", "simulate", "wrap_angle"]

FloatArray = NDArray[np.float64]

#: The run is complete when the progress is within this distance of the path end, m.
FINISH_TOLERANCE = 0.02

# Spacing of the dense path samples kept for plotting, m.
_PATH_SAMPLE_SPACING = 0.01


def wrap_angle(angle: float) -> float:
    """``angle`` wrapped to (-pi, pi], rad."""
    a = math.remainder(angle, 2.0 * math.pi)  # in [-pi, pi]
    return math.pi if a == -math.pi else a


def path_errors(path: Any, position: FloatArray, s_hint: float | None) -> tuple[float, float, float]:
    """Nearest path point and the errors of ``position`` relative to it.

    Parameters
    ----------
    path : passivebot.path.Path
    position : ndarray, shape (2,)
        Representative point, world frame, m.
    s_hint : float or None
        Previous arc length (the nearest local minimum to it is taken).

    Returns
    -------
    s : float
        Arc length of the nearest point, m.
    distance : float
        ``|p - path.point(s)|``, m.
    lateral : float
        ``cross2(t(s), p - path.point(s))``: signed, positive to the left of the path, m.
    """
    s = float(path.nearest(position, s_hint))
    d = np.asarray(position, dtype=float) - np.asarray(path.point(s), dtype=float)
    lateral = float(cross2(np.asarray(path.tangent(s), dtype=float), d))
    return s, float(math.hypot(d[0], d[1])), lateral


def simulate(
    scenario: Scenario,
    controller: str | None = None,
    *,
    progress: Callable[[float], None] | None = None,
) -> Result:
    """Run one scenario.

    Parameters
    ----------
    scenario : Scenario
        The validated scenario (see :func:`passivebot.scenario.load_scenario`).
    controller : str, optional
        A key of ``passivebot.control.CONTROLLERS``; None runs the scenario's own.
    progress : callable, optional
        Called with the fraction of the run done (0..1), about every 1 % and at the end.

    Returns
    -------
    Result
        Arrays sampled at ``scenario.record_rate`` plus metrics.

    Raises
    ------
    ValueError
        If ``controller`` is not a registered name.
    """
    name = scenario.controller.name if controller is None else controller
    if name not in CONTROLLERS:
        raise ValueError(f"controller: must be one of {', '.join(sorted(CONTROLLERS))}, got {name!r}")

    path = build_path(scenario)
    plan = build_plan(scenario, name, path=path)
    params = build_plant_params(scenario)
    plant_seq, human_seq = np.random.SeedSequence(scenario.seed).spawn(2)
    plant = Plant(params, rng=np.random.default_rng(plant_seq))
    human = build_human(scenario, path)
    human.reset(np.random.default_rng(human_seq))
    controllers = [make_controller(name, plan, k) for k in range(params.n_robots)]
    for c in controllers:
        c.reset()

    pose0 = initial_object_pose(scenario, path)
    yaws0 = pose0[2] + np.radians([r.initial_yaw_deg for r in scenario.robots])
    state = plant.reset(q0=np.concatenate([pose0, yaws0]))

    n, k = params.n_robots, params.n_wheels
    dt = scenario.dt
    control_every = max(1, round(scenario.control_period / dt))
    record_every = max(1, round(1.0 / (scenario.record_rate * dt)))
    n_steps = math.ceil(scenario.duration / dt - 1e-9)
    report_every = max(1, n_steps // 100)
    finish_s = path.length - FINISH_TOLERANCE

    rec: dict[str, list[Any]] = {key: [] for key in _RECORDED}
    control_feasible: list[NDArray[np.bool_]] = []
    commands = np.zeros((n, k))
    outputs: list[ControlOutput] = [c.safe_output() for c in controllers]
    s_hint: float | None = None
    s_now, dist, lateral = path_errors(path, state.q[:2], None)
    completed = False
    finish_time: float | None = None

    def record(force: FloatArray) -> None:
        q = state.q
        heading_d = plan.desired_heading(s_now)[0]
        rec["t"].append(state.t)
        rec["object_pose"].append(q[:3].copy())
        rec["robot_pose"].append(plant.robot_poses(state))
        rec["wheel_speeds"].append(np.asarray(state.wheel_speeds, dtype=float).copy())
        rec["brake_commands"].append(commands.copy())
        rec["brake_torques"].append(np.asarray(state.torques, dtype=float).copy())
        rec["human_force"].append(np.asarray(force, dtype=float).reshape(2))
        rec["kinetic_energy"].append(plant.kinetic_energy(state))
        rec["human_work"].append(state.human_work)
        rec["dissipation"].append(state.dissipation)
        rec["desired_pose"].append(np.array([*np.asarray(path.point(s_now), dtype=float), heading_d]))
        rec["progress"].append(s_now)
        rec["position_error"].append(dist)
        rec["lateral_error"].append(lateral)
        rec["orientation_error"].append(wrap_angle(float(q[2]) - heading_d))
        rec["virtual_force"].append(np.array([o.virtual_force for o in outputs]))
        rec["brake_force"].append(np.array([o.brake_force for o in outputs]))
        rec["assist_force"].append(np.array([o.assist for o in outputs]))
        rec["feasible"].append(np.array([o.feasible for o in outputs], dtype=bool))

    for i in range(n_steps + 1):
        control_step = i % control_every == 0
        if control_step:
            s_now, dist, lateral = path_errors(path, state.q[:2], s_hint)
            s_hint = s_now
            observations = plant.observe(state)
            # Each controller sees its own observation only (the distribution is real).
            outputs = [c.step(observations[j]) for j, c in enumerate(controllers)]
            commands = np.array([o.commands for o in outputs], dtype=float)
            control_feasible.append(np.array([o.feasible for o in outputs], dtype=bool))
            if s_now >= finish_s:
                completed, finish_time = True, state.t
        force = np.asarray(human.force(state.t, state.q[:3], state.v[:3]), dtype=float)
        if i % record_every == 0 or completed or i == n_steps:
            if not control_step:  # errors of this very instant, not of the last control step
                s_now, dist, lateral = path_errors(path, state.q[:2], s_hint)
            record(force)
        if completed or i == n_steps:
            break
        state = plant.step(state, commands, force.reshape(1, 2))
        if progress is not None and i % report_every == 0:
            progress(i / n_steps)
    if progress is not None:
        progress(1.0)

    arrays = {key: np.asarray(val) for key, val in rec.items()}
    arrays["feasible"] = arrays["feasible"].astype(bool)
    cf = np.asarray(control_feasible, dtype=bool).reshape(-1, n)
    length = path.length
    n_points = max(200, math.ceil(length / _PATH_SAMPLE_SPACING) + 1)
    path_points = np.asarray(path.point(np.linspace(0.0, length, n_points)), dtype=float)
    metrics = compute_metrics(
        t=arrays["t"],
        position_error=arrays["position_error"],
        orientation_error=arrays["orientation_error"],
        human_force=arrays["human_force"],
        assist_force=arrays["assist_force"],
        kinetic_energy=arrays["kinetic_energy"],
        human_work=arrays["human_work"],
        dissipation=arrays["dissipation"],
        brake_torques=arrays["brake_torques"],
        wheel_speeds=arrays["wheel_speeds"],
        control_feasible=cf,
        completed=completed,
        finish_time=finish_time,
    )
    from passivebot import __version__

    return Result(
        **arrays,
        control_feasible=cf,
        path_points=path_points,
        attachments=np.array([r.attachment for r in scenario.robots], dtype=float),
        max_brake_torque=np.array([r.layout.max_brake_torque for r in scenario.robots], dtype=float),
        controller=name,
        scenario=scenario.model_dump(mode="json"),
        seed=scenario.seed,
        version=__version__,
        metrics=metrics,
    )


_RECORDED = (
    "t",
    "object_pose",
    "robot_pose",
    "wheel_speeds",
    "brake_commands",
    "brake_torques",
    "human_force",
    "kinetic_energy",
    "human_work",
    "dissipation",
    "desired_pose",
    "progress",
    "position_error",
    "lateral_error",
    "orientation_error",
    "virtual_force",
    "brake_force",
    "assist_force",
    "feasible",
)
