"""Human operator models: the speed regulator, steering, recorded forces and seeded noise."""

from __future__ import annotations

import math
import re
from pathlib import Path as FsPath

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from passivebot.human import (
    ForceNoise,
    OUForceNoise,
    PiecewiseSpeed,
    Pusher,
    RecordedForce,
    SpeedVariation,
    SteeringHuman,
)
from passivebot.path import Line, paper_path

REST = np.zeros(3)


def moving(theta: float, speed: float, omega: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Pose at the origin with heading ``theta`` and velocity ``speed`` along it."""
    return np.array([0.0, 0.0, theta]), np.array([speed * math.cos(theta), speed * math.sin(theta), omega])


# -- pusher ------------------------------------------------------------------------------------
def test_pusher_at_preferred_speed_applies_exactly_the_feedforward() -> None:
    h = Pusher(0.5, 80.0, 40.0, feedforward=6.0)
    pose, vel = moving(0.0, 0.5)
    np.testing.assert_array_equal(h.force(0.0, pose, vel), [6.0, 0.0])


def test_pusher_is_linear_in_speed_error_until_the_limit_and_never_pulls() -> None:
    gain, ff, fmax, v_star = 80.0, 6.0, 40.0, 0.5
    h = Pusher(v_star, gain, fmax, feedforward=ff)
    speeds = np.array([0.5, 0.45, 0.4, 0.3, 0.2, 0.0, -0.3, 0.55, 0.6, 1.0])
    mags = np.array([h.force(0.0, *moving(0.0, v))[0] for v in speeds])
    expected = np.clip(gain * (v_star - speeds) + ff, 0.0, fmax)
    np.testing.assert_allclose(mags, expected, rtol=0, atol=1e-12)
    # slope gain below the limit, then saturated, zero (not negative) when too fast
    assert mags[1] - mags[0] == pytest.approx(gain * 0.05, abs=1e-12)
    assert mags[5] == fmax and mags[6] == fmax
    assert mags[8] == 0.0 and mags[9] == 0.0


@settings(max_examples=80, deadline=None)
@given(
    theta=st.floats(-10, 10),
    vx=st.floats(-3, 3),
    vy=st.floats(-3, 3),
    omega=st.floats(-3, 3),
    hx=st.floats(-1, 1),
    hy=st.floats(-1, 1),
)
def test_property_pusher_never_pulls_and_respects_the_limit(
    theta: float, vx: float, vy: float, omega: float, hx: float, hy: float
) -> None:
    h = Pusher(0.6, 50.0, 30.0, feedforward=2.0, handle=(hx, hy))
    f = h.force(0.0, [1.0, -2.0, theta], [vx, vy, omega])
    e = np.array([math.cos(theta), math.sin(theta)])
    assert f @ e >= 0.0
    assert abs(float(e[0] * f[1] - e[1] * f[0])) < 1e-12  # along the heading only
    assert np.linalg.norm(f) <= 30.0 + 1e-12


@pytest.mark.parametrize("theta", [0.0, 0.7, 2.0, -2.5, 4.0])
def test_pusher_direction_follows_the_heading_exactly(theta: float) -> None:
    h = Pusher(0.5, 80.0, 40.0, heading_offset=0.3)
    f = h.force(0.0, [2.0, 1.0, theta], REST)
    np.testing.assert_allclose(f, 40.0 * np.array([math.cos(theta + 0.3), math.sin(theta + 0.3)]), atol=1e-12)


def test_pusher_feels_the_velocity_of_its_handle() -> None:
    # Rotating in place at ω with the handle 0.5 m to the left: the handle moves backwards at ω·0.5.
    h = Pusher(0.5, 80.0, 100.0, handle=(0.0, 0.5))
    f = h.force(0.0, [0.0, 0.0, 0.0], [0.0, 0.0, 0.4])
    np.testing.assert_allclose(f, [80.0 * (0.5 + 0.2), 0.0], atol=1e-12)
    # heading 90°: R h = (-0.5, 0), so ω × R h = (0, -0.5) at ω = 1
    np.testing.assert_allclose(h.handle_velocity([0, 0, math.pi / 2], [0.1, 0, 1.0]), [0.1, -0.5], atol=1e-15)

    np.testing.assert_allclose(h.handle_position([1.0, 2.0, math.pi / 2]), [0.5, 2.0], atol=1e-15)


def test_pusher_along_the_path_tangent() -> None:
    path = paper_path()
    h = Pusher(0.5, 80.0, 30.0, direction="path", path=path)
    h.reset(np.random.default_rng(0))
    s = 1.5 + 1.5 * math.pi / 4  # middle of the arc: tangent at 45°
    pose = np.array([*path.point(s), 1.2])  # the object's heading does not matter
    f = h.force(0.0, pose, REST)
    np.testing.assert_allclose(f, 30.0 * np.array([math.sqrt(0.5), math.sqrt(0.5)]), atol=1e-12)


# -- steering ----------------------------------------------------------------------------------
def test_steering_pull_sign_and_magnitude() -> None:
    line = Line((0.0, 0.0), (10.0, 0.0))
    h = SteeringHuman(0.5, 80.0, 50.0, path=line, steer_gain=100.0, steer_share=0.4)
    h.reset(np.random.default_rng(0))
    # at preferred speed, 0.1 m left of the path: pushed only by the pull, to the right
    np.testing.assert_allclose(h.force(0.0, [2.0, 0.1, 0.0], [0.5, 0.0, 0.0]), [0.0, -10.0], atol=1e-12)
    np.testing.assert_allclose(h.force(0.1, [2.0, -0.05, 0.0], [0.5, 0.0, 0.0]), [0.0, 5.0], atol=1e-12)
    # the pull saturates at steer_share * max_force = 20 N
    np.testing.assert_allclose(h.force(0.2, [2.0, 1.0, 0.0], [0.5, 0.0, 0.0]), [0.0, -20.0], atol=1e-12)
    # below the speed the push is the regulator's 80 * 0.5 = 40 N
    np.testing.assert_allclose(h.force(0.3, [2.0, 1.0, 0.0], REST), [40.0, -20.0], atol=1e-12)
    # moving backwards the push saturates at what is left of the total limit
    f = h.force(0.4, [2.0, 1.0, 0.0], [-1.0, 0.0, 0.0])
    np.testing.assert_allclose(f, [math.sqrt(50.0**2 - 20.0**2), -20.0], atol=1e-12)
    assert np.linalg.norm(f) == pytest.approx(50.0, abs=1e-12)


def test_path_reference_is_the_representative_point_not_the_handle() -> None:
    path = paper_path()
    s = 1.5 + 1.5 * math.pi / 4  # middle of the arc, tangent at 45°
    pose = np.array([*path.point(s), math.pi / 4])  # on the path, heading along it
    h = SteeringHuman(0.5, 80.0, 50.0, path=path, steer_gain=100.0, handle=(-0.6, 0.0))
    f = h.force(0.0, pose, [0.5 * math.sqrt(0.5), 0.5 * math.sqrt(0.5), 0.0])
    # at the preferred speed and on the path: no push and no pull, although the rear handle
    # itself is off the path
    np.testing.assert_allclose(f, [0.0, 0.0], atol=1e-12)
    assert np.linalg.norm(path.point(path.nearest(h.handle_position(pose))) - h.handle_position(pose)) > 0.1


def test_steering_with_lookahead_corrects_a_heading_error() -> None:
    line = Line((0.0, 0.0), (10.0, 0.0))
    h = SteeringHuman(0.5, 80.0, 50.0, path=line, steer_gain=100.0, steer_share=0.4, lookahead=1.0)
    h.reset(np.random.default_rng(0))
    # handle on the path, object turned 0.1 rad left: the point 1 m ahead is sin(0.1) m left
    f = h.force(0.0, [2.0, 0.0, 0.1], [0.5, 0.0, 0.0])
    np.testing.assert_allclose(f, [0.0, -100.0 * math.sin(0.1)], atol=1e-12)
    plain = SteeringHuman(0.5, 80.0, 50.0, path=line, steer_gain=100.0, steer_share=0.4)
    np.testing.assert_allclose(plain.force(0.0, [2.0, 0.0, 0.1], [0.5, 0.0, 0.0]), [0.0, 0.0], atol=1e-12)


# -- recorded ----------------------------------------------------------------------------------
def test_recorded_force_interpolation_zero_outside_and_object_frame() -> None:
    rec = RecordedForce([0.0, 1.0, 3.0], [0.0, 10.0, 20.0], [5.0, 5.0, -5.0])
    got = [rec.force(t, REST, REST) for t in (-0.5, 0.0, 0.25, 1.0, 2.0, 3.0, 3.5)]
    np.testing.assert_allclose(got, [[0, 0], [0, 5], [2.5, 5], [10, 5], [15, 0], [20, -5], [0, 0]], atol=1e-12)
    obj = RecordedForce([0.0, 1.0], [10.0, 10.0], [0.0, 0.0], frame="object")
    np.testing.assert_allclose(obj.force(0.5, [0.0, 0.0, math.pi / 2], REST), [0.0, 10.0], atol=1e-12)
    np.testing.assert_allclose(obj.force(0.6, [0.0, 0.0, math.pi / 6], REST), [10 * math.sqrt(3) / 2, 5.0], atol=1e-12)


def test_recorded_force_csv_round_trip(tmp_path: FsPath) -> None:
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.01, 0.1, 50))
    rec = RecordedForce(t, rng.normal(size=50), rng.normal(size=50), frame="object")
    file = tmp_path / "rec.csv"
    rec.to_csv(file)
    back = RecordedForce.from_csv(file)
    assert back.frame == "object"
    np.testing.assert_array_equal(back.t, rec.t)
    np.testing.assert_array_equal(back.fx, rec.fx)
    np.testing.assert_array_equal(back.fy, rec.fy)
    plain = tmp_path / "plain.csv"
    plain.write_text("fx, t ,fy\n1,0,2\n\n3,1,4\n")
    p = RecordedForce.from_csv(plain, frame="object")
    assert p.frame == "object"
    np.testing.assert_allclose(p.force(0.5, REST, REST), [2.0, 3.0])


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("t,fx\n0,1\n", "line 1: header must name t, fx, fy once each, got 't,fx'"),
        ("t,fx,fy\n0,1,2\n0.1,1\n", "line 3: expected 3 fields, got 2"),
        ("t,fx,fy\n0,1,2\n0.1,abc,2\n", "line 3: fx: not a number: 'abc'"),
        ("t,fx,fy\n0,1,2\n0.1,1,nan\n", "line 3: fy: must be finite, got 'nan'"),
        ("t,fx,fy\n0,1,2\n0.2,1,2\n\n0.1,1,2\n", "line 5: t: must increase, got 0.1 after 0.2"),
        ("t,fx,fy,frame\n0,1,2,world\n1,1,2,body\n", "line 3: frame: must be 'world' or 'object', got 'body'"),
        ("t,fx,fy,frame\n0,1,2,world\n1,1,2,object\n", "line 3: frame: 'object' differs from 'world' on line 2"),
        ("t,fx,fy\n0,1,2\n", "need at least 2 samples, got 1"),
    ],
)
def test_recorded_force_csv_errors_name_the_line(tmp_path: FsPath, text: str, message: str) -> None:
    file = tmp_path / "bad.csv"
    file.write_text(text)
    with pytest.raises(ValueError, match="^" + re.escape(f"{file}: {message}") + "$"):
        RecordedForce.from_csv(file)


def test_recorded_force_frame_keyword_must_agree_with_the_column(tmp_path: FsPath) -> None:
    file = tmp_path / "f.csv"
    file.write_text("t,fx,fy,frame\n0,1,2,world\n1,1,2,world\n")
    msg = "frame: keyword 'object' contradicts the file's frame column 'world'"
    with pytest.raises(ValueError, match="^" + re.escape(msg) + "$"):
        RecordedForce.from_csv(file, frame="object")


# -- seeded variability ------------------------------------------------------------------------
def run(h: Pusher, seed: int, times: np.ndarray) -> np.ndarray:
    h.reset(np.random.default_rng(seed))
    return np.array([h.force(t, [0.0, 0.0, 0.3], [0.1, 0.0, 0.0]) for t in times])


def noisy() -> Pusher:
    return Pusher(
        0.5,
        60.0,
        200.0,
        noise=ForceNoise(std=4.0, time_constant=0.3),
        speed_variation=SpeedVariation(fraction=0.2, mean_interval=1.0),
    )


def test_same_seed_same_sequence_different_seed_differs() -> None:
    times = np.linspace(0.0, 5.0, 300)
    a, b, c = run(noisy(), 11, times), run(noisy(), 11, times), run(noisy(), 12, times)
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a - c)) > 1.0
    h = noisy()  # reset restarts the sequence
    first = run(h, 11, times)
    np.testing.assert_array_equal(first, run(h, 11, times))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), v=st.floats(-1.0, 2.0), theta=st.floats(-4, 4))
def test_property_noisy_pusher_never_pulls_and_stays_within_the_limit(seed: int, v: float, theta: float) -> None:
    h = Pusher(0.5, 60.0, 20.0, noise=ForceNoise(std=15.0, time_constant=0.1))
    h.reset(np.random.default_rng(seed))
    e = np.array([math.cos(theta), math.sin(theta)])
    for t in np.linspace(0.0, 1.0, 20):
        f = h.force(t, [0.0, 0.0, theta], [v * e[0], v * e[1], 0.0])
        assert f @ e >= -1e-12
        assert np.linalg.norm(f) <= 20.0 + 1e-9


def test_zero_std_gives_exactly_the_noiseless_force() -> None:
    times = np.linspace(0.0, 3.0, 50)
    clean = run(Pusher(0.5, 60.0, 40.0, feedforward=3.0), 5, times)
    zero = run(Pusher(0.5, 60.0, 40.0, feedforward=3.0, noise=ForceNoise(std=0.0, time_constant=0.1)), 5, times)
    np.testing.assert_array_equal(zero, clean)


def test_ou_stationary_std_and_correlation_with_irregular_times() -> None:
    ou = OUForceNoise(ForceNoise(std=3.0, time_constant=0.2))
    ou.reset(np.random.default_rng(2))
    times = np.cumsum(np.random.default_rng(3).uniform(0.005, 0.03, 60_000))  # irregular steps
    x = np.array([ou.sample(t) for t in times])
    assert np.std(x[:, 0]) == pytest.approx(3.0, rel=0.1)
    assert np.std(x[:, 1]) == pytest.approx(3.0, rel=0.1)
    assert abs(np.corrcoef(x[:, 0], x[:, 1])[0, 1]) < 0.1  # independent axes
    # the same time twice gives the same value, and the process does not move
    ou2 = OUForceNoise(ForceNoise(std=3.0, time_constant=0.2))
    ou2.reset(np.random.default_rng(4))
    v1, v2 = ou2.sample(1.0), ou2.sample(1.0)
    np.testing.assert_array_equal(v1, v2)
    # lag-τ autocorrelation exp(-1) on a regular grid
    ou3 = OUForceNoise(ForceNoise(std=1.0, time_constant=0.2))
    ou3.reset(np.random.default_rng(5))
    y = np.array([ou3.sample(t) for t in np.arange(0.0, 400.0, 0.02)])[:, 0]
    lag = 10  # 0.2 s
    assert np.corrcoef(y[:-lag], y[lag:])[0, 1] == pytest.approx(math.exp(-1.0), abs=0.05)


def test_speed_changes_are_piecewise_constant_within_the_fraction() -> None:
    h = Pusher(0.5, 60.0, 40.0, speed_variation=SpeedVariation(fraction=0.2, mean_interval=2.0))
    h.reset(np.random.default_rng(9))
    fine = np.arange(0.0, 400.0, 0.05)
    v = np.array([h.preferred_speed(t) for t in fine])
    assert v.min() >= 0.4 and v.max() <= 0.6
    changes = np.count_nonzero(np.diff(v))
    assert changes == pytest.approx(400.0 / 2.0, rel=0.2)  # Poisson changes at mean interval 2 s
    # the value at a time does not depend on how often it was asked for
    h.reset(np.random.default_rng(9))
    coarse = fine[::37]
    np.testing.assert_array_equal([h.preferred_speed(t) for t in coarse], v[::37])


def test_time_must_not_decrease_and_reset_is_required_for_randomness() -> None:
    h = Pusher(0.5, 60.0, 40.0)
    h.force(1.0, REST, REST)
    with pytest.raises(ValueError, match=re.escape("t: must not decrease between calls, got 0.5 after 1.0")):
        h.force(0.5, REST, REST)
    with pytest.raises(ValueError, match=re.escape("object_pose: must be finite, got [ 0. nan  0.]")):
        h.force(2.0, [0.0, math.nan, 0.0], REST)
    with pytest.raises(
        ValueError, match=re.escape("object_pose/object_velocity: must have shape (3,), got (2,) and (3,)")
    ):
        h.force(2.0, [0.0, 0.0], REST)
    with pytest.raises(RuntimeError, match=re.escape("OUForceNoise: call reset(rng) before sampling")):
        Pusher(0.5, 60.0, 40.0, noise=ForceNoise(std=1.0)).force(0.0, REST, REST)


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: Pusher(-0.1, 60.0, 40.0), "speed: must be >= 0, got -0.1"),
        (lambda: Pusher(0.5, 0.0, 40.0), "gain: must be > 0, got 0.0"),
        (lambda: Pusher(0.5, 60.0, math.nan), "max_force: must be > 0, got nan"),
        (lambda: Pusher(0.5, 60.0, 40.0, direction="back"), "direction: must be 'heading' or 'path', got 'back'"),  # type: ignore[arg-type]
        (lambda: Pusher(0.5, 60.0, 40.0, direction="path"), "path: required when direction='path', got None"),
        (lambda: Pusher(0.5, 60.0, 40.0, handle=(0.0, math.inf)), "handle: must be finite, got [ 0. inf]"),
        (lambda: Pusher(0.5, 60.0, 40.0, feedforward=-1.0), "feedforward: must be >= 0, got -1.0"),
        (lambda: ForceNoise(std=-1.0), "std: must be >= 0, got -1.0"),
        (lambda: ForceNoise(std=1.0, time_constant=0.0), "time_constant: must be > 0, got 0.0"),
        (lambda: SpeedVariation(fraction=1.0), "fraction: must be in [0, 1), got 1.0"),
        (
            lambda: SteeringHuman(0.5, 60.0, 40.0, path=paper_path(), steer_gain=10.0, steer_share=1.5),
            "steer_share: must be in [0, 1], got 1.5",
        ),
        (
            lambda: RecordedForce([0.0, 1.0, 1.0], [0, 0, 0], [0, 0, 0]),
            "t: must be strictly increasing, got t[2] = 1.0 after 1.0",
        ),
        (lambda: RecordedForce([0.0], [0], [0]), "t: need a 1-D sequence of at least 2 times, got shape (1,)"),
        (
            lambda: RecordedForce([0.0, 1.0], [0, 0, 0], [0, 0]),
            "fx: must have the same length as t (2), got shape (3,)",
        ),
        (
            lambda: RecordedForce([0.0, 1.0], [0, 0], [0, 0], frame="robot"),
            "frame: must be 'world' or 'object', got 'robot'",
        ),  # type: ignore[arg-type]
    ],
)
def test_bad_arguments_raise_exact_messages(make, message: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match="^" + re.escape(message) + "$"):
        make()


def test_a_process_set_to_anothers_state_continues_it_exactly() -> None:
    """state() / set_state() carry everything the next samples depend on but the generator:
    a fresh process given the state and a generator at the same point draws the same future."""
    ou, speed = OUForceNoise(ForceNoise(std=3.0, time_constant=0.2)), PiecewiseSpeed(SpeedVariation(0.4, 0.5))
    ou.reset(np.random.default_rng(1))
    speed.reset(np.random.default_rng(2))
    for t in np.linspace(0.0, 2.0, 37):
        ou.sample(float(t))
        speed.factor(float(t))
    ou2, speed2 = OUForceNoise(ou.params), PiecewiseSpeed(speed.params)
    for new, old in ((ou2, ou), (speed2, speed)):
        g = np.random.default_rng()
        g.bit_generator.state = old.rng.bit_generator.state  # type: ignore[union-attr]
        new.reset(g)
    ou2.set_state(*ou.state())
    speed2.set_state(*speed.state())
    for t in np.linspace(2.05, 6.0, 60):
        assert np.array_equal(ou2.sample(float(t)), ou.sample(float(t)))
        assert speed2.factor(float(t)) == speed.factor(float(t))
    x, _ = ou.state()
    x[0] += 1.0  # a copy: the process is not changed through it
    assert not np.array_equal(x, ou.state()[0])
