"""The Plant's public surface: validation, clipping, determinism, sensors and odometry."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from passivebot.kinematics import OmniRobot
from passivebot.observation import RobotObservation
from passivebot.plant import (
    BrakeFailure,
    ObjectParams,
    Plant,
    PlantParams,
    PlantState,
    RobotParams,
    SensorParams,
    quantise,
)

# ---------------------------------------------------------------- parameters


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: ObjectParams(mass=0.0), r"mass: must be > 0, got 0\.0"),
        (lambda: ObjectParams(mass=-2.0), r"mass: must be > 0, got -2\.0"),
        (lambda: ObjectParams(mass=float("nan")), r"mass: must be > 0, got nan"),
        (lambda: ObjectParams(inertia=-1.0, size=None), r"inertia: must be > 0, got -1\.0"),
        (lambda: ObjectParams(inertia=1.0), r"inertia: give either inertia or size, not both"),
        (lambda: ObjectParams(inertia=None, size=None), r"inertia: give either inertia or size, got neither"),
        (lambda: ObjectParams(size=(1.0, 0.0)), r"size: must be \(length, width\) with both > 0, got \(1\.0, 0\.0\)"),
        (lambda: RobotParams(mass=0.0), r"mass: must be > 0, got 0\.0"),
        (lambda: RobotParams(inertia=float("inf")), r"inertia: must be > 0, got inf"),
        (lambda: RobotParams(wheel_inertia=-1e-3), r"wheel_inertia: must be >= 0, got -0\.001"),
        (lambda: RobotParams(rolling_resistance=float("nan")), r"rolling_resistance: must be >= 0, got nan"),
        (lambda: RobotParams(joint_friction=-0.1), r"joint_friction: must be >= 0, got -0\.1"),
        (lambda: PlantParams(dt=0.0), r"dt: must be > 0, got 0\.0"),
        (lambda: PlantParams(dt=-1e-3), r"dt: must be > 0, got -0\.001"),
        (lambda: PlantParams(dt=float("nan")), r"dt: must be > 0, got nan"),
        (lambda: PlantParams(attachments=((0.0, 0.0),)), r"attachments: need one point per robot \(2\), got 1"),
        (lambda: PlantParams(attachments=((0.0, float("nan")), (1.0, 0.0))), r"attachments: must be finite"),
        (lambda: PlantParams(handles=()), r"handles: must have shape \(\.\.\., 2\), got shape \(0,\)"),
        (lambda: PlantParams(robots=()), r"robots: must be a non-empty sequence of RobotParams"),
        (
            lambda: PlantParams(robots=(RobotParams(), RobotParams(robot=OmniRobot(wheel_angles=(0, 1.5, 3, 4.5))))),
            r"robots: all robots must have the same number of wheels, got \[3, 4\]",
        ),
        (lambda: PlantParams(brake_time_constant=-0.1), r"brake_time_constant: must be >= 0, got -0\.1"),
        (
            lambda: PlantParams(brake_failures=(BrakeFailure(robot=2, wheel=0),)),
            r"brake_failures: no brake \(robot=2, wheel=0\)",
        ),
        (
            lambda: PlantParams(brake_failures=(BrakeFailure(0, 0, "stuck_value", value=9.0),)),
            r"brake_failures: value must be <= tau_max=5\.6, got 9\.0",
        ),
        (
            lambda: BrakeFailure(robot=0, wheel=0, mode="loose"),
            r"mode: must be 'stuck_zero' or 'stuck_value', got 'loose'",
        ),
        (lambda: SensorParams(encoder_counts=-5), r"encoder_counts: must be an integer >= 0, got -5"),
        (lambda: SensorParams(wheel_speed_noise=-1.0), r"wheel_speed_noise: must be >= 0, got -1\.0"),
        (lambda: SensorParams(odometry_radius_error=-1.0), r"odometry_radius_error: must be a finite number > -1"),
    ],
)
def test_bad_parameters_raise_naming_the_field_and_value(build, message: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match=message):
        build()


def test_derived_parameters() -> None:
    obj = ObjectParams(mass=12.0, size=(2.0, 1.0))
    assert obj.yaw_inertia == pytest.approx(12.0 * 5.0 / 12.0)
    p = PlantParams()
    assert (p.n_robots, p.n_wheels, p.n_dof) == (2, 3, 5)
    assert p.total_mass == pytest.approx(20.0 + 2 * 12.0)
    # PRP: J_w^T J_w = diag(3 / (2 r²), 3 / (2 r²), 3 L² / r²) = diag(600, 600, 48).
    rp = RobotParams(wheel_inertia=0.01)
    np.testing.assert_allclose(rp.body_inertia, np.diag([18.0, 18.0, 0.73]), atol=1e-12)


# ---------------------------------------------------------------- step inputs


@pytest.fixture
def plant() -> Plant:
    return Plant(PlantParams())


def test_wrong_command_shape_is_rejected(plant: Plant) -> None:
    s = plant.reset()
    with pytest.raises(ValueError, match=r"brake_commands: must have shape \(2, 3\), got shape \(3,\)"):
        plant.step(s, np.ones(3))
    with pytest.raises(ValueError, match=r"human_forces: must have shape \(1, 2\), got shape \(2, 2\)"):
        plant.step(s, np.ones((2, 3)), np.ones((2, 2)))


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (-0.1, r"brake_commands: must lie in \[0, tau_max=5\.6\], got -0\.1 at robot 1, wheel 2"),
        (6.0, r"brake_commands: must lie in \[0, tau_max=5\.6\], got 6\.0 at robot 1, wheel 2"),
        (float("nan"), r"brake_commands: must be finite"),
        (float("inf"), r"brake_commands: must be finite"),
    ],
)
def test_commands_out_of_range_or_not_finite_raise(plant: Plant, value: float, message: str) -> None:
    cmd = np.ones((2, 3))
    cmd[1, 2] = value
    with pytest.raises(ValueError, match=message):
        plant.step(plant.reset(), cmd)


def test_clip_commands_clips_to_the_brake_range() -> None:
    plant = Plant(PlantParams(clip_commands=True))
    s = plant.step(plant.reset(), [[-1.0, 2.0, 9.0], [0.5, 5.6, 100.0]])
    np.testing.assert_array_equal(s.brake_levels, [[0.0, 2.0, 5.6], [0.5, 5.6, 5.6]])


def test_reset_checks_the_initial_state(plant: Plant) -> None:
    with pytest.raises(ValueError, match=r"q0: must have shape \(5,\), got shape \(4,\)"):
        plant.reset(q0=np.zeros(4))
    with pytest.raises(ValueError, match=r"v0: must be finite"):
        plant.reset(v0=[0, 0, float("nan"), 0, 0])


def test_noisy_sensors_need_an_explicit_rng() -> None:
    p = PlantParams(sensors=SensorParams(wheel_speed_noise=0.01))
    with pytest.raises(ValueError, match=r"rng: sensor noise is on, pass an explicit np\.random\.Generator"):
        Plant(p)
    with pytest.raises(ValueError, match=r"rng: must be a numpy\.random\.Generator, got 42"):
        Plant(p, rng=42)  # type: ignore[arg-type]


def test_state_is_immutable(plant: Plant) -> None:
    s = plant.reset()
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.t = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError, match="read-only"):
        s.q[0] = 1.0


# ---------------------------------------------------------------- determinism and sensors

NOISY = SensorParams(
    encoder_counts=4096,
    joint_encoder_counts=2048,
    wheel_speed_noise=0.02,
    joint_angle_noise=1e-3,
    odometry_increment_noise=1e-4,
    odometry_radius_error=0.01,
)


def _noisy_run(seed: int, steps: int = 300) -> tuple[list[PlantState], list[tuple[RobotObservation, ...]]]:
    plant = Plant(PlantParams(sensors=NOISY, brake_time_constant=0.02), rng=np.random.default_rng(seed))
    s = plant.reset(v0=[0.4, 0.1, 0.3, 0.0, 0.2])
    states, obs = [s], [plant.observe(s)]
    for i in range(steps):
        s = plant.step(s, np.full((2, 3), 0.5 + 0.4 * math.sin(i / 30)), [[20.0, 5.0]])
        states.append(s)
        obs.append(plant.observe(s))
    return states, obs


def test_same_seed_gives_bit_identical_states_and_observations() -> None:
    a_states, a_obs = _noisy_run(7)
    b_states, b_obs = _noisy_run(7)
    for sa, sb in zip(a_states, b_states, strict=True):
        for f in dataclasses.fields(PlantState):
            np.testing.assert_array_equal(getattr(sa, f.name), getattr(sb, f.name))
    for oa, ob in zip(a_obs, b_obs, strict=True):
        for ra, rb in zip(oa, ob, strict=True):
            np.testing.assert_array_equal(ra.wheel_speeds, rb.wheel_speeds)
            np.testing.assert_array_equal(ra.odometry, rb.odometry)
            assert ra.joint_angle == rb.joint_angle
    c_states, _ = _noisy_run(8)
    assert not np.array_equal(a_states[-1].odometry, c_states[-1].odometry)
    np.testing.assert_array_equal(a_states[-1].q, c_states[-1].q)  # noise never touches the physics


def test_ideal_observation_reports_the_robots_own_sensors() -> None:
    plant = Plant(PlantParams())
    s = plant.reset(q0=[0.5, -0.2, 0.3, 0.7, -0.1], v0=[0.2, 0.0, 0.4, 0.1, 0.0])
    s = plant.step(s, np.full((2, 3), 0.3), [[10.0, 0.0]])
    obs = plant.observe(s)
    assert [o.index for o in obs] == [0, 1]
    for k, o in enumerate(obs):
        assert o.t == s.t
        assert o.joint_angle == pytest.approx(s.q[3 + k] - s.q[2], abs=1e-15)
        np.testing.assert_array_equal(o.wheel_speeds, s.wheel_speeds[k])
        np.testing.assert_array_equal(o.wheel_angles, s.wheel_angles[k])
        np.testing.assert_array_equal(o.odometry, s.odometry[k])
        assert o.valid


def test_wheel_angles_integrate_the_wheel_speeds() -> None:
    plant = Plant(PlantParams())
    s = plant.reset(v0=[0.3, 0.2, 0.5, 0.0, 0.4])
    total = np.zeros((2, 3))
    for _ in range(100):
        s = plant.step(s, np.full((2, 3), 0.2))
        total += plant.params.dt * s.wheel_speeds
    np.testing.assert_allclose(s.wheel_angles, total, atol=1e-12)
    # The stored speeds are those over the last step; the helper gives W(q) v at the state.
    W = plant.model.wheel_speed_map(s.q)
    np.testing.assert_allclose(plant.wheel_speeds(s), (W @ s.v).reshape(2, 3))


def test_ideal_odometry_tracks_the_true_robot_pose() -> None:
    plant = Plant(PlantParams())
    s = s0 = plant.reset(q0=[0.0, 0.0, 0.2, 0.2, 0.5], v0=[0.5, 0.2, 0.6, -0.4, 0.9])
    np.testing.assert_array_equal(s.odometry, plant.robot_poses(s))
    for _ in range(1000):
        s = plant.step(s, np.full((2, 3), 0.05), [[15.0, 3.0]])
    travelled = np.linalg.norm(plant.robot_poses(s)[:, :2] - plant.robot_poses(s0)[:, :2], axis=1)
    assert np.all(travelled > 0.2)
    # Midpoint dead reckoning on exact increments: error well below 1e-3 of the distance.
    err = np.abs(s.odometry - plant.robot_poses(s))
    assert np.all(err[:, :2].max(axis=1) < 1e-3 * travelled)
    assert np.all(err[:, 2] < 1e-6)


def test_odometry_radius_error_scales_the_dead_reckoned_displacement() -> None:
    e = 0.05
    plant = Plant(PlantParams(sensors=SensorParams(odometry_radius_error=e)))
    s = s0 = plant.reset(v0=[0.5, 0.0, 0.0, 0.0, 0.0])  # pure translation along x, yaws 0
    for _ in range(500):
        s = plant.step(s, np.zeros((2, 3)))
    true_d = plant.robot_poses(s)[:, 0] - plant.robot_poses(s0)[:, 0]
    odo_d = s.odometry[:, 0] - s0.odometry[:, 0]
    np.testing.assert_allclose(odo_d, (1 + e) * true_d, rtol=1e-9)


def test_quantisation_and_noise_statistics() -> None:
    res = 2 * math.pi / 4096
    a = np.array([0.0, 0.5 * res, 1.5 * res, -0.5 * res])
    np.testing.assert_allclose(quantise(a, 4096), [0.0, 0.0, res, -res])
    np.testing.assert_array_equal(quantise(a, 0), a)
    states, obs = _noisy_run(3, steps=400)
    errs = np.array([o[0].wheel_speeds - s.wheel_speeds[0] for s, o in zip(states, obs, strict=True)])
    assert errs.std() == pytest.approx(0.02, rel=0.1)
    angles = np.array([o[1].wheel_angles for o in obs])
    np.testing.assert_allclose(angles / res, np.round(angles / res), atol=1e-6)
    joint_err = np.array([o[0].joint_angle - (s.q[3] - s.q[2]) for s, o in zip(states, obs, strict=True)])
    assert np.abs(joint_err).max() < 2 * math.pi / 2048 + 6e-3  # quantum plus 6 sigma


def test_state_helpers_agree_with_the_model(plant: Plant) -> None:
    s = plant.reset(q0=[1.0, 2.0, 0.5, 0.1, 0.2], v0=[0.1, 0.2, 0.3, 0.4, 0.5])
    np.testing.assert_array_equal(plant.object_pose(s), [1.0, 2.0, 0.5])
    np.testing.assert_array_equal(plant.object_velocity(s), [0.1, 0.2, 0.3])
    np.testing.assert_allclose(plant.robot_poses(s), plant.model.robot_poses(s.q))
    np.testing.assert_allclose(plant.robot_velocities(s), plant.model.robot_velocities(s.q, s.v))
    assert plant.kinetic_energy(s) == pytest.approx(0.5 * s.v @ plant.model.mass_matrix(s.q) @ s.v)
