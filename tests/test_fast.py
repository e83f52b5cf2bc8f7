"""Fast paths give the same results as the general code they shortcut (bit for bit)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from passivebot import path as P
from passivebot.control.virtual import as_gain

PATHS = {
    "paper": P.paper_path(),
    "slalom": P.slalom_path(),
    "rounded": P.from_waypoints([(0, 0), (2, 0), (2, 2), (0, 2.5)], corner_radius=0.5),
    "closed": P.CompositePath(
        [P.Line((0, 0), (1, 0)), P.Arc((1, 1), 1, -math.pi / 2, math.pi), P.Line((1, 2), (0, 2)),
         P.Arc((0, 1), 1, math.pi / 2, math.pi)],
        closed=True,
    ),
    "circle": P.Arc((0.5, -0.2), 1.3, 0.4, -2 * math.pi),
    "line": P.Line((0, 0), (1, 2)),
    "spline": P.Spline([(0, 0), (1, 0.5), (2, 0), (3, 1)]),  # no scalar twins: the generic default
}


@pytest.mark.parametrize("name", sorted(PATHS))
def test_scalar_queries_equal_the_vectorised_ones(name: str) -> None:
    path = PATHS[name]
    rng = np.random.default_rng(3)
    L = path.length
    span = 3 * L if path.closed else 0.5
    s = np.concatenate([rng.uniform(-span, L + span, 400), [0.0, L, -0.0]])
    if isinstance(path, P.CompositePath):
        s = np.concatenate([s, path.offsets, np.nextafter(path.offsets, -1), np.nextafter(path.offsets, 9)])
    for fn in ("point", "tangent", "heading", "curvature"):
        vec = getattr(path, fn)(s)
        for i, si in enumerate(s.tolist()):
            one = getattr(path, fn)(si)
            # What the general code gives for this one value (a 1-element array) ...
            ref = getattr(path, fn)(np.array([si]))[0]
            assert one.shape == ref.shape and np.array_equal(one, ref), (fn, si)
            assert np.array_equal(getattr(path, fn)(np.float64(si)), one)
            # ... and, for closed forms, for the whole batch (a spline's Newton inversion of
            # s(u) stops on the batch's worst error, so its batches differ at 1e-13).
            if name != "spline":
                assert np.array_equal(one, vec[i]), (fn, si)


@pytest.mark.parametrize("name", sorted(set(PATHS) - {"spline"}))
def test_hinted_nearest_equals_the_array_search(name: str) -> None:
    path = PATHS[name]
    rng = np.random.default_rng(5)
    L = path.length
    pts = path.point(rng.uniform(0, L, 400)) + rng.normal(0, 0.4, (400, 2))
    hints = rng.uniform(-2 * L, 2 * L, 400) if path.closed else rng.uniform(-0.3, L + 0.3, 400)
    for p, h in zip(pts, hints, strict=True):
        fast = path.nearest(p, float(h))
        slow = path.nearest(p[None, :], np.array([h]))[0]  # a batch: the general search
        assert fast.shape == () and float(fast) == float(slow), (p, h)


def test_nearest_fast_path_still_validates() -> None:
    path = PATHS["paper"]
    with pytest.raises(ValueError, match="p: must be finite"):
        path.nearest(np.array([np.nan, 0.0]), 0.5)
    with pytest.raises(ValueError, match="s: must be finite"):
        path.point(float("inf"))


def test_math_trig_matches_numpy_here() -> None:
    # The arc twins use math.cos/sin where the vectorised hooks use numpy's: equal on this
    # platform (if a platform's libm differs, this test says so before the path tests do).
    x = np.random.default_rng(0).uniform(-20, 20, 20000)
    assert np.array_equal(np.cos(x), [math.cos(v) for v in x.tolist()])
    assert np.array_equal(np.sin(x), [math.sin(v) for v in x.tolist()])


def test_validated_gain_is_reused_and_a_writeable_copy_is_checked_again() -> None:
    g = as_gain("kp", [[2.0, 0.5], [0.5, 1.0]])
    assert as_gain("kp", g) is g
    assert np.array_equal(as_gain("kp", g.copy()), g)
    bad = np.array([[1.0, 0.0], [0.0, -1.0]])
    with pytest.raises(ValueError, match=r"kp: must be positive semi-definite, got \[\[1.0, 0.0\], \[0.0, -1.0\]\]"):
        as_gain("kp", bad)
    bad.setflags(write=False)  # read-only but never validated: still refused
    with pytest.raises(ValueError, match="positive semi-definite"):
        as_gain("kp", bad)


def _stacked(theta: object, v: object, sign: float) -> np.ndarray:
    # The original stacked form of R(theta) v and R(theta)^T v.
    th = np.asarray(theta, dtype=float)
    w = np.asarray(v, dtype=float)
    c, s = np.cos(th), sign * np.sin(th)
    return np.stack([c * w[..., 0] - s * w[..., 1], s * w[..., 0] + c * w[..., 1]], axis=-1)


def test_rotations_equal_the_stacked_form() -> None:
    from passivebot.kinematics import body_from_world, world_from_body

    rng = np.random.default_rng(2)
    for _ in range(300):
        th = float(rng.uniform(-10, 10))
        for args in ((th, rng.normal(size=2)), (np.float64(th), rng.normal(size=2)), (th, rng.normal(size=(3, 2))),
                     (rng.normal(size=3), rng.normal(size=(3, 2))), (th, [0.5, -2.0]),
                     (rng.normal(size=(4, 1)), rng.normal(size=(3, 2)))):
            for fn, sign in ((world_from_body, 1.0), (body_from_world, -1.0)):
                got, want = fn(*args), _stacked(*args, sign)
                assert got.shape == want.shape and np.array_equal(got, want)
    from passivebot.kinematics import _world_from_body

    with np.errstate(invalid="ignore"):
        assert np.isnan(_world_from_body(float("inf"), np.ones(2))).all()  # numpy's answer, not math's error
    with pytest.raises(ValueError, match="theta: must be finite, got inf"):
        world_from_body(float("inf"), np.ones(2))  # the public function rejects it first (issue 8)


# ------------------------------------------------------------------ compiled plant kernel
def _model(n: int, damped: bool) -> object:
    from passivebot.plant import Plant, PlantParams, RobotParams

    ang = np.linspace(0, 2 * math.pi, n, endpoint=False)
    robot = RobotParams(rolling_resistance=0.02, joint_friction=0.3) if damped else RobotParams()
    params = PlantParams(robots=tuple(robot for _ in range(n)),
                         attachments=tuple((0.9 * math.cos(a), 0.4 * math.sin(a)) for a in ang),
                         handles=((-1.0, 0.0), (0.3, 0.2)))
    return Plant(params)


@pytest.mark.parametrize(("n", "damped"), [(2, False), (2, True), (5, True)])
def test_step_matrices_compiled_equals_its_source_and_the_numpy_model(n: int, damped: bool) -> None:
    from passivebot._fast.plant_kernels import step_matrices

    plant = _model(n, damped)
    m = plant.model  # type: ignore[attr-defined]
    assert m.has_damping == damped
    rng = np.random.default_rng(n)
    h = 1e-3
    for _ in range(50):
        q, v, f = rng.normal(size=m.N), rng.normal(size=m.N), 20 * rng.normal(size=(2, 2))
        args = (q, v, m.s, m.body_inertia, m.wheel_jacobians, m.object_mass, m.object_inertia, m.handles, f,
                m.rolling, m.joint_damping, h, m.has_damping)
        fast = step_matrices(*args)
        for a, b in zip(fast, step_matrices.py_func(*args), strict=True):
            assert np.array_equal(a, b)  # compiled = interpreted source, bit for bit
        asm = m.assemble(q, v)
        A = asm.mass_matrix + h * m.damping_matrix(asm.wheel_map) if damped else asm.mass_matrix
        Qh = m.human_generalized_force(q, f)
        ref = (asm.mass_matrix, A, asm.wheel_map, Qh, asm.mass_matrix @ v + h * (Qh - asm.velocity_terms))
        # numpy's small matrix products sum in another order: rounding-level differences only.
        for a, b in zip(fast, ref, strict=True):
            assert np.max(np.abs(a - b)) <= 1e-14 * max(1.0, float(np.max(np.abs(b))))


def test_plant_runs_agree_with_and_without_the_kernel(monkeypatch: pytest.MonkeyPatch) -> None:
    from passivebot.plant import sensors, stepper

    def run(fast: bool) -> list[object]:
        monkeypatch.setattr(stepper, "FAST", fast)
        monkeypatch.setattr(sensors, "FAST", fast)
        plant = _model(2, True)
        s = plant.reset(v0=[0.3, 0.1, 0.2, 0.0, 0.0])  # type: ignore[attr-defined]
        out = []
        for i in range(400):  # brakes modulated around holding: stick-slip switches
            cmd = np.clip(0.4 + 0.4 * np.sin(0.03 * i + np.arange(6).reshape(2, 3)), 0, 5.6)
            f = np.array([[15.0 * (1 + math.sin(0.002 * i)), 5.0], [0.0, -3.0]])
            s = plant.step(s, cmd, f)  # type: ignore[attr-defined]
            out.append(s)
        return out

    a, b = run(True), run(False)
    sticking = sum(int(np.sum(np.abs(s.wheel_speeds) == 0.0)) for s in a)  # type: ignore[attr-defined]
    assert sticking > 0  # the test covers the stuck-wheel projection too
    for sa, sb in zip(a, b, strict=True):
        for key in ("q", "v", "torques", "wheel_speeds", "odometry"):
            assert np.max(np.abs(getattr(sa, key) - getattr(sb, key))) <= 1e-12, key
        assert abs(sa.brake_dissipation - sb.brake_dissipation) <= 1e-12  # type: ignore[attr-defined]


def test_step_energies_and_odometry_kernels_equal_their_source_and_numpy() -> None:
    from passivebot._fast.plant_kernels import odometry_step, step_energies

    plant = _model(3, True)
    m = plant.model  # type: ignore[attr-defined]
    odo = plant._odo  # type: ignore[attr-defined]
    rng = np.random.default_rng(9)
    h = 1e-3
    for _ in range(50):
        N, nk = m.N, m.n * m.k
        X = rng.normal(size=(N, N))
        A = X @ X.T + N * np.eye(N)
        vf, vp, Qh = rng.normal(size=N), rng.normal(size=N), rng.normal(size=N)
        lam, ws = rng.normal(size=nk), rng.normal(size=nk)
        args = (A, vf, vp, Qh, lam, ws, m.rolling, m.joint, h, True)
        got = step_energies(*args)
        assert got == step_energies.py_func(*args)
        # Without the quadratic forms (the closed loop's call): those two are 0, the rest the same bits.
        assert step_energies(*args, False) == (0.0, 0.0, *got[2:])
        jr = m.joint_rates(vp)
        want = (0.5 * vf @ (A @ vf), 0.5 * vp @ (A @ vp), h * Qh @ vp, -lam @ ws, h * (m.rolling @ (ws * ws)),
                h * (m.joint @ (jr * jr)))
        assert np.allclose(got, want, rtol=1e-14, atol=1e-15)
        pose, dphi = rng.normal(size=(m.n, 3)), 0.01 * rng.normal(size=(m.n, m.k))
        fast = odometry_step(pose, dphi, odo.body_from_wheels)
        assert np.array_equal(fast, odometry_step.py_func(pose, dphi, odo.body_from_wheels))
        d = (odo.body_from_wheels @ dphi[:, :, None])[:, :, 0]
        mid = pose[:, 2] + 0.5 * d[:, 2]
        want_pose = pose + np.stack([np.cos(mid) * d[:, 0] - np.sin(mid) * d[:, 1],
                                     np.sin(mid) * d[:, 0] + np.cos(mid) * d[:, 1], d[:, 2]], axis=1)
        assert np.max(np.abs(fast - want_pose)) <= 1e-15 * max(1.0, float(np.max(np.abs(pose))))


# ------------------------------------------------------------------ brake allocation kernels
def _allocation_problems(seed: int, n: int) -> tuple[object, np.ndarray, np.ndarray]:
    """A random three-wheel robot and n problems: every sign pattern, wheels at rest and at
    +-speed_eps, forces inside, on and far outside the polygons, and exact zeros."""
    import passivebot as pb

    rng = np.random.default_rng(seed)
    while True:
        try:
            robot = pb.OmniRobot(wheel_angles=tuple(np.sort(rng.uniform(0, 2 * np.pi, 3))),
                                 wheel_radius=tuple(rng.uniform(0.03, 0.1, 3)),
                                 wheel_distance=tuple(rng.uniform(0.1, 0.4, 3)),
                                 max_brake_torque=float(rng.uniform(1, 10)), speed_eps=1e-6)
            break
        except ValueError:
            continue
    w = rng.normal(0, 10, (n, 3))
    kind = rng.integers(0, 4, (n, 3))
    w[kind == 0] = 0.0
    w[kind == 1] = rng.choice([-1e-6, 1e-6, -2e-6, 2e-6], int(np.sum(kind == 1)))
    scale = robot.max_brake_torque / min(robot.radii)
    fv = rng.normal(0, scale, (n, 2)) * rng.choice([0.01, 0.3, 1.0, 10.0], (n, 1))
    fv[: n // 20] = 0.0
    return robot, w, fv


def _interpret_allocation(monkeypatch: pytest.MonkeyPatch) -> None:
    # The interpreted kernels call project_one through the module: make that the source too
    # (the compiled kernels hold their own compiled copy).
    from passivebot._fast import alloc_kernels as ak

    monkeypatch.setattr(ak, "project_one", ak.project_one.py_func)


def test_allocation_kernels_equal_their_interpreted_source(monkeypatch: pytest.MonkeyPatch) -> None:
    from passivebot._fast import alloc_kernels as ak
    from passivebot.brakes import _packed_table

    _interpret_allocation(monkeypatch)

    for seed in range(4):
        robot, w, fv = _allocation_problems(seed, 400)
        table = _packed_table(robot)  # type: ignore[arg-type]
        codes = []
        for wi, fi in zip(w, fv, strict=True):
            out, buf = np.empty(10), [0.0] * 10
            code = ak.allocate_into(table, wi, fi, out)
            assert code == ak.allocate_into.py_func(table.tolist(), wi.tolist(), fi.tolist(), buf)
            assert out.tobytes() == np.array(buf).tobytes()  # bit for bit, signed zeros too
            codes.append(code)
        assert set(codes) == {0, 1}
        outs = [np.empty((len(w), 2)), np.empty((len(w), 2)), np.empty((len(w), 3)), np.empty((len(w), 3)),
                np.empty(len(w), dtype=bool)]
        refs = [np.empty_like(o) for o in outs]
        assert ak.allocate_batch(table, w, fv, *outs) == 0
        ak.allocate_batch.py_func(table, w, fv, *refs)
        for o, r in zip(outs, refs, strict=True):
            assert o.tobytes() == r.tobytes()
        assert np.array_equal(outs[4], np.array(codes) == 1)
    bad = np.array([0.0, np.nan, 0.0])
    assert ak.allocate_into(table, bad, np.zeros(2), np.empty(10)) == -1
    assert ak.allocate_into.py_func(table.tolist(), [0.0, 0.0, 0.0], [math.inf, 0.0], [0.0] * 10) == -1


def test_allocation_does_not_depend_on_numba(monkeypatch: pytest.MonkeyPatch) -> None:
    import passivebot._fast as fast
    from passivebot.brakes import allocate_brakes

    def run(enabled: bool, seed: int) -> tuple[list[object], object]:
        monkeypatch.setattr(fast, "ENABLED", enabled)
        robot, w, fv = _allocation_problems(seed, 600)  # a new robot: its kernels are chosen afresh
        fv[::7] *= 30.0  # far outside: rounding grows with the force
        return [allocate_brakes(robot, wi, fi) for wi, fi in zip(w, fv, strict=True)], allocate_brakes(robot, w, fv)

    _interpret_allocation(monkeypatch)
    for seed in range(4):
        (one_c, batch_c), (one_i, batch_i) = run(True, seed), run(False, seed)
        for key in ("force", "assist", "torques", "commands", "feasible"):
            # The same source compiled and interpreted for one problem; the compiled batch loops
            # that code, and without numba the batch is its elementwise numpy twin: bit for bit.
            c = np.array([getattr(a, key) for a in one_c])
            assert c.tobytes() == np.array([getattr(a, key) for a in one_i]).tobytes(), (seed, key)
            assert getattr(batch_c, key).tobytes() == c.tobytes(), (seed, key)
            assert getattr(batch_i, key).tobytes() == c.tobytes(), (seed, key)


def test_one_problem_fast_path_checks_its_arguments() -> None:
    import passivebot as pb

    robot = pb.OmniRobot()
    w, fv = np.array([1.0, -2.0, 0.5]), np.array([30.0, -12.0])
    ref = pb.allocate_brakes(robot, w, fv)
    with pytest.raises(ValueError, match=r"wheel_speeds: must be finite, got \[1\.  nan 0\.5\]"):
        pb.allocate_brakes(robot, np.array([1.0, np.nan, 0.5]), fv)
    with pytest.raises(ValueError, match="virtual_force: must be finite"):
        pb.allocate_brakes(robot, w, np.array([np.inf, 0.0]))
    with pytest.raises(ValueError, match=r"wheel_speeds: must have shape \(\.\.\., 3\), got shape \(4,\)"):
        pb.allocate_brakes(robot, np.zeros(4), fv)
    # Other dtypes, lists, read-only and strided arrays take other routes to the same answer.
    ro = w.copy()
    ro.setflags(write=False)
    strided = np.repeat(w, 2)[::2]
    for args in ((ro, fv), (strided, fv), (w.tolist(), fv.tolist()), (w, fv.astype(np.float32))):
        got = pb.allocate_brakes(robot, *args)
        want = pb.allocate_brakes(robot, np.array(args[0], dtype=float), np.array(args[1], dtype=float))
        assert got.torques.tobytes() == want.torques.tobytes() and got.force.tobytes() == want.force.tobytes()
    assert pb.allocate_brakes(robot, ro, fv).torques.tobytes() == ref.torques.tobytes()
    assert ref.feasible.shape == () and ref.feasible.dtype == bool
    # Four wheels: the general exact code (no kernel).
    four = pb.OmniRobot(wheel_angles=tuple(np.deg2rad([45, 135, 225, 315])))
    assert pb.allocate_brakes(four, np.array([1.0, -2.0, 0.5, 0.0]), fv).torques.shape == (4,)


def test_a_robot_with_its_allocation_kernels_pickles_without_them() -> None:
    import copy
    import pickle

    import passivebot as pb

    robot = pb.OmniRobot(wheel_radius=0.06)
    w, fv = np.array([1.0, -2.0, 0.5]), np.array([30.0, -12.0])
    want = pb.allocate_brakes(robot, w, fv).torques
    for other in (pickle.loads(pickle.dumps(robot)), copy.deepcopy(robot)):
        assert other == robot and "_brakes_one" not in other.__dict__
        assert pb.allocate_brakes(other, w, fv).torques.tobytes() == want.tobytes()


def test_the_numba_cache_directory_follows_every_kernel_source(tmp_path: Any) -> None:
    """A change to any kernel file gives a fresh cache: numba alone would keep the closed loop's
    machine code when only a kernel it calls (in another file) changed."""
    import shutil

    import passivebot._fast as fast_pkg

    src = Path(fast_pkg.__file__).parent
    for f in src.glob("*.py"):
        shutil.copy(f, tmp_path / f.name)
    first = fast_pkg._cache_dir(str(tmp_path))
    assert first is not None and Path(first).parent == tmp_path / "__pycache__" and Path(first).is_dir()
    assert fast_pkg._cache_dir(str(tmp_path)) == first  # same sources, same directory
    with open(tmp_path / "brake_kernels.py", "a") as f:
        f.write("\n# a change in a kernel the loop calls\n")
    second = fast_pkg._cache_dir(str(tmp_path))
    assert second is not None and second != first
