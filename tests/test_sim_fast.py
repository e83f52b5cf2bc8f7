"""The compiled closed loop (``passivebot.sim_fast``) gives the Python loop's results.

The Python loop of :func:`passivebot.sim.simulate` (``compiled=False``) is the reference. The
two do the same arithmetic except where the reference hands small products to BLAS (``@``,
which may fuse a multiply and an add) and where the compiled brake solver and daqp reach the
same stick/slip partition through different roundings. Over a closed-loop run these 1e-15
differences stay below about 1e-10. The tolerance here is 1e-8 of each column's scale (1e-6
for the brake torques, whose held-wheel values are not unique): a wrong sign, index or step
would be of order 1.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import passivebot._fast as fast
import passivebot.sim_fast as sim_fast
from passivebot.scenario import Scenario, load_scenario, scenario_from_dict
from passivebot.sim import Simulation, simulate, wrap_angle

needs_numba = pytest.mark.skipif(not fast.ENABLED, reason="numba absent or disabled (PASSIVEBOT_NO_NUMBA)")

COLUMNS = (
    "t", "object_pose", "robot_pose", "wheel_speeds", "brake_commands", "brake_torques", "human_force",
    "kinetic_energy", "human_work", "dissipation", "desired_pose", "progress", "position_error", "lateral_error",
    "orientation_error", "virtual_force", "brake_force", "assist_force",
)
ATOL = 1e-8
# A held wheel's torque is not unique (the brake QP's Hessian is singular for n >= 2): both
# solvers report the regularised minimum-norm impulses, which agree to the QP's conditioning,
# ~1e-7 relative (measured 1.1e-7 on a random five-robot case); the motion does not depend on it.
TORQUE_TOL = 1e-6


def _reference(monkeypatch: pytest.MonkeyPatch, scenario: Any, controller: str | None = None) -> Any:
    return simulate(scenario, controller, compiled=False)


def _used(monkeypatch: pytest.MonkeyPatch) -> list[bool]:
    calls: list[bool] = []
    original = sim_fast.run_compiled

    def spy(*args: Any, **kwargs: Any) -> bool:
        calls.append(original(*args, **kwargs))
        return calls[-1]

    monkeypatch.setattr(sim_fast, "run_compiled", spy)
    return calls


def _drive(sim: Simulation, controllers: list[Any]) -> None:
    """Run ``sim`` to its end by the Python loop of ``simulate`` (each robot's own step)."""
    for c in controllers:
        c.reset()
    while not sim.done:
        if sim.control_due:
            sim.apply([c.step(o) for c, o in zip(controllers, sim.observations(), strict=True)])
        sim.advance()


def _assert_same(ref: Any, new: Any, skip: tuple[str, ...] = ()) -> None:
    """Every column and metric (but those named in ``skip``) within ATOL of its scale / 1e-9, the flags equal."""
    for key in COLUMNS:
        if key in skip:
            continue
        a, b = np.asarray(getattr(ref, key)), np.asarray(getattr(new, key))
        assert a.shape == b.shape, key
        scale = 1.0 + float(np.max(np.abs(a))) if a.size else 1.0
        np.testing.assert_allclose(b, a, rtol=0.0, atol=TORQUE_TOL * scale if key == "brake_torques" else ATOL * scale,
                                   err_msg=key)
    np.testing.assert_array_equal(new.feasible, ref.feasible)
    np.testing.assert_array_equal(new.control_feasible, ref.control_feasible)
    for key, value in ref.metrics.items():
        if key in skip:
            continue
        other = new.metrics[key]
        if isinstance(value, float) and isinstance(other, float):
            assert other == pytest.approx(value, rel=1e-9, abs=1e-12), key
        else:
            assert other == value, key


@needs_numba
@pytest.mark.parametrize(
    ("name", "controller"),
    [("paper", "distributed"), ("paper", "capacity"), ("paper-inline", "capacity"), ("three-robots", "distributed")],
)
def test_compiled_loop_matches_python_loop(monkeypatch: pytest.MonkeyPatch, name: str, controller: str) -> None:
    sc = load_scenario(name).with_overrides({"duration": 8.0})
    ref = _reference(monkeypatch, sc, controller)
    calls = _used(monkeypatch)
    new = simulate(sc, controller)
    assert calls == [True]
    _assert_same(ref, new)


@needs_numba
def test_compiled_loop_whole_paper_run_finishes_identically(monkeypatch: pytest.MonkeyPatch) -> None:
    sc = load_scenario("paper")
    ref = _reference(monkeypatch, sc)
    calls = _used(monkeypatch)
    new = simulate(sc)
    assert calls == [True]
    assert new.metrics["completed"] and new.metrics["time_to_finish_s"] == ref.metrics["time_to_finish_s"]
    _assert_same(ref, new)


@needs_numba
def test_compiled_loop_covers_lag_failures_quantisation_and_drift(monkeypatch: pytest.MonkeyPatch) -> None:
    sc = load_scenario("paper").with_overrides({
        "duration": 6.0,
        "brakes": {"lag": 0.03, "faults": [
            {"robot": 0, "wheel": 1, "mode": "stuck_value", "value": 1.5, "at": 1.0, "diagnosed": False},
            {"robot": 1, "wheel": 2, "mode": "stuck_zero", "at": 2.5, "diagnosed": False},
        ]},
        "sensors": {"encoder_counts": 4096, "joint_encoder_counts": 2048, "odometry_radius_error": 0.02},
    })
    ref = _reference(monkeypatch, sc, "capacity")
    calls = _used(monkeypatch)
    new = simulate(sc, "capacity")
    assert calls == [True]
    _assert_same(ref, new)
    # The faults are in the loop: the stuck brake's torque is bounded by its stuck level.
    t = np.asarray(new.t)
    assert np.all(np.abs(np.asarray(new.brake_torques)[t > 1.0 + 0.01, 0, 1]) <= 1.5 + 1e-9)
    assert np.all(np.asarray(new.brake_torques)[t > 2.5 + 0.01, 1, 2] == 0.0)


@needs_numba
def test_many_robots_holding_the_object_are_solved_compiled(monkeypatch: pytest.MonkeyPatch) -> None:
    """16 robots hold the object at rest: the brake QP's objective is ~1e-12, which an absolute
    progress test took for cycling (every plant step then went to daqp in Python)."""
    from passivebot._fast import loop_kernels as lk

    ang = [2 * math.pi * i / 16 + 0.5 * math.pi for i in range(16)]
    sc = load_scenario("paper").with_overrides({
        "duration": 0.2,
        "path": {"kind": "loop"},
        "robots": [{"attachment": [0.5 * math.cos(a), 0.25 * math.sin(a)]} for a in ang],
    })
    ref = _reference(monkeypatch, sc)
    codes: list[int] = []
    real = lk.closed_loop

    def spy(*args: Any) -> tuple[int, int]:
        out = real(*args)
        codes.append(out[0])
        return out

    monkeypatch.setattr(lk, "closed_loop", spy)
    new = simulate(sc)
    assert codes == [lk.DONE]  # one call: no step left to the reference
    _assert_same(ref, new)


@needs_numba
def test_final_state_is_the_python_loops(monkeypatch: pytest.MonkeyPatch) -> None:
    sc = load_scenario("paper").with_overrides({"duration": 2.0})
    with monkeypatch.context() as m:
        m.setattr(sim_fast, "run_compiled", lambda *a, **k: False)
        ref = Simulation(sc)
        from passivebot.control import make_controller

        _drive(ref, [make_controller(ref.controller, ref.plan, j) for j in range(ref.n_robots)])
    new = Simulation(sc)
    ctrls = [make_controller(new.controller, new.plan, j) for j in range(new.n_robots)]
    for c in ctrls:
        c.reset()
    assert sim_fast.run_compiled(new, ctrls)
    assert new.done and new.step_index == ref.step_index and new.completed == ref.completed
    for key in ("q", "v", "brake_levels", "torques", "wheel_angles", "wheel_speeds", "odometry"):
        np.testing.assert_allclose(getattr(new.state, key), getattr(ref.state, key), rtol=0, atol=1e-9, err_msg=key)
    assert new.state.t == ref.state.t and new.state.step_count == ref.state.step_count
    assert new.state.human_work == pytest.approx(ref.state.human_work, rel=1e-10)
    assert new.state.dissipation == pytest.approx(ref.state.dissipation, rel=1e-10)
    assert new.finish().metrics["rms_orientation_error_deg"] == pytest.approx(
        ref.finish().metrics["rms_orientation_error_deg"], rel=1e-9)


@pytest.mark.parametrize(
    "overrides",
    [
        {"human": {"model": "steering", "speed": 0.3, "gain": 150.0, "max_force": 60.0}},
        {"controller": {"name": "nondistributed"}},
    ],
)
def test_uncovered_cases_are_declined_and_left_untouched(overrides: dict[str, Any]) -> None:
    sc = load_scenario("paper").with_overrides({"duration": 0.1, **overrides})
    sim = Simulation(sc)
    from passivebot.control import make_controller

    ctrls = [make_controller(sim.controller, sim.plan, j) for j in range(sim.n_robots)]
    q0 = np.array(sim.state.q)
    assert sim_fast.run_compiled(sim, ctrls) is False
    assert sim.step_index == 0 and not sim.done and np.array_equal(sim.state.q, q0)
    assert len(sim._rec["t"]) == 0


NOISY = {"sensors": {"wheel_speed_noise_std": 0.01, "joint_angle_noise_std": 0.002,
                     "odometry_increment_noise_std": 0.0005}}
# A shaky, changeable human: force noise (20 N, strong enough to hit the 60 N limit and to
# pull back, both clipped) and a preferred speed redrawn about every 0.5 s.
SHAKY = {"human": {"model": "pusher", "speed": 0.3, "gain": 150.0, "max_force": 60.0, "handle": [-0.6, 0.0],
                   "noise": {"std": 20.0, "time_constant": 0.2},
                   "speed_variation": {"fraction": 0.4, "mean_interval": 0.5}}}


# Encoder dropout: each robot loses its reading at a control step with this probability (a
# uniform draw per robot after the readings' noise); the robot then resets and releases its brakes.
DROPOUT = {"sensors": {"encoder_dropout": 0.1}}
NOISY_DROPOUT = {"sensors": {**NOISY["sensors"], "encoder_dropout": 0.1}}


@needs_numba
@pytest.mark.parametrize(("name", "random"), [("paper", NOISY), ("paper-inline", NOISY), ("three-robots", NOISY),
                                             ("paper", SHAKY), ("paper", {**NOISY, **SHAKY}), ("paper", DROPOUT),
                                             ("three-robots", NOISY_DROPOUT)])
def test_noise_is_drawn_as_the_python_loop_draws_it(monkeypatch: pytest.MonkeyPatch, name: str,
                                                  random: dict[str, Any]) -> None:
    """The compiled loop draws each reading's noise from the plant's generator in the Python
    loop's order (every wheel, then every joint, at a control step; the odometry increments each
    plant step), and the pusher's force noise and speed changes from its own two generators as
    it does. A draw out of order would move a reading by the noise's size (1e-3 to 10); the two
    loops agree to rounding, as without noise. (Bit for bit with sensor noise alone, measured
    on this machine; not asserted, since the Python pusher's 2-element ``f @ e`` is BLAS's dot,
    which fuses a multiply-add here, fma(f1, e1, f0 e0), and the kernel's sum does not.)"""
    sc = load_scenario(name).with_overrides({"duration": 4.0, **random})
    ref = _reference(monkeypatch, sc)
    calls = _used(monkeypatch)
    new = simulate(sc)
    assert calls == [True]
    _assert_same(ref, new)
    clean = simulate(load_scenario(name).with_overrides({"duration": 4.0}))
    assert not np.array_equal(clean.brake_commands, new.brake_commands)  # the noise did act
    if "encoder_dropout" in random.get("sensors", {}):
        # Readings were lost (10 % of 800 control steps a robot): a lost robot releases its
        # brakes, so every robot's commands are all zero in more of the records than without
        # (measured: 6 to 42 points more).
        def released(r: Any) -> np.ndarray:
            return np.asarray((np.asarray(r.brake_commands) == 0.0).all(axis=2).mean(axis=0))

        assert np.all(released(new) - released(clean) > 0.03)
    if "human" in random:  # both limits of the noisy push were met: the 60 N and the "never pull"
        theta = new.object_pose[:, 2]
        along = new.human_force[:, 0] * np.cos(theta) + new.human_force[:, 1] * np.sin(theta)
        assert np.max(np.hypot(*new.human_force.T)) == pytest.approx(60.0, rel=1e-12)
        assert np.min(np.abs(along)) < 1e-12


@needs_numba
def test_the_loop_has_two_versions_noiseless_and_with_every_generator(monkeypatch: pytest.MonkeyPatch) -> None:
    """A run with no random process passes None for all three generators (numba prunes every
    draw); any random process, alone or with others, passes all three, and the loop tests each
    process's parameter at run time: two compiled versions, not one per mix of processes (the
    test suite compiled five of the two-robot loop, about 18 s each)."""
    import inspect

    import passivebot._fast.loop_kernels as lk

    names = list(inspect.signature(lk.closed_loop.py_func).parameters)
    at = [names.index(g) for g in ("rng", "noise_rng", "speed_rng")]
    calls = _used(monkeypatch)
    for random in ({}, NOISY, SHAKY, DROPOUT, {"sensors": {"odometry_increment_noise_std": 1e-4}},
                   {"human": {**SHAKY["human"], "speed_variation": {"fraction": 0.0}}}):
        simulate(load_scenario("paper").with_overrides({"duration": 0.3, **random}))
    assert calls == [True] * 6
    kinds = {tuple(type(sig[j]).__name__ for j in at) for sig in lk.closed_loop_2x3.signatures}
    assert kinds == {("NoneType",) * 3, ("NumPyRandomGeneratorType",) * 3}


@needs_numba
@pytest.mark.parametrize("overrides", [{}, {"controller": {"name": "capacity"}}, {"sensors": {"encoder_counts": 1024}},
                                       {"brakes": {"lag": 0.02}}, DROPOUT])
def test_the_loop_compiled_for_two_robots_records_the_general_loops_bits(
        monkeypatch: pytest.MonkeyPatch, overrides: dict[str, Any]) -> None:
    """``closed_loop_2x3`` is ``closed_loop``'s source with the counts as constants: the same
    operations in the same order, so every recorded byte is the general loop's (quantised
    encoders included, where a rounding's difference would grow to a percent of the metrics)."""
    import passivebot._fast.loop_kernels as lk

    assert lk.loop_for(2, 3) is lk.closed_loop_2x3 and lk.loop_for(3, 3) is lk.closed_loop
    assert lk.closed_loop_2x3 is not lk.closed_loop
    sc = load_scenario("paper").with_overrides({"duration": 6.0, **overrides})
    fixed = simulate(sc)
    monkeypatch.setattr(lk, "loop_for", lambda n, k: lk.closed_loop)
    general = simulate(sc)
    for key in (*COLUMNS, "feasible", "control_feasible"):
        assert np.asarray(getattr(fixed, key)).tobytes() == np.asarray(getattr(general, key)).tobytes(), key
    assert fixed.metrics == general.metrics


# A path that crosses itself at (0.5, 0): out along y = 0, round two corners, back down x = 0.5.
CROSSING = {"path": {"kind": "waypoints", "points": [[0.0, 0.0], [1.0, 0.0], [1.0, 0.6], [0.5, 0.6], [0.5, -0.6]],
                     "corner_radius": 0.2},
            "initial_offset": {"position": [0.0, 0.0], "heading_deg": 0.0}}


@needs_numba
def test_a_lost_reading_forgets_the_path_hint_as_the_python_loop_does(monkeypatch: pytest.MonkeyPatch) -> None:
    """After a lost reading a robot's next search is global, with no hint (``reset()``).

    On the shipped paths a hinted and a global search find the same point, so only a path that
    passes a point twice tells them apart: at the second pass of the crossing (t = 13 s) the
    global search may pick the first. A compiled loop that kept the stale hint was measured
    0.62 N m off the Python loop in the brake commands here; the loops agree to rounding.
    """
    sc = load_scenario("paper").with_overrides({"duration": 15.0, **CROSSING, **DROPOUT})
    ref = _reference(monkeypatch, sc)
    calls = _used(monkeypatch)
    new = simulate(sc)
    assert calls == [True]
    _assert_same(ref, new)
    progress = np.asarray(new.progress)
    assert progress[-1] > 2.5  # the run did reach the second pass (s = 2.48 at the crossing)


@needs_numba
def test_the_compiled_loop_leaves_the_plants_generator_where_the_python_loop_does() -> None:
    from passivebot.control import make_controller

    sc = load_scenario("paper").with_overrides({"duration": 1.0, **NOISY_DROPOUT, **SHAKY})
    sims = [Simulation(sc), Simulation(sc)]
    ctrls = [[make_controller(s.controller, s.plan, j) for j in range(s.n_robots)] for s in sims]
    assert sim_fast.run_compiled(sims[0], ctrls[0])
    _drive(sims[1], ctrls[1])
    compiled, python = sims
    assert compiled.plant.rng.bit_generator.state == python.plant.rng.bit_generator.state
    for part in ("force_noise", "speed_process"):  # the pusher's processes: generators and state
        a, b = getattr(compiled.human, part), getattr(python.human, part)
        assert a.rng.bit_generator.state == b.rng.bit_generator.state, part
    (xa, ta), (xb, tb) = compiled.human.force_noise.state(), python.human.force_noise.state()
    assert np.array_equal(xa, xb) and ta == tb
    assert compiled.human.speed_process.state() == python.human.speed_process.state()


@needs_numba
@pytest.mark.parametrize("noisy", [False, True])
def test_a_step_left_to_the_reference_reruns_the_whole_run_in_python(monkeypatch: pytest.MonkeyPatch,
                                                                     noisy: bool) -> None:
    """With noisy sensors and a shaky human every generator is put back first, so the rerun draws the same noise."""
    from passivebot._fast import loop_kernels as lk

    sc = load_scenario("paper").with_overrides({"duration": 1.0, **({**NOISY, **SHAKY} if noisy else {})})
    ref = _reference(monkeypatch, sc)
    real = lk.loop_for(2, 3)

    def fails_half_way(i0: int, i1: int, *args: Any) -> tuple[int, int]:
        code, i = real(i0, min(i1, 400), *args)
        return (lk.FALLBACK, i) if i >= 400 else (code, i)

    monkeypatch.setattr(lk, "loop_for", lambda n, k: fails_half_way)
    calls = _used(monkeypatch)
    new = simulate(sc)
    assert calls == [False]
    for key in COLUMNS:  # the Python loop alone: bit for bit
        np.testing.assert_array_equal(getattr(new, key), getattr(ref, key), err_msg=key)


@needs_numba
def test_progress_is_reported_in_order_up_to_one() -> None:
    seen: list[float] = []
    simulate(load_scenario("paper").with_overrides({"duration": 1.0}), progress=seen.append)
    assert seen[-1] == 1.0 and len(seen) >= 50
    assert all(a <= b for a, b in itertools.pairwise(seen))


def test_compiled_must_be_a_bool() -> None:
    with pytest.raises(TypeError, match=r"^compiled: must be a bool, got 'yes'$"):
        simulate(load_scenario("paper"), compiled="yes")  # type: ignore[arg-type]


@needs_numba
def test_compiled_false_runs_the_python_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = _used(monkeypatch)
    simulate(load_scenario("paper").with_overrides({"duration": 0.05}), compiled=False)
    assert calls == []


@needs_numba
def test_the_loop_and_what_it_calls_each_step_count_no_references() -> None:
    """A compiled function with numba's reference counting on updates the count of every array
    it passes on, atomically: a third of the paper run's time before the loop went without
    (loop_kernels' docstring). A kernel put back on ``jit`` would still give the same results,
    so only this catches it."""
    from passivebot._fast import arrow_kernels as ak
    from passivebot._fast import brake_kernels as bk
    from passivebot._fast import control_kernels as ck
    from passivebot._fast import loop_kernels as lk
    from passivebot._fast import plant_kernels as pk

    per_step = [lk.closed_loop, lk.closed_loop_2x3, lk.integrate, lk._record, lk._control_step, lk._path_errors,
                lk._pusher, lk._quantise, lk._wrap_angle, bk.velocity_step_counted, ak.arrow_velocity_step,
                pk.kinetic_energy, ck._nearest_near, ck._nearest_global, ck._path_at, ck.pairwise_sum]
    counted = [f.py_func.__name__ for f in per_step if f.targetoptions.get("_nrt", True)]
    assert counted == []


@needs_numba
@pytest.mark.parametrize("offset", [0.0, -0.0, 0.2])
def test_the_loops_pusher_with_the_shared_cos_and_sin_is_the_pushers_force(offset: float) -> None:
    """The loop computes ``cos``/``sin`` of the heading once a step for the pusher and the step
    matrices; without an offset the pusher takes its direction from them as ``(c, s + offset)``,
    which is ``(cos(theta + offset), sin(theta + offset))`` bit for bit, the sign of a zero
    included. The force is then :meth:`Pusher.force`'s: bit for bit at rest, and to rounding
    in motion (the reference's 2-element ``@`` is BLAS's dot, which fuses a multiply-add)."""
    from passivebot._fast import loop_kernels as lk
    from passivebot.human import Pusher

    rng = np.random.default_rng(3)
    thetas = [-0.0, 0.0, math.pi, -math.pi / 2, 5e-324, -5e-324, *rng.uniform(-4.0, 4.0, 40)]
    if offset == 0.0:
        for theta in thetas:
            shared = np.array([math.cos(theta), math.sin(theta) + offset])
            assert shared.tobytes() == np.array([math.cos(theta + offset), math.sin(theta + offset)]).tobytes()
    h = Pusher(0.3, 150.0, 60.0, heading_offset=offset, handle=(-0.6, 0.1))
    h.reset(np.random.default_rng(0))
    Hc = np.zeros(lk.H_SIZE)
    Hc[: lk.H_HANDLE] = h.speed, h.gain, h.max_force, h.heading_offset, h.feedforward
    Hc[lk.H_HANDLE : lk.H_HANDLE + 2] = -0.6, 0.1
    for i, theta in enumerate(thetas):
        at_rest = i < 6
        vel = (0.0, 0.0, 0.0) if at_rest else tuple(rng.normal(0.0, 0.4, 3))
        want = h.force(0.001 * i, (0.0, 0.0, theta), vel)
        got = np.array(lk._pusher(Hc, np.zeros(lk.HS_SIZE), None, None, 0.001 * i, theta, math.cos(theta),
                                  math.sin(theta), *vel))
        if at_rest:
            assert got.tobytes() == want.tobytes(), (theta, got, want)
        else:
            np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-13)


def test_wrap_angle_kernel_is_wrap_angle_bit_for_bit() -> None:
    from passivebot._fast.loop_kernels import _wrap_angle

    rng = np.random.default_rng(3)
    values = [0.0, -0.0, math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 2 * math.pi, 1e300, -1e-300, 5e15,
              math.nextafter(math.pi, 0.0), math.nextafter(-math.pi, -4.0), *rng.normal(0.0, 20.0, 2000),
              *(k * math.pi for k in range(-50, 51)), *(k * 0.5 * math.pi for k in range(-40, 41))]
    for x in values:
        a, b = _wrap_angle(float(x)), wrap_angle(float(x))
        assert a == b and math.copysign(1.0, a) == math.copysign(1.0, b), x
    assert math.isnan(_wrap_angle(math.nan)) and math.isnan(_wrap_angle(math.inf))


@st.composite
def covered_scenarios(draw: st.DrawFn) -> Scenario:
    """Random scenarios inside what the compiled loop covers (PRP robots, a noiseless pusher,
    ``distributed`` or ``capacity``), with lag, undiagnosed failed brakes, quantised encoders
    and odometry drift; recorded at every plant step."""
    n = draw(st.integers(1, 5))
    fl = st.floats
    length, width = draw(fl(0.4, 2.5)), draw(fl(0.3, 1.0))
    robots = [
        {
            "attachment": [draw(fl(-length / 2, length / 2)), draw(fl(-width / 2, width / 2))],
            "mass": draw(fl(2.0, 30.0)),
            "initial_yaw_deg": draw(fl(-180.0, 180.0)),
        }
        for _ in range(n)
    ]
    dt = draw(st.sampled_from([0.002, 0.004, 0.005]))
    faults = [
        {"robot": draw(st.integers(0, n - 1)), "wheel": draw(st.integers(0, 2)),
         "mode": draw(st.sampled_from(["stuck_zero", "stuck_value"])), "value": draw(fl(0.0, 2.0)),
         "at": draw(fl(0.0, 0.3)), "diagnosed": False}
        for _ in range(draw(st.integers(0, 2)))
    ]
    data = {
        "name": "compiled-case",
        "robots": robots,
        "object": {"mass": draw(fl(5.0, 60.0)), "size": [length, width]},
        "human": {"model": "pusher", "handle": [draw(fl(-length / 2, length / 2)), 0.0],
                  "speed": draw(fl(0.0, 0.8)), "gain": draw(fl(20.0, 200.0)), "max_force": draw(fl(10.0, 100.0)),
                  "heading_offset_deg": draw(st.sampled_from([0.0, -0.0, 0.0, 15.0]))},
        "path": draw(st.sampled_from([{"kind": "paper"}, {"kind": "loop"},
                                      {"kind": "line", "length": 2.0, "heading_deg": 30.0}])),
        "controller": {"name": draw(st.sampled_from(["distributed", "capacity"])), "kp": draw(fl(50.0, 400.0)),
                       "kd": draw(fl(0.0, 150.0))},
        "dt": dt,
        "control_period": dt * draw(st.sampled_from([1, 2, 5])),
        "record_rate": 1.0 / dt,
        "duration": draw(st.sampled_from([0.3, 0.6])),
        "sensors": {"encoder_counts": draw(st.sampled_from([0, 4096])),
                    "odometry_radius_error": draw(fl(-0.05, 0.05))},
        "brakes": {"lag": draw(st.sampled_from([0.0, 0.02])), "faults": faults},
        "initial_offset": {"position": [0.0, draw(fl(-0.1, 0.1))], "heading_deg": draw(fl(-10.0, 10.0))},
    }
    return scenario_from_dict(data)


@needs_numba
@settings(max_examples=40, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(scenario=covered_scenarios())
def test_random_covered_scenarios_match_the_python_loop_and_keep_the_brakes_passive(
    monkeypatch: pytest.MonkeyPatch, scenario: Scenario
) -> None:
    ref = simulate(scenario, compiled=False)
    calls = _used(monkeypatch)
    new = simulate(scenario)
    monkeypatch.undo()
    assert calls == [True]
    _assert_same(ref, new)
    # Every recorded step of the compiled run: the brakes never push and stay in their bounds.
    tau, w = np.asarray(new.brake_torques), np.asarray(new.wheel_speeds)
    assert np.all(np.isfinite(tau)) and np.all(np.isfinite(w))
    assert np.all(tau * w <= 1e-9)
    assert np.all(np.abs(tau) <= np.asarray(new.max_brake_torque)[None, :, None] + 1e-9)


@needs_numba
@pytest.mark.parametrize(("n", "controller"), [(6, "distributed"), (9, "capacity"), (12, "distributed")])
def test_many_robots_take_the_arrow_step_and_match_the_python_loop(monkeypatch: pytest.MonkeyPatch, n: int,
                                                                   controller: str) -> None:
    """From ``ARROW_MIN_ROBOTS`` robots on, the loop's plant step is the O(n) arrow kernel; the
    Python loop's is the dense reference (daqp). Ideal encoders: with quantised ones, a held
    wheel's angle sits on a count's edge from the start, and the sign of its ~1e-18 rounding
    decides the count read, which two exact solvers need not share."""
    from passivebot._fast import loop_kernels as lk

    assert n >= lk.ARROW_MIN_ROBOTS
    ang = [2 * math.pi * i / n + 0.3 for i in range(n)]
    sc = load_scenario("paper").with_overrides({
        "duration": 1.5,
        "robots": [{"attachment": [0.5 * math.cos(a), 0.25 * math.sin(a)], "initial_yaw_deg": 20.0 * i}
                   for i, a in enumerate(ang)],
    })
    ref = _reference(monkeypatch, sc, controller)
    calls = _used(monkeypatch)
    new = simulate(sc, controller)
    assert calls == [True]
    _assert_same(ref, new)


@needs_numba
def test_a_step_the_arrow_kernel_leaves_is_taken_in_the_loop_by_the_dense_one(monkeypatch: pytest.MonkeyPatch) -> None:
    """Six robots on an ellipse, on the long loop path: in its first 100 steps the arrow kernel's
    QP leaves at least one step (measured: step 44, its path cycling on a degenerate partition).
    The loop takes it by the dense kernel (warm from the previous step's partition) without
    returning to Python; the motion equals the Python loop's."""
    import passivebot.plant.plant as plant_mod
    import passivebot.plant.stepper as stp
    from passivebot._fast import arrow_kernels as ak
    from passivebot._fast import brake_kernels as bk
    from passivebot._fast import loop_kernels as lk

    n = 6
    ang = [2 * math.pi * i / n + 0.5 * math.pi for i in range(n)]
    sc = load_scenario("paper").with_overrides({
        "duration": 0.1, "path": {"kind": "loop", "width": 60.0, "height": 40.0},
        "robots": [{"attachment": [0.5 * math.cos(a), 0.25 * math.sin(a)]} for a in ang],
    })
    steps: list[tuple[Any, ...]] = []
    original_step = plant_mod.velocity_step

    def spy_step(model: Any, q: Any, v: Any, levels: Any, forces: Any, dt: float) -> Any:
        steps.append((model, q.copy(), v.copy(), np.array(levels, dtype=float).reshape(-1), np.array(forces), dt))
        return original_step(model, q, v, levels, forces, dt)

    monkeypatch.setattr(plant_mod, "velocity_step", spy_step)
    ref = _reference(monkeypatch, sc)
    monkeypatch.setattr(plant_mod, "velocity_step", original_step)
    left = 0
    for model, q, v, lv, f, dt in steps:
        c = stp._constants(model)
        N, m = model.N, model.n * model.k
        nf, ni = ak.arrow_work_sizes(model.n, model.k)
        status, _ = ak.arrow_velocity_step(q, v, lv, f, dt, *c[:10], np.empty(N), np.empty(N), np.empty(m),
                                           np.empty(m), np.empty(m, dtype=bool), np.empty(6), np.zeros(nf),
                                           np.zeros(ni, dtype=np.int64), np.full(m, bk.NO_GUESS, dtype=np.int64))
        left += status != bk.OK
    assert len(steps) == 100 and left >= 1
    codes: list[int] = []
    original_loop = lk.closed_loop

    def spy_loop(*args: Any) -> Any:
        out = original_loop(*args)
        codes.append(out[0])
        return out

    monkeypatch.setattr(lk, "closed_loop", spy_loop)
    calls = _used(monkeypatch)
    new = simulate(sc)
    assert calls == [True] and codes == [lk.DONE]
    # The motion is the Python loop's. The held wheels' torques are not: all 18 wheels hold the
    # object from rest, the QP's Hessian is far from full rank, and the arrow kernel's
    # regularised impulses differ from the dense kernel's by up to 0.28 N m here (before this
    # fallback existed too; the motion does not depend on them), so they are checked for their
    # bounds only, and the two metrics they enter for what they must be.
    torque_dependent = ("brake_torques", "assist_force", "energy_balance_error_J", "max_brake_power_W")
    _assert_same(ref, new, skip=torque_dependent)
    tau = np.asarray(new.brake_torques)
    assert np.all(np.abs(tau) <= np.asarray(new.max_brake_torque)[None, :, None] + 1e-9)
    # What the torques enter: the held wheels' speeds are rounding, so the brake power stays at
    # rounding and the energy balance moves by rounding only.
    assert new.metrics["max_brake_power_W"] <= 1e-9
    assert new.metrics["energy_balance_error_J"] == pytest.approx(ref.metrics["energy_balance_error_J"], abs=1e-9)
