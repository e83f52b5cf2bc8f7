"""The run's memory: the preallocated recorder and the block-wise metrics give the same numbers."""

from __future__ import annotations

import numpy as np

from passivebot.result import _BLOCK, _all_rows, _force_sum, _norm2, _per_sample, _total_force
from passivebot.sim import _Column


def test_column_equals_asarray_of_the_samples_early_end_full_and_overflow() -> None:
    rng = np.random.default_rng(0)
    for capacity, count in ((10, 3), (10, 10), (4, 11), (1, 1)):
        samples = [rng.normal(size=(2, 3)) for _ in range(count)]
        col = _Column(capacity)
        for s in samples:
            col.append(s)
        got = col.array()
        assert len(col) == count
        assert got.dtype == np.float64 and got.shape == (count, 2, 3)
        assert got.tobytes() == np.asarray(samples).tobytes()


def test_column_keeps_the_sample_dtype_and_an_empty_one_is_like_asarray() -> None:
    col = _Column(5)
    for flags in ([True, False], [False, False]):
        col.append(np.array(flags))
    assert col.array().dtype == np.bool_ and col.array().tolist() == [[True, False], [False, False]]
    scalars = _Column(3)
    for x in (0.5, 1.5):
        scalars.append(x)
    assert scalars.array().tolist() == [0.5, 1.5]
    assert _Column(3).array().shape == np.asarray([]).shape


def test_block_wise_sample_figures_are_bit_identical() -> None:
    rng = np.random.default_rng(1)
    for n in (1, 2, 3, 7, 8, 9, 16):  # the column forms (one, two robots) and numpy's own
        a = rng.normal(size=(2 * _BLOCK + 3, n, 2)) * rng.choice([0.0, 1e-8, 1.0, 1e8], size=(2 * _BLOCK + 3, n, 2))
        a[rng.random(a.shape) < 0.1] = -0.0
        assert _per_sample(_force_sum, a).tobytes() == np.linalg.norm(a, axis=-1).sum(axis=-1).tobytes()
        assert _per_sample(_total_force, a).tobytes() == np.linalg.norm(a.sum(axis=-2), axis=-1).tobytes()
        assert _norm2(a[:, 0]).tobytes() == np.linalg.norm(a[:, 0], axis=-1).tobytes()
        flags = rng.random((50, n)) < 0.9
        assert np.array_equal(_all_rows(flags), np.all(flags, axis=-1))
    three = rng.normal(size=(5, 3))
    assert _norm2(three).tobytes() == np.linalg.norm(three, axis=-1).tobytes()


def test_sweep_hands_out_the_longest_cases_first_and_keeps_ties_in_order() -> None:
    from passivebot.sweep import _longest_first, build_cases, parse_param

    data = {"duration": 4.0, "dt": 0.001, "seed": 0}
    cases = build_cases(data, [parse_param("duration=2,6,4"), parse_param("human.speed=0.3,0.4")], ["free"])
    order = [(dict(c.overrides)["duration"], c.index) for c in _longest_first(data, cases)]
    assert order == [(6, 2), (6, 3), (4, 4), (4, 5), (2, 0), (2, 1)]
    dt_cases = build_cases(data, [parse_param("dt=0.001,0.0005")], ["free"])
    assert [c.index for c in _longest_first(data, dt_cases)] == [1, 0]  # halving dt doubles the steps
