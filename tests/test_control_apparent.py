"""The paper's design dynamics (eqs. 4, 7–9, 11, 12) against closed forms and each other."""

from __future__ import annotations

import numpy as np
import pytest

from passivebot.control.apparent import (
    apparent_acceleration,
    human_force_split,
    object_apparent_dynamics,
    representative_point_condition,
    robot_acceleration,
    torque_basis,
)


def test_torque_basis_is_the_identity() -> None:
    np.testing.assert_array_equal(torque_basis(), np.eye(3))
    with pytest.raises(ValueError, match="k: must be an integer >= 3, got 2"):
        torque_basis(2)


def test_eq9_equals_eq7_for_any_split_of_the_human_force() -> None:
    rng = np.random.default_rng(0)
    m = np.diag([25.0, 30.0])
    d = np.diag([4.0, 6.0])
    for _ in range(20):
        v, fh, fv = rng.normal(size=2), rng.normal(0, 20, 2), rng.normal(0, 20, 2)
        fa = rng.normal(0, 10, 2)
        ft = human_force_split(fh, fa)  # eq. 8
        fw = fv - fa  # eq. 10
        np.testing.assert_allclose(apparent_acceleration(m, d, v, ft, fv), robot_acceleration(m, d, v, fh, fw),
                                   rtol=1e-12, atol=1e-12)
    # closed form, scalar mass and damping
    np.testing.assert_allclose(robot_acceleration(10.0, 2.0, [1.0, 0.0], [5.0, 1.0], [-1.0, 0.0]), [0.2, 0.1])


def test_eq11_vanishes_at_the_centre_of_mass_only() -> None:
    masses = np.stack([10.0 * np.eye(2), 10.0 * np.eye(2)])
    np.testing.assert_allclose(representative_point_condition(masses, [[0.0, -0.25], [0.0, 0.25]]), 0.0)
    off = representative_point_condition(masses, [[0.0, -0.25], [0.0, 0.35]])
    np.testing.assert_allclose(off, [1.0, 0.0])  # 10 * (0.35 - 0.25) in the r_y slot of P_k


def test_eq12_rotational_inertia_is_the_sum_of_m_r_squared() -> None:
    rng = np.random.default_rng(1)
    r = rng.normal(0, 0.5, (4, 2))
    m = rng.uniform(5, 15, 4)
    inertia, damping = object_apparent_dynamics(m[:, None, None] * np.eye(2), 2.0 * np.stack([np.eye(2)] * 4), r)
    assert inertia[2, 2] == pytest.approx(float(np.sum(m * np.sum(r**2, axis=1))), rel=1e-12)
    np.testing.assert_allclose(inertia[:2, :2], m.sum() * np.eye(2), rtol=1e-12)
    assert damping[2, 2] == pytest.approx(2.0 * float(np.sum(r**2)), rel=1e-12)
    np.testing.assert_array_equal(inertia[:2, 2], 0.0)


def test_bad_shapes_name_the_argument() -> None:
    with pytest.raises(ValueError, match=r"mass: must be a number or have shape \(\.\.\., 2, 2\)"):
        robot_acceleration(np.ones(3), 1.0, [0, 0], [0, 0], [0, 0])
    with pytest.raises(ValueError, match="assist: must be finite"):
        human_force_split([1.0, 2.0], [np.nan, 0.0])
    with pytest.raises(ValueError, match=r"masses, r_re: need shapes"):
        representative_point_condition(np.stack([np.eye(2)] * 2), np.zeros((3, 2)))
