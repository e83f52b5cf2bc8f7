"""The compiled velocity step (``_fast/brake_kernels``) against the numpy + LAPACK + daqp reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

import passivebot.plant.brake_qp as bq
import passivebot.plant.stepper as st
from passivebot._fast import ENABLED
from passivebot._fast import brake_kernels as bk
from passivebot.plant import Plant, PlantParams, RobotParams

pytestmark = pytest.mark.skipif(not ENABLED, reason="numba disabled: the reference is the only path")


def _plant(n: int) -> Plant:
    ang = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    att = tuple((0.9 * math.cos(a), 0.4 * math.sin(a)) for a in ang)
    return Plant(PlantParams(robots=tuple(RobotParams() for _ in range(n)), attachments=att, handles=((-1.0, 0.0),)))


def _levels(rng: np.random.Generator, shape: tuple[int, int], kind: str) -> np.ndarray:
    if kind == "zero":
        return np.zeros(shape)
    if kind == "stuck":  # far above any impulse a step needs: every wheel held
        return np.full(shape, 5.0)
    if kind == "slipping":  # far below: every wheel slips
        return rng.uniform(1e-6, 1e-4, shape)
    c = rng.uniform(0.0, 0.2, shape)
    if kind == "released":
        c[rng.random(shape) < 0.4] = 0.0
    return c


KINDS = ("zero", "stuck", "slipping", "released", "random")


def _compare(plant: Plant, q: np.ndarray, v: np.ndarray, c: np.ndarray, f: np.ndarray) -> bool:
    """Compiled vs reference on one step; False if the compiled step fell back to the reference."""
    m, h = plant.model, plant.params.dt
    out = st._compiled_step(m, q, v, c, f, h)
    ref = st.reference_step(m, q, v, c, f, h)
    if out is None:
        return False
    scale = max(float(np.abs(ref.velocity).max()), float(np.abs(ref.free_velocity).max()), 1e-300)
    np.testing.assert_array_equal(out.sticking, ref.sticking)
    np.testing.assert_allclose(out.free_velocity, ref.free_velocity, rtol=1e-12, atol=1e-12 * scale)
    np.testing.assert_allclose(out.velocity, ref.velocity, rtol=1e-12, atol=1e-12 * scale)
    wscale = max(float(np.abs(ref.wheel_speeds).max()), 1e-300)
    np.testing.assert_allclose(out.wheel_speeds, ref.wheel_speeds, rtol=1e-12, atol=1e-12 * wscale)
    b = h * c.reshape(-1)
    assert np.all(np.abs(out.impulses) <= b)
    slip = ~ref.sticking
    np.testing.assert_array_equal(out.impulses[slip], ref.impulses[slip])  # exactly -b sgn
    # Stuck impulses are daqp's x, unpolished: equal to the QP's conditioning, and they do no work.
    np.testing.assert_allclose(out.impulses, ref.impulses, rtol=0, atol=1e-5 * max(float(b.max(initial=0.0)), 1e-300))
    for name in ("metric_energy_free", "metric_energy_post", "human_work", "brake_dissipation",
                 "rolling_dissipation", "joint_dissipation"):
        a, r = getattr(out, name), getattr(ref, name)
        e = max(ref.metric_energy_free, abs(ref.human_work), 1e-300)
        assert abs(a - r) <= 1e-12 * e + 1e-12 * abs(r), (name, a, r)
    return True


def test_constants_are_brake_qps() -> None:
    assert bk.REGULARISATION == bq.REGULARISATION
    assert bk.RANK_CUT == bq._RANK_CUT
    assert bk.NOISE == bq._NOISE
    assert bk.PRIMAL_TOL == bq.PRIMAL_TOL


@pytest.mark.parametrize("n", [2, 3, 4, 8])
def test_random_states_agree_with_the_reference(n: int) -> None:
    plant = _plant(n)
    rng = np.random.default_rng(100 + n)
    N, shape = plant.model.N, (n, plant.model.k)
    done = fell_back = 0
    for trial in range(60):
        q = np.concatenate([rng.uniform(-2, 2, 2), rng.uniform(-math.pi, math.pi, 1 + n)])
        v = rng.normal(0.0, [0.5, 0.5, 0.5] + [1.0] * n)
        if trial % 7 == 0:
            v[:] = 0.0  # at rest: held wheels, cancellation to exactly 0
        c = _levels(rng, shape, KINDS[trial % len(KINDS)])
        f = rng.normal(0.0, 20.0, (1, 2))
        assert v.shape == (N,)
        if _compare(plant, q, v, c, f):
            done += 1
        else:
            fell_back += 1
    assert fell_back == 0, fell_back  # the exact tolerance leaves nothing to daqp's path


def test_all_stuck_locks_every_dof_exactly() -> None:
    plant = _plant(2)
    q = np.array([0.1, -0.2, 0.3, 0.2, -0.4])
    v = 1e-4 * np.array([1.0, -2.0, 0.5, 1.0, -1.0])
    c = np.full((2, 3), 5.0)
    f = np.zeros((1, 2))
    out = st._compiled_step(plant.model, q, v, c, f, plant.params.dt)
    assert out is not None and out.sticking.all()
    assert _compare(plant, q, v, c, f)
    # Six dependent stuck rows on five DOF: the pivoted factorisation finds rank 5, v+ = 0.
    assert np.array_equal(out.velocity, np.zeros(5))
    assert np.array_equal(out.wheel_speeds, np.zeros(6))


def test_recorded_stick_slip_run_agrees() -> None:
    # A run that stays in stick-slip (the bench's): the partition changes every few steps.
    for n in (2, 8):
        plant = _plant(n)
        s = plant.reset()
        fell_back = 0
        for _ in range(300):
            t = s.t
            cmd = np.clip(0.05 + 0.04 * np.sin(3 * t + np.arange(3 * n).reshape(n, 3)), 0.0, 5.6)
            f = np.array([[12.0 * n * (1 + math.sin(2 * t)), 4.0 * n * math.cos(1.5 * t)]])
            if not _compare(plant, np.asarray(s.q), np.asarray(s.v), cmd, f):
                fell_back += 1
            s = plant.step(s, cmd, f)
        assert fell_back == 0, (n, fell_back)


def _kernel_args(plant: Plant, q: np.ndarray, v: np.ndarray, c: np.ndarray,
                 guess: np.ndarray | None = None) -> tuple[object, ...]:
    m = plant.model
    consts = st._constants(m)
    nf, ni = consts[-1]
    N, k = m.N, m.n * m.k
    outs = (np.empty(N), np.empty(N), np.empty(k), np.empty(k), np.empty(k, dtype=bool), np.empty(6), np.zeros(nf),
            np.zeros(ni, dtype=np.int64), np.full(k, bk.NO_GUESS, dtype=np.int64) if guess is None else guess.copy())
    return (q, v, c.reshape(-1), np.array([[5.0, -3.0]]), plant.params.dt, *consts[:10], *outs)


def _interpreted(monkeypatch: pytest.MonkeyPatch) -> object:
    """``velocity_step_counted`` with every kernel it calls interpreted (their ``py_func``)."""
    from passivebot._fast import plant_kernels as pk

    scopes = []
    for mod in (bk, pk):
        for name, fn in list(vars(mod).items()):
            if hasattr(fn, "py_func") and getattr(fn, "py_func", fn) is not fn:
                monkeypatch.setattr(bk, name, fn.py_func, raising=False)
                if fn.py_func.__globals__ is not vars(mod):
                    scopes.append(fn.py_func.__globals__)  # a specialised copy's own (box_qp_6)
    for scope in scopes:
        for name, fn in list(scope.items()):
            if hasattr(fn, "py_func") and getattr(fn, "py_func", fn) is not fn:
                monkeypatch.setitem(scope, name, fn.py_func)
    return bk.velocity_step_counted


def test_interpreted_kernel_equals_compiled_bit_for_bit(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(7)
    cases, results = [], []
    for n in (2, 3):
        plant = _plant(n)
        guess = np.full(3 * n, bk.NO_GUESS, dtype=np.int64)
        for kind in KINDS * 2:  # the second round warm (the guess of the previous state)
            q = np.concatenate([rng.uniform(-1, 1, 2), rng.uniform(-math.pi, math.pi, 1 + n)])
            v = rng.normal(0.0, 0.3, n + 3)
            c = _levels(rng, (n, 3), kind)
            a = _kernel_args(plant, q, v, c, guess)
            e = _kernel_args(plant, q, v, c, guess)
            sa = bk.velocity_step_kernel(*a)
            se, ie = bk.velocity_step_counted(*e)
            assert sa == se
            cases.append(_kernel_args(plant, q, v, c, guess))
            results.append((se, ie, a[15:], e[15:]))
            guess = np.asarray(a[-1])
    interpreted = _interpreted(monkeypatch)  # compiled code first: numba must not compile under the patch
    for args, (se, ie, a, e) in zip(cases, results, strict=True):
        sb, ib = interpreted(*args)
        assert sb == se and ib == ie
        for x, y, z in zip(a, args[15:], e, strict=True):
            assert np.array_equal(x, y) and np.array_equal(x, z)


def test_box_qp_follows_daqps_path() -> None:
    # Same partition and the same iteration count as daqp on the stick-slip QPs.
    import daqp

    plant = _plant(2)
    m, h = plant.model, plant.params.dt
    s = plant.reset()
    checked = 0
    for _ in range(200):
        cmd = np.clip(0.05 + 0.04 * np.sin(3 * s.t + np.arange(6).reshape(2, 3)), 0.0, 5.6)
        f = np.array([[24.0 * (1 + math.sin(2 * s.t)), 8.0 * math.cos(1.5 * s.t)]])
        asm = m.assemble(s.q, s.v)
        A = asm.mass_matrix + h * m.damping_matrix(asm.wheel_map)
        X = bq.spd_solve(A, np.column_stack([asm.mass_matrix @ s.v + h * (m.human_generalized_force(s.q, f)
                                                                          - asm.velocity_terms), asm.wheel_map.T]))
        W = asm.wheel_map
        H = W @ X[:, 1:]
        H = 0.5 * (H + H.T)
        g = W @ X[:, 0]
        b = h * cmd.reshape(-1)
        Hr = H.copy()
        Hr.flat[:: H.shape[0] + 1] += bq.REGULARISATION * H.diagonal().max()
        _, _, flag, info = daqp.solve(Hr, g, np.zeros((0, 6)), b.copy(), -b, primal_tol=bq.PRIMAL_TOL * b.max())
        x, side = np.empty(6), np.empty(6, dtype=np.int64)
        status, iters = bk.box_qp(H, g, b, 6, bq.REGULARISATION, x, side, np.empty(200), np.empty(12, dtype=np.int64),
                                  False)
        if status == bk.OK:
            assert flag == 1
            assert np.array_equal(side, np.sign(info["lam"]).astype(np.int64))
            assert iters == info["iterations"]
            checked += 1
        # box_qp_6 (the same source compiled for m = 6): the same path and bits, cold and warm
        # (from the partition found, and from one with a wheel moved to the other side).
        for warm, guess in ((False, side), (True, side), (True, np.roll(side, 1))):
            x6, side6 = np.zeros(6), guess.copy()
            x1, side1 = np.zeros(6), guess.copy()
            got = bk.box_qp_6(H, g, b, 6, bq.REGULARISATION, x6, side6, np.empty(200), np.empty(12, dtype=np.int64),
                              warm)
            want = bk.box_qp(H, g, b, 6, bq.REGULARISATION, x1, side1, np.empty(200), np.empty(12, dtype=np.int64),
                             warm)
            assert got == want and x6.tobytes() == x1.tobytes() and np.array_equal(side6, side1)
        s = plant.step(s, cmd, f)
    assert checked == 200


def test_pivoted_cholesky_matches_lapack() -> None:
    from scipy.linalg import lapack

    rng = np.random.default_rng(3)
    for r, rank in ((6, 5), (6, 3), (4, 4), (24, 8), (1, 1)):
        G = rng.normal(size=(r, rank))
        Hs = G @ G.T
        tol = bk.RANK_CUT * Hs.diagonal().max()
        c, piv, lrank, _ = lapack.dpstrf(Hs, tol=tol, lower=1)
        C = Hs.copy()
        p = np.empty(r, dtype=np.int64)
        got = bk.pivoted_cholesky(C, r, tol, p, np.empty(2 * r))
        assert got == lrank == rank
        assert np.array_equal(p[:got], piv[:got] - 1)
        np.testing.assert_allclose(np.tril(C)[:, :got], np.tril(c)[:, :got], rtol=1e-10, atol=1e-12)
    assert bk.pivoted_cholesky(np.zeros((3, 3)), 3, 0.0, np.empty(3, dtype=np.int64), np.empty(6)) == 0


def test_paper_run_metrics_equal_the_reference(monkeypatch: pytest.MonkeyPatch) -> None:
    from passivebot.scenario import load_scenario
    from passivebot.sim import simulate

    scenario = load_scenario("paper")
    fast = simulate(scenario)
    monkeypatch.setattr(st, "_compiled_step", lambda *a, **k: None)
    ref = simulate(scenario)
    # Measured: the headline metrics within 5e-13 relative (rounding, accumulated over 21 750 steps).
    for key in ("rms_position_error_m", "max_position_error_m", "rms_orientation_error_deg", "human_work_J",
                "mean_human_force_N", "mean_assist_force_N", "time_to_finish_s", "peak_brake_deceleration_mps2",
                "infeasible_fraction"):
        assert fast.metrics[key] == pytest.approx(ref.metrics[key], rel=1e-9, abs=0.0), key


def _stick_slip(n: int, steps: int) -> tuple[Plant, list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]]:
    """The bench's stick-slip run: (q, v, levels, force) per step."""
    plant = _plant(n)
    s = plant.reset()
    rec = []
    for _ in range(steps):
        t = s.t
        cmd = np.clip(0.05 + 0.04 * np.sin(3 * t + np.arange(3 * n).reshape(n, 3)), 0.0, 5.6)
        f = np.array([[12.0 * n * (1 + math.sin(2 * t)), 4.0 * n * math.cos(1.5 * t)]])
        rec.append((np.asarray(s.q), np.asarray(s.v), cmd, f))
        s = plant.step(s, cmd, f)
    return plant, rec


def _run_kernel(plant: Plant, q: np.ndarray, v: np.ndarray, c: np.ndarray, f: np.ndarray,
                guess: np.ndarray) -> tuple[int, int, tuple[np.ndarray, ...]]:
    m = plant.model
    consts = st._constants(m)
    nf, ni = consts[-1]
    N, k = m.N, m.n * m.k
    outs = (np.empty(N), np.empty(N), np.empty(k), np.empty(k), np.empty(k, dtype=bool), np.empty(6), np.zeros(nf),
            np.zeros(ni, dtype=np.int64))
    status, iters = bk.velocity_step_counted(q, v, c.reshape(-1), f, plant.params.dt, *consts[:10], *outs, guess)
    return status, iters, outs[:6]


@pytest.mark.parametrize("n", [2, 8])
def test_warm_start_equals_cold_start_on_a_recorded_run(n: int) -> None:
    plant, rec = _stick_slip(n, 300)
    k = 3 * n
    guess = np.full(k, bk.NO_GUESS, dtype=np.int64)
    hits = 0
    for q, v, c, f in rec:
        sw, iw, warm = _run_kernel(plant, q, v, c, f, guess)
        cold_guess = np.full(k, bk.NO_GUESS, dtype=np.int64)
        sc, ic, cold = _run_kernel(plant, q, v, c, f, cold_guess)
        assert sw == sc == bk.OK and ic > 0
        hits += iw == 0
        # Same partition, hence the same projection: v+, the wheel speeds and energies bit for bit
        # (only the unpolished impulses of stuck wheels may differ, by the QP's conditioning).
        assert np.array_equal(guess, cold_guess)
        assert np.array_equal(warm[4], cold[4])
        for a, b in zip(warm[:2] + warm[3:4] + warm[5:], cold[:2] + cold[3:4] + cold[5:], strict=True):
            assert np.array_equal(a, b)
        bmax = plant.params.dt * float(c.max())
        np.testing.assert_allclose(warm[2], cold[2], rtol=0, atol=1e-6 * bmax)
        # The partition written back: -1 / 0 / +1 by the impulse's side, 0 for a stuck wheel.
        np.testing.assert_array_equal(guess, np.where(cold[4], 0, np.sign(cold[2])).astype(np.int64))
    # Measured: the previous step's partition is this step's in 299 of 300 steps at n = 2, 297 at n = 8.
    assert hits >= 0.95 * len(rec), hits


def test_a_wrong_guess_is_rejected_and_a_released_brake_forgotten() -> None:
    plant, rec = _stick_slip(2, 60)
    q, v, c, f = rec[-1]
    ref_guess = np.full(6, bk.NO_GUESS, dtype=np.int64)
    _, _, ref = _run_kernel(plant, q, v, c, f, ref_guess)
    for wrong in (np.zeros(6), np.ones(6), -np.ones(6), -ref_guess):
        guess = wrong.astype(np.int64)
        status, iters, out = _run_kernel(plant, q, v, c, f, guess)
        assert status == bk.OK and iters > 0  # not the KKT partition: solved from scratch
        assert np.array_equal(guess, ref_guess) and np.array_equal(out[0], ref[0])
    c2 = c.copy()
    c2[0, 1] = 0.0
    guess = ref_guess.copy()
    status, _, out = _run_kernel(plant, q, v, c2, f, guess)
    assert status == bk.OK and guess[1] == 0 and out[2][1] == 0.0


def test_the_old_tolerance_let_stuck_wheels_exceed_their_brake() -> None:
    """daqp's default primal tolerance (1e-6 N m s) against brake_qp's (PRIMAL_TOL max b)."""
    import daqp

    plant, rec = _stick_slip(32, 200)
    m, h = plant.model, plant.params.dt
    k = 96
    worst_old = worst_new = worst_kernel = -math.inf
    for q, v, c, f in rec:
        asm = m.assemble(q, v)
        W = asm.wheel_map
        A = asm.mass_matrix + h * m.damping_matrix(W)
        X = bq.spd_solve(A, np.column_stack([asm.mass_matrix @ v + h * (m.human_generalized_force(q, f)
                                                                      - asm.velocity_terms), W.T]))
        H = W @ X[:, 1:]
        H = 0.5 * (H + H.T)
        g = W @ X[:, 0]
        b = h * c.reshape(-1)
        Hr = H.copy()
        Hr.flat[:: H.shape[0] + 1] += bq.REGULARISATION * H.diagonal().max()
        for tol in (None, bq.PRIMAL_TOL * b.max()):
            x, _, flag, info = daqp.solve(Hr, g, np.zeros((0, k)), b.copy(), -b, **({} if tol is None else
                                                                                   {"primal_tol": tol}))
            assert flag == 1
            stuck = info["lam"] == 0.0
            over = float(np.max(((np.abs(x) - b) / b)[stuck], initial=-math.inf))  # of the wheel's own bound
            if tol is None:
                worst_old = max(worst_old, over)
            else:
                worst_new = max(worst_new, over)
        xk, side = np.empty(k), np.empty(k, dtype=np.int64)
        status, _ = bk.box_qp(H, g, b, k, bq.REGULARISATION, xk, side, np.empty(3 * k * k + 6 * k),
                              np.empty(2 * k, dtype=np.int64), False)
        assert status == bk.OK
        worst_kernel = max(worst_kernel, float(np.max(((np.abs(xk) - b) / b)[side == 0], initial=-math.inf)))
    # Measured (n = 32, 200 steps): the old tolerance held a wheel needing 7.3 % more than its
    # brake's bound; with PRIMAL_TOL every stuck wheel is strictly inside it (the closest at -0.011 %).
    assert worst_old > 0.01
    assert worst_new < 0.0 and worst_kernel < 0.0


@pytest.mark.parametrize("n", [1, 2, 5])
def test_kinetic_energy_kernel_is_the_mass_matrix_form(n: int) -> None:
    """The closed loop's recorded ``T`` (no mass matrix formed) against ``½ v^T M(q) v``."""
    from passivebot._fast.plant_kernels import kinetic_energy

    m = _plant(n).model
    rng = np.random.default_rng(n)
    for _ in range(50):
        q, v = rng.normal(0.0, 2.0, n + 3), rng.normal(0.0, 1.0, n + 3)
        got = kinetic_energy(q, v, m.s, m.body_inertia, m.object_mass, m.object_inertia)
        assert got == pytest.approx(m.kinetic_energy(q, v), rel=1e-13)
        assert kinetic_energy.py_func(q, v, m.s, m.body_inertia, m.object_mass, m.object_inertia) == got


def test_solves_side_by_side_equal_one_at_a_time_bit_for_bit() -> None:
    """``cholesky_solve_columns`` interleaves the columns' substitutions; each column's arithmetic is unchanged."""
    rng = np.random.default_rng(11)
    for n, cols in ((1, 1), (5, 6), (8, 24), (3, 1)):
        G = rng.normal(size=(n, n))
        A = G @ G.T + n * np.eye(n)
        L = np.zeros((n, n))
        assert bk.cholesky(A, L, n)
        B = rng.normal(size=(n, cols))
        one = B.copy()
        for c in range(cols):
            x = np.ascontiguousarray(one[:, c])
            bk.cholesky_solve(L, n, x)
            one[:, c] = x
        both = B.copy()
        bk.cholesky_solve_columns(L, n, both, cols)
        assert np.array_equal(both, one)
        interp = B.copy()
        bk.cholesky_solve_columns.py_func(L, n, interp, cols)
        assert np.array_equal(interp, one)
        np.testing.assert_allclose(A @ one, B, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("n", [1, 2, 5])
def test_damped_step_metric_is_the_dense_sum_bit_for_bit(n: int) -> None:
    """``A = M + dt (W^T diag(rolling) W + D_joint)``: the kernel adds each robot's own wheels only
    (the other terms are exact zeros); the dense sum over every wheel in order gives the same bits,
    and the model's numpy form the same matrix to rounding."""
    from passivebot._fast.plant_kernels import step_matrices

    ang = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    robots = tuple(RobotParams(rolling_resistance=0.02 * (i + 1), joint_friction=0.3 + 0.1 * i) for i in range(n))
    att = tuple((0.9 * math.cos(a), 0.4 * math.sin(a)) for a in ang)
    m = Plant(PlantParams(robots=robots, attachments=att, handles=((-1.0, 0.0),))).model
    assert m.has_damping
    rng = np.random.default_rng(20 + n)
    dt = 1e-3
    for _ in range(20):
        q, v = rng.normal(0.0, 2.0, n + 3), rng.normal(0.0, 1.0, n + 3)
        M, A, W, _, _ = step_matrices(q, v, m.s, m.body_inertia, m.wheel_jacobians, m.object_mass,
                                      m.object_inertia, m.handles, np.zeros((1, 2)), m.rolling, m.joint_damping,
                                      dt, True)
        N = n + 3
        dense = np.empty((N, N))
        for i in range(N):
            for j in range(N):
                acc = 0.0
                for r in range(W.shape[0]):
                    acc += float(W[r, i]) * float(m.rolling[r]) * float(W[r, j])
                dense[i, j] = float(M[i, j]) + dt * (acc + float(m.joint_damping[i, j]))
        assert np.array_equal(A, dense)
        np.testing.assert_allclose(A, M + dt * m.damping_matrix(W), rtol=1e-13, atol=1e-15)


def _full_products(q: np.ndarray, v: np.ndarray, m: object) -> tuple[np.ndarray, np.ndarray]:
    """``M`` and ``W`` with every term of ``B_k``'s products summed, zeros and ones included (the
    kernel's loops before it skipped them), in Python floats."""
    n, kw = m.n, m.k  # type: ignore[attr-defined]
    N = n + 3
    M = np.zeros((N, N))
    M[0, 0] += m.object_mass  # type: ignore[attr-defined]
    M[1, 1] += m.object_mass  # type: ignore[attr-defined]
    M[2, 2] += m.object_inertia  # type: ignore[attr-defined]
    W = np.zeros((n * kw, N))
    for k in range(n):
        psi, theta = float(q[3 + k]), float(q[2])
        cp, sp = math.cos(psi), math.sin(psi)
        ct, st = math.cos(theta), math.sin(theta)
        cb, sb = ct * cp + st * sp, st * cp - ct * sp  # R(theta - psi), as the kernel forms it
        jx, jy = -float(m.s[k, 1]), float(m.s[k, 0])  # type: ignore[attr-defined]
        B = [[cp, sp, cb * jx - sb * jy, 0.0], [-sp, cp, sb * jx + cb * jy, 0.0], [0.0, 0.0, 0.0, 1.0]]
        I = m.body_inertia[k]  # type: ignore[attr-defined]
        IB = [[sum((float(I[r, j2]) * B[j2][j] for j2 in range(3)), 0.0) for j in range(4)] for r in range(3)]
        cols = (0, 1, 2, 3 + k)
        for i in range(4):
            for j in range(4):
                acc = 0.0
                for r in range(3):
                    acc += B[r][i] * IB[r][j]
                M[cols[i], cols[j]] += acc
        for w in range(kw):
            for j in range(4):
                acc = 0.0
                for r in range(3):
                    acc += float(m.wheel_jacobians[k, w, r]) * B[r][j]  # type: ignore[attr-defined]
                W[k * kw + w, cols[j]] = acc
    return M, W


@pytest.mark.parametrize("n", [1, 2, 3])
def test_step_matrices_skip_only_exact_zeros_bit_for_bit(n: int) -> None:
    """The kernel leaves out ``B_k``'s exact zeros and one: ``M`` and ``W`` keep every bit, the
    sign of each zero included (at rest, at right angles and at -0.0 the products are zeros of
    either sign), against every term summed."""
    from passivebot._fast.plant_kernels import step_matrices

    m = _plant(n).model
    rng = np.random.default_rng(40 + n)
    N = n + 3
    states = [(np.zeros(N), np.zeros(N)), (np.full(N, -0.0), np.full(N, -0.0)),
              (np.full(N, 0.5 * math.pi), np.zeros(N)), (np.array([0.0, 0.0, -0.0] + [math.pi] * n), np.ones(N))]
    states += [(rng.normal(0.0, 2.0, N), rng.normal(0.0, 1.0, N)) for _ in range(30)]
    for q, v in states:
        M, _, W, _, _ = step_matrices(q, v, m.s, m.body_inertia, m.wheel_jacobians, m.object_mass, m.object_inertia,
                                      m.handles, np.zeros((1, 2)), m.rolling, m.joint_damping, 1e-3, m.has_damping)
        M_full, W_full = _full_products(q, v, m)
        assert M.tobytes() == M_full.tobytes() and W.tobytes() == W_full.tobytes()


def test_a_guess_one_wheel_off_is_repaired_to_the_cold_partition() -> None:
    """A rejected guess is repaired (at most ``REPAIRS`` partitions) before daqp's path; the answer is the cold one."""
    plant, rec = _stick_slip(2, 60)
    tried = repaired = 0
    for q, v, c, f in rec[5::5]:
        cold_guess = np.full(6, bk.NO_GUESS, dtype=np.int64)
        _, ic, cold = _run_kernel(plant, q, v, c, f, cold_guess)
        assert ic > 0
        for w in range(6):
            for wrong in (-1, 0, 1):
                if wrong == cold_guess[w] or c.reshape(-1)[w] == 0.0:
                    continue
                guess = cold_guess.copy()
                guess[w] = wrong
                status, iters, out = _run_kernel(plant, q, v, c, f, guess)
                assert status == bk.OK and iters > 0
                assert np.array_equal(guess, cold_guess)
                for a, b in zip(out[:2] + out[3:], cold[:2] + cold[3:], strict=True):
                    assert np.array_equal(a, b)
                tried += 1
                repaired += iters <= bk.REPAIRS
    # Measured: every one of the 132 guesses is repaired: 44 in one partition, 59 in two, 29 in three.
    assert tried > 100 and repaired == tried, (tried, repaired)


@pytest.mark.parametrize("n", [1, 2, 5])
def test_wheel_dot_is_the_full_row_sum_bit_for_bit(n: int) -> None:
    """``wheel_dot`` skips the exact zeros of a wheel's row of ``W``; the full loop gives the same bits."""
    from passivebot._fast.plant_kernels import step_matrices

    m = _plant(n).model
    rng = np.random.default_rng(30 + n)
    for _ in range(20):
        q, v = rng.normal(0.0, 2.0, n + 3), rng.normal(0.0, 1.0, n + 3)
        _, _, W, _, _ = step_matrices(q, v, m.s, m.body_inertia, m.wheel_jacobians, m.object_mass, m.object_inertia,
                                      m.handles, np.zeros((1, 2)), m.rolling, m.joint_damping, 1e-3, False)
        x = rng.normal(size=n + 3)
        x[rng.integers(n + 3)] = -0.0
        for r in range(W.shape[0]):
            full = 0.0
            for j in range(n + 3):
                full += float(W[r, j]) * float(x[j])
            got = bk.wheel_dot(W, r, 3 + r // m.k, x)
            assert got == full and math.copysign(1.0, got) == math.copysign(1.0, full)
            assert bk.wheel_dot.py_func(W, r, 3 + r // m.k, x) == got
        # A row of zeros times -0.0: the loop's sum is +0.0 (0.0 + -0.0), and so is wheel_dot's.
        assert math.copysign(1.0, bk.wheel_dot(np.zeros_like(W), 0, 3, -np.ones(n + 3))) == 1.0
