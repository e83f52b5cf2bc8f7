"""Brake math (eqs. 1–10) against closed forms, an independent QP solver and its optimality conditions."""

from __future__ import annotations

import math

import numpy as np
import pytest
import qpsolvers
from hypothesis import example, given, settings
from hypothesis import strategies as st

import passivebot as pb
from passivebot.brakes import (
    allocate_brakes,
    feasible_force_polygon,
    motion_type,
    torque_bounds,
    zero_moment_torques,
)

PRP = pb.OmniRobot()
TMAX = PRP.max_brake_torque
R = PRP.wheel_radius


# ----------------------------------------------------------------------------- reference solver


def _daqp(*args: np.ndarray, **kw: np.ndarray) -> np.ndarray | None:
    """daqp through qpsolvers, tight tolerances first, its defaults as a fallback."""
    for opts in ({"primal_tol": 1e-13, "dual_tol": 1e-13}, {}):
        x = qpsolvers.solve_qp(*args, **kw, solver="daqp", **opts)
        if x is not None:
            return np.asarray(x)
    return None


def reference_allocation(
    robot: pb.OmniRobot, w: np.ndarray, fv: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    """Independent formulation solved by daqp: variables tau, equality m.tau = 0, box from eq. 1.

    For three wheels the Hessian A^T A + m m^T is positive definite and equals the objective on
    the zero-moment plane. For more wheels a second stage picks the minimum-norm torques.
    """
    jt = np.array(robot.wheel_jacobian.T)  # writable copy: daqp wants writable buffers
    a, m = jt[:2].copy(), jt[2].copy()
    lo, hi = torque_bounds(robot, w)
    k = robot.n_wheels
    zero = np.zeros(1)
    if k == 3:
        tau = _daqp(a.T @ a + np.outer(m, m), -a.T @ fv, A=m[None, :], b=zero, lb=lo, ub=hi)
        return None if tau is None else (a @ tau, tau)
    delta = 1e-14
    tau1 = _daqp(a.T @ a + np.outer(m, m) + delta * np.eye(k), -a.T @ fv, A=m[None, :], b=zero, lb=lo, ub=hi)
    if tau1 is None:
        return None
    f1 = a @ tau1
    tau = _daqp(np.eye(k), np.zeros(k), A=jt, b=np.array([f1[0], f1[1], 0.0]), lb=lo, ub=hi)
    return None if tau is None else (a @ tau, tau)


def random_robot(rng: np.random.Generator, k: int = 3) -> pb.OmniRobot:
    while True:
        angles = np.sort(rng.uniform(0, 2 * np.pi, k))
        try:
            return pb.OmniRobot(
                wheel_angles=tuple(angles),
                wheel_radius=tuple(rng.uniform(0.03, 0.1, k)),
                wheel_distance=tuple(rng.uniform(0.1, 0.4, k)),
                max_brake_torque=float(rng.uniform(1, 10)),
            )
        except ValueError:
            continue


def random_speeds(rng: np.random.Generator, robot: pb.OmniRobot) -> np.ndarray:
    k = robot.n_wheels
    w = rng.normal(0, 10, k)
    kind = rng.integers(0, 4, k)
    eps = robot.speed_eps
    w = np.where(kind == 0, 0.0, w)  # exact zeros
    w = np.where(kind == 1, rng.choice([-1, 1], k) * eps * rng.choice([0.5, 1.0, 1.5], k), w)  # near eps
    return w


def random_force(rng: np.random.Generator, robot: pb.OmniRobot) -> np.ndarray:
    scale = robot.max_brake_torque / min(robot.radii) * rng.choice([0.1, 1.0, 10.0])
    return rng.normal(0, scale, 2)


@pytest.mark.parametrize("k", [3, 4])
def test_agrees_with_daqp_on_random_problems(k: int) -> None:
    rng = np.random.default_rng(20261214 + k)
    n_cases = 1000 if k == 3 else 200
    worst_f = worst_t = 0.0
    failures = 0
    for _ in range(n_cases):
        robot = random_robot(rng, k)
        w = random_speeds(rng, robot)
        fv = random_force(rng, robot)
        got = allocate_brakes(robot, w, fv)
        ref = reference_allocation(robot, w, fv)
        if ref is None:
            # daqp gives up only on the degenerate set {0} (every wheel turning the same way).
            failures += 1
            assert len(feasible_force_polygon(robot, w)) == 1
            np.testing.assert_allclose(got.torques, 0.0, atol=1e-15)
            continue
        f_ref, t_ref = ref
        fscale = robot.max_brake_torque / min(robot.radii)
        worst_f = max(worst_f, float(np.max(np.abs(got.force - f_ref))) / fscale)
        worst_t = max(worst_t, float(np.max(np.abs(got.torques - t_ref))) / robot.max_brake_torque)
    assert failures <= n_cases // 20
    assert worst_f <= 1e-9
    assert worst_t <= 1e-9 if k == 3 else worst_t <= 1e-7


def test_guarantees_hold_exactly_and_moment_is_zero() -> None:
    rng = np.random.default_rng(7)
    for _ in range(300):
        robot = random_robot(rng, int(rng.integers(3, 6)))
        w = random_speeds(rng, robot)
        fv = random_force(rng, robot)
        got = allocate_brakes(robot, w, fv)
        moving = np.abs(w) > robot.speed_eps
        assert np.all(got.torques[moving] * w[moving] <= 0.0)
        assert np.all(np.abs(got.torques) <= robot.max_brake_torque)
        wrench = robot.wrench(got.torques)
        fscale = robot.max_brake_torque * float(np.max(np.abs(robot.wheel_jacobian)))
        assert abs(wrench[2]) <= 1e-12 * fscale
        np.testing.assert_allclose(wrench[:2], got.force, rtol=1e-14, atol=1e-13 * fscale)
        np.testing.assert_array_equal(got.commands, np.abs(got.torques))
        np.testing.assert_allclose(got.force + got.assist, fv, rtol=1e-15, atol=1e-12 * fscale)
        assert bool(got.feasible) == bool(np.allclose(got.assist, 0, atol=1e-9 * fscale))


# ----------------------------------------------------------------------------- closed forms


def test_pure_translation_along_x_gives_the_triangle() -> None:
    v = 0.3
    w = PRP.wheel_speeds([v, 0.0, 0.0])
    poly = feasible_force_polygon(PRP, w)
    expected = {(0.0, 0.0), (-3 * TMAX / (2 * R), math.sqrt(3) * TMAX / (2 * R)),
                (-3 * TMAX / (2 * R), -math.sqrt(3) * TMAX / (2 * R))}
    assert len(poly) == 3
    for p in poly:
        assert min(math.dist(p, e) for e in expected) < 1e-9
    # counter-clockwise: positive signed area
    x, y = poly[:, 0], poly[:, 1]
    assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0


def test_at_rest_the_polygon_is_the_hexagon_of_the_torque_box() -> None:
    poly = feasible_force_polygon(PRP, [0.0, 0.0, 0.0])
    assert len(poly) == 6
    # Vertices: two torques at opposite limits, the third zero (an edge of the box meeting the plane).
    jt = PRP.wheel_jacobian.T
    expected = []
    for i in range(3):
        for j in range(3):
            if i != j:
                tau = np.zeros(3)
                tau[i], tau[j] = TMAX, -TMAX
                expected.append((jt @ tau)[:2])
    for e in expected:
        assert min(np.linalg.norm(poly - e, axis=1)) < 1e-9
    radii = np.linalg.norm(poly, axis=1)
    np.testing.assert_allclose(radii, radii[0], rtol=1e-12)  # regular for the symmetric PRP


def test_same_sign_wheels_give_the_single_point_zero() -> None:
    w = PRP.wheel_speeds([0.0, 0.0, 2.0])  # pure spin: all wheels turn the same way
    assert np.all(w > 0)
    poly = feasible_force_polygon(PRP, w)
    np.testing.assert_array_equal(poly, np.zeros((1, 2)))
    a = allocate_brakes(PRP, w, [30.0, -40.0])
    np.testing.assert_allclose(a.force, 0.0, atol=1e-12)
    np.testing.assert_allclose(a.assist, [30.0, -40.0], atol=1e-12)


def test_a_brake_cannot_accelerate_the_robot() -> None:
    w = PRP.wheel_speeds([0.3, 0.0, 0.0])
    a = allocate_brakes(PRP, w, [50.0, 0.0])
    np.testing.assert_allclose(a.force, 0.0, atol=1e-12)
    assert not a.feasible
    b = allocate_brakes(PRP, w, [-20.0, 5.0])  # deceleration with a small lateral part is feasible
    assert b.feasible
    np.testing.assert_allclose(b.force, [-20.0, 5.0], rtol=1e-13)
    np.testing.assert_allclose(b.assist, 0.0, atol=1e-12)


def test_motion_types_follow_table_one() -> None:
    signs = [(1, 1, 1), (1, 1, -1), (1, -1, 1), (1, -1, -1), (-1, 1, 1), (-1, 1, -1), (-1, -1, 1), (-1, -1, -1)]
    for j, s in enumerate(signs, start=1):
        assert motion_type(PRP, np.array(s, dtype=float)) == j
    assert motion_type(PRP, [1.0, 0.0, -1.0]) == 0


def test_zero_moment_torques_invert_equation_two() -> None:
    f = np.array([[12.0, -3.0], [0.0, 7.0]])
    tau = zero_moment_torques(PRP, f)
    np.testing.assert_allclose(PRP.wrench(tau), np.c_[f, np.zeros(2)], atol=1e-12)


def test_allocation_broadcasts_over_batches() -> None:
    rng = np.random.default_rng(3)
    w = rng.normal(0, 5, (4, 5, 3))
    fv = rng.normal(0, 100, (5, 2))
    a = allocate_brakes(PRP, w, fv)
    assert a.force.shape == (4, 5, 2) and a.torques.shape == (4, 5, 3) and a.feasible.shape == (4, 5)
    for i in range(4):
        for j in range(5):
            one = allocate_brakes(PRP, w[i, j], fv[j])
            np.testing.assert_allclose(one.force, a.force[i, j], rtol=1e-13, atol=1e-11)
            np.testing.assert_allclose(one.torques, a.torques[i, j], rtol=1e-13, atol=1e-13)


def test_more_wheels_use_minimum_norm_torques() -> None:
    robot = pb.OmniRobot(wheel_angles=tuple(np.deg2rad([45, 135, 225, 315])))
    w = robot.wheel_speeds([0.2, 0.1, 0.0])
    a = allocate_brakes(robot, w, [-40.0, 10.0])
    # Any other feasible torque vector with the same wrench has a larger norm: walk the null space.
    null = np.linalg.svd(robot.wheel_jacobian.T)[2][-1]
    lo, hi = torque_bounds(robot, w)
    for t in np.linspace(-3, 3, 121):
        other = a.torques + t * null
        if np.all((other >= lo) & (other <= hi)) and abs(t) > 1e-9:
            assert np.sum(other**2) > np.sum(a.torques**2)


# ----------------------------------------------------------------------------- properties

speeds = st.lists(
    st.one_of(st.just(0.0), st.floats(-50, 50, allow_nan=False), st.sampled_from([1e-6, -1e-6, 2e-6, -2e-6])),
    min_size=3, max_size=3,
)
forces = st.lists(st.floats(-2000, 2000, allow_nan=False), min_size=2, max_size=2)


@settings(max_examples=300, deadline=None)
@given(w=speeds, fv=forces)
# Found by this test: far outside, two boundary points 1e-5 N apart have bit-equal squared
# distances, and comparing those picked the wrong one (alloc_kernels.closer).
@example(w=[1.0, 1.0, 0.0], fv=[-1024.0, 1e-05])
def test_projection_is_optimal_idempotent_and_keeps_zero_inside(w: list[float], fv: list[float]) -> None:
    w_arr = np.array(w)
    poly = feasible_force_polygon(PRP, w_arr)
    a = allocate_brakes(PRP, w_arr, fv)
    scale = TMAX / R
    # brake constraint
    moving = np.abs(w_arr) > PRP.speed_eps
    assert np.all(a.torques[moving] * w_arr[moving] <= 0)
    assert np.all(np.abs(a.torques) <= TMAX)
    # 0 is in the polygon: its projection is itself
    z = allocate_brakes(PRP, w_arr, [0.0, 0.0])
    assert z.feasible and np.allclose(z.force, 0, atol=1e-12 * scale)
    # optimality of a projection: (Fv - Fw) . (p - Fw) <= 0 for every vertex p
    d = np.asarray(fv) - a.force
    assert np.all((poly - a.force) @ d <= 1e-9 * scale * (1 + np.linalg.norm(d)))
    # projecting a projected point changes nothing
    again = allocate_brakes(PRP, w_arr, a.force)
    np.testing.assert_allclose(again.force, a.force, atol=1e-10 * scale)


# ----------------------------------------------------------------------------- bad input


def test_bad_arguments_name_the_argument() -> None:
    with pytest.raises(ValueError, match=r"wheel_speeds: must have shape \(\.\.\., 3\), got shape \(2,\)"):
        allocate_brakes(PRP, [1.0, 2.0], [0.0, 0.0])
    with pytest.raises(ValueError, match="virtual_force: must be finite, got"):
        allocate_brakes(PRP, [1.0, 2.0, 3.0], [np.nan, 0.0])
    with pytest.raises(ValueError, match="wheel_speeds: must be finite"):
        feasible_force_polygon(PRP, [np.inf, 0, 0])
    with pytest.raises(ValueError, match="does not broadcast"):
        allocate_brakes(PRP, np.zeros((3, 3)), np.zeros((2, 2)))
    with pytest.raises(TypeError, match="robot: must be an OmniRobot, got dict"):
        allocate_brakes({}, [0, 0, 0], [0, 0])  # type: ignore[arg-type]


def test_bad_robots_are_rejected() -> None:
    with pytest.raises(ValueError, match=r"wheel_radius: must be > 0, got -0\.05"):
        pb.OmniRobot(wheel_radius=-0.05)
    with pytest.raises(ValueError, match="wheel_angles: layout .* is singular"):
        pb.OmniRobot(wheel_angles=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="wheel_angles: need a sequence of at least 3 angles"):
        pb.OmniRobot(wheel_angles=(0.0, 1.0))
    with pytest.raises(ValueError, match="max_brake_torque: must be a finite number > 0, got nan"):
        pb.OmniRobot(max_brake_torque=float("nan"))
    with pytest.raises(ValueError, match=r"wheel_distance: must be a number or a sequence of 3 numbers"):
        pb.OmniRobot(wheel_distance=(0.2, 0.2))


def test_batches_agree_with_daqp_for_forces_far_outside() -> None:
    # Rounding grows with the virtual force: a fixed slack once rejected the true nearest edge
    # point of a batch and returned a farther vertex.
    robot = pb.OmniRobot(wheel_angles=(3.927590651355011, 4.873776931938056, 5.637360571650786),
                         wheel_radius=(0.04576450329934143, 0.05101163994378578, 0.09114874117773833),
                         wheel_distance=(0.10157959136967243, 0.34636852551482994, 0.3391208286256139),
                         max_brake_torque=5.211414575593487)
    rng = np.random.default_rng(11)
    w = rng.normal(0, 10, (300, 3)) * rng.choice([0.0, 1.0], (300, 3))
    fv = rng.normal(0, 2000, (300, 2))
    w[0], fv[0] = [-2.557553275, 2e-6, -1e-6], [-1715.40592684, -973.11586261]
    got = allocate_brakes(robot, w, fv)
    fscale = robot.max_brake_torque / min(robot.radii)
    for i in range(len(w)):
        ref = reference_allocation(robot, w[i], fv[i])
        if ref is not None:
            assert np.max(np.abs(got.force[i] - ref[0])) <= 1e-9 * fscale, i
