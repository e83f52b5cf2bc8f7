"""Per-robot controllers: registry, isolation, safe output, and each algorithm's output."""

from __future__ import annotations

import math

import numpy as np
import pytest

from passivebot.brakes import allocate_brakes, feasible_force_polygon
from passivebot.control import (
    CONTROLLERS,
    CapacityController,
    ControlOutput,
    Plan,
    RobotController,
    cannot_generate,
    make_controller,
    missing_moment,
    moment_arm,
    moment_preserving_projection,
    paper_compensation,
    signed_compensation,
    unachievable_force,
    virtual_force,
)
from passivebot.control.estimation import ObjectEstimator
from passivebot.kinematics import OmniRobot, body_from_world, cross2, rot2, world_from_body
from passivebot.observation import RobotObservation
from passivebot.path import paper_path
from passivebot.plant import Plant, PlantModel, PlantParams, PlantState, RobotParams

ATT = np.array([[0.0, 0.25], [0.0, -0.25]])
H = 0.005


def _plan() -> Plan:
    return Plan(robots=(OmniRobot(), OmniRobot()), attachments=ATT, path=paper_path(), kp=200.0, kd=80.0,
                control_period=H)


def _state(seed: int):
    rng = np.random.default_rng(seed)
    q = np.array([0.8, 0.05 * rng.normal(), 0.1 * rng.normal(), rng.uniform(-3, 3), rng.uniform(-3, 3)])
    v = np.array([0.3, 0.05 * rng.normal(), 0.2 * rng.normal(), rng.normal(), rng.normal()])
    return q, v


def _observations(q, v, t=1.0):
    """Two ideal consecutive readings per robot from the plant model (the truth)."""
    model = PlantModel(PlantParams(robots=(RobotParams(), RobotParams()), attachments=tuple(map(tuple, ATT))))
    poses = model.robot_poses(q)
    wheels = (model.wheel_speed_map(q) @ v).reshape(2, 3)
    joint, rate = q[3:] - q[2], v[3:] - v[2]
    return model, [
        (
            RobotObservation(i, t - H, np.zeros(3), wheels[i], float(joint[i] - H * rate[i]), poses[i]),
            RobotObservation(i, t, np.zeros(3), wheels[i], float(joint[i]), poses[i]),
        )
        for i in range(2)
    ]


def _run(ctrl: RobotController, pair) -> ControlOutput:
    ctrl.reset()
    ctrl.step(pair[0])
    return ctrl.step(pair[1])


def test_registry_and_unknown_names() -> None:
    assert set(CONTROLLERS) == {"free", "nondistributed", "distributed", "capacity"}
    plan = _plan()
    for name, cls in CONTROLLERS.items():
        c = make_controller(name, plan, 1)
        assert type(c) is cls and c.index == 1 and c.name == name
    with pytest.raises(ValueError, match=r"^name: unknown controller 'pid'; valid names: capacity, distributed, "
                                         r"free, nondistributed$"):
        make_controller("pid", plan, 0)
    with pytest.raises(ValueError, match=r"^index: must be an int in \[0, 2\), got 2$"):
        make_controller("free", plan, 2)
    with pytest.raises(TypeError, match=r"^plan: must be a Plan, got dict$"):
        make_controller("free", {}, 0)  # type: ignore[arg-type]


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_a_controller_reads_only_its_own_observation(name: str) -> None:
    plan = _plan()
    plant = Plant(PlantParams(robots=(RobotParams(), RobotParams()), attachments=tuple(map(tuple, ATT))))
    state = plant.reset(v0=[0.3, 0.0, 0.1, 0.0, 0.0])
    obs = plant.observe(state)
    ctrl = make_controller(name, plan, 0)
    for bad in (state, obs, obs[0].__dict__, plant):
        with pytest.raises(TypeError, match=r"^obs: must be a RobotObservation, got "):
            ctrl.step(bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"^obs.index: this controller runs on robot 0, got 1$"):
        ctrl.step(obs[1])
    ctrl.step(obs[0])
    # After a step, nothing reachable from the controller is a plant, a plant state, or any
    # observation (its estimator keeps two floats of its own past readings).
    seen: set[int] = set()

    def walk(x, depth=0):
        if id(x) in seen or depth > 6:
            return
        seen.add(id(x))
        assert not isinstance(x, Plant | PlantModel | PlantState | RobotObservation), f"holds a {type(x).__name__}"
        if isinstance(x, dict):
            for v in x.values():
                walk(v, depth + 1)
        elif isinstance(x, list | tuple):
            for v in x:
                walk(v, depth + 1)
        elif hasattr(x, "__dict__") and not isinstance(x, type):
            for v in vars(x).values():
                walk(v, depth + 1)

    walk(ctrl)
    est = ctrl._estimator
    assert isinstance(est, ObjectEstimator)
    # The free controller estimates nothing; the others remember their own last joint reading.
    assert est._last == (None if name == "free" else (obs[0].t, obs[0].joint_angle))


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_invalid_or_non_finite_observations_release_the_brakes(name: str) -> None:
    plan = _plan()
    _, pairs = _observations(*_state(0))
    ctrl = make_controller(name, plan, 0)
    good = pairs[0][1]
    bad_obs = [
        RobotObservation(0, good.t, good.wheel_angles, good.wheel_speeds, good.joint_angle, good.odometry, False),
        RobotObservation(0, good.t, good.wheel_angles, np.array([np.nan, 0, 0]), good.joint_angle, good.odometry),
        RobotObservation(0, good.t, good.wheel_angles, good.wheel_speeds, math.inf, good.odometry),
        RobotObservation(0, good.t, good.wheel_angles, good.wheel_speeds[:2], good.joint_angle, good.odometry),
        RobotObservation(0, math.nan, good.wheel_angles, good.wheel_speeds, good.joint_angle, good.odometry),
    ]
    for b in bad_obs:
        out = ctrl.step(b)
        np.testing.assert_array_equal(out.commands, np.zeros(3))
        np.testing.assert_array_equal(out.virtual_force, np.zeros(2))
        assert out.feasible is (name == "free")


def test_nondistributed_is_eq15_allocated_in_the_robot_frame() -> None:
    plan = _plan()
    q, v = _state(3)
    model, pairs = _observations(q, v)
    ref = plan.reference(q[:2], v[:2])
    vel = model.robot_velocities(q, v)[:, :2]
    pos = model.robot_poses(q)[:, :2]
    for k in range(2):
        out = _run(make_controller("nondistributed", plan, k), pairs[k])
        fv = virtual_force(plan.kp, plan.kd, ref.robot_positions[k], pos[k], ref.robot_velocities[k], vel[k])
        np.testing.assert_allclose(out.virtual_force, fv, atol=1e-9)
        alloc = allocate_brakes(OmniRobot(), pairs[k][1].wheel_speeds, body_from_world(q[3 + k], fv))
        np.testing.assert_allclose(out.commands, alloc.commands, atol=1e-9)
        np.testing.assert_allclose(out.brake_force, world_from_body(q[3 + k], alloc.force), atol=1e-9)
        np.testing.assert_allclose(out.assist + out.brake_force, out.virtual_force, atol=1e-12)
        assert np.all((out.commands >= 0) & (out.commands <= OmniRobot().max_brake_torque))


@pytest.mark.parametrize("seed", range(10))
def test_distributed_is_eq30_and_both_robots_agree_on_the_compensation(seed: int) -> None:
    plan = _plan()
    q, v = _state(seed)
    model, pairs = _observations(q, v)
    ref = plan.reference(q[:2], v[:2])
    vel = model.robot_velocities(q, v)[:, :2]
    fv = virtual_force(plan.kp, plan.kd, ref.robot_positions, model.robot_poses(q)[:, :2], ref.robot_velocities, vel)
    R = rot2(q[2])
    comp = paper_compensation(plan.r_re, vel @ R, fv @ R, v_eps=plan.v_eps) @ R.T  # eqs. 17 and 29
    for k in range(2):
        out = _run(make_controller("distributed", plan, k), pairs[k])
        np.testing.assert_allclose(out.virtual_force, fv[k] + comp[k], atol=1e-9)


def test_distributed_compensates_in_the_fig8_situation() -> None:
    # Robot 1 (right) is asked to speed up along its motion: it cannot; robot 0 brakes for it.
    plan = _plan()
    q = np.array([0.8, 0.0, -0.05, 0.0, 0.0])  # turned right of the tangent: CCW moment wanted
    v = np.array([0.3, 0.0, 0.0, 0.0, 0.0])
    _, pairs = _observations(q, v)
    nd = [_run(make_controller("nondistributed", plan, k), pairs[k]) for k in range(2)]
    d = [_run(make_controller("distributed", plan, k), pairs[k]) for k in range(2)]
    assert nd[1].virtual_force[0] > 0 and not nd[1].feasible  # the right robot would have to push
    assert d[0].virtual_force[0] < nd[0].virtual_force[0] - 1.0  # the left one brakes harder
    np.testing.assert_allclose(d[1].virtual_force, nd[1].virtual_force)


def test_moment_preserving_projection_is_optimal() -> None:
    rng = np.random.default_rng(5)
    robot = OmniRobot()
    on_line = 0
    for _ in range(100):
        w = robot.wheel_speeds(rng.normal(size=3))
        poly = feasible_force_polygon(robot, w)
        target = rng.normal(scale=150.0, size=2)
        arm = rng.normal(size=2)
        got = moment_preserving_projection(poly, target, arm)
        assert len(poly) == 1 or _in_polygon(poly, got)
        # 1) No polygon point comes closer to the target's moment (vertices bound the range).
        reach = poly @ arm
        want = float(np.clip(target @ arm, reach.min(), reach.max()))
        assert float(got @ arm) == pytest.approx(want, abs=1e-9 * (1 + abs(want)))
        # 2) On that moment line, no polygon point is nearer to the target (dense line search).
        if len(poly) >= 3:
            u = arm / np.linalg.norm(arm)
            wdir = np.array([-u[1], u[0]])
            lam = np.linspace(-400.0, 400.0, 20001)  # 0.04 N apart
            pts = want / np.linalg.norm(arm) * u + lam[:, None] * wdir
            inside = _inside_many(poly, pts)
            if inside.any():
                best = float(np.min(np.linalg.norm(pts[inside] - target, axis=1)))
                assert np.linalg.norm(got - target) <= best + 0.021
                on_line += 1
    assert on_line > 25


def _inside_many(poly, pts, tol=1e-9):
    e = np.roll(poly, -1, axis=0) - poly
    c = e[None, :, 0] * (pts[:, None, 1] - poly[None, :, 1]) - e[None, :, 1] * (pts[:, None, 0] - poly[None, :, 0])
    return np.all(c >= -tol * (1 + np.abs(pts).max(axis=1, keepdims=True)), axis=1)


def _in_polygon(poly, p, tol=1e-7) -> bool:
    if len(poly) == 2:
        a, b = poly
        t = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
        return bool(np.linalg.norm(a + t * (b - a) - p) <= tol * (1 + np.linalg.norm(p)))
    e = np.roll(poly, -1, axis=0) - poly
    return bool(np.all(e[:, 0] * (p[1] - poly[:, 1]) - e[:, 1] * (p[0] - poly[:, 0]) >= -tol * (1 + np.abs(p).max())))


@pytest.mark.parametrize("seed", range(60))
def test_signed_compensation_restores_the_missing_moment_with_the_papers_magnitudes(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 5))
    r = rng.normal(size=(n, 2))
    v = rng.normal(size=(n, 2))
    f = rng.normal(scale=10.0, size=(n, 2))
    if seed % 5 == 0:
        r[0] = 0.0  # a robot on the representative point takes no share
    ours = signed_compensation(r, v, f)
    paper = paper_compensation(r, v, f)
    unable = cannot_generate(v, f)
    n_un = missing_moment(r, unachievable_force(f, unable))
    has_arm = ~unable & (np.linalg.norm(r, axis=1) > 0)
    got = float(np.sum(-cross2(r, ours)))
    if has_arm.any():
        assert got == pytest.approx(n_un, rel=1e-12, abs=1e-12)  # exactly the missing moment
    else:
        assert got == 0.0
    # Same component magnitudes as eqs. 26–27 (only the signs differ), zero for unable robots.
    np.testing.assert_allclose(np.abs(ours), np.abs(paper), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(ours[unable], 0.0)


def test_signed_compensation_fixes_the_papers_sign_one_behind_the_other() -> None:
    # Inline: the front robot (s = (0.4, 0)) cannot push left along its leftward drift; the
    # rear one's own force points left too, so eq. 27 pushes it left: the wrong moment.
    r = np.array([[-0.4, 0.0], [0.4, 0.0]])
    v = np.array([[0.3, 0.05], [0.3, -0.05]])
    f = np.array([[0.0, 6.0], [-1.0, 2.0]])
    assert cannot_generate(v, f).tolist() == [True, False]
    n_un = missing_moment(r, unachievable_force(f, cannot_generate(v, f)))
    assert n_un == pytest.approx(2.4)
    paper = paper_compensation(r, v, f)
    assert float(np.sum(-cross2(r, paper))) == pytest.approx(-2.4)  # the wrong sign
    ours = signed_compensation(r, v, f)
    np.testing.assert_allclose(ours, [[0.0, 0.0], [0.0, -6.0]], atol=1e-12)
    assert float(np.sum(-cross2(r, ours))) == pytest.approx(2.4)


@pytest.mark.parametrize("seed", range(6))
def test_capacity_controller_is_eq30_signed_and_realised_on_its_own_polygon(seed: int) -> None:
    plan = _plan()
    q, v = _state(seed)
    model, pairs = _observations(q, v)
    ref = plan.reference(q[:2], v[:2])
    vel = model.robot_velocities(q, v)[:, :2]
    fv = virtual_force(plan.kp, plan.kd, ref.robot_positions, model.robot_poses(q)[:, :2], ref.robot_velocities, vel)
    R = rot2(q[2])
    comp = signed_compensation(plan.r_re, vel @ R, fv @ R, v_eps=plan.v_eps) @ R.T
    for k in range(2):
        out = _run(CapacityController(plan, k), pairs[k])
        np.testing.assert_allclose(out.virtual_force, fv[k] + comp[k], atol=1e-9)
        # The brake force is the polygon point nearest to the virtual force in the metric that
        # weighs the moment-arm direction 1 + moment_priority times (brute force over the polygon).
        poly = world_from_body(q[3 + k], feasible_force_polygon(OmniRobot(), pairs[k][1].wheel_speeds))
        assert len(poly) == 1 or _in_polygon(poly, out.brake_force, tol=1e-6)
        arm = world_from_body(q[2], moment_arm(plan.r_re[k]))
        u = arm / np.linalg.norm(arm)
        A = np.eye(2) + CapacityController.moment_priority * np.outer(u, u)
        pts = np.vstack([np.random.default_rng(0).dirichlet(np.ones(len(poly)), size=5000) @ poly, poly])
        d = np.einsum("ij,jk,ik->i", pts - out.virtual_force, A, pts - out.virtual_force)
        e = out.brake_force - out.virtual_force
        assert e @ A @ e <= d.min() + 1e-6


def test_capacity_controller_polygon_cache_is_exact() -> None:
    # The polygon depends on the wheel speeds only through their sign pattern.
    ctrl = CapacityController(_plan(), 0)
    rng = np.random.default_rng(8)
    robot = OmniRobot()
    for _ in range(200):
        w = robot.wheel_speeds(rng.normal(size=3)) * rng.choice([1.0, 1e-3, 10.0])
        w[rng.random(3) < 0.1] = 0.0
        np.testing.assert_array_equal(ctrl._polygon(w), feasible_force_polygon(robot, w))
    assert 1 < len(ctrl._polygons) <= 27


def test_moment_weighted_projection_spans_eq10_to_the_exact_moment() -> None:
    from passivebot.control.ours import moment_weighted_projection

    rng = np.random.default_rng(12)
    robot = OmniRobot()
    for _ in range(60):
        w = robot.wheel_speeds(rng.normal(size=3))
        poly = feasible_force_polygon(robot, w)
        target = rng.normal(scale=150.0, size=2)
        arm = rng.normal(size=2)
        # priority 0 is eq. 10's nearest point: the lead's allocation, an independent code path.
        np.testing.assert_allclose(
            moment_weighted_projection(poly, target, arm, 0.0), allocate_brakes(robot, w, target).force, atol=1e-8
        )
        # A finite priority minimises the weighted distance (brute force over the polygon).
        rho = 3.0
        got = moment_weighted_projection(poly, target, arm, rho)
        u = arm / np.linalg.norm(arm)
        A = np.eye(2) + rho * np.outer(u, u)
        pts = np.vstack([rng.dirichlet(np.ones(len(poly)), size=5000) @ poly, poly])
        d = np.einsum("ij,jk,ik->i", pts - target, A, pts - target)
        assert (got - target) @ A @ (got - target) <= d.min() + 1e-6
        assert len(poly) == 1 or _in_polygon(poly, got)
        # The limit priority -> inf is the moment-preserving point.
        far = moment_weighted_projection(poly, target, arm, 1e12)
        exact = moment_weighted_projection(poly, target, arm, math.inf)
        np.testing.assert_allclose(exact, moment_preserving_projection(poly, target, arm))
        assert abs((far - exact) @ arm) <= 1e-3 * (1 + abs(exact @ arm))


def test_the_control_layer_never_imports_the_plant() -> None:
    import ast
    import subprocess
    import sys

    code = "import sys, passivebot.control; print(sorted(m for m in sys.modules if m.startswith('passivebot.')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    loaded = ast.literal_eval(out)
    assert "passivebot.control" in loaded
    assert not [m for m in loaded if m.startswith(("passivebot.plant", "passivebot.sim", "passivebot.plotting"))]
