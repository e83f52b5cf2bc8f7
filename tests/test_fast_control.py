"""The compiled control step gives the reference step's outputs (``passivebot.control.fast_step``).

Over recorded closed-loop observations, a controller on the fast path and one forced onto the
reference Python (``_fast = None``) must agree: equal feasibility, and every output array within
``1e-12 (1 + |reference|)``. Not always bit for bit: the reference multiplies small matrices and
vectors with ``@`` (the wheel-to-body map, ``v . t``, the PD gains, our projection's metric),
which numpy hands to BLAS, whose kernels may fuse a multiply and an add; the kernel writes the
same sums unfused, in the source's order (measured: at most ~1e-13 relative on these runs).
Everything else (path search, rotations, the pairwise sums over robots, the allocation) is the
same operations in the same order, and the compiled kernel equals its own interpreted source
bit for bit.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import passivebot._fast as fast
from passivebot import path as P
from passivebot.control import make_controller
from passivebot.control.plan import Plan
from passivebot.observation import RobotObservation
from test_fast import PATHS as FAST_PATHS

#: The tests that compare the compiled step with the reference; the others hold either way.
needs_numba = pytest.mark.skipif(not fast.ENABLED, reason="numba absent or disabled (PASSIVEBOT_NO_NUMBA)")

OUTPUTS = ("commands", "virtual_force", "brake_force", "assist")
RTOL = 1e-12
_RECORDS: dict[tuple[int, str, str], tuple[Plan, list[tuple[RobotObservation, ...]]]] = {}


def _record(n: int, name: str, steps: int = 250, variant: str = "", **overrides: Any) -> tuple[
        Plan, list[tuple[RobotObservation, ...]]]:
    """Closed-loop observations of ``name`` on the paper scenario with ``n`` robots (the
    benchmark's own recording, bench/bench_control.py), and the plan."""
    key = (n, name, variant)
    if key not in _RECORDS:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
        try:
            import bench_control
        finally:
            sys.path.pop(0)
        _RECORDS[key] = bench_control._record(n, steps, name, **overrides)  # type: ignore[assignment]
    return _RECORDS[key]


def _pair(name: str, plan: Plan, j: int) -> tuple[Any, Any]:
    fast_c, ref_c = make_controller(name, plan, j), make_controller(name, plan, j)
    ref_c._fast = None  # the reference Python step
    return fast_c, ref_c


def _assert_close(a: Any, r: Any, where: object) -> None:
    assert a.feasible == r.feasible, where
    for key in OUTPUTS:
        x, y = getattr(a, key), getattr(r, key)
        assert x.shape == y.shape and not x.flags.writeable, (where, key)
        assert np.all(np.abs(x - y) <= RTOL * (1.0 + np.abs(y))), (where, key, x, y)


def _assert_state_close(cf: Any, cr: Any, where: object) -> None:
    assert (cf._s_hint is None) == (cr._s_hint is None), where
    assert cf._estimator._last == cr._estimator._last, where
    for got, want in ((cf.last_estimate, cr.last_estimate), (cf.last_reference, cr.last_reference)):
        assert (got is None) == (want is None), where
        if want is None:
            continue
        for f in dataclasses.fields(want):
            x, y = np.asarray(getattr(got, f.name)), np.asarray(getattr(want, f.name))
            assert x.shape == y.shape and np.all(np.abs(x - y) <= RTOL * (1.0 + np.abs(y))), (where, f.name)


def _run_both(name: str, plan: Plan, record: list[tuple[RobotObservation, ...]], *, check_state: bool = True) -> int:
    """Step fast and reference controllers through ``record``; the number of fast steps."""
    pairs = [_pair(name, plan, j) for j in range(plan.n_robots)]
    fast_steps = 0
    for step, obs in enumerate(record):
        for (cf, cr), o in zip(pairs, obs, strict=True):
            _assert_close(cf.step(o), cr.step(o), (step, o.index))
            fast_steps += cf._fast is not None and cf._pending is not None
            if check_state and (step % 17 == 0 or step == len(record) - 1):
                _assert_state_close(cf, cr, (step, o.index))
    return fast_steps


@needs_numba
@pytest.mark.parametrize("n", [2, 16])
@pytest.mark.parametrize("name", ["distributed", "capacity"])
def test_fast_step_equals_the_reference_over_a_closed_loop_run(name: str, n: int) -> None:
    plan, record = _record(n, name)
    fast_steps = _run_both(name, plan, record)
    assert fast_steps == len(record) * n  # every step ran compiled, the first (no hint) too


@needs_numba
@pytest.mark.parametrize("name", ["distributed", "capacity"])
def test_fast_step_with_a_speed_limit_and_a_heading_offset(name: str) -> None:
    base, record = _record(2, name, variant="limit", **{"controller.speed_limit": 0.05})
    assert base.speed_limit is not None
    plan = dataclasses.replace(base, orientation=P.OrientationProfile.constant_offset(math.radians(12.0)))
    assert _run_both(name, plan, record) > 0
    limited = [o for obs in record for o in obs if np.hypot(*o.wheel_speeds[:2]) > 0]
    assert limited  # the run moved


class _TangentPlusSine:
    """A heading law the kernel cannot see inside: any object with heading(s) and rate(s)."""

    def __init__(self, path: Any) -> None:
        self.path = path

    def heading(self, s: Any) -> Any:
        return self.path.heading(s) + 0.1 * np.sin(s)

    def rate(self, s: Any) -> Any:
        return self.path.curvature(s) + 0.1 * np.cos(s)


def test_a_heading_profile_falls_back_to_the_reference() -> None:
    # Any heading law but the tangent (plus a constant) is the reference's.
    base, record = _record(2, "distributed")
    plan = dataclasses.replace(base, orientation=_TangentPlusSine(base.path))
    c = make_controller("distributed", plan, 0)
    c.step(record[0][0])
    assert c._fast is None
    assert _run_both("distributed", plan, record[:60]) == 0


@needs_numba
def test_the_scenarios_orientation_offset_runs_compiled() -> None:
    # build_plan gives a constant-offset OrientationProfile, which the kernel covers.
    base, record = _record(2, "distributed", variant="offset", **{"path.orientation_offset_deg": 12.0})
    assert isinstance(base.orientation, P.OrientationProfile) and base.orientation.mode == "offset"
    c = make_controller("distributed", base, 0)
    c.step(record[0][0])
    assert c._fast is not None
    assert _run_both("distributed", base, record[:60]) > 0


#: Paths of lines and arcs other than the paper's (those of tests/test_fast.py).
PATHS = {key: FAST_PATHS[key] for key in ("closed", "circle", "line", "rounded", "slalom")}


@needs_numba
@pytest.mark.parametrize("path_name", sorted(PATHS))
@pytest.mark.parametrize("name", ["distributed", "capacity"])
def test_fast_step_on_other_line_and_arc_paths(name: str, path_name: str) -> None:
    base, record = _record(2, name)
    plan = dataclasses.replace(base, path=PATHS[path_name])
    assert _run_both(name, plan, record[:120]) > 0


@pytest.mark.parametrize("name", ["distributed", "capacity"])
def test_an_uncovered_path_falls_back_to_the_reference(name: str) -> None:
    base, record = _record(2, name)
    plan = dataclasses.replace(base, path=P.Spline([(0, 0), (1.5, 0.2), (2.5, 1.2), (3, 3)]))
    c = make_controller(name, plan, 0)
    c.step(record[0][0])
    assert c._fast is None
    assert _run_both(name, plan, record[:60]) == 0


@pytest.mark.parametrize("name", ["distributed", "capacity"])
def test_without_numba_the_reference_runs(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    plan, record = _record(2, name)
    monkeypatch.setattr(fast, "ENABLED", False)
    c = make_controller(name, plan, 1)
    ref = make_controller(name, plan, 1)
    ref._fast = None
    for obs in record[:40]:
        a, r = c.step(obs[1]), ref.step(obs[1])
        assert c._fast is None
        for key in OUTPUTS:  # the very same code: bit for bit
            assert getattr(a, key).tobytes() == getattr(r, key).tobytes()
        assert a.feasible == r.feasible


@pytest.mark.parametrize("name", ["distributed", "capacity"])
def test_bad_observations_keep_the_reference_behaviour(name: str) -> None:
    plan, record = _record(2, name)
    obs = [o[0] for o in record[:80]]
    bad = {
        20: dataclasses.replace(obs[20], valid=False),
        21: dataclasses.replace(obs[21], joint_angle=math.nan),
        40: dataclasses.replace(obs[40], wheel_speeds=np.array([0.0, math.inf, 0.0])),
        50: dataclasses.replace(obs[50], wheel_speeds=obs[50].wheel_speeds.tolist()),  # not an array
        60: dataclasses.replace(obs[60], odometry=np.zeros(2)),  # wrong shape
    }
    cf, cr = _pair(name, plan, 0)
    for i, o in enumerate(obs):
        o = bad.get(i, o)
        a, r = cf.step(o), cr.step(o)
        _assert_close(a, r, i)
        _assert_state_close(cf, cr, i)
        if i in bad and i != 50:
            assert not a.feasible and not np.any(a.commands)  # released brakes
            assert cf._s_hint is None and cf.last_estimate is None


@needs_numba
def test_capacity_with_a_diagnosed_fault_in_force_takes_the_reference() -> None:
    from passivebot.control.plan import DiagnosedFault

    base, record = _record(2, "capacity")
    plan = dataclasses.replace(base, faults=(DiagnosedFault(robot=1, wheel=0, level=0.0, at=record[30][0].t),))
    obs = [o[0] for o in record[:60]]
    cf, cr = _pair("capacity", plan, 0)
    for i, o in enumerate(obs):
        _assert_close(cf.step(o), cr.step(o), i)
        assert (cf._pending is None) == (i >= 30)  # from when the fault is in force, the reference


@needs_numba
def test_the_kernel_equals_its_interpreted_source(monkeypatch: pytest.MonkeyPatch) -> None:
    from passivebot._fast import alloc_kernels as ak
    from passivebot._fast import control_kernels as ck

    for name in ("distributed", "capacity"):
        plan, record = _record(2, name)
        c = make_controller(name, plan, 0)
        c.step(record[0][0])
        f = c._fast
        args = []
        last = (record[0][0].t, record[0][0].joint_angle)
        for i, o in enumerate(r[0] for r in record[1:120]):
            hint = math.nan if i % 5 == 0 else 0.3  # nan: no hint, the global search
            args.append((o.odometry, o.wheel_speeds, o.joint_angle, o.t, last[0], last[1], True, hint))
            last = (o.t, o.joint_angle)
        compiled = []
        for a in args:
            e, res = np.zeros_like(f.scratch), np.empty(9)
            code = ck.control_step(f.consts, f.path, f.grid, f.table, *a, e, res)
            compiled.append((code, e, res))
        with monkeypatch.context() as m:  # every helper interpreted too
            for mod in (ck, ak):
                for key, fn in list(vars(mod).items()):
                    if hasattr(fn, "py_func") and key != "control_step":
                        m.setattr(mod, key, fn.py_func)
            for a, (code, e, res) in zip(args, compiled, strict=True):
                e2, res2 = np.zeros_like(f.scratch), np.empty(9)
                assert ck.control_step.py_func(f.consts, f.path.tolist(), f.grid.tolist(), f.table.tolist(), *a,
                                               e2, res2) == code
                assert e2.tobytes() == e.tobytes() and (code > 1 or res2.tobytes() == res.tobytes())


@pytest.mark.parametrize("path_name", sorted(FAST_PATHS))
def test_the_kernels_nearest_points_are_the_paths(path_name: str) -> None:
    from passivebot._fast import control_kernels as ck
    from passivebot.control.fast_step import pack_path

    path = FAST_PATHS[path_name]
    packed = pack_path(path)
    if path_name == "spline":
        assert packed is None  # not covered: the reference's
        return
    assert packed is not None
    table, grid = packed
    rng = np.random.default_rng(11)
    lo, hi = np.min(path.point(np.linspace(0, path.length, 50)), axis=0) - 1, np.max(
        path.point(np.linspace(0, path.length, 50)), axis=0) + 1
    span = 2 * path.length if path.closed else 0.3
    for p in rng.uniform(lo, hi, (300, 2)):
        s = ck._nearest_global(table, float(p[0]), float(p[1]))
        assert abs(s - float(path.nearest(p))) <= 1e-12 * (1 + path.length)
        hint = float(rng.uniform(-span, path.length + span))
        assert ck._nearest_near(table, grid, float(p[0]), float(p[1]), hint, P.DEFAULT_WINDOW) == float(
            path.nearest(p, hint))
        at = ck._path_at(table, hint)
        want = (*path.point(hint), *path.tangent(hint), float(path.heading(hint)), float(path.curvature(hint)))
        assert at == want


def test_pairwise_sum_is_numpys_order() -> None:
    from passivebot._fast.control_kernels import pairwise_sum

    rng = np.random.default_rng(5)
    for n in range(0, 129):
        a = rng.normal(size=n) * 10.0 ** rng.integers(-6, 6, n)
        assert pairwise_sum(a, 0, n) == float(np.sum(a))
        assert pairwise_sum.py_func(a.tolist(), 0, n) == float(np.sum(a))


def test_the_arc_remainder_is_pythons_bit_for_bit() -> None:
    # _mod_two_pi skips numba's divmod helper inside (-2 pi, 2 pi); it must still be x % 2 pi
    # exactly, signed zeros and the edges of its fast range included, compiled and interpreted.
    from passivebot._fast import control_kernels as ck

    two_pi = 2.0 * math.pi
    edges = [0.0, -0.0, 5e-324, -5e-324, 1e-300, -1e-300, math.pi, -math.pi, two_pi, -two_pi,
             math.nextafter(two_pi, 0.0), -math.nextafter(two_pi, 0.0), math.nextafter(two_pi, 10.0),
             -math.nextafter(two_pi, 10.0), 1e-17, -1e-17, 3 * two_pi, -3.5 * two_pi, math.inf, -math.inf]
    rng = np.random.default_rng(3)
    values = edges + list(rng.uniform(-20.0, 20.0, 2000)) + list(rng.normal(0.0, 1e-12, 200))
    for x in values:
        want = x % two_pi
        for got in (ck._mod_two_pi(x), ck._mod_two_pi.py_func(x)):
            assert (math.isnan(got) and math.isnan(want)) or (got == want and math.copysign(1.0, got) == math.copysign(
                1.0, want)), (x, got, want)
    assert math.isnan(ck._mod_two_pi(math.nan))


def test_the_packed_polygons_are_the_feasible_polygons() -> None:
    # Ours projects on the robot's packed polygons (the allocation table) in the fast path and
    # on feasible_force_polygon in the reference: the same vertices, pattern by pattern.
    import itertools

    from passivebot._fast import alloc_kernels as ak
    from passivebot.brakes import _packed_table, feasible_force_polygon

    robot = _record(2, "capacity")[0].robots[0]
    table = _packed_table(robot)
    speed = {0: 0.0, 1: 1.0, 2: -1.0}
    for idx, pattern in enumerate(itertools.product((0, 1, 2), repeat=3)):
        base = ak.FACES + ak.FACE_SIZE * idx
        m = int(table[base])
        poly = feasible_force_polygon(robot, np.array([speed[s] for s in pattern]))
        assert table[base + 1 : base + 1 + 2 * m].tobytes() == poly.ravel().tobytes(), pattern


@needs_numba
def test_a_stepped_controller_pickles_and_keeps_its_last_estimate() -> None:
    import pickle

    plan, record = _record(2, "distributed")
    c = make_controller("distributed", plan, 0)
    for o in record[:5]:
        c.step(o[0])
    est = c.last_estimate
    c.step(record[5][0])
    assert c._pending is not None
    clone = pickle.loads(pickle.dumps(c))
    assert clone.last_estimate is not None and clone.last_estimate.heading == c.last_estimate.heading
    assert est is not None and est.heading != c.last_estimate.heading
    a, b = clone.step(record[6][0]), c.step(record[6][0])
    for key in OUTPUTS:
        assert getattr(a, key).tobytes() == getattr(b, key).tobytes()


def test_a_path_is_packed_once_and_its_tables_are_read_only() -> None:
    # Every robot of every run on one path shares its packed table: the same arrays, read-only,
    # equal to a fresh pack; another path (even an equal one) gets its own.
    from passivebot.control.fast_step import _pack_path, pack_path

    path = P.paper_path()
    first, again, fresh = pack_path(path), pack_path(path), _pack_path(path)
    assert first is not None and again is not None and fresh is not None
    assert first[0] is again[0] and first[1] is again[1]
    assert all(a.tobytes() == b.tobytes() and not a.flags.writeable for a, b in zip(first, fresh, strict=True))
    other = pack_path(P.paper_path())
    assert other is not None and other[0] is not first[0]
    assert pack_path(P.Spline([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]])) is None
