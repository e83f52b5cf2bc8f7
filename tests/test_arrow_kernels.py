"""The O(n) velocity step (``_fast/arrow_kernels``) against the dense kernel and the daqp reference."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

import passivebot.plant.stepper as st
from passivebot._fast import ENABLED
from passivebot._fast import arrow_kernels as ak
from passivebot._fast import brake_kernels as bk
from passivebot.plant import Plant, PlantParams, RobotParams
from test_fast_plant import _stick_slip  # the bench's stick-slip run, on the same plant as _plant

pytestmark = pytest.mark.skipif(not ENABLED, reason="numba disabled: the reference is the only path")

KINDS = ("zero", "stuck", "slipping", "released", "random")


def _plant(n: int, attachments: Any = None) -> Plant:
    if attachments is None:
        ang = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
        attachments = tuple((0.9 * math.cos(a), 0.4 * math.sin(a)) for a in ang)
    return Plant(PlantParams(robots=tuple(RobotParams() for _ in range(n)), attachments=attachments,
                             handles=((-1.0, 0.0),)))


def _levels(rng: np.random.Generator, shape: tuple[int, int], kind: str) -> np.ndarray:
    if kind == "zero":
        return np.zeros(shape)
    if kind == "stuck":  # far above any impulse a step needs: every wheel held
        return np.full(shape, 5.0)
    if kind == "slipping":
        return rng.uniform(1e-6, 1e-4, shape)
    c = rng.uniform(0.0, 0.2, shape)
    if kind == "released":
        c[rng.random(shape) < 0.4] = 0.0
    return c


def _step(fn: Any, sizes: tuple[int, int], plant: Plant, q: np.ndarray, v: np.ndarray, c: np.ndarray,
          f: np.ndarray, guess: np.ndarray) -> tuple[int, int, tuple[np.ndarray, ...]]:
    m = plant.model
    consts = st._constants(m)
    N, k = m.N, m.n * m.k
    outs = (np.empty(N), np.empty(N), np.empty(k), np.empty(k), np.empty(k, dtype=bool), np.empty(6),
            np.zeros(sizes[0]), np.zeros(sizes[1], dtype=np.int64))
    status, iters = fn(q, v, c.reshape(-1), f, plant.params.dt, *consts[:10], *outs, guess)
    return status, iters, outs[:6]


def _arrow(plant: Plant, q: np.ndarray, v: np.ndarray, c: np.ndarray, f: np.ndarray,
           guess: np.ndarray | None = None) -> tuple[int, int, tuple[np.ndarray, ...]]:
    n = plant.model.n
    g = np.full(3 * n, bk.NO_GUESS, dtype=np.int64) if guess is None else guess
    return _step(ak.arrow_velocity_step, ak.arrow_work_sizes(n, 3), plant, q, v, c, f, g)


def _dense(plant: Plant, q: np.ndarray, v: np.ndarray, c: np.ndarray,
           f: np.ndarray) -> tuple[int, int, tuple[np.ndarray, ...]]:
    g = np.full(3 * plant.model.n, bk.NO_GUESS, dtype=np.int64)
    return _step(bk.velocity_step_counted, st._constants(plant.model)[-1], plant, q, v, c, f, g)


def _state(rng: np.random.Generator, n: int, rest: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    q = np.concatenate([rng.normal(0.0, 1.0, 3), rng.uniform(-3.0, 3.0, n)])
    v = np.zeros(n + 3) if rest else np.concatenate([rng.normal(0.0, 0.3, 3), rng.normal(0.0, 1.0, n)])
    return q, v, rng.normal(0.0, 20.0, (1, 2))


def _assert_agree(a: tuple[np.ndarray, ...], d: tuple[np.ndarray, ...], c: np.ndarray, dt: float) -> None:
    """Arrow outputs ``a`` against the dense kernel's ``d``: the partition exactly, the motion to rounding."""
    np.testing.assert_array_equal(a[4], d[4])
    scale = max(float(np.abs(d[0]).max()), float(np.abs(d[1]).max()), 1e-300)
    np.testing.assert_allclose(a[0], d[0], rtol=0, atol=1e-12 * scale)  # v+
    np.testing.assert_allclose(a[1], d[1], rtol=0, atol=1e-12 * scale)  # v_f
    np.testing.assert_allclose(a[3], d[3], rtol=0, atol=1e-12 * scale)  # wheel speeds (W is O(1))
    slip = ~d[4]
    np.testing.assert_array_equal(a[2][slip], d[2][slip])  # exactly -b sgn, or 0 released
    b = dt * c.reshape(-1)
    assert np.all(np.abs(a[2]) <= b)
    # Held wheels' impulses are the regularised QP's (not unique without it): its conditioning.
    np.testing.assert_allclose(a[2], d[2], rtol=0, atol=1e-6 * max(float(b.max(initial=0.0)), 1e-300))
    e = max(abs(d[5][0]), abs(d[5][2]), 1e-300)
    np.testing.assert_allclose(a[5], d[5], rtol=1e-12, atol=1e-12 * e)


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8, 16, 24])
def test_random_states_agree_with_the_dense_kernel(n: int) -> None:
    plant = _plant(n)
    rng = np.random.default_rng(n)
    for kind in KINDS:
        for trial in range(8):
            q, v, f = _state(rng, n, rest=kind == "stuck" and trial % 2 == 1)
            c = _levels(rng, (n, 3), kind)
            sa, _, a = _arrow(plant, q, v, c, f)
            sd, _, d = _dense(plant, q, v, c, f)
            assert sa == sd == bk.OK, (kind, trial)
            _assert_agree(a, d, c, plant.params.dt)


def test_dependent_wheels_agree_with_the_reference() -> None:
    """Two robots on one attachment at one yaw: their wheels' rows are equal (the QP is degenerate)."""
    plant = _plant(3, attachments=((0.0, 0.0), (0.0, 0.0), (1.0, 0.0)))
    m, dt = plant.model, plant.params.dt
    rng = np.random.default_rng(3)
    for trial in range(40):
        q, v, f = _state(rng, 3)
        q[4] = q[3]
        if trial % 2:
            v[4] = v[3]
        c = np.full((3, 3), 5.0) if trial % 4 == 0 else rng.uniform(0.0, 0.2, (3, 3))
        ref = st.reference_step(m, q, v, c, f, dt)
        sa, _, a = _arrow(plant, q, v, c, f)
        assert sa == bk.OK
        np.testing.assert_array_equal(a[4], ref.sticking)
        scale = max(float(np.abs(ref.velocity).max()), 1e-300)
        np.testing.assert_allclose(a[0], ref.velocity, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(a[3], ref.wheel_speeds, rtol=0, atol=1e-12 * scale)


def test_every_wheel_held_at_rest_is_exactly_at_rest() -> None:
    plant = _plant(6)
    rng = np.random.default_rng(1)
    q, v, _ = _state(rng, 6, rest=True)
    status, _, a = _arrow(plant, q, v, np.full((6, 3), 5.0), np.array([[3.0, -2.0]]))
    assert status == bk.OK and a[4].all()
    assert np.all(a[0] == 0.0) and np.all(a[3] == 0.0)  # the noise cut: exactly 0, as the reference
    assert a[5][1] == 0.0 and a[5][3] == 0.0  # no kinetic energy left, no brake work


@pytest.mark.parametrize("n", [3, 12])
def test_warm_start_equals_cold_start_and_the_dense_kernel_on_a_recorded_run(n: int) -> None:
    plant, rec = _stick_slip(n, 200)
    guess = np.full(3 * n, bk.NO_GUESS, dtype=np.int64)
    kept = repaired = 0
    for q, v, c, f in rec:
        sw, iw, warm = _arrow(plant, q, v, c, f, guess)
        cold_guess = np.full(3 * n, bk.NO_GUESS, dtype=np.int64)
        sc, ic, cold = _arrow(plant, q, v, c, f, cold_guess)
        assert sw == sc == bk.OK and ic > 0
        kept += iw == 0
        repaired += 0 < iw <= ak.REPAIRS
        # One partition, one projection: v+, the wheel speeds and the energies bit for bit.
        assert np.array_equal(guess, cold_guess)
        for a, b in zip(warm[:2] + warm[3:], cold[:2] + cold[3:], strict=True):
            assert np.array_equal(a, b)
        _assert_agree(warm, _dense(plant, q, v, c, f)[2], c, plant.params.dt)
    # The first step has no guess. Measured: the guess is kept in 198 (n = 3) and 196 (n = 12)
    # of the other 199 steps; the rest are repaired, none goes to daqp's path.
    assert kept >= 0.95 * len(rec) and kept + repaired == len(rec) - 1, (kept, repaired)


def test_a_short_workspace_falls_back_and_forgets_the_guess() -> None:
    plant = _plant(4)
    rng = np.random.default_rng(0)
    q, v, f = _state(rng, 4)
    guess = np.zeros(12, dtype=np.int64)
    nf, ni = ak.arrow_work_sizes(4, 3)
    status, _, _ = _step(ak.arrow_velocity_step, (nf - 1, ni), plant, q, v, np.full((4, 3), 0.1), f, guess)
    assert status == bk.FALLBACK and np.all(guess == bk.NO_GUESS)


def test_an_indefinite_metric_is_reported() -> None:
    plant = _plant(2)
    m = plant.model
    consts = list(st._constants(m))
    consts[1] = -np.asarray(consts[1])  # negative body inertia: A is not positive definite
    rng = np.random.default_rng(0)
    q, v, f = _state(rng, 2)
    N, k = m.N, 6
    nf, ni = ak.arrow_work_sizes(2, 3)
    guess = np.zeros(k, dtype=np.int64)
    status, _ = ak.arrow_velocity_step(q, v, np.full(k, 0.1), f, plant.params.dt, *consts[:10], np.empty(N),
                                       np.empty(N), np.empty(k), np.empty(k), np.empty(k, dtype=bool), np.empty(6),
                                       np.zeros(nf), np.zeros(ni, dtype=np.int64), guess)
    assert status == bk.NOT_POSITIVE_DEFINITE and np.all(guess == bk.NO_GUESS)


def test_interpreted_kernel_equals_compiled_bit_for_bit(monkeypatch: pytest.MonkeyPatch) -> None:
    """The same source interpreted (every kernel it calls by its ``py_func``) gives the same bits."""
    rng = np.random.default_rng(5)
    cases = []
    for n in (2, 4):
        plant = _plant(n)
        guess = np.full(3 * n, bk.NO_GUESS, dtype=np.int64)
        for kind in KINDS * 2:  # the second round warm
            q, v, f = _state(rng, n)
            c = _levels(rng, (n, 3), kind)
            cases.append((plant, q, v, c, f, guess.copy(), _arrow(plant, q, v, c, f, guess)))
    for name, fn in list(vars(ak).items()):
        if getattr(fn, "py_func", fn) is not fn:
            monkeypatch.setattr(ak, name, fn.py_func)
    for plant, q, v, c, f, g, (s, it, out) in cases:
        si, ii, outi = _step(ak.arrow_velocity_step, ak.arrow_work_sizes(plant.model.n, 3), plant, q, v, c, f, g)
        assert (si, ii) == (s, it)
        for a, b in zip(out, outi, strict=True):
            assert np.array_equal(a, b)
