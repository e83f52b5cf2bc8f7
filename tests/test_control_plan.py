"""The shared plan and the desired motion it implies (plan.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from passivebot.control import Plan
from passivebot.kinematics import OmniRobot, rot2
from passivebot.path import Arc, Line, OrientationProfile

ATT = np.array([[0.0, 0.25], [0.0, -0.25]])


def _plan(path, **kw) -> Plan:
    return Plan(robots=(OmniRobot(), OmniRobot()), attachments=ATT, path=path, **kw)


def test_reference_on_a_line_is_the_foot_of_the_perpendicular() -> None:
    plan = _plan(Line((0.0, 0.0), (4.0, 0.0)))
    ref = plan.reference([1.0, 0.2], [0.3, 0.1])
    assert ref.s == pytest.approx(1.0)
    np.testing.assert_allclose(ref.point, [1.0, 0.0], atol=1e-15)
    assert ref.heading == 0.0 and ref.heading_rate == 0.0
    assert ref.s_dot == pytest.approx(0.3)
    np.testing.assert_allclose(ref.robot_positions, [[1.0, 0.25], [1.0, -0.25]], atol=1e-15)
    np.testing.assert_allclose(ref.robot_velocities, [[0.3, 0.0], [0.3, 0.0]], atol=1e-15)


def test_reference_velocity_is_the_time_derivative_of_the_reference_on_an_arc() -> None:
    # An object sliding along an arc of radius 1.5: s_dot = v.t is the exact rate of the nearest
    # point, and the desired robot velocities are the derivatives of the desired positions.
    arc = Arc((0.0, 0.0), 1.5, -0.5 * math.pi, 0.5 * math.pi)
    plan = _plan(arc)
    omega, t0, dt = 0.2, 1.0, 1e-6

    def pose(t):
        phi = -0.5 * math.pi + omega * t
        return 1.5 * np.array([math.cos(phi), math.sin(phi)]), 1.5 * omega * np.array([-math.sin(phi), math.cos(phi)])

    p, v = pose(t0)
    ref = plan.reference(p, v)
    assert ref.s_dot == pytest.approx(1.5 * omega)
    assert ref.heading == pytest.approx(-0.5 * math.pi + omega * t0 + 0.5 * math.pi)
    assert ref.heading_rate == pytest.approx(omega)
    ahead = plan.reference(*pose(t0 + dt))
    behind = plan.reference(*pose(t0 - dt))
    fd = (ahead.robot_positions - behind.robot_positions) / (2 * dt)
    np.testing.assert_allclose(ref.robot_velocities, fd, atol=1e-7)
    # Robot i sits at p_d + R(theta_d) s_i.
    np.testing.assert_allclose(ref.robot_positions, ref.point + (rot2(ref.heading) @ ATT.T).T, atol=1e-14)


def test_desired_point_stops_at_the_end_of_an_open_path() -> None:
    plan = _plan(Line((0.0, 0.0), (1.0, 0.0)))
    past = plan.reference([1.4, 0.0], [0.3, 0.0])
    assert past.s == pytest.approx(1.0) and past.s_dot == 0.0
    before = plan.reference([-0.2, 0.0], [-0.3, 0.0])
    assert before.s == 0.0 and before.s_dot == 0.0
    np.testing.assert_allclose(past.robot_velocities, 0.0)


def test_orientation_profiles() -> None:
    arc = Arc((0.0, 0.0), 2.0, -0.5 * math.pi, 0.5 * math.pi)
    off = _plan(arc, orientation=OrientationProfile.constant_offset(0.3))
    tangent = _plan(arc)
    h0, r0 = tangent.desired_heading(1.0)
    h1, r1 = off.desired_heading(1.0)
    assert h1 == pytest.approx(h0 + 0.3) and r1 == pytest.approx(r0) and r0 == pytest.approx(0.5)
    table = _plan(Line((0.0, 0.0), (3.0, 0.0)), orientation=OrientationProfile.table([0.0, 2.0], [0.0, 1.0]))
    h, r = table.desired_heading(1.0)
    assert h == pytest.approx(0.5) and r == pytest.approx(0.5)

    class Spin:
        def heading(self, s):
            return 2.0 * s

        def rate(self, s):
            return 2.0

    assert _plan(arc, orientation=Spin()).desired_heading(0.25) == (0.5, 2.0)


@pytest.mark.parametrize(
    ("kw", "msg"),
    [
        ({"robots": ()}, r"^robots: must be a non-empty tuple of OmniRobot, got \(\)$"),
        (
            {"attachments": np.zeros((3, 2))},
            r"^attachments: must have shape \(2, 2\) \(one per robot\), got shape \(3, 2\)$",
        ),
        ({"attachments": [[0.0, np.inf], [0.0, 0.0]]}, r"^attachments: must be finite"),
        ({"path": "paper"}, r"^path: must be a passivebot.path.Path, got 'paper'$"),
        ({"kp": -1.0}, r"^kp: must be positive semi-definite, got -1.0$"),
        ({"control_period": 0.0}, r"^control_period: must be > 0, got 0.0$"),
        ({"v_eps": -1e-3}, r"^v_eps: must be >= 0, got -0.001$"),
        ({"orientation": 3}, r"^orientation: must be None, an OrientationProfile or have heading\(s\) and rate\(s\)"),
    ],
)
def test_plan_validation_names_the_field(kw, msg) -> None:
    args = {"robots": (OmniRobot(), OmniRobot()), "attachments": ATT, "path": Line((0, 0), (1, 0))}
    args.update(kw)
    with pytest.raises(ValueError, match=msg):
        Plan(**args)


def test_plan_holds_read_only_gains_and_attachments() -> None:
    plan = _plan(Line((0, 0), (1, 0)), kp=100.0, kd=[[10.0, 0.0], [0.0, 20.0]])
    np.testing.assert_array_equal(plan.kp, 100.0 * np.eye(2))
    np.testing.assert_array_equal(plan.r_re, -ATT)
    with pytest.raises(ValueError, match="read-only"):
        plan.kd[0, 0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        plan.attachments[0, 0] = 1.0
