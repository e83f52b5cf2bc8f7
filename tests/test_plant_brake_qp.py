"""The brake QP: KKT conditions, exact optimality against brute force, uniqueness of v+."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from passivebot.plant import PlantModel, PlantParams, RobotParams, solve_brake_impulses


def _problem(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A brake step of an n-robot plant: metric A, wheel map W, free velocity, impulse bounds."""
    rng = np.random.default_rng(seed)
    att = tuple((float(x), float(y)) for x, y in rng.uniform(-0.8, 0.8, size=(n, 2)))
    p = PlantParams(robots=tuple(RobotParams() for _ in range(n)), attachments=att)
    model = PlantModel(p)
    q = rng.normal(size=model.N)
    A = model.mass_matrix(q)
    W = model.wheel_speed_map(q)
    v_free = rng.normal(size=model.N) * (0.05, 0.01, 0.002)[seed % 3]  # slip- to stick-heavy
    h = 1e-3
    bounds = h * rng.uniform(0.0, 5.6, size=W.shape[0])
    bounds[rng.random(W.shape[0]) < 0.15] = 0.0  # some brakes released
    return A, W, v_free, bounds


def _objective(A: np.ndarray, W: np.ndarray, v_free: np.ndarray, bounds: np.ndarray, v: np.ndarray) -> float:
    d = v - v_free
    return float(0.5 * d @ A @ d + bounds @ np.abs(W @ v))


def _brute_force(A: np.ndarray, W: np.ndarray, v_free: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """The primal minimiser by enumerating stick / slip(+) / slip(-) for every braked wheel.

    For a partition, slipping wheels give fixed impulses and the stuck ones confine v to the
    null space of their rows; the partition of the true minimiser gives it, and any candidate
    is a feasible point, so the lowest objective wins.
    """
    on = np.flatnonzero(bounds > 0)
    Ainv = np.linalg.inv(A)
    best, best_f = v_free, _objective(A, W, v_free, bounds, v_free)
    for labels in itertools.product((0, 1, -1), repeat=on.size):
        lab = np.array(labels)
        slip = on[lab != 0]
        v = v_free - Ainv @ W[slip].T @ (bounds[slip] * lab[lab != 0])
        stuck = on[lab == 0]
        if stuck.size:
            _, sv, Vt = np.linalg.svd(W[stuck])
            Z = Vt[int(np.sum(sv > 1e-10 * sv[0])) :].T
            v = Z @ np.linalg.solve(Z.T @ A @ Z, Z.T @ A @ v) if Z.shape[1] else np.zeros_like(v)
        f = _objective(A, W, v_free, bounds, v)
        if f < best_f:
            best, best_f = v, f
    return best


@pytest.mark.parametrize(("n", "seed"), [(1, 0), (1, 1), (2, 2), (2, 3), (2, 4), (4, 5), (4, 6), (8, 7)])
def test_kkt_conditions_hold(n: int, seed: int) -> None:
    A, W, v_free, bounds = _problem(n, seed)
    sol = solve_brake_impulses(A, W, v_free, bounds)
    lam, ws = sol.impulses, sol.wheel_speeds
    np.testing.assert_allclose(ws, W @ sol.velocity)
    # Box: exact.
    assert np.all(np.abs(lam) <= bounds)
    assert np.all(lam[bounds == 0] == 0)
    # Stationarity A (v+ - v_f) = W^T lambda (lambda is daqp's, v+ the exact projection).
    scale = np.abs(W.T @ lam).max() + 1e-300
    np.testing.assert_allclose(A @ (sol.velocity - v_free), W.T @ lam, atol=1e-7 * scale)
    # Complementarity: stuck wheels do not turn; slipping ones carry -b sgn(phi_dot).
    speed_scale = np.abs(W @ v_free).max()
    assert np.all(np.abs(ws[sol.sticking]) <= 1e-12 * speed_scale)
    slip = ~sol.sticking & (bounds > 0)
    np.testing.assert_array_equal(np.abs(lam[slip]), bounds[slip])
    assert np.all(lam * ws <= 1e-15 * speed_scale * bounds.max())
    moving = slip & (np.abs(ws) > 1e-12 * speed_scale)
    np.testing.assert_array_equal(np.sign(lam[moving]), -np.sign(ws[moving]))


@pytest.mark.parametrize(("n", "seed"), [(1, 10), (1, 11), (2, 12), (2, 13), (2, 14)])
def test_velocity_is_the_exact_minimiser_found_by_brute_force(n: int, seed: int) -> None:
    A, W, v_free, bounds = _problem(n, seed)
    sol = solve_brake_impulses(A, W, v_free, bounds)
    ref = _brute_force(A, W, v_free, bounds)
    f_sol = _objective(A, W, v_free, bounds, sol.velocity)
    f_ref = _objective(A, W, v_free, bounds, ref)
    assert f_sol <= f_ref + 1e-15 * max(1.0, abs(f_ref))
    # Strong convexity: ½ ||v - v*||²_A <= f(v) - f(v*), so the velocities agree too.
    np.testing.assert_allclose(sol.velocity, ref, atol=1e-12)


def test_singular_hessian_still_gives_a_unique_velocity() -> None:
    # n = 4: 12 wheels on 7 DOF. Reordering the wheels changes which lambda the solver picks
    # among the optimal ones, but v+ is unique.
    A, W, v_free, _ = _problem(4, 20)
    bounds = np.full(W.shape[0], 1e-3 * 5.6)
    H = W @ np.linalg.inv(A) @ W.T
    assert np.linalg.matrix_rank(H) == A.shape[0] < W.shape[0]
    sol = solve_brake_impulses(A, W, v_free, bounds)
    perm = np.random.default_rng(0).permutation(W.shape[0])
    sol_p = solve_brake_impulses(A, W[perm], v_free, bounds[perm])
    np.testing.assert_allclose(sol_p.velocity, sol.velocity, atol=1e-12)
    np.testing.assert_allclose(W.T @ sol.impulses, W[perm].T @ sol_p.impulses, atol=1e-9)


def test_strong_brakes_stop_everything_exactly() -> None:
    A, W, v_free, _ = _problem(2, 21)
    bounds = np.full(W.shape[0], 1e3)
    sol = solve_brake_impulses(A, W, v_free, bounds)
    np.testing.assert_array_equal(sol.velocity, 0.0)
    assert sol.sticking.all()


def test_released_brakes_leave_the_free_velocity() -> None:
    A, W, v_free, _ = _problem(2, 22)
    sol = solve_brake_impulses(A, W, v_free, np.zeros(W.shape[0]))
    np.testing.assert_array_equal(sol.velocity, v_free)
    np.testing.assert_array_equal(sol.impulses, 0.0)


@pytest.mark.parametrize("seed", range(6))
def test_brake_step_never_adds_energy(seed: int) -> None:
    A, W, v_free, bounds = _problem(2 + seed % 3, 30 + seed)
    sol = solve_brake_impulses(A, W, v_free, bounds)
    e_free = 0.5 * v_free @ A @ v_free
    e_post = 0.5 * sol.velocity @ A @ sol.velocity
    assert e_post <= e_free * (1 + 1e-12)


def test_a_failed_daqp_solve_is_retried_then_reported(monkeypatch: pytest.MonkeyPatch) -> None:
    import daqp

    from passivebot.plant import brake_qp

    A, W, v_free, bounds = _problem(2, 40)
    ref = solve_brake_impulses(A, W, v_free, bounds)
    real = daqp.solve
    calls: list[float] = []

    def flaky(H, *args, **settings):  # type: ignore[no-untyped-def]
        calls.append(float(H[0, 0]))
        if len(calls) == 1:
            return None, None, -2, {}  # cycling
        return real(H, *args, **settings)

    monkeypatch.setattr(brake_qp.daqp, "solve", flaky)
    sol = solve_brake_impulses(A, W, v_free, bounds)
    assert len(calls) == 2 and calls[1] > calls[0]  # retried with a larger regularisation
    np.testing.assert_allclose(sol.velocity, ref.velocity, atol=1e-12)  # same exact velocity
    monkeypatch.setattr(brake_qp.daqp, "solve", lambda *a, **k: (None, None, -4, {}))
    with pytest.raises(RuntimeError, match=r"brake QP: daqp exit flag -4 \(expected 1, optimal\)"):
        solve_brake_impulses(A, W, v_free, bounds)
