"""One robot's estimate of the object and of every robot's virtual force (estimation.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from passivebot.control import ObjectEstimator, Plan, virtual_force
from passivebot.control.estimation import wrap_angle
from passivebot.kinematics import OmniRobot, rot2
from passivebot.observation import RobotObservation
from passivebot.path import Line, paper_path
from passivebot.plant import PlantModel, PlantParams, RobotParams

H = 0.005  # control period, s

ATTACH = np.array([[0.0, 0.25], [0.0, -0.25], [0.7, 0.1]])


def _model() -> PlantModel:
    return PlantModel(PlantParams(robots=(RobotParams(),) * 3, attachments=tuple(map(tuple, ATTACH))))


def _plan(path=None, kp=200.0, kd=80.0) -> Plan:
    return Plan(robots=(OmniRobot(),) * 3, attachments=ATTACH, path=path or paper_path(), kp=kp, kd=kd)


def _ideal_observations(model: PlantModel, q, v, t=1.0):
    """Two consecutive ideal readings per robot (the truth from the plant model), the second at ``t``."""
    n, k = model.n, model.k
    poses = model.robot_poses(q)
    wheels = (model.wheel_speed_map(q) @ v).reshape(n, k)
    joint = q[3:] - q[2]
    joint_rate = v[3:] - v[2]
    out = []
    for i in range(n):
        prev = RobotObservation(i, t - H, np.zeros(k), wheels[i], float(joint[i] - H * joint_rate[i]), poses[i])
        now = RobotObservation(i, t, np.zeros(k), wheels[i], float(joint[i]), poses[i])
        out.append((prev, now))
    return out


def _true_forces(plan: Plan, model: PlantModel, q, v):
    vel = model.robot_velocities(q, v)
    ref = plan.reference(q[:2], v[:2])
    return virtual_force(
        plan.kp, plan.kd, ref.robot_positions, model.robot_poses(q)[:, :2], ref.robot_velocities, vel[:, :2]
    )


def _random_state(rng):
    q = np.concatenate([[1.2 + 0.6 * rng.random(), 0.3 * rng.random()], rng.uniform(-math.pi, math.pi, 4)])
    v = rng.normal(size=6) * np.array([0.3, 0.3, 0.5, 1.0, 1.0, 1.0])
    return q, v


@pytest.mark.parametrize("seed", range(20))
def test_ideal_sensors_every_robot_recovers_every_virtual_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    model, plan = _model(), _plan()
    q, v = _random_state(rng)
    truth = _true_forces(plan, model, q, v)
    scale = 1.0 + float(np.max(np.abs(truth)))
    for k, (prev, now) in enumerate(_ideal_observations(model, q, v)):
        est_k = ObjectEstimator(plan, k)
        est_k.update(prev)
        est = est_k.update(now)
        assert est.heading == pytest.approx(q[2], abs=1e-12)
        np.testing.assert_allclose(est.position, q[:2], atol=1e-12)
        np.testing.assert_allclose(est.velocity, v[:2], atol=1e-12)
        assert est.rate == pytest.approx(v[2], abs=1e-11)
        ref = plan.reference(est.position, est.velocity)
        got = virtual_force(plan.kp, plan.kd, ref.robot_positions, est.robot_positions, ref.robot_velocities,
                            est.robot_velocities)
        assert float(np.max(np.abs(got - truth))) <= 1e-12 * scale


def test_odometry_position_drift_shifts_every_estimate_by_minus_kp_times_the_lateral_drift() -> None:
    # On a straight path a position drift d of robot k's odometry moves its desired point by d_x
    # and every robot it estimates by d: each estimated force changes by -K_p (0, d_y), exactly.
    kp = np.array([[200.0, 30.0], [10.0, 150.0]])
    model, plan = _model(), _plan(Line((0.0, 0.0), (5.0, 0.0)), kp=kp)
    rng = np.random.default_rng(7)
    q, v = _random_state(rng)
    truth = _true_forces(plan, model, q, v)
    drift = np.array([0.04, -0.03])
    for k, (prev, now) in enumerate(_ideal_observations(model, q, v)):
        odo = now.odometry + np.array([*drift, 0.0])
        est_k = ObjectEstimator(plan, k)
        est_k.update(RobotObservation(k, prev.t, prev.wheel_angles, prev.wheel_speeds, prev.joint_angle, odo))
        est = est_k.update(RobotObservation(k, now.t, now.wheel_angles, now.wheel_speeds, now.joint_angle, odo))
        ref = plan.reference(est.position, est.velocity)
        got = virtual_force(plan.kp, plan.kd, ref.robot_positions, est.robot_positions, ref.robot_velocities,
                            est.robot_velocities)
        np.testing.assert_allclose(got - truth, np.tile(-kp @ [0.0, drift[1]], (3, 1)), atol=1e-9)


def test_odometry_heading_drift_matches_the_rigid_body_closed_form() -> None:
    # Heading drift e of robot k's odometry: it sees the object turned by e about itself and all
    # velocities turned by e. On the x-axis path the change of robot i's force is
    #   K_p [((R-I)(-s_k)).x e_x - (R-I)(s_i - s_k)] + K_d [(((R-I) v_o).x) e_x - (R-I) v_i]
    kp, kd = 200.0, 80.0
    model, plan = _model(), _plan(Line((0.0, 0.0), (5.0, 0.0)), kp=kp, kd=kd)
    q, v = _random_state(np.random.default_rng(11))
    truth = _true_forces(plan, model, q, v)
    vel = model.robot_velocities(q, v)[:, :2]
    ex = np.array([1.0, 0.0])
    for e in (0.01, 0.05):
        RI = rot2(e) - np.eye(2)
        for k, (prev, now) in enumerate(_ideal_observations(model, q, v)):
            odo = now.odometry + np.array([0.0, 0.0, e])
            est_k = ObjectEstimator(plan, k)
            est_k.update(RobotObservation(k, prev.t, prev.wheel_angles, prev.wheel_speeds, prev.joint_angle, odo))
            est = est_k.update(RobotObservation(k, now.t, now.wheel_angles, now.wheel_speeds, now.joint_angle, odo))
            ref = plan.reference(est.position, est.velocity)
            got = virtual_force(plan.kp, plan.kd, ref.robot_positions, est.robot_positions, ref.robot_velocities,
                                est.robot_velocities)
            s_world = (rot2(q[2]) @ ATTACH.T).T  # R(theta) s_i
            want = np.array([
                kp * ((RI @ -s_world[k])[0] * ex - RI @ (s_world[i] - s_world[k]))
                + kd * ((RI @ v[:2])[0] * ex - RI @ vel[i])
                for i in range(3)
            ])
            np.testing.assert_allclose(got - truth, want, atol=1e-9)
            # Size: at most (K_p |s_i - s_k| + K_p |s_k| + 2 K_d |v|) |2 sin(e/2)| per robot.
            bound = abs(2 * math.sin(e / 2)) * (
                kp * (np.linalg.norm(ATTACH - ATTACH[k], axis=1) + np.linalg.norm(ATTACH[k]))
                + kd * (np.linalg.norm(v[:2]) + np.linalg.norm(vel, axis=1))
            )
            assert np.all(np.linalg.norm(got - truth, axis=1) <= bound + 1e-12)


def test_joint_rate_is_the_backward_difference_and_starts_at_zero() -> None:
    plan = _plan()
    est = ObjectEstimator(plan, 0)
    w = np.zeros(3)
    odo = np.array([0.0, 0.25, 0.5])
    first = est.update(RobotObservation(0, 0.0, w, w, 0.1, odo))
    assert first.rate == 0.0  # no history: joint rate taken as 0, omega from the wheels is 0
    second = est.update(RobotObservation(0, 0.01, w, w, 0.1 + 0.02, odo))
    assert second.rate == pytest.approx(-2.0)  # theta_dot = omega_k - joint_dot = 0 - 2
    # Across the ±pi seam the difference is wrapped.
    wrapped = est.update(RobotObservation(0, 0.02, w, w, wrap_angle(0.12 + 2 * math.pi - 0.01), odo))
    assert wrapped.rate == pytest.approx(1.0)
    est.reset()
    assert est.update(RobotObservation(0, 0.03, w, w, 3.0, odo)).rate == 0.0
