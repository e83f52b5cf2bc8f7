"""Plant faults and their compensation: encoder dropout, diagnosed brake failures in the plan.

Design (documented in the module docstring of :mod:`passivebot.control.ours`): a brake failure
is a *diagnosed* fault declared in the shared plan (``brakes.faults[i].diagnosed``), so every
robot knows it without messages. The shipped rule (``"gated"``) shares the failed robot's
moment where that was measured not to hurt (two robots, a brake that gives nothing);
``"integral"`` (measured, selectable) adds a heading integral to the moment the robots without
a fault make (clamped, held where the robot's brakes cannot follow, leaking).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from passivebot.control import DiagnosedFault, Plan, fault_compensation, make_controller, signed_compensation
from passivebot.control.ours import moment_arm
from passivebot.plant import Plant, SensorParams
from passivebot.scenario import build_plan, build_plant_params, load_scenario

R_RE = np.array([[0.0, -0.25], [0.0, 0.25], [0.4, 0.0]])  # three robots (object frame)
V = np.array([[0.3, 0.0], [0.3, 0.0], [0.3, 0.0]])


def test_the_failed_robots_moment_is_shared_by_the_others() -> None:
    # Every force opposes the motion (all able by eq. 18): only the fault leaves a moment.
    f = np.array([[-10.0, 5.0], [-4.0, 0.0], [-2.0, -3.0]])
    comp = fault_compensation(R_RE, V, f, [0])
    p = moment_arm(R_RE)
    lost = float(f[0] @ p[0])
    assert lost != 0.0
    np.testing.assert_array_equal(comp[0], 0.0)  # the failed robot takes no share
    # The others add exactly the lost moment, each the same magnitude per lever metre.
    assert float(np.einsum("ij,ij->", comp, p)) == pytest.approx(lost, rel=1e-12)
    np.testing.assert_allclose(np.linalg.norm(comp[1:], axis=1), abs(lost) / np.linalg.norm(p[1:], axis=1).sum())
    # Each share is perpendicular to its lever arm (pure moment, as signed_compensation's).
    np.testing.assert_allclose(np.einsum("ij,ij->i", comp, R_RE), 0.0, atol=1e-12)


def test_no_fault_no_compensation_and_an_unable_robot_is_not_counted_twice() -> None:
    f = np.array([[10.0, 5.0], [-4.0, 0.0], [-2.0, -3.0]])  # robot 0 pushes along its motion
    np.testing.assert_array_equal(fault_compensation(R_RE, V, f, []), 0.0)
    # Robot 0 is already unable (eq. 18): signed_compensation shares its moment, not this.
    np.testing.assert_array_equal(fault_compensation(R_RE, V, f, [0]), 0.0)
    assert np.any(signed_compensation(R_RE, V, f) != 0.0)


@pytest.mark.parametrize(
    ("faulty", "message"),
    [([3], r"faulty: robot indices must lie in \[0, 3\), got 3"), ([-1], r"got -1")],
)
def test_fault_compensation_rejects_unknown_robots(faulty: list[int], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        fault_compensation(R_RE, V, np.zeros((3, 2)), faulty)


def test_diagnosed_fault_validation() -> None:
    with pytest.raises(ValueError, match=r"^level: "):
        DiagnosedFault(robot=0, wheel=0, level=-1.0)
    with pytest.raises(ValueError, match=r"^robot: must be an integer >= 0, got True$"):
        DiagnosedFault(robot=True, wheel=0)  # type: ignore[arg-type]
    plan = build_plan(load_scenario("paper"))
    with pytest.raises(ValueError, match=r"faults: no brake \(robot=2, wheel=0\)"):
        Plan(robots=plan.robots, attachments=plan.attachments, path=plan.path, faults=(DiagnosedFault(2, 0),))
    with pytest.raises(ValueError, match=r"faults: level must be <= tau_max=5.6, got 6.0"):
        Plan(robots=plan.robots, attachments=plan.attachments, path=plan.path, faults=(DiagnosedFault(0, 0, 6.0),))


def test_only_diagnosed_faults_reach_the_plan_and_all_reach_the_plant() -> None:
    s = load_scenario("paper").with_overrides(
        {
            "brakes.faults": [
                {"robot": 0, "wheel": 1, "mode": "stuck_value", "value": 2.0, "at": 1.5},
                {"robot": 1, "wheel": 2, "mode": "stuck_zero", "diagnosed": False},
            ]
        }
    )
    assert build_plan(s).faults == (DiagnosedFault(robot=0, wheel=1, level=2.0, at=1.5),)
    assert len(build_plant_params(s).brake_failures) == 2


def test_ours_compensates_only_after_the_fault_time(monkeypatch: pytest.MonkeyPatch) -> None:
    import passivebot.control.ours as ours

    monkeypatch.setattr(ours.CapacityController, "fault_rule", "gated")  # the rule that shares

    s = load_scenario("paper").with_overrides(
        {"brakes.faults": [{"robot": 1, "wheel": 0, "mode": "stuck_zero", "at": 0.5}]}
    )
    plan = build_plan(s)
    plant = Plant(build_plant_params(s), rng=np.random.default_rng(0))
    obs = plant.observe(plant.reset(v0=[0.3, 0, 0, 0, 0]))[0]
    calls: list[list[int]] = []
    real = ours.fault_compensation

    def spy(*args: object, **kwargs: object) -> np.ndarray:
        calls.append(list(args[3]))  # type: ignore[call-overload]
        return np.full((2, 2), 1.0) + 0.0 * real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(ours, "fault_compensation", spy)
    c = make_controller("capacity", plan, 0)
    early = c.step(obs)
    assert calls == []  # t = 0 < at = 0.5: the plan's fault is not in force yet
    late = type(obs)(
        index=0,
        t=0.6,
        wheel_angles=obs.wheel_angles,
        wheel_speeds=obs.wheel_speeds,
        joint_angle=obs.joint_angle,
        odometry=obs.odometry,
    )
    c.reset()
    out = c.step(late)
    assert calls == [[1]]
    # The compensation (1 N, 1 N in the object frame) is added to robot 0's virtual force.
    heading = c.last_estimate.heading  # type: ignore[union-attr]
    ch, sh = math.cos(heading), math.sin(heading)
    np.testing.assert_allclose(out.virtual_force - early.virtual_force, [ch - sh, sh + ch], atol=1e-9)


# --- encoder dropout -------------------------------------------------------------------------


def test_encoder_dropout_rate_and_determinism() -> None:
    s = load_scenario("paper").with_overrides({"sensors.encoder_dropout": 0.2})
    params = build_plant_params(s)
    assert params.sensors.encoder_dropout == 0.2 and not params.sensors.ideal
    plant = Plant(params, rng=np.random.default_rng(3))
    state = plant.reset()
    valid = np.array([[o.valid for o in plant.observe(state)] for _ in range(2000)])
    # Binomial(4000, 0.8): 5 sigma is 0.032.
    assert abs(valid.mean() - 0.8) < 0.032
    plant2 = Plant(params, rng=np.random.default_rng(3))
    again = np.array([[o.valid for o in plant2.observe(state)] for _ in range(2000)])
    np.testing.assert_array_equal(valid, again)


def test_no_dropout_draws_nothing() -> None:
    params = build_plant_params(load_scenario("paper"))
    rng = np.random.default_rng(5)
    plant = Plant(params, rng=rng)
    before = rng.bit_generator.state
    assert all(o.valid for o in plant.observe(plant.reset()))
    assert rng.bit_generator.state == before


@pytest.mark.parametrize("bad", [-0.1, 1.0, math.nan, True])
def test_encoder_dropout_validation(bad: float) -> None:
    with pytest.raises(ValueError, match=r"^encoder_dropout: must be a number in \[0, 1\), got "):
        SensorParams(encoder_dropout=bad)


def test_dropout_needs_an_rng() -> None:
    params = build_plant_params(load_scenario("paper").with_overrides({"sensors.encoder_dropout": 0.1}))
    with pytest.raises(ValueError, match="rng: sensor noise is on"):
        Plant(params)


def test_a_dropped_observation_releases_the_robots_brakes() -> None:
    s = load_scenario("paper")
    plan = build_plan(s)
    plant = Plant(build_plant_params(s))
    obs = plant.observe(plant.reset(v0=[0.3, 0, 0, 0, 0]))[0]
    c = make_controller("capacity", plan, 0)
    dropped = type(obs)(
        index=0,
        t=obs.t,
        wheel_angles=obs.wheel_angles,
        wheel_speeds=obs.wheel_speeds,
        joint_angle=obs.joint_angle,
        odometry=obs.odometry,
        valid=False,
    )
    out = c.step(dropped)
    np.testing.assert_array_equal(out.commands, 0.0)
    assert not out.feasible


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("sensors.encoder_dropout", 1.0, "sensors.encoder_dropout: must be < 1, got 1.0"),
        ("sensors.encoder_dropout", -0.5, "sensors.encoder_dropout: must be >= 0, got -0.5"),
    ],
)
def test_scenario_dropout_errors(key: str, value: float, message: str) -> None:
    from passivebot.scenario import ScenarioError

    with pytest.raises(ScenarioError) as info:
        load_scenario("paper").with_overrides({key: value})
    assert info.value.problems == [message]


def test_diagnosed_must_be_a_bool() -> None:
    from passivebot.scenario import ScenarioError

    with pytest.raises(ScenarioError) as info:
        load_scenario("paper").with_overrides(
            {"brakes.faults": [{"robot": 0, "wheel": 0, "mode": "stuck_zero", "diagnosed": "yes"}]}
        )
    assert info.value.problems == ["brakes.faults[0].diagnosed: input should be a valid boolean, got 'yes'"]


# --- which diagnosed faults ours acts on (measured: tools/fault_table.py, ours' docstring) ----


def _diagnosed(name: str, robot: int, mode: str = "stuck_zero", **extra: object) -> object:
    fault = {"robot": robot, "wheel": 0, "at": 0.0, "mode": mode, "diagnosed": True, **extra}
    return load_scenario(name).with_overrides({"brakes.faults": [fault]})


def test_the_gated_rule_acts_only_where_sharing_was_measured_not_to_hurt(monkeypatch: pytest.MonkeyPatch) -> None:
    from passivebot.control.ours import CapacityController

    monkeypatch.setattr(CapacityController, "fault_rule", "gated")
    two = build_plan(_diagnosed("paper", 0))  # type: ignore[arg-type]
    assert make_controller("capacity", two, 1).acted_faults() == two.faults  # type: ignore[attr-defined]
    # A brake stuck at a level still brakes; three robots already correct the pose themselves.
    stuck = build_plan(_diagnosed("paper", 0, "stuck_value", value=2.0))  # type: ignore[arg-type]
    assert make_controller("capacity", stuck, 1).acted_faults() == ()  # type: ignore[attr-defined]
    three = build_plan(_diagnosed("three-robots", 0))  # type: ignore[arg-type]
    assert three.faults and make_controller("capacity", three, 1).acted_faults() == ()  # type: ignore[attr-defined]


FAST = {"dt": 0.005, "control_period": 0.005, "record_rate": 50.0}


def test_a_diagnosed_fault_gated_does_not_act_on_runs_exactly_as_undiagnosed(monkeypatch: pytest.MonkeyPatch) -> None:
    from passivebot.control.ours import CapacityController
    from passivebot.sim import simulate

    monkeypatch.setattr(CapacityController, "fault_rule", "gated")

    # Three robots in a row, front robot's wheel 0 released: sharing measured 6.66° -> 16.2°
    # (not finished); gated, the diagnosed run is the undiagnosed one, compiled step included.
    runs = []
    for diagnosed in (False, True):
        fault = {"robot": 0, "wheel": 0, "at": 0.0, "mode": "stuck_zero", "diagnosed": diagnosed}
        s = load_scenario("three-robots").with_overrides({**FAST, "duration": 8.0, "brakes.faults": [fault]})
        runs.append(simulate(s, "capacity").metrics)
    assert runs[0] == runs[1]


def test_diagnosed_sharing_gains_where_the_gated_rule_acts(monkeypatch: pytest.MonkeyPatch) -> None:
    from passivebot.control.ours import CapacityController
    from passivebot.sim import simulate

    monkeypatch.setattr(CapacityController, "fault_rule", "gated")

    # One behind the other, the front robot's wheel 2 released: measured 21.5° undiagnosed,
    # 6.8° diagnosed over the whole path (tools/fault_table.py settings).
    out = {}
    for diagnosed in (False, True):
        fault = {"robot": 0, "wheel": 2, "at": 0.0, "mode": "stuck_zero", "diagnosed": diagnosed}
        s = load_scenario("paper-inline").with_overrides({**FAST, "brakes.faults": [fault]})
        out[diagnosed] = simulate(s, "capacity").metrics
    assert out[True]["completed"] and out[False]["completed"]
    assert out[True]["rms_orientation_error_deg"] < 0.5 * out[False]["rms_orientation_error_deg"]


@pytest.mark.parametrize(
    "rule", ["share", "gated", "none", "realise", "steer", "steer-share", "steer-residual", "gated-integral"]
)
def test_no_fault_rule_changes_a_healthy_step(rule: str, monkeypatch: pytest.MonkeyPatch) -> None:
    from passivebot.control.ours import CapacityController

    s = load_scenario("paper")
    plan = build_plan(s)
    plant = Plant(build_plant_params(s), rng=np.random.default_rng(0))
    state = plant.reset(v0=[0.3, 0.02, 0.05, 0, 0])
    reference = [make_controller("capacity", plan, j) for j in range(2)]
    monkeypatch.setattr(CapacityController, "fault_rule", rule)
    trial = [make_controller("capacity", plan, j) for j in range(2)]
    for _ in range(20):
        obs = plant.observe(state)
        a = [c.step(o) for c, o in zip(reference, obs, strict=True)]
        b = [c.step(o) for c, o in zip(trial, obs, strict=True)]
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x.commands, y.commands)
            np.testing.assert_array_equal(x.virtual_force, y.virtual_force)
        state = plant.step(state, np.stack([x.commands for x in a]))


def test_a_released_wheel_leaves_a_segment_across_the_body_that_brakes_the_motion() -> None:
    # The kinematics behind the yaw-steering rule (measured, not shipped): a PRP whose wheel 0
    # (at 90°, rolling along the body x axis) gives nothing brakes with zero moment only along
    # its body y axis, against the motion's y component, and only while the motion is within
    # 60° of that axis (wheels 1 and 2 then turn opposite ways).
    from passivebot.control.ours import _FaultyRobot
    from passivebot.kinematics import OmniRobot

    prp = OmniRobot()
    fr = _FaultyRobot(prp, {0: 0.0})
    along_y = fr.polygon(prp.wheel_speeds([0.0, 0.3, 0.0]))
    assert along_y is not None
    np.testing.assert_allclose(np.sort(along_y[:, 1]), [-math.sqrt(3) * 5.6 / 0.05, 0.0], atol=1e-9)
    np.testing.assert_allclose(along_y[:, 0], 0.0, atol=1e-9)
    along_x = fr.polygon(prp.wheel_speeds([0.3, 0.0, 0.0]))
    np.testing.assert_allclose(along_x, [[0.0, 0.0]], atol=1e-9)  # type: ignore[arg-type]


# --- the heading integral (fault_rule "integral", measured and selectable) ----------------------


@pytest.fixture
def integral_rule(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every capacity controller of the test runs the ``"integral"`` fault rule."""
    from passivebot.control.ours import CapacityController

    monkeypatch.setattr(CapacityController, "fault_rule", "integral")


def _integral_controller(index: int = 1) -> tuple[object, object, object]:
    """Controller ``index`` of ``paper`` with robot 0's wheel 0 diagnosed stuck at 0, and the
    estimate and reference of one real step (moving at 0.3 m/s along x)."""
    s = _diagnosed("paper", 0)
    plan = build_plan(s)  # type: ignore[arg-type]
    plant = Plant(build_plant_params(s), rng=np.random.default_rng(0))  # type: ignore[arg-type]
    c = make_controller("capacity", plan, index)
    c.step(plant.observe(plant.reset(v0=[0.3, 0.0, 0.0, 0.0, 0.0]))[index])
    return c, c.last_estimate, c.last_reference


@pytest.mark.usefixtures("integral_rule")
def test_the_heading_integral_ramps_on_a_constant_error_then_holds_at_its_clamp() -> None:
    import dataclasses

    c, est, ref = _integral_controller()
    plan = c.plan  # type: ignore[attr-defined]
    # K_I = K_theta / T_i: K_theta = kp sum |s_i|^2 (the PD's rotational stiffness), T_i = 4 kd / kp.
    kp, kd = float(plan.kp[0, 0]), float(plan.kd[0, 0])
    k_i, _ = c.heading_integral_gains()  # type: ignore[attr-defined]
    assert k_i == pytest.approx(kp * float(np.sum(plan.attachments**2)) / (4.0 * kd / kp), rel=1e-12)
    e = 0.5  # rad, desired minus estimated heading: a constant deficit of positive moment
    est = dataclasses.replace(est, heading=ref.heading - e, velocity=np.array([0.3, 0.0]))  # type: ignore[arg-type]
    v = np.array([[0.3, 0.0], [0.3, 0.0]])
    f = np.array([[-20.0, 0.0], [-10.0, 0.0]])  # the failed robot 0's force bounds the integral
    p = moment_arm(plan.r_re)
    bound = 20.0 * float(np.linalg.norm(p[0]))
    dt = 0.005
    c._integral_t = None  # type: ignore[attr-defined]
    steps = 0
    for k in range(400):
        comp = c._integral_compensation(est, ref, v, f, [0], k * dt)  # type: ignore[attr-defined]
        m = c._heading_integral  # type: ignore[attr-defined]
        ramp = k_i * e * k * dt  # the closed form of the integral of a constant error
        if ramp < bound:
            assert m == pytest.approx(ramp, rel=1e-9, abs=1e-12)
            steps += 1
        else:
            assert m == pytest.approx(bound, rel=1e-12)
        # The healthy robot takes the whole moment along its arm; the failed one nothing.
        np.testing.assert_array_equal(comp[0], 0.0)
        assert float(comp[1] @ p[1]) == pytest.approx(m, rel=1e-12, abs=1e-12)
    assert 10 < steps < 400  # the ramp was seen, and so was the clamp


@pytest.mark.usefixtures("integral_rule")
def test_the_heading_integral_stops_where_the_brakes_cannot_follow_and_leaks() -> None:
    import dataclasses

    c, est, ref = _integral_controller()
    plan = c.plan  # type: ignore[attr-defined]
    tau = 4.0 * float(plan.kd[0, 0]) / float(plan.kp[0, 0])  # the leak time is the integral time
    est = dataclasses.replace(est, heading=ref.heading - 0.02, velocity=np.array([0.3, 0.0]))  # type: ignore[arg-type]
    v = np.array([[0.3, 0.0], [0.3, 0.0]])
    f = np.array([[-20.0, 0.0], [-10.0, 0.0]])
    dt = 0.005
    c._integral_t, c._heading_integral = 0.0, 1.0  # type: ignore[attr-defined]
    # The robot's brakes fell short of its moment in the direction the error asks for more.
    c._moment_gap = 0.5  # type: ignore[attr-defined]
    c._integral_compensation(est, ref, v, f, [0], dt)  # type: ignore[attr-defined]
    assert c._heading_integral == pytest.approx(math.exp(-dt / tau), rel=1e-12)  # type: ignore[attr-defined]
    # Short the other way: integrating on reduces the shortfall.
    c._moment_gap = -0.5  # type: ignore[attr-defined]
    before = c._heading_integral  # type: ignore[attr-defined]
    c._integral_compensation(est, ref, v, f, [0], 2 * dt)  # type: ignore[attr-defined]
    assert c._heading_integral > before  # type: ignore[attr-defined]
    # At rest a brake makes no moment from motion: the integral leaks.
    c._moment_gap = 0.0  # type: ignore[attr-defined]
    still = dataclasses.replace(est, velocity=np.array([0.01, 0.0]))
    before = c._heading_integral  # type: ignore[attr-defined]
    c._integral_compensation(still, ref, v, f, [0], 3 * dt)  # type: ignore[attr-defined]
    assert c._heading_integral == pytest.approx(before * math.exp(-dt / tau), rel=1e-12)  # type: ignore[attr-defined]
    c.reset()  # type: ignore[attr-defined]
    assert c._heading_integral == 0.0 and c._integral_t is None  # type: ignore[attr-defined]


def _run(name: str, robot: int, wheel: int, diagnosed: bool, **overrides: object) -> dict[str, object]:
    from passivebot.sim import simulate

    fault = {"robot": robot, "wheel": wheel, "at": 0.0, "mode": "stuck_zero", "diagnosed": diagnosed}
    s = load_scenario(name).with_overrides({**FAST, **overrides, "brakes.faults": [fault]})
    return simulate(s, "capacity").metrics


@pytest.mark.parametrize(
    ("name", "robot", "wheel", "bound"),
    [
        # Measured (tools/fault_table.py --matrix): one behind the other, the front robot's
        # wheel 2 released, 21.5° undiagnosed, 6.79° gated, 4.05° with the integral (from
        # t = 5 s: 3.68° -> 1.80°); three in a row, the rear robot's wheel 1 released, 17.4°
        # undiagnosed and gated, 1.29° (from t = 0 only: from t = 5 s it loses, 3.49° -> 4.70°).
        ("paper-inline", 0, 2, 0.3),
        ("three-robots", 2, 1, 0.2),
    ],
)
@pytest.mark.usefixtures("integral_rule")
def test_the_heading_integral_cuts_the_heading_error_of_a_diagnosed_fault(
    name: str, robot: int, wheel: int, bound: float
) -> None:
    undiagnosed = _run(name, robot, wheel, False)
    diagnosed = _run(name, robot, wheel, True)
    assert undiagnosed["completed"] and diagnosed["completed"]
    assert diagnosed["rms_orientation_error_deg"] < bound * undiagnosed["rms_orientation_error_deg"]  # type: ignore[operator]


def test_an_undiagnosed_fault_runs_the_same_under_every_fault_rule(monkeypatch: pytest.MonkeyPatch) -> None:
    from passivebot.control.ours import CapacityController

    # The plan knows no fault: the heading integral never runs (the compiled loop included).
    out = []
    for rule in ("gated", "integral"):
        monkeypatch.setattr(CapacityController, "fault_rule", rule)
        out.append(_run("three-robots", 2, 1, False, duration=6.0))
    assert out[0] == out[1]


# Switching numba off in a process that has compiled the kernels leaves the interpreted
# allocation calling a compiled helper with a list (numba warns of reflected lists); without
# numba (PASSIVEBOT_NO_NUMBA=1) that helper is plain Python.
@pytest.mark.filterwarnings(r"ignore:\s*Encountered the use of a type that is scheduled for deprecation")
@pytest.mark.parametrize("rule", ["gated", "integral"])
def test_a_diagnosed_fault_run_does_not_depend_on_numba(rule: str, monkeypatch: pytest.MonkeyPatch) -> None:
    import passivebot._fast as fast
    from passivebot.control.ours import CapacityController

    monkeypatch.setattr(CapacityController, "fault_rule", rule)

    # From the fault's time on the reference Python step runs (FastStep leaves to it every
    # fault the rule acts on), so the compiled and the interpreted runs are the same.
    compiled = _run("paper-inline", 0, 2, True, duration=4.0)
    monkeypatch.setattr(fast, "ENABLED", False)
    assert _run("paper-inline", 0, 2, True, duration=4.0) == compiled
