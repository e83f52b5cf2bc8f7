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
    assert fell_back <= 3, fell_back  # only where daqp's tolerance decides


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
        assert fell_back <= 6, (n, fell_back)


def _kernel_args(plant: Plant, q: np.ndarray, v: np.ndarray, c: np.ndarray) -> tuple[object, ...]:
    m = plant.model
    consts = st._constants(m)
    nf, ni = consts[-1]
    N, k = m.N, m.n * m.k
    outs = (np.empty(N), np.empty(N), np.empty(k), np.empty(k), np.empty(k, dtype=bool), np.empty(6), np.zeros(nf),
            np.zeros(ni, dtype=np.int64))
    return (q, v, c.reshape(-1), np.array([[5.0, -3.0]]), plant.params.dt, *consts[:10], *outs)


def test_interpreted_kernel_equals_compiled_bit_for_bit() -> None:
    rng = np.random.default_rng(7)
    for n in (2, 3):
        plant = _plant(n)
        for kind in KINDS:
            q = np.concatenate([rng.uniform(-1, 1, 2), rng.uniform(-math.pi, math.pi, 1 + n)])
            v = rng.normal(0.0, 0.3, n + 3)
            c = _levels(rng, (n, 3), kind)
            a = _kernel_args(plant, q, v, c)
            b = _kernel_args(plant, q, v, c)
            sa = bk.velocity_step_kernel(*a)
            sb = bk.velocity_step_kernel.py_func(*b)
            assert sa == sb
            for x, y in zip(a[15:21], b[15:21], strict=True):
                assert np.array_equal(x, y), kind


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
        _, _, flag, info = daqp.solve(Hr, g, np.zeros((0, 6)), b.copy(), -b)
        x, side = np.empty(6), np.empty(6, dtype=np.int64)
        status, iters = bk.box_qp(H, g, b, 6, bq.REGULARISATION, x, side, np.empty(200), np.empty(12, dtype=np.int64))
        if status == bk.OK:
            assert flag == 1
            assert np.array_equal(side, np.sign(info["lam"]).astype(np.int64))
            assert iters == info["iterations"]
            checked += 1
        s = plant.step(s, cmd, f)
    assert checked >= 190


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
