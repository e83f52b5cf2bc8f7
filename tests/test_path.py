"""Paths: closed forms, nearest point against brute force, joints, spline arc length, tracking."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from passivebot.path import (
    Arc,
    CompositePath,
    Line,
    OrientationProfile,
    Path,
    Spline,
    from_waypoints,
    loop_path,
    paper_path,
    slalom_path,
)

SPLINE_PTS = [[0.0, 0.0], [1.0, 1.0], [2.0, 0.0], [3.0, 1.0], [4.0, -1.0]]


def all_paths() -> dict[str, Path]:
    return {
        "paper": paper_path(),
        "slalom": slalom_path(),
        "loop": loop_path(),
        "spline": Spline(SPLINE_PTS),
        "fillet": from_waypoints([[0, 0], [2, 0], [2, 2], [0, 3]], corner_radius=0.5),
        "polyline": from_waypoints([[0, 0], [2, 0], [2, 2], [0, 3]]),
        "cw_arc": Arc((0.0, 0.0), 2.0, 0.5, -2.5),
        "closed_spline": Spline([[0, 0], [3, 0], [3, 2], [1, 2.5], [-1, 1]], closed=True),
    }


def brute_nearest(path: Path, pts: np.ndarray, n: int = 20_001) -> tuple[np.ndarray, np.ndarray, float]:
    s = np.linspace(0.0, path.length, n)
    q = path.point(s)
    d = np.linalg.norm(q[None, :, :] - pts[:, None, :], axis=2)
    return s[d.argmin(axis=1)], d.min(axis=1), path.length / (n - 1)


# -- closed forms ------------------------------------------------------------------------------
def test_line_closed_forms_and_clamping() -> None:
    line = Line((1.0, 2.0), (4.0, 6.0))
    assert line.length == pytest.approx(5.0, abs=1e-15)
    np.testing.assert_allclose(line.point([0.0, 2.5, 5.0]), [[1, 2], [2.5, 4], [4, 6]], atol=1e-15)
    np.testing.assert_allclose(line.tangent(1.0), [0.6, 0.8], atol=1e-15)
    assert line.heading(3.0) == pytest.approx(math.atan2(4, 3), abs=1e-15)
    np.testing.assert_array_equal(line.curvature([0.0, 1.0, 5.0]), 0.0)
    # open path: s beyond the ends is clamped to the ends
    np.testing.assert_allclose(line.point([-1.0, 7.0]), [[1, 2], [4, 6]], atol=1e-15)


@pytest.mark.parametrize("sweep", [1.2, -1.2, 2 * math.pi])
def test_arc_closed_forms(sweep: float) -> None:
    c, r, a0 = np.array([1.0, -1.0]), 0.8, 0.3
    arc = Arc(c, r, a0, sweep)
    assert arc.length == pytest.approx(r * abs(sweep), abs=1e-14)
    s = np.linspace(0.0, arc.length, 7)
    sign = math.copysign(1.0, sweep)
    phi = a0 + sign * s / r
    np.testing.assert_allclose(arc.point(s), c + r * np.stack([np.cos(phi), np.sin(phi)], 1), atol=1e-14)
    np.testing.assert_allclose(arc.tangent(s), sign * np.stack([-np.sin(phi), np.cos(phi)], 1), atol=1e-14)
    np.testing.assert_allclose(arc.curvature(s), sign / r, atol=1e-14)
    # the heading turns by the sweep, continuously
    assert arc.heading(arc.length) - arc.heading(0.0) == pytest.approx(sweep, abs=1e-12)


def test_paper_path_closed_forms_and_c1_joints() -> None:
    path = paper_path()
    assert path.length == pytest.approx(3.0 + 0.75 * math.pi, abs=1e-14)
    j1, j2 = 1.5, 1.5 + 0.75 * math.pi
    np.testing.assert_allclose(path.point([0.0, j1, j2, path.length]), [[0, 0], [1.5, 0], [3, 1.5], [3, 3]], atol=1e-14)
    mid = 1.5 + 0.375 * math.pi
    np.testing.assert_allclose(path.point(mid), [1.5 + 1.5 * math.sin(math.pi / 4), 1.5 - 1.5 * math.cos(math.pi / 4)])
    np.testing.assert_allclose(path.curvature([0.7, mid, 4.9]), [0.0, 1 / 1.5, 0.0], atol=1e-14)
    np.testing.assert_allclose(path.heading([0.0, mid, path.length]), [0.0, math.pi / 4, math.pi / 2], atol=1e-14)
    for j in (j1, j2):  # C1: point and tangent continuous across each joint
        e = 1e-9
        assert np.linalg.norm(path.point(j + e) - path.point(j - e)) < 3e-9
        assert np.linalg.norm(path.tangent(j + e) - path.tangent(j - e)) < 1e-8


def test_slalom_and_loop_geometry() -> None:
    sl = slalom_path()
    assert sl.length == pytest.approx(1.2 + 1.5 * math.pi, abs=1e-12)
    assert sl.heading(sl.length) == pytest.approx(0.0, abs=1e-12)
    # each outer (half) bend shifts the line by r (1 - cos turn); the inner ones cancel
    np.testing.assert_allclose(sl.end, [1.2 + 6 * math.sin(math.pi / 4), 2 - math.sqrt(2)], atol=1e-12)
    odd = slalom_path(n_bends=3, turn=0.5, radius=2.0, lead=0.0)
    np.testing.assert_allclose(odd.end, [4 * 2.0 * math.sin(0.5), 0.0], atol=1e-12)
    lp = loop_path(width=3.0, height=2.0, corner_radius=0.5)
    assert lp.closed
    assert lp.length == pytest.approx(2 * 5.0 - (8 - 2 * math.pi) * 0.5, abs=1e-12)
    assert lp.turning == pytest.approx(2 * math.pi, abs=1e-12)
    s = np.linspace(0.0, lp.length, 13)
    np.testing.assert_allclose(lp.point(s + lp.length), lp.point(s), atol=1e-12)
    np.testing.assert_allclose(lp.heading(s + 2 * lp.length), lp.heading(s) + 4 * math.pi, atol=1e-12)
    circle = loop_path(width=2.0, height=2.0, corner_radius=1.0)
    assert circle.length == pytest.approx(2 * math.pi, abs=1e-12)
    np.testing.assert_allclose(circle.curvature(np.linspace(0, 6, 9)), 1.0, atol=1e-12)


def test_heading_is_continuous_along_every_path() -> None:
    spiral = Spline([[math.cos(a) * (1 + a / 6), math.sin(a) * (1 + a / 6)] for a in np.linspace(0, 5 * math.pi, 30)])
    paths = all_paths()
    poly = paths.pop("polyline")
    for path in [*paths.values(), spiral]:
        s = np.linspace(0.0, path.length, 4001)
        assert np.abs(np.diff(path.heading(s))).max() < 0.05, repr(path)[:60]
    # polar angle 5π plus the change of the tangent's angle to the radius, atan(r / r')
    expected = 5 * math.pi + math.atan(6 * (1 + 5 * math.pi / 6)) - math.atan(6)
    assert spiral.heading(spiral.length) - spiral.heading(0.0) == pytest.approx(expected, abs=0.1)
    # A polyline's heading steps by each corner's turn angle, never by a 2π wrap.
    np.testing.assert_allclose(
        poly.heading(poly.offsets), [0.0, math.pi / 2, math.pi - math.atan(0.5), math.pi - math.atan(0.5)]
    )


# -- nearest point -----------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(all_paths()))
def test_nearest_matches_brute_force_near_and_far(name: str) -> None:
    path = all_paths()[name]
    rng = np.random.default_rng(7)
    dense = path.point(np.linspace(0, path.length, 200))
    box_lo, box_hi = dense.min(0), dense.max(0)
    near = path.point(rng.uniform(0, path.length, 150)) + rng.normal(scale=0.2, size=(150, 2))
    far = rng.uniform(box_lo - 5.0, box_hi + 5.0, size=(150, 2))
    beyond = np.array([path.start + np.array([-1.0, -0.5]), path.end + np.array([0.7, 0.9])])
    pts = np.concatenate([near, far, beyond])
    s = path.nearest(pts)
    assert np.all((s >= 0.0) & (s <= path.length))
    d = np.linalg.norm(path.point(s) - pts, axis=1)
    _, d_brute, ds = brute_nearest(path, pts)
    assert np.all(d <= d_brute + 1e-12)  # never worse than any sample
    assert np.all(d_brute - d <= ds)  # and as good as the true minimum


def test_nearest_beyond_ends_and_at_the_arc_centre() -> None:
    path = paper_path()
    assert path.nearest([-1.0, 0.3]) == 0.0
    assert path.nearest([3.5, 4.0]) == pytest.approx(path.length, abs=1e-14)
    # The arc centre is 1.5 m from the whole arc and from both lines' ends: any answer at 1.5 m.
    s = path.nearest([1.5, 1.5])
    assert np.linalg.norm(path.point(s) - [1.5, 1.5]) == pytest.approx(1.5, abs=1e-12)
    arc = Arc((0.0, 0.0), 1.0, 0.0, 1.0)
    assert np.linalg.norm(arc.point(arc.nearest([0.0, 0.0]))) == pytest.approx(1.0, abs=1e-14)
    # Behind the arc's gap, the nearer end wins.
    assert arc.nearest([math.cos(3.0), math.sin(3.0)]) == pytest.approx(1.0, abs=1e-14)
    assert arc.nearest([math.cos(4.0), math.sin(4.0)]) == 0.0


def test_project_record_and_lateral_sign() -> None:
    path = paper_path()
    pts = np.array([[0.5, 0.2], [0.5, -0.3], [1.5 + 1.0, 1.5 - 1.0]])
    pr = path.project(pts)
    np.testing.assert_allclose(pr.s, [0.5, 0.5, 1.5 + 1.5 * math.pi / 4], atol=1e-14)
    # left of the path (towards the turn centre on the arc) is positive
    r_in = math.sqrt(2.0)
    np.testing.assert_allclose(pr.lateral_error, [0.2, -0.3, 1.5 - r_in], atol=1e-14)
    np.testing.assert_allclose(pr.distance, np.abs(pr.lateral_error), atol=1e-14)
    np.testing.assert_allclose(pr.curvature, [0.0, 0.0, 1 / 1.5], atol=1e-14)
    np.testing.assert_allclose(pr.heading, [0.0, 0.0, math.pi / 4], atol=1e-14)
    one = path.project([0.5, 0.2])
    assert one.s.shape == () and one.point.shape == (2,)


@pytest.mark.parametrize("name", ["paper", "slalom", "loop", "fillet", "cw_arc"])
def test_scalar_closed_forms_agree_with_the_vectorised_search(name: str) -> None:
    # Lines and arcs answer tracking queries with plain-float closed forms; they must agree
    # with the vectorised implementation on any sub-interval.
    path = all_paths()[name]
    assert path._has_scalar
    rng = np.random.default_rng(5)
    pts = rng.uniform(-3, 6, (300, 2))
    lo = rng.uniform(0, path.length, 300)
    hi = np.minimum(lo + rng.uniform(0, 2.0, 300), path.length)
    s_vec = path._nearest_on(pts, lo, hi)
    for i in range(300):
        s, d2 = path._nearest_on_scalar(float(pts[i, 0]), float(pts[i, 1]), float(lo[i]), float(hi[i]))
        d_vec = float(np.sum((path.point(s_vec[i]) - pts[i]) ** 2))
        assert d2 == pytest.approx(d_vec, abs=1e-12)
        assert lo[i] <= s <= hi[i]
        assert float(np.sum((path.point(s) - pts[i]) ** 2)) == pytest.approx(d2, abs=1e-12)


@pytest.mark.parametrize("name", list(all_paths()))
def test_scalar_twins_are_bit_identical_to_the_array_path(name: str) -> None:
    # A float s (or an ndarray point with a float hint) takes plain-float shortcuts; they must
    # give exactly what the array code gives.
    path = all_paths()[name]
    rng = np.random.default_rng(8)
    for s in [0.0, path.length, *rng.uniform(-1.0, 2.5 * path.length, 40).tolist()]:
        for f in (path.point, path.tangent, path.heading, path.curvature):
            np.testing.assert_array_equal(f(float(s)), f(np.array([s]))[0])
    for _ in range(40):
        p = rng.uniform(-2.0, 5.0, 2)
        hint = float(rng.uniform(0.0, path.length))
        assert float(path.nearest(p, hint)) == float(path.nearest(p[None, :], np.array([hint]))[0])


def test_hint_keeps_tracking_where_the_global_nearest_jumps() -> None:
    # A hairpin: two long legs 0.4 m apart.
    path = from_waypoints([[0, 0], [3, 0], [3, 0.4], [0, 0.4]], corner_radius=0.2)
    p = np.array([1.5, 0.22])  # 0.22 m from the first leg, 0.18 m from the second
    s_global = path.nearest(p)
    assert path.point(s_global)[1] == pytest.approx(0.4)  # the global answer is the other leg
    assert path.nearest(p, s_hint=1.4) == pytest.approx(1.5, abs=1e-12)  # the hint keeps the first
    # a point sliding along the first leg, nearer to the second one all the way
    s = 0.0
    for x in np.linspace(0.1, 2.7, 120):
        s = float(path.nearest([x, 0.22], s_hint=s))
        assert s == pytest.approx(x, abs=1e-12)
        assert path.point(path.nearest([x, 0.22]))[1] == pytest.approx(0.4)


@pytest.mark.parametrize("name", ["slalom", "loop", "fillet", "spline"])
def test_tracking_a_moving_point_never_jumps(name: str) -> None:
    path = all_paths()[name]
    rng = np.random.default_rng(3)
    laps = 2.5 if path.closed else 1.0
    true_s = np.linspace(0.0, laps * path.length, 500)
    step = true_s[1] - true_s[0]
    normal = np.array([[0, -1], [1, 0]]) @ path.tangent(true_s).T
    pts = path.point(true_s) + (0.04 * rng.uniform(-1, 1, true_s.size))[:, None] * normal.T
    s, track = 0.0, []
    for p in pts:
        s = float(path.nearest(p, s_hint=s))
        track.append(s)
    track_arr = np.array(track)
    assert np.max(np.abs(np.diff(track_arr))) < 2 * step + 0.1  # bounded by the lateral wiggle
    assert track_arr[-1] == pytest.approx(true_s[-1], abs=0.05)  # progress beyond one lap counted


def test_closed_nearest_without_hint_is_in_first_lap() -> None:
    lp = loop_path()
    s = lp.nearest(lp.point(np.linspace(0, lp.length, 50, endpoint=False)))
    assert np.all((s >= 0) & (s < lp.length))
    np.testing.assert_allclose(s, np.linspace(0, lp.length, 50, endpoint=False), atol=1e-12)
    # with a hint just before the end of lap 1, the start point maps to lap 2
    assert lp.nearest(lp.start, s_hint=lp.length - 0.1) == pytest.approx(lp.length, abs=1e-12)
    assert lp.nearest(lp.point(0.05), s_hint=-0.1) == pytest.approx(0.05, abs=1e-12)


# -- splines -----------------------------------------------------------------------------------
def test_spline_arc_length_against_numerical_integration() -> None:
    sp = Spline(SPLINE_PTS)
    u = sp._cs.x

    def speed(v: float) -> float:
        return float(np.hypot(*sp._d1(v)))

    total = sum(quad(speed, u[i], u[i + 1], epsabs=1e-14, epsrel=1e-13, limit=200)[0] for i in range(4))
    assert sp.length == pytest.approx(total, abs=1e-11)
    s = np.linspace(0.0, sp.length, 501)
    np.testing.assert_allclose(sp.s_of_u(sp.u_of_s(s)), s, atol=1e-12)
    # unit speed: |dp/ds| = 1 by central differences
    h = 1e-5
    speed = np.linalg.norm(sp.point(s[1:-1] + h) - sp.point(s[1:-1] - h), axis=1) / (2 * h)
    np.testing.assert_allclose(speed, 1.0, atol=1e-8)
    # the spline passes through its waypoints
    np.testing.assert_allclose(sp.point(sp.s_of_u(u)), SPLINE_PTS, atol=1e-12)


def test_spline_curvature_against_a_circle() -> None:
    a = np.linspace(0.0, math.pi, 40)
    sp = Spline(np.stack([2 * np.cos(a), 2 * np.sin(a)], 1))
    s = np.linspace(0.3 * sp.length, 0.7 * sp.length, 21)
    np.testing.assert_allclose(sp.curvature(s), 0.5, atol=1e-3)  # interpolation error, not ours
    assert sp.length == pytest.approx(2 * math.pi, abs=1e-4)
    # tangent agrees with the numerical derivative of the point
    h = 1e-6
    fd = (sp.point(s + h) - sp.point(s - h)) / (2 * h)
    np.testing.assert_allclose(sp.tangent(s), fd, atol=1e-7)


def test_closed_spline_is_c2_across_the_closure_and_tracks_over_laps() -> None:
    a = np.linspace(0.0, 2 * math.pi, 9)[:-1]
    sp = Spline(np.stack([2 * np.cos(a), np.sin(a)], 1), closed=True)  # an ellipse-like loop
    assert sp.closed
    assert sp.turning == pytest.approx(2 * math.pi, abs=1e-9)
    e = 1e-7
    for f in (sp.point, sp.tangent):
        assert np.linalg.norm(f(sp.length - e) - f(e)) < 1e-6  # continuous where it closes
    assert sp.curvature(sp.length - e) == pytest.approx(float(sp.curvature(e)), abs=1e-5)  # C2
    np.testing.assert_allclose(sp.point(sp.length + 0.3), sp.point(0.3), atol=1e-12)
    s, true_s = 0.0, np.linspace(0.0, 2.2 * sp.length, 300)
    for q in sp.point(true_s):
        s = float(sp.nearest(q, s_hint=s))
    assert s == pytest.approx(true_s[-1], abs=1e-9)
    with pytest.raises(
        ValueError, match=re.escape("waypoints: a closed spline needs at least 3 distinct points, got 2")
    ):
        Spline([[0, 0], [1, 0]], closed=True)


def test_from_waypoints_polyline_and_fillets() -> None:
    pts = [[0, 0], [2, 0], [2, 2], [0, 3]]
    poly = from_waypoints(pts)
    assert poly.length == pytest.approx(2 + 2 + math.sqrt(5), abs=1e-14)
    np.testing.assert_allclose(poly.point(poly.offsets), pts, atol=1e-14)
    r = 0.5
    fil = from_waypoints(pts, corner_radius=r)
    turn2 = math.pi - math.atan2(1, 2) - math.pi / 2  # heading change at the second corner
    cuts = r * math.tan(math.pi / 4) * 2 + r * math.tan(turn2 / 2) * 2
    assert fil.length == pytest.approx(poly.length - cuts + r * (math.pi / 2 + turn2), abs=1e-12)
    for j in fil.offsets[1:-1]:
        assert np.linalg.norm(fil.tangent(j + 1e-9) - fil.tangent(j - 1e-9)) < 1e-8
    assert fil.curvature(fil.offsets[1] + 0.1) == pytest.approx(1 / r)
    # collinear waypoints need no arc
    straight = from_waypoints([[0, 0], [1, 0], [2, 0]], corner_radius=0.3)
    assert straight.length == pytest.approx(2.0)


# -- hypothesis properties ---------------------------------------------------------------------
PROPS = {"paper": paper_path(), "slalom": slalom_path(), "loop": loop_path(), "spline": Spline(SPLINE_PTS)}


@settings(max_examples=60, deadline=None)
@given(
    name=st.sampled_from(sorted(PROPS)),
    x=st.floats(-4, 8),
    y=st.floats(-4, 6),
    samples=st.lists(st.floats(0, 1), min_size=1, max_size=20),
)
def test_property_nearest_no_farther_than_any_point(name: str, x: float, y: float, samples: list[float]) -> None:
    path = PROPS[name]
    p = np.array([x, y])
    d_best = np.linalg.norm(path.point(path.nearest(p)) - p)
    d_samples = np.linalg.norm(path.point(np.array(samples) * path.length) - p, axis=1)
    assert np.all(d_best <= d_samples + 1e-12)


@settings(max_examples=60, deadline=None)
@given(name=st.sampled_from(sorted(PROPS)), frac=st.floats(0, 1))
def test_property_point_of_nearest_of_point_is_identity(name: str, frac: float) -> None:
    path = PROPS[name]
    q = path.point(frac * path.length)
    np.testing.assert_allclose(path.point(path.nearest(q)), q, atol=1e-9)


# -- orientation profiles ----------------------------------------------------------------------
def test_orientation_profiles() -> None:
    path = paper_path()
    s = np.array([0.0, 2.0, 5.0])
    np.testing.assert_array_equal(OrientationProfile.tangent().desired_heading(path, s), path.heading(s))
    np.testing.assert_allclose(OrientationProfile.constant_offset(0.3).desired_heading(path, s), path.heading(s) + 0.3)
    tab = OrientationProfile.table([0.0, 2.0, 4.0], [0.0, 1.0, 0.5])
    np.testing.assert_allclose(tab.desired_heading(path, [-1.0, 1.0, 3.0, 9.0]), [0.0, 0.5, 0.75, 0.5])
    lp = loop_path()
    lap = OrientationProfile.table([0.0, lp.length], [0.0, 2 * math.pi])
    np.testing.assert_allclose(lap.desired_heading(lp, [lp.length / 2, 1.5 * lp.length]), [math.pi, 3 * math.pi])


# -- validation --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: Line((0, 0), (0, 0)), "end: must differ from start (zero-length line), got [0., 0.]"),
        (lambda: Line((0, np.nan), (1, 0)), "start: must be finite, got [ 0. nan]"),
        (lambda: Arc((0, 0), 0.0, 0.0, 1.0), "radius: must be > 0, got 0.0"),
        (lambda: Arc((0, 0), -1.0, 0.0, 1.0), "radius: must be > 0, got -1.0"),
        (lambda: Arc((0, 0), 1.0, 0.0, 0.0), "sweep: must satisfy 0 < |sweep| <= 2*pi, got 0.0"),
        (lambda: Spline([[0, 0]]), "waypoints: need at least 2 points, got 1"),
        (lambda: Spline([[0, 0], [1, 0], [1, 0]]), "waypoints: consecutive points 1 and 2 coincide at [1., 0.]"),
        (lambda: from_waypoints([[0, 0], [1, 1], [1, 1]]), "points: consecutive points 1 and 2 coincide at [1., 1.]"),
        (lambda: from_waypoints([[0, 0], [1, 0]], corner_radius=0.0), "corner_radius: must be > 0, got 0.0"),
        (
            lambda: from_waypoints([[0, 0], [1, 0], [1, 1]], corner_radius=2.0),
            "corner_radius: 2.0 is too large for the line from waypoint 0 to 1 (needs 2 m, has 1 m)",
        ),
        (
            lambda: from_waypoints([[0, 0], [1, 0], [0, 0]], corner_radius=0.1),
            "points: the path reverses at waypoint 1 [1., 0.]; it cannot be rounded",
        ),
        (
            lambda: CompositePath([Line((0, 0), (1, 0)), Line((1, 0.1), (2, 0))]),
            "segments[1]: start must join the end of segments[0] within 1e-09 m, gap 0.1 m",
        ),
        (
            lambda: CompositePath([Line((0, 0), (1, 0)), Line((1, 0), (2, 0))], closed=True),
            "closed: the end must join the start within 1e-09 m, gap 2 m",
        ),
        (lambda: CompositePath([]), "segments: need at least one segment, got none"),
        (lambda: loop_path(corner_radius=1.5), "corner_radius: must be <= min(width, height) / 2 = 1.0, got 1.5"),
        (lambda: paper_path().point(np.nan), "s: must be finite, got nan"),
        (lambda: paper_path().nearest([np.inf, 0.0]), "p: must be finite, got [inf  0.]"),
        (lambda: paper_path().nearest([1.0, 0.0], 1.0, window=0.0), "window: must be > 0, got 0.0"),
        (
            lambda: OrientationProfile.table([0.0, 1.0, 1.0], [0, 0, 0]),
            "s: must be strictly increasing, got s[2] = 1.0 after 1.0",
        ),
    ],
)
def test_bad_arguments_raise_exact_messages(make, message: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match="^" + re.escape(message) + "$"):
        make()


@pytest.mark.parametrize("name", sorted(all_paths()))
def test_sample_points_are_the_points_at_evenly_spaced_lengths_and_a_fresh_copy(name: str) -> None:
    path = all_paths()[name]
    for n in (2, 200, 377, *range(3, 13)):  # more sizes than are kept
        want = np.asarray(path.point(np.linspace(0.0, path.length, n)), dtype=float)
        first = path.sample_points(n)
        assert first.tobytes() == want.tobytes()
        first[:] = 99.0  # the caller's own array: the next call is not changed
        again = path.sample_points(n)
        assert again.tobytes() == want.tobytes() and again is not first
