"""Eqs. 15–30: the virtual force and the paper's compensation, against the paper's text."""

from __future__ import annotations

import math

import numpy as np
import pytest

from passivebot.control import (
    cannot_generate,
    compensation_components,
    feasibility_angle,
    final_virtual_force,
    lever_angle,
    missing_moment,
    object_frame,
    paper_compensation,
    share_magnitude,
    unachievable_force,
    virtual_force,
    world_compensation,
)
from passivebot.kinematics import cross2, rot2


def reference_compensation(r_re, vel, fv, v_eps=0.0):
    """Eqs. 18–29 written from the paper's text with loops and ifs, DESIGN.md edge cases."""
    n = len(r_re)
    unable = []
    for i in range(n):
        vx, vy = vel[i]
        fx, fy = fv[i]
        speed = math.hypot(vx, vy)
        fnorm = math.hypot(fx, fy)
        if speed <= v_eps or fnorm == 0.0:
            unable.append(False)  # at rest or nothing asked: able
            continue
        cos_t = (vx * fx + vy * fy) / (speed * fnorm)
        theta = math.acos(max(-1.0, min(1.0, cos_t)))  # eq. 19
        unable.append(theta < math.pi / 2)  # eq. 18
    n_un = 0.0
    for i in range(n):
        if unable[i]:  # eq. 20
            rx, ry = r_re[i]
            fx, fy = fv[i]
            n_un += -(rx * fy - ry * fx)  # eq. 21
    den = 0.0
    for i in range(n):
        if not unable[i]:  # eq. 23
            den += math.hypot(*r_re[i])
    share = abs(n_un) / den if den > 0.0 else 0.0  # eq. 22
    out = np.zeros((n, 2))
    for k in range(n):
        rx, ry = r_re[k]
        if unable[k] or math.hypot(rx, ry) == 0.0:
            continue  # eqs. 24–25; no lever arm: no share
        if ry == 0.0:
            th = math.pi / 2  # atan(±inf)
        else:
            th = math.atan(rx / ry)  # eq. 28
        sgn = lambda x: (x > 0) - (x < 0)  # noqa: E731
        out[k, 0] = share * math.cos(abs(th)) * sgn(fv[k][0])  # eq. 26
        out[k, 1] = share * math.sin(abs(th)) * sgn(fv[k][1])  # eq. 27
    return out


def _random_case(rng: np.random.Generator):
    n = int(rng.integers(1, 6))
    r = rng.normal(size=(n, 2))
    v = rng.normal(size=(n, 2))
    f = rng.normal(scale=20.0, size=(n, 2))
    # Sprinkle every DESIGN.md edge case.
    for i in range(n):
        u = rng.random()
        if u < 0.1:
            v[i] = 0.0  # at rest
        elif u < 0.2:
            f[i] = 0.0  # zero virtual force
        elif u < 0.3:
            r[i] = 0.0  # robot on the representative point
        elif u < 0.4:
            f[i, int(rng.integers(2))] = 0.0  # sgn(0) = 0
        elif u < 0.5:
            r[i, 1] = 0.0  # r_y = 0: atan(r_x / 0)
        elif u < 0.6:
            f[i] = np.array([-v[i, 1], v[i, 0]]) * 2.0  # exactly across (dot is exactly 0): theta = 90°
        elif u < 0.65:
            v[i] = v[i] * 1e-4  # below v_eps
    return r, v, f


@pytest.mark.parametrize("seed", range(300))
def test_paper_compensation_matches_reference_on_random_cases(seed: int) -> None:
    rng = np.random.default_rng(seed)
    r, v, f = _random_case(rng)
    v_eps = 1e-3
    got = paper_compensation(r, v, f, v_eps=v_eps)
    want = reference_compensation(r.tolist(), v.tolist(), f.tolist(), v_eps)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_no_able_robot_with_a_lever_arm_means_no_compensation() -> None:
    r = np.array([[0.0, 0.5], [0.0, 0.0]])  # robot 1 sits on the representative point
    v = np.array([[1.0, 0.0], [1.0, 0.0]])
    f = np.array([[3.0, 0.0], [-2.0, 1.0]])  # robot 0 unable, robot 1 able but with no arm
    assert missing_moment(r, unachievable_force(f, cannot_generate(v, f))) == pytest.approx(1.5)
    np.testing.assert_array_equal(paper_compensation(r, v, f), np.zeros((2, 2)))


def test_fig8_compensation_restores_the_missing_moment() -> None:
    # Side by side across the motion: the left robot brakes for the right one.
    r = np.array([[0.0, -0.25], [0.0, 0.25]])
    v = np.array([[0.3, 0.0], [0.3, 0.0]])
    f = np.array([[-4.0, 1.0], [4.0, -1.0]])
    unable = cannot_generate(v, f)
    assert unable.tolist() == [False, True]
    n_un = missing_moment(r, unachievable_force(f, unable))
    assert n_un == pytest.approx(0.25 * 4.0)  # r_y F_x - r_x F_y of the right robot
    comp = paper_compensation(r, v, f)
    np.testing.assert_allclose(comp, [[-4.0, 0.0], [0.0, 0.0]])
    assert float(np.sum(-cross2(r, comp))) == pytest.approx(n_un)


def test_feasibility_angle_and_test_agree_with_the_definition() -> None:
    v = np.array([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 0.0], [1.0, 1.0]])
    f = np.array([[1.0, 1.0], [0.0, 2.0], [-1.0, 0.1], [1.0, 0.0], [0.0, 0.0]])
    th = feasibility_angle(v, f)
    np.testing.assert_allclose(th[:3], [math.pi / 4, math.pi / 2, math.pi - math.atan(0.1)])
    assert np.isnan(th[3]) and np.isnan(th[4])
    assert cannot_generate(v, f).tolist() == [True, False, False, False, False]
    # Below v_eps a robot is held by static friction: able.
    assert cannot_generate([[1e-4, 0.0]], [[1.0, 0.0]], v_eps=1e-3).tolist() == [False]
    assert cannot_generate([[1e-4, 0.0]], [[1.0, 0.0]]).tolist() == [True]


def test_lever_angle_is_the_direction_across_the_lever_arm() -> None:
    rng = np.random.default_rng(1)
    r = rng.normal(size=(50, 2))
    th = lever_angle(r)
    assert np.all((th >= 0) & (th <= math.pi / 2))
    # (cos|θ|, sin|θ|) are the component magnitudes of the unit vector across r.
    across = np.stack([r[:, 1], -r[:, 0]], axis=1) / np.linalg.norm(r, axis=1, keepdims=True)
    np.testing.assert_allclose(np.stack([np.cos(th), np.sin(th)], axis=1), np.abs(across), atol=1e-15)
    # With the signs of the missing moment, such a force gives the moment |F||r| (max per newton).
    share = 2.0
    sign = 1.0
    f_like = np.stack([np.sign(r[:, 1]) * sign, -np.sign(r[:, 0]) * sign], axis=1)  # right signs
    comp = compensation_components(share, r, f_like, np.zeros(50, bool))
    np.testing.assert_allclose(-cross2(r, comp), share * np.linalg.norm(r, axis=1), rtol=1e-12)
    # With the signs taken the other way, the same magnitudes give the opposite moment.
    comp = compensation_components(share, r, -f_like, np.zeros(50, bool))
    np.testing.assert_allclose(-cross2(r, comp), -share * np.linalg.norm(r, axis=1), rtol=1e-12)
    assert lever_angle([0.3, 0.0]) == pytest.approx(math.pi / 2)
    assert lever_angle([0.0, 0.0]) == 0.0


def test_share_magnitude_divides_by_the_able_lever_arms_only() -> None:
    r = np.array([[3.0, 4.0], [0.0, 1.0], [1.0, 0.0]])
    assert share_magnitude(-12.0, r, np.array([False, True, False])) == pytest.approx(12.0 / 6.0)
    assert share_magnitude(5.0, r, np.array([True, True, True])) == 0.0


def test_virtual_force_is_the_pd_law_with_matrix_gains() -> None:
    kp = np.array([[200.0, 10.0], [0.0, 100.0]])
    kd = 30.0
    qd, q = np.array([[1.0, 2.0], [0.0, 0.0]]), np.array([[0.5, 1.0], [0.1, -0.2]])
    vd, v = np.array([[0.3, 0.0], [0.0, 0.0]]), np.array([[0.1, 0.1], [0.0, 0.5]])
    got = virtual_force(kp, kd, qd, q, vd, v)
    want = np.array([kp @ (qd[i] - q[i]) + kd * (vd[i] - v[i]) for i in range(2)])
    np.testing.assert_allclose(got, want, rtol=1e-15)


def test_virtual_force_rejects_bad_gains_by_name() -> None:
    msg = r"^kp: must be positive semi-definite, got \[\[-1\.0, 0\.0\], \[0\.0, 1\.0\]\]$"
    with pytest.raises(ValueError, match=msg):
        virtual_force(np.diag([-1.0, 1.0]), 1.0, [0, 0], [0, 0], [0, 0], [0, 0])
    with pytest.raises(ValueError, match=r"^kd: must be a number or a \(2, 2\) matrix, got shape \(3,\)$"):
        virtual_force(1.0, [1.0, 2.0, 3.0], [0, 0], [0, 0], [0, 0], [0, 0])


def test_frames_round_trip_and_eq29_rotates_back() -> None:
    rng = np.random.default_rng(3)
    th = 0.7
    fw = rng.normal(size=(4, 2))
    fo = object_frame(th, fw)
    np.testing.assert_allclose(fo, fw @ rot2(th), rtol=1e-14)  # R^T F row-wise
    np.testing.assert_allclose(world_compensation(th, fo), fw, rtol=1e-14)
    np.testing.assert_allclose(final_virtual_force(fw, fw), 2 * fw)


def test_paper_compensation_rejects_mismatched_shapes() -> None:
    with pytest.raises(ValueError, match=r"^r_re, velocities, virtual_forces: must all have shape \(n, 2\)"):
        paper_compensation(np.zeros((2, 2)), np.zeros((3, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"^velocities: must be finite"):
        paper_compensation(np.zeros((1, 2)), [[np.nan, 0.0]], np.zeros((1, 2)))
    with pytest.raises(ValueError, match=r"^v_eps: must be >= 0, got -1.0$"):
        paper_compensation(np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)), v_eps=-1.0)
