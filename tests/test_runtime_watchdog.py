"""The plant-side watchdog: the safe law's closed forms, the state machine and its bound."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("msgpack")  # the wire schema (extra "runtime")

from passivebot.control import ControlOutput
from passivebot.runtime.messages import CommandMsg
from passivebot.runtime.watchdog import SafeBrake, Watchdog, WatchdogParams, safe_brake_commands

P = 0.02  # control period of these tests, s


def cmd(robot: int, step: int, commands: tuple[float, ...] = (1.0, 2.0, 0.5)) -> CommandMsg:
    z = (0.0, 0.0)
    return CommandMsg(0, 0, robot, step, step * P, commands, z, z, z, True, False, 0, 0)


def dog(params: WatchdogParams | None = None) -> Watchdog:
    law = SafeBrake(damping=0.1, max_command=0.3)
    return Watchdog([law, law], [5.6, 5.6], 3, params or WatchdogParams(timeout=0.05, recover=3))


def is_safe_output(out: ControlOutput, speeds: np.ndarray) -> bool:
    return bool(np.array_equal(out.commands, np.minimum(0.1 * np.abs(speeds), 0.3)) and not out.feasible)


def test_safe_law_closed_form() -> None:
    w = np.array([-10.0, 0.0, 2.0, math.nan])
    np.testing.assert_array_equal(safe_brake_commands(w, 0.1, 0.5), [0.5, 0.0, 0.2, 0.5])


def test_safe_law_parameters_from_the_robot() -> None:
    law = SafeBrake.from_robot(
        mass=20.0,
        wheel_radius=0.05,
        n_wheels=3,
        max_brake_torque=5.6,
        params=WatchdogParams(damping_time=2.0, max_decel=1.5),
    )
    assert law.damping == pytest.approx(20.0 * 0.05**2 / (3 * 2.0))
    assert law.max_command == pytest.approx(1.5 * 20.0 * 0.05 / 3)
    # Every wheel at c_max gives at most k c_max / r = m a_max of brake force.
    assert 3 * law.max_command / 0.05 == pytest.approx(20.0 * 1.5)
    tiny = SafeBrake.from_robot(mass=1e4, wheel_radius=0.05, n_wheels=3, max_brake_torque=5.6, params=WatchdogParams())
    assert tiny.max_command == 5.6  # never more than the brake can give


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-50, 50), min_size=1, max_size=6), st.floats(0, 10), st.floats(0, 5))
def test_safe_torque_is_passive_and_bounded(speeds: list[float], b: float, cmax: float) -> None:
    w = np.array(speeds)
    c = safe_brake_commands(w, b, cmax)
    tau = -c * np.sign(w)  # how the plant applies a magnitude against the motion
    assert np.all(tau * w <= 0.0)  # eq. 1
    assert np.all((c >= 0) & (c <= cmax))
    np.testing.assert_allclose(c, np.minimum(b * np.abs(w), cmax))


def test_safe_law_slows_a_free_wheel_towards_rest_without_reversing() -> None:
    # A single wheel of the robot: J phidot' = -min(b |phidot|, c_max) sgn(phidot); with the
    # reflected inertia J = m r^2 / k the speed decays with time constant T_d once below saturation.
    m, r, k = 20.0, 0.05, 3
    law = SafeBrake.from_robot(mass=m, wheel_radius=r, n_wheels=k, max_brake_torque=5.6, params=WatchdogParams())
    inertia = m * r * r / k
    w, h = 3.0, 1e-4
    for _ in range(int(1.0 / h)):
        w -= h * law.commands(np.array([w]))[0] * np.sign(w) / inertia
    assert 0.0 < w == pytest.approx(3.0 * math.exp(-1.0), rel=1e-3)


def test_params_are_validated() -> None:
    with pytest.raises(ValueError, match=r"^timeout: must be > 0, got 0$"):
        WatchdogParams(timeout=0)
    with pytest.raises(ValueError, match=r"^recover: must be an int >= 1, got 0$"):
        WatchdogParams(recover=0)
    with pytest.raises(ValueError, match=r"^max_decel: must be > 0, got -1.0$"):
        WatchdogParams(max_decel=-1.0)


def test_missing_commands_trip_within_the_bound_and_hold_until_then() -> None:
    wd = dog()
    w = np.array([5.0, -1.0, 0.2])
    for s in range(3):
        wd.offer(s * P, cmd(0, s), 0, fresh=True)
        np.testing.assert_array_equal(wd.output(0, w).commands, [1.0, 2.0, 0.5])
    last_ok = 2 * P
    s = 3
    while not wd.is_safe[0]:
        wd.offer(s * P, None, 0, fresh=False)
        if not wd.is_safe[0]:  # zero-order hold of the last valid command
            np.testing.assert_array_equal(wd.output(0, w).commands, [1.0, 2.0, 0.5])
        s += 1
    t_safe = (s - 1) * P
    assert last_ok + wd.params.timeout < t_safe <= last_ok + wd.bound(P) + 1e-12
    assert is_safe_output(wd.output(0, w), w)
    assert wd.events[-1].reason == "no fresh valid command within the timeout"
    assert not wd.is_safe[1] and [e.robot for e in wd.events] == [0]  # robot 1 never offered: untouched


def test_invalid_commands_trip_at_once() -> None:
    for bad, why in [
        ((math.nan, 0.0, 0.0), "commands: not finite"),
        ((6.0, 0.0, 0.0), "commands: outside [0, 5.6] N m"),
        ((-0.1, 0.0, 0.0), "commands: outside [0, 5.6] N m"),
        ((1.0, 1.0), "commands: 2 values for 3 wheels"),
    ]:
        wd = dog()
        wd.offer(0.0, cmd(0, 0), 0, fresh=True)
        wd.offer(P, cmd(0, 1, bad), 0, fresh=True)
        assert wd.is_safe[0] and wd.events[-1].reason == f"invalid command ({why})"
    wd = dog()
    wd.offer(0.0, cmd(1, 0), 0, fresh=True)  # robot 1's command on robot 0's key
    assert wd.is_safe[0] and wd.events[-1].reason == "invalid command (robot 1 on robot 0's key)"


def test_recovery_needs_consecutive_fresh_valid_commands() -> None:
    wd = dog()
    w = np.array([1.0, 1.0, 1.0])
    wd.offer(0.0, cmd(0, 0, (math.nan, 0.0, 0.0)), 0, fresh=True)
    wd.offer(1 * P, cmd(0, 1), 0, fresh=True)
    wd.offer(2 * P, cmd(0, 2), 0, fresh=True)
    wd.offer(3 * P, cmd(0, 2), 0, fresh=False)  # a stale repeat breaks the streak
    assert wd.is_safe[0] and wd.stale[0] == 1
    for s in range(4, 6):
        wd.offer(s * P, cmd(0, s), 0, fresh=True)
        assert wd.is_safe[0] and is_safe_output(wd.output(0, w), w)
    wd.offer(6 * P, cmd(0, 6), 0, fresh=True)
    assert not wd.is_safe[0]
    assert [(e.state, e.t) for e in wd.events] == [("safe", 0.0), ("armed", pytest.approx(6 * P))]
    np.testing.assert_array_equal(wd.output(0, w).commands, [1.0, 2.0, 0.5])


def test_start_is_not_a_trip_but_nothing_held_means_the_safe_law() -> None:
    wd = dog()
    w = np.array([2.0, 0.0, -4.0])
    wd.offer(0.0, None, 0, fresh=False)
    assert not wd.is_safe[0] and wd.events == []
    assert is_safe_output(wd.output(0, w), w)
    wd.offer(P, cmd(0, 1), 0, fresh=True)  # the first command is taken at once
    np.testing.assert_array_equal(wd.output(0, w).commands, [1.0, 2.0, 0.5])
