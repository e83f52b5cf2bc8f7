"""The multibody model against independent computations: point velocities, Lagrange, virtual work."""

from __future__ import annotations

import math

import numpy as np
import pytest

from passivebot.kinematics import OmniRobot, body_from_world, cross2, rot2
from passivebot.plant import ObjectParams, PlantModel, PlantParams, RobotParams


def _hetero_params() -> PlantParams:
    """Three robots with different 4-wheel layouts, wheel inertia and an off-centre object."""
    layouts = [
        OmniRobot(wheel_angles=(0.0, math.pi / 2, math.pi, 3 * math.pi / 2), wheel_radius=0.05, wheel_distance=0.2),
        OmniRobot(wheel_angles=(0.3, 1.9, 3.3, 4.6), wheel_radius=(0.04, 0.05, 0.06, 0.05), wheel_distance=0.25),
        OmniRobot(wheel_angles=(0.1, 1.5, 3.0, 4.4), wheel_radius=0.045, wheel_distance=(0.18, 0.2, 0.22, 0.2)),
    ]
    robots = tuple(
        RobotParams(robot=r, mass=10.0 + i, inertia=0.2 + 0.1 * i, wheel_inertia=2e-3 * (i + 1))
        for i, r in enumerate(layouts)
    )
    return PlantParams(
        object=ObjectParams(mass=25.0, inertia=3.1, size=None),
        robots=robots,
        attachments=((-0.7, 0.1), (0.6, 0.3), (0.2, -0.5)),
        handles=((-0.9, 0.2), (0.4, 0.4)),
    )


def _kinetic_energy_from_bodies(params: PlantParams, q: np.ndarray, v: np.ndarray) -> float:
    """T from each body's own velocity, with the wheels' spin from OmniRobot.wheel_speeds."""
    T = 0.5 * params.object.mass * (v[0] ** 2 + v[1] ** 2) + 0.5 * params.object.yaw_inertia * v[2] ** 2
    for k, (rp, s) in enumerate(zip(params.robots, params.attachments, strict=True)):
        e = rot2(q[2]) @ np.asarray(s)
        pdot = v[:2] + v[2] * np.array([-e[1], e[0]])
        psi, psidot = q[3 + k], v[3 + k]
        nu = np.concatenate([body_from_world(psi, pdot), [psidot]])
        phidot = rp.robot.wheel_speeds(nu)
        T += 0.5 * rp.mass * pdot @ pdot + 0.5 * rp.inertia * psidot**2 + 0.5 * rp.wheel_inertia * phidot @ phidot
    return float(T)


@pytest.fixture(scope="module")
def hetero() -> tuple[PlantParams, PlantModel]:
    p = _hetero_params()
    return p, PlantModel(p)


def test_mass_matrix_gives_the_kinetic_energy_of_every_body(hetero: tuple[PlantParams, PlantModel]) -> None:
    params, model = hetero
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.normal(size=model.N) * 2
        v = rng.normal(size=model.N)
        assert model.kinetic_energy(q, v) == pytest.approx(_kinetic_energy_from_bodies(params, q, v), rel=1e-12)
        M = model.mass_matrix(q)
        np.testing.assert_allclose(M, M.T, atol=1e-12)
        assert np.linalg.eigvalsh(M)[0] > 0


def test_wheel_map_matches_the_robot_jacobian_on_the_body_velocity(hetero: tuple[PlantParams, PlantModel]) -> None:
    params, model = hetero
    rng = np.random.default_rng(2)
    q = rng.normal(size=model.N)
    v = rng.normal(size=model.N)
    W = model.wheel_speed_map(q)
    assert W.shape == (model.n * model.k, model.N)
    for k, rp in enumerate(params.robots):
        e = rot2(q[2]) @ np.asarray(params.attachments[k])
        pdot = v[:2] + v[2] * np.array([-e[1], e[0]])
        nu = np.concatenate([body_from_world(q[3 + k], pdot), [v[3 + k]]])
        np.testing.assert_allclose((W @ v)[4 * k : 4 * k + 4], rp.robot.wheel_speeds(nu), rtol=1e-12, atol=1e-12)


def test_velocity_terms_equal_the_lagrangian_ones_from_finite_differences_of_M(
    hetero: tuple[PlantParams, PlantModel],
) -> None:
    # c_i = sum_jl dM_ij/dq_l v_l v_j - 1/2 v^T dM/dq_i v, with dM/dq by central differences.
    _, model = hetero
    rng = np.random.default_rng(3)
    d = 1e-6
    for _ in range(5):
        q = rng.normal(size=model.N)
        v = rng.normal(size=model.N)
        dM = np.empty((model.N, model.N, model.N))
        for i in range(model.N):
            e = np.zeros(model.N)
            e[i] = d
            dM[i] = (model.mass_matrix(q + e) - model.mass_matrix(q - e)) / (2 * d)
        mdot = np.einsum("lij,l->ij", dM, v)
        c_ref = mdot @ v - 0.5 * np.einsum("iab,a,b->i", dM, v, v)
        np.testing.assert_allclose(model.velocity_product_terms(q, v), c_ref, atol=1e-7 * np.abs(c_ref).max())
        # Power identity of the velocity-product terms.
        assert v @ model.velocity_product_terms(q, v) == pytest.approx(0.5 * v @ mdot @ v, rel=1e-6)


def test_single_point_mass_robot_feels_the_centripetal_force_only() -> None:
    # No wheel inertia: the only velocity term is m theta_dot² toward the centre of mass.
    p = PlantParams(robots=(RobotParams(mass=7.0),), attachments=((0.5, 0.0),), handles=((0.0, 0.0),))
    model = PlantModel(p)
    q = np.array([0.0, 0.0, 0.3, 1.2])
    v = np.array([0.0, 0.0, 2.0, -0.4])
    c = model.velocity_product_terms(q, v)
    e = rot2(0.3) @ np.array([0.5, 0.0])
    np.testing.assert_allclose(c[:2], -7.0 * 4.0 * e, rtol=1e-12)
    np.testing.assert_allclose(c[2:], 0.0, atol=1e-12)


def test_human_generalized_force_does_the_virtual_work_of_the_handle_forces(
    hetero: tuple[PlantParams, PlantModel],
) -> None:
    params, model = hetero
    rng = np.random.default_rng(4)
    q = rng.normal(size=model.N)
    f = rng.normal(size=(2, 2)) * 30
    Q = model.human_generalized_force(q, f)
    u = rng.normal(size=model.N)
    d = 1e-6
    work = 0.0
    for j, h in enumerate(params.handles):

        def point(qq: np.ndarray, h: tuple[float, float] = h) -> np.ndarray:
            return qq[:2] + rot2(qq[2]) @ np.asarray(h)

        work += f[j] @ (point(q + d * u) - point(q - d * u)) / (2 * d)
    assert Q @ u == pytest.approx(work, rel=1e-8)
    # The moment is the cross product of the lever arm and the force, summed over handles.
    r = np.array([rot2(q[2]) @ np.asarray(h) for h in params.handles])
    assert Q[2] == pytest.approx(float(np.sum(cross2(r, f))), rel=1e-12)


def test_rolling_and_joint_forces_dissipate_their_viscous_power() -> None:
    robots = (RobotParams(rolling_resistance=0.3, joint_friction=0.7), RobotParams(rolling_resistance=0.1))
    model = PlantModel(PlantParams(robots=robots))
    rng = np.random.default_rng(5)
    q, v = rng.normal(size=5), rng.normal(size=5)
    phidot = model.wheel_speed_map(q) @ v
    b = np.repeat([0.3, 0.1], 3)
    assert model.rolling_resistance_force(q, v) @ v == pytest.approx(-np.sum(b * phidot**2), rel=1e-12)
    joint_rate = v[3:] - v[2]
    assert model.joint_friction_force(v) @ v == pytest.approx(-0.7 * joint_rate[0] ** 2, rel=1e-12)
    np.testing.assert_allclose(model.joint_rates(v), joint_rate)
    D = model.damping_matrix(model.wheel_speed_map(q))
    np.testing.assert_allclose(-D @ v, model.rolling_resistance_force(q, v) + model.joint_friction_force(v), atol=1e-12)


def test_brake_generalized_force_is_the_wrench_of_eq2_on_each_robot() -> None:
    # One robot at the object's centre: the generalized force on (x, y) is R(psi) (F_x, F_y), on psi N.
    p = PlantParams(robots=(RobotParams(),), attachments=((0.0, 0.0),), handles=((0.0, 0.0),))
    model = PlantModel(p)
    q = np.array([0.2, -0.1, 0.4, 0.9])
    tau = np.array([[1.0, -2.0, 0.5]])
    wrench = p.robots[0].robot.wrench(tau[0])
    Q = model.brake_generalized_force(q, tau)
    np.testing.assert_allclose(Q[:2], rot2(0.9) @ wrench[:2], atol=1e-12)
    assert Q[2] == pytest.approx(0.0, abs=1e-12)
    assert Q[3] == pytest.approx(wrench[2], rel=1e-12)


def test_momentum_is_the_sum_over_bodies() -> None:
    p = PlantParams()
    model = PlantModel(p)
    rng = np.random.default_rng(6)
    q, v = rng.normal(size=5), rng.normal(size=5)
    P, L = model.momentum(q, v)
    poses, vels = model.robot_poses(q), model.robot_velocities(q, v)
    P_ref = p.object.mass * v[:2] + sum(r.mass * vels[k, :2] for k, r in enumerate(p.robots))
    L_ref = p.object.yaw_inertia * v[2] + p.object.mass * float(cross2(q[:2], v[:2]))
    for k, r in enumerate(p.robots):
        L_ref += r.inertia * v[3 + k] + r.mass * float(cross2(poses[k, :2], vels[k, :2]))
    np.testing.assert_allclose(P, P_ref, rtol=1e-12)
    assert L == pytest.approx(L_ref, rel=1e-12)


def test_robot_poses_and_velocities_follow_the_attachment() -> None:
    p = PlantParams()
    model = PlantModel(p)
    q = np.array([1.0, 2.0, math.pi / 2, 0.1, 0.2])
    poses = model.robot_poses(q)
    np.testing.assert_allclose(poses[:, :2], [[1.0, 2.0 - 0.6], [1.0, 2.0 + 0.6]], atol=1e-12)
    np.testing.assert_allclose(poses[:, 2], [0.1, 0.2])
    d = 1e-7
    v = np.array([0.3, -0.2, 0.7, 1.0, -1.0])
    fd = (model.robot_poses(q + d * v) - model.robot_poses(q - d * v)) / (2 * d)
    np.testing.assert_allclose(model.robot_velocities(q, v), fd, atol=1e-7)
