"""Kinematics: the wheel Jacobian and frame changes against closed forms and identities."""

from __future__ import annotations

import math

import numpy as np
import pytest

import passivebot as pb


def test_wheel_speeds_of_pure_motions() -> None:
    prp = pb.OmniRobot()
    r, L = 0.05, 0.2
    # Spin: every wheel rolls L*omega/r forward.
    np.testing.assert_allclose(prp.wheel_speeds([0, 0, 1.5]), np.full(3, L * 1.5 / r), rtol=1e-15)
    # Translation along x: wheel 1 (at 90°) rolls backward at v/r, the others forward at v/(2r).
    np.testing.assert_allclose(prp.wheel_speeds([0.3, 0, 0]), [-0.3 / r, 0.15 / r, 0.15 / r], atol=1e-12)


def test_power_of_brake_torques_equals_wrench_power() -> None:
    rng = np.random.default_rng(1)
    robot = pb.OmniRobot(wheel_angles=(0.1, 2.0, 4.0, 5.0), wheel_radius=(0.04, 0.05, 0.06, 0.05),
                         wheel_distance=(0.2, 0.25, 0.3, 0.2))
    for _ in range(50):
        nu = rng.normal(size=3)
        tau = rng.normal(size=4)
        assert robot.wrench(tau) @ nu == pytest.approx(tau @ robot.wheel_speeds(nu), rel=1e-12)


def test_body_velocity_inverts_wheel_speeds() -> None:
    rng = np.random.default_rng(2)
    for k in (3, 5):
        robot = pb.OmniRobot(wheel_angles=tuple(np.linspace(0, 2 * np.pi, k, endpoint=False) + 0.3))
        nu = rng.normal(size=(10, 3))
        np.testing.assert_allclose(robot.body_velocity(robot.wheel_speeds(nu)), nu, atol=1e-12)


def test_frame_changes_are_rotations_and_inverse() -> None:
    rng = np.random.default_rng(3)
    th = rng.uniform(-np.pi, np.pi, 20)
    v = rng.normal(size=(20, 2))
    w = pb.world_from_body(th, v)
    np.testing.assert_allclose(pb.body_from_world(th, w), v, atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(w, axis=1), np.linalg.norm(v, axis=1), rtol=1e-14)
    R = pb.rot2(th)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", R, v), w, atol=1e-14)
    np.testing.assert_allclose(pb.world_from_body(math.pi / 2, [1.0, 0.0]), [0.0, 1.0], atol=1e-16)
    assert pb.cross2([1.0, 0.0], [0.0, 1.0]) == 1.0


def test_wheel_positions_lie_on_the_circle() -> None:
    prp = pb.OmniRobot()
    np.testing.assert_allclose(np.linalg.norm(prp.wheel_positions, axis=1), 0.2, rtol=1e-15)
    np.testing.assert_allclose(prp.wheel_positions[0], [0.0, 0.2], atol=1e-15)


def test_robot_is_hashable_and_compares_by_value() -> None:
    assert pb.OmniRobot() == pb.OmniRobot()
    assert hash(pb.OmniRobot()) == hash(pb.OmniRobot())
    assert pb.OmniRobot(max_brake_torque=3.0) != pb.OmniRobot()
