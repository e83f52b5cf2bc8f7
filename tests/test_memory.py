"""The run's memory: what the result derives instead of storing is what storing it gave, bit for
bit, and the metrics make no full-length temporaries yet equal the whole-array expressions."""

from __future__ import annotations

import tracemalloc
from typing import Any

import numpy as np
import pytest

from passivebot.control import CONTROLLERS, make_controller
from passivebot.result import _BLOCK, Result, compute_metrics, load_result
from passivebot.scenario import load_scenario
from passivebot.sim import Simulation


class _Probe(Simulation):
    """The simulation, also keeping every recorded sample's assist as the controllers gave it."""

    def _record(self, force: Any) -> None:
        super()._record(force)
        self.assists.append(np.array([o.assist for o in self._outputs]))


def _run(name: str, controller: str, **overrides: Any) -> tuple[Result, np.ndarray]:
    sim = _Probe(load_scenario(name).with_overrides(overrides), controller)
    sim.assists = []
    ctrls = [make_controller(sim.controller, sim.plan, j) for j in range(sim.n_robots)]
    for c in ctrls:
        c.reset()
    while not sim.done:
        if sim.control_due:
            sim.apply([c.step(o) for c, o in zip(ctrls, sim.observations(), strict=True)])
        sim.advance()
    return sim.finish(), np.asarray(sim.assists)


@pytest.mark.parametrize("controller", sorted(CONTROLLERS))
@pytest.mark.parametrize(
    ("name", "overrides"),
    [
        ("paper", {"duration": 1.5}),
        ("three-robots", {"duration": 1.0}),
        ("slalom", {"duration": 1.0, "record_rate": 1000.0}),
    ],
)
def test_derived_assist_is_the_controllers_own_bit_for_bit(
    name: str, overrides: dict[str, Any], controller: str
) -> None:
    res, given = _run(name, controller, **overrides)
    assert not Result.assist_force.stored(res)  # the recorder no longer holds it
    derived = res.assist_force
    assert derived.dtype == np.float64 and derived.shape == given.shape
    assert derived.tobytes() == given.tobytes()
    assert not derived.flags.writeable  # a write to a derived array would be lost
    whole = _whole_array_metrics(res)
    assert res.metrics == whole  # every metric, exactly (no NaN among them)


def test_save_load_round_trip_stores_the_assist_and_old_directories_load(tmp_path: Any) -> None:
    res, _ = _run("paper", "distributed", duration=0.5)
    res.save(tmp_path / "r")
    with np.load(tmp_path / "r" / "arrays.npz") as npz:
        assert npz["assist_force"].tobytes() == res.assist_force.tobytes()  # the format keeps it
    back = load_result(tmp_path / "r")  # what an older version wrote looks just the same
    assert Result.assist_force.stored(back)
    for name, arr in res.arrays().items():
        assert back.arrays()[name].tobytes() == arr.tobytes(), name
    assert back.metrics == res.metrics


def test_a_given_assist_is_kept_as_given() -> None:
    res, _ = _run("paper", "free", duration=0.2)
    fields = {name: getattr(res, name) for name in ("controller", "scenario", "seed", "version", "metrics")}
    other = np.full_like(res.virtual_force, 7.0)
    kept = Result(**{**res.arrays(), "assist_force": other}, **fields)
    assert Result.assist_force.stored(kept) and kept.assist_force is other
    derived = Result(**{k: v for k, v in res.arrays().items() if k != "assist_force"}, **fields)
    assert derived.assist_force.tobytes() == res.assist_force.tobytes()


def _old_compute_metrics(**kw: Any) -> dict[str, Any]:
    """The whole-array expressions of the metrics (what compute_metrics computed before it
    worked a block at a time): the oracle."""
    power = np.asarray(kw["brake_torques"], float) * np.asarray(kw["wheel_speeds"], float)
    e = np.asarray(kw["position_error"], float)
    eo = np.degrees(np.abs(np.asarray(kw["orientation_error"], float)))
    fh = np.linalg.norm(np.asarray(kw["human_force"], float), axis=-1)
    fa = np.linalg.norm(np.asarray(kw["assist_force"], float), axis=-1).sum(axis=-1)
    ke, work, diss = (np.asarray(kw[k], float) for k in ("kinetic_energy", "human_work", "dissipation"))
    cf = np.asarray(kw["control_feasible"], bool)
    bf = np.asarray(kw["brake_force"], float)
    total = np.linalg.norm(bf.sum(axis=-2), axis=-1)
    t = np.asarray(kw["t"], float)
    return {
        "rms_position_error_m": float(np.sqrt(np.mean(e**2))),
        "max_position_error_m": float(np.max(e)),
        "rms_orientation_error_deg": float(np.sqrt(np.mean(eo**2))),
        "max_orientation_error_deg": float(np.max(eo)),
        "completed": bool(kw["completed"]),
        "time_to_finish_s": float(kw["finish_time"]) if kw["completed"] and kw["finish_time"] is not None else None,
        "duration_s": float(t[-1] - t[0]),
        "human_work_J": float(work[-1]),
        "mean_human_force_N": float(np.mean(fh)),
        "peak_human_force_N": float(np.max(fh)),
        "mean_assist_force_N": float(np.mean(fa)),
        "infeasible_fraction": float(np.mean(~np.all(cf, axis=-1))) if cf.shape[0] > 0 else 0.0,
        "energy_balance_error_J": float(np.max(np.abs(ke - ke[0] + diss - work))),
        "max_brake_power_W": float(np.max(power)) if power.size else 0.0,
        "peak_brake_deceleration_mps2": float(np.max(total)) / float(kw["moving_mass"]),
    }


def _whole_array_metrics(res: Result) -> dict[str, Any]:
    sc = res.scenario
    return _old_compute_metrics(
        **{k: getattr(res, k) for k in ("t", "position_error", "orientation_error", "human_force", "assist_force",
                                         "kinetic_energy", "human_work", "dissipation", "brake_torques", "wheel_speeds",
                                         "control_feasible", "brake_force")},
        completed=res.metrics["completed"],
        finish_time=res.metrics["time_to_finish_s"],
        moving_mass=sc["object"]["mass"] + sum(r["mass"] for r in sc["robots"]),
    )


def _synthetic_arrays(T: int, n: int, k: int, seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(seed)

    def f(*shape: int) -> np.ndarray:
        a = rng.normal(size=shape) * rng.choice([0.0, 1e-8, 1.0, 1e8], size=shape)
        a[rng.random(shape) < 0.05] = -0.0
        return a

    vf, bf = f(T, n, 2), f(T, n, 2)
    return dict(
        t=np.arange(T) * 1e-3, position_error=np.abs(f(T)), orientation_error=f(T), human_force=f(T, 2),
        kinetic_energy=f(T), human_work=f(T), dissipation=f(T), brake_torques=f(T, n, k), wheel_speeds=f(T, n, k),
        control_feasible=rng.random((T // 5 + 1, n)) < 0.9, completed=True, finish_time=0.5,
        virtual_force=vf, brake_force=bf, moving_mass=48.5,
    )


@pytest.mark.parametrize(("T", "n", "k"), [(1, 1, 3), (7, 2, 2), (2 * _BLOCK + 5, 2, 3), (_BLOCK, 5, 4)])
def test_block_wise_metrics_equal_the_whole_array_ones_bit_for_bit(T: int, n: int, k: int) -> None:
    kw = _synthetic_arrays(T, n, k, seed=T + n)
    assist = kw["virtual_force"] - kw["brake_force"]
    want = _old_compute_metrics(**kw, assist_force=assist)
    assert compute_metrics(**kw) == want  # the assist derived
    assert compute_metrics(**kw, assist_force=assist) == want  # the assist given
    with pytest.raises(ValueError, match="assist_force"):
        compute_metrics(**{**kw, "virtual_force": None})


def test_metrics_make_no_full_length_temporaries_but_one_buffer() -> None:
    T = 40 * _BLOCK
    kw = _synthetic_arrays(T, 2, 3, seed=0)
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        compute_metrics(**kw)
        peak = tracemalloc.get_traced_memory()[1] - before
    finally:
        tracemalloc.stop()
    # One (T,) float buffer (8 B a sample) and a few blocks' temporaries (measured: 10.4 B a
    # sample here); the whole-array expressions held 128 B a sample at their peak.
    assert peak < 9 * T + 4 * 8 * 6 * _BLOCK
