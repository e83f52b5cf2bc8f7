"""Closed loop on the plant: the per-robot controllers drive the simulated robots.

A minimal harness (the scenario module does this for real): Plant at 1 kHz, one controller per
robot stepped every plant step with that robot's observation only, a human who pushes at the
rear handle along the object's axis (so the human gives no moment about the representative
point: the robots' brakes alone steer the object) at up to 60 N to keep 0.3 m/s.

Run this file as a script to print the comparison of the controllers on the paper path:
``python tests/test_control_closed_loop.py``.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass

import numpy as np
import pytest

from passivebot.control import Plan, make_controller, paper_compensation
from passivebot.path import Arc, CompositePath, Line, Path, paper_path
from passivebot.plant import ObjectParams, Plant, PlantParams, RobotParams, SensorParams

SIDE = ((0.0, 0.25), (0.0, -0.25))  # the paper's Fig. 8: side by side across the motion
INLINE = ((0.4, 0.0), (-0.4, 0.0))  # one behind the other
HANDLE = (-0.6, 0.0)
START = (0.0, 0.05, math.radians(5.0))  # 5 cm left of the path start, turned 5°


@dataclass(frozen=True)
class Run:
    t: np.ndarray  # (T,)
    q: np.ndarray  # (T, n+3)
    s: np.ndarray  # (T,) arc length of the nearest path point
    heading_error: np.ndarray  # (T,) rad
    lateral_error: np.ndarray  # (T,) m
    power: np.ndarray  # (T, n, k) torque x wheel speed of the brakes, W
    energy_error: float  # human work - (kinetic energy change + dissipation), J
    human_work: float
    brake_dissipation: float
    finished: bool
    feasible_fraction: float


def short_path() -> CompositePath:
    """0.4 m straight, a 90° left arc of radius 0.8 m, 0.4 m straight (fast tests)."""
    return CompositePath([
        Line((0.0, 0.0), (0.4, 0.0)),
        Arc((0.4, 0.8), 0.8, -0.5 * math.pi, 0.5 * math.pi),
        Line((1.2, 0.8), (1.2, 1.2)),
    ])


def simulate(
    name: str,
    attachments=SIDE,
    *,
    path: Path | None = None,
    duration: float = 2.0,
    speed: float = 0.3,
    offset=START,
    sensors: SensorParams | None = None,
    seed: int = 0,
    stop_at_end: bool = True,
    control_every: int = 1,
    record_every: int = 1,
    probe=None,
) -> Run:
    att = np.asarray(attachments, dtype=float)
    n = len(att)
    robots = tuple(
        RobotParams(mass=10.0, inertia=0.3, wheel_inertia=1e-4, rolling_resistance=0.02, joint_friction=0.05)
        for _ in range(n)
    )
    params = PlantParams(
        object=ObjectParams(mass=20.0, size=(1.2, 0.6)),
        robots=robots,
        attachments=tuple(map(tuple, att)),
        handles=(HANDLE,),
        dt=1e-3,
        sensors=sensors or SensorParams(),
    )
    plant = Plant(params, rng=np.random.default_rng(seed))
    path = path or paper_path()
    plan = Plan(robots=tuple(r.robot for r in robots), attachments=att, path=path, kp=200.0, kd=80.0,
                control_period=control_every * params.dt, v_eps=1e-3)
    ctrls = [make_controller(name, plan, i) for i in range(n)]
    q0 = np.zeros(3 + n)
    q0[:3] = offset
    q0[3:] = offset[2]
    state = first = plant.reset(q0)
    ts, qs, ss, he, le, pw = [], [], [], [], [], []
    s_hint = None
    feasible = 0
    steps = round(duration / params.dt)
    finished = False
    commands = np.zeros((n, params.n_wheels))
    for i in range(steps):
        if i % control_every == 0:  # zero-order hold between control steps
            outs = [c.step(o) for c, o in zip(ctrls, plant.observe(state), strict=True)]
            feasible += sum(o.feasible for o in outs)
            commands = np.array([o.commands for o in outs])
            if probe is not None:
                probe(ctrls)
        th = state.q[2]
        axis = np.array([math.cos(th), math.sin(th)])
        push = min(max(60.0 * (speed - float(state.v[:2] @ axis)), 0.0), 60.0) * axis
        state = plant.step(state, commands, push[None])
        pw.append(np.asarray(state.torques) * np.asarray(state.wheel_speeds))
        if i % record_every and i != steps - 1:
            continue
        s = float(path.nearest(state.q[:2], s_hint))
        s_hint = s
        ts.append(state.t)
        qs.append(np.asarray(state.q))
        ss.append(s)
        he.append(math.remainder(state.q[2] - float(path.heading(s)), 2 * math.pi))
        le.append(float(np.linalg.norm(state.q[:2] - path.point(s))))
        if stop_at_end and s >= path.length - 1e-3:
            finished = True
            break
    return Run(
        t=np.array(ts), q=np.array(qs), s=np.array(ss), heading_error=np.array(he), lateral_error=np.array(le),
        power=np.array(pw), energy_error=-plant.energy_balance(state, first), human_work=state.human_work,
        brake_dissipation=state.brake_dissipation, finished=finished,
        feasible_fraction=feasible / (n * math.ceil(len(pw) / control_every)),
    )


def metrics(run: Run, skip: float = 2.0) -> dict[str, float]:
    """Orientation and position errors (after ``skip`` s of initial transient) and energies."""
    m = run.t > skip
    return {
        "rms_heading_deg": float(np.degrees(np.sqrt(np.mean(run.heading_error[m] ** 2)))),
        "max_heading_deg": float(np.degrees(np.max(np.abs(run.heading_error[m])))),
        "rms_lateral_m": float(np.sqrt(np.mean(run.lateral_error[m] ** 2))),
        "human_work_J": run.human_work,
        "brake_J": run.brake_dissipation,
        "time_s": float(run.t[-1]),
        "finished": float(run.finished),
    }


# --------------------------------------------------------------------------- fast tests

_RUNS: dict[str, Run] = {}


def _short(name: str) -> Run:
    if name not in _RUNS:
        _RUNS[name] = simulate(name, path=short_path(), duration=1.5, control_every=5)
    return _RUNS[name]


@pytest.mark.parametrize("name", ["free", "nondistributed", "distributed", "capacity"])
def test_brakes_never_push_and_energy_balances(name: str) -> None:
    run = _short(name)
    assert len(run.t) == 1500
    # Passivity: no brake ever gives power (tau * phi_dot <= 0, up to rounding).
    assert float(np.max(run.power)) <= 1e-9
    # The human's work goes into kinetic energy and dissipation; what is left is the stepper's
    # own numerical dissipation (O(h), never a gain: the plant's tests bound it by 20 J/s x h).
    assert 0.0 <= run.energy_error <= 20.0 * 1e-3 * run.t[-1]
    assert run.energy_error <= 2e-3 * run.human_work
    if name == "free":
        assert run.brake_dissipation == 0.0
    else:
        assert run.brake_dissipation > 0.0


def test_braking_controllers_correct_the_initial_heading_error_and_free_does_not() -> None:
    # Start 5° off and 5 cm left of the path; 1.5 s later the braking controllers have more than
    # halved the error, the free robots have not changed it.
    start = math.radians(5.0)
    for name in ("nondistributed", "distributed", "capacity"):
        run = _short(name)
        assert abs(run.heading_error[-1]) < 0.7 * start, name
        assert run.lateral_error[-1] < 0.7 * 0.05, name
    assert abs(_short("free").heading_error[-1]) > 0.9 * start


def test_identical_seeds_give_identical_runs_with_noisy_sensors() -> None:
    noisy = SensorParams(wheel_speed_noise=0.05, joint_angle_noise=1e-3, odometry_increment_noise=1e-5)
    kw = {"path": short_path(), "duration": 0.5, "sensors": noisy, "control_every": 5}
    a = simulate("capacity", seed=3, **kw)
    b = simulate("capacity", seed=3, **kw)
    c = simulate("capacity", seed=4, **kw)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.power, b.power)
    assert a.human_work == b.human_work
    assert not np.array_equal(a.q, c.q)


def test_single_prp_pushed_straight_converges_to_the_line() -> None:
    # Section II, n = 1: the robot at the representative point, 8 cm left of a straight line.
    run = simulate(
        "nondistributed", attachments=((0.0, 0.0),), path=Line((0.0, 0.0), (5.0, 0.0)), duration=4.0,
        offset=(0.0, 0.08, 0.0), control_every=5,
    )
    y = run.q[:, 1]
    assert y[0] == pytest.approx(0.08, abs=1e-3)
    assert abs(y[run.t <= 2.0][-1]) < 0.3 * 0.08  # mostly corrected within 2 s
    assert np.max(-y) < 0.15 * 0.08  # overshoot below 15 %
    assert abs(y[-1]) < 0.005
    assert run.q[-1, 0] > 0.5  # while going forward


# --------------------------------------------------------------------------- slow tests


# Measured: on the inline arrangement the non-distributed law (eq. 15 alone) cannot turn the
# object through the arc (12.4° rms heading error, not at the end after 40 s), so it is left out.
# Measured with the exact brake QP (brake_qp.PRIMAL_TOL): inline, ours at 1 kHz control falls
# into its poor regime (README, "Our numbers": 2.49 deg rms, 9.26 deg max, against the paper's
# 2.07 / 5.78); it passed only while held wheels could exceed their brake by up to 2 % (daqp's
# absolute 1e-6 tolerance: 1.20 / 3.76). Strict: a retuned ours that passes again turns it red.
_POOR_REGIME = pytest.mark.xfail(
    strict=True, reason="exact brake QP: ours inline at 1 kHz control is in its poor regime (README)"
)
FINISHING = [(SIDE, "nondistributed"), (SIDE, "distributed"), (SIDE, "capacity"), (INLINE, "distributed"),
             pytest.param(INLINE, "capacity", marks=_POOR_REGIME)]


@pytest.mark.slow
@pytest.mark.parametrize(("attachments", "name"), FINISHING)
def test_braking_controllers_finish_the_paper_path(attachments, name: str) -> None:
    run = simulate(name, attachments, duration=40.0, record_every=10)
    assert run.finished
    m = metrics(run)
    assert m["max_heading_deg"] < 7.0 and m["rms_lateral_m"] < 0.03
    assert float(np.max(run.power)) <= 1e-9


@pytest.mark.slow
@pytest.mark.parametrize(
    ("attachments", "work_ratio"),
    [pytest.param(SIDE, 1.0, id="side"), pytest.param(INLINE, 1.05, id="inline", marks=_POOR_REGIME)],
)
def test_capacity_beats_distributed_on_orientation(attachments, work_ratio: float) -> None:
    # Side by side ours needs less human work than the paper; one behind the other, turning the
    # object takes lateral brake force, which costs braking: measured +2.6 % human work there.
    ours = metrics(simulate("capacity", attachments, duration=40.0, record_every=10))
    paper = metrics(simulate("distributed", attachments, duration=40.0, record_every=10))
    assert ours["rms_heading_deg"] < 0.9 * paper["rms_heading_deg"]
    assert ours["max_heading_deg"] < 1.05 * paper["max_heading_deg"]  # side by side: +0.9 %
    assert ours["human_work_J"] <= work_ratio * paper["human_work_J"]


def paper_sign_statistics(attachments, duration: float = 40.0) -> dict[str, float]:
    """How often eqs. 26–27 (signs from the receiver's own force) give the wrong moment.

    At every control step of a ``distributed`` run, from robot 0's own estimate: the missing
    moment ``N_un`` (eq. 21) and the moment ``N_c`` of the compensation of all robots. Returns
    the fractions of steps with ``N_un != 0`` where ``N_c`` has the right sign, the wrong sign,
    or is zero, and the median of ``N_c / N_un``.
    """
    from passivebot.control import cannot_generate, missing_moment, object_frame, unachievable_force
    from passivebot.kinematics import cross2

    pairs: list[tuple[float, float]] = []

    def probe(ctrls) -> None:
        c = ctrls[0]
        est, ref = c.last_estimate, c.last_reference
        if est is None or ref is None:
            return
        forces = object_frame(est.heading, c.all_virtual_forces(est, ref))
        vel = object_frame(est.heading, est.robot_velocities)
        r = c.plan.r_re
        unable = cannot_generate(vel, forces, v_eps=c.plan.v_eps)
        n_un = missing_moment(r, unachievable_force(forces, unable))
        comp = paper_compensation(r, vel, forces, v_eps=c.plan.v_eps)
        if n_un != 0.0:
            pairs.append((n_un, float(np.sum(-cross2(r, comp)))))

    simulate("distributed", attachments, duration=duration, probe=probe)
    a = np.array(pairs)
    right = np.sign(a[:, 1]) == np.sign(a[:, 0])
    zero = a[:, 1] == 0.0
    return {
        "steps": float(len(a)),
        "right": float(np.mean(right)),
        "wrong": float(np.mean(~right & ~zero)),
        "zero": float(np.mean(zero)),
        "median_ratio": float(np.median(a[:, 1] / a[:, 0])),
    }


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "signs":
        for arr in ("side", "inline"):
            print(arr, paper_sign_statistics(SIDE if arr == "side" else INLINE), flush=True)
        sys.exit(0)
    names = sys.argv[1].split(",") if len(sys.argv) > 1 else ["free", "nondistributed", "distributed", "capacity"]
    arrs = sys.argv[2].split(",") if len(sys.argv) > 2 else ["side", "inline"]
    for arr in arrs:
        for nm in names:
            t0 = time.perf_counter()
            res = metrics(simulate(nm, SIDE if arr == "side" else INLINE, duration=40.0, record_every=10))
            wall = time.perf_counter() - t0
            print(arr, nm, {k: round(v, 4) for k, v in res.items()}, f"{wall:.0f} s wall", flush=True)
