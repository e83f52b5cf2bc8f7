"""Result: metrics against hand computations, exact save/load round trip, damaged directories."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from passivebot.result import ARRAY_FIELDS, Result, ResultError, compute_metrics, load_result


def synthetic(T: int = 5, n: int = 2, k: int = 3, C: int = 8, seed: int = 0) -> Result:
    """A result filled with seeded random arrays of the right shapes."""
    rng = np.random.default_rng(seed)

    def f(*shape: int) -> np.ndarray:
        return rng.normal(size=shape)

    res = Result(
        t=np.arange(T) * 0.01,
        object_pose=f(T, 3),
        robot_pose=f(T, n, 3),
        wheel_speeds=f(T, n, k),
        brake_commands=np.abs(f(T, n, k)),
        brake_torques=f(T, n, k),
        human_force=f(T, 2),
        kinetic_energy=np.abs(f(T)),
        human_work=np.cumsum(np.abs(f(T))),
        dissipation=np.cumsum(np.abs(f(T))),
        desired_pose=f(T, 3),
        progress=np.cumsum(np.abs(f(T))),
        position_error=np.abs(f(T)),
        lateral_error=f(T),
        orientation_error=f(T),
        virtual_force=f(T, n, 2),
        brake_force=f(T, n, 2),
        assist_force=f(T, n, 2),
        feasible=rng.random((T, n)) < 0.5,
        control_feasible=rng.random((C, n)) < 0.5,
        path_points=f(17, 2),
        attachments=f(n, 2),
        max_brake_torque=np.full(n, 5.6),
        controller="distributed",
        scenario={"name": "synthetic", "robots": [{"mass": 10.0}] * n, "dt": 0.001},
        seed=seed,
        version="0.1.0",
    )
    res.metrics = metrics_of(res, completed=True, finish_time=0.03)
    return res


def metrics_of(r: Result, *, completed: bool, finish_time: float | None) -> dict[str, Any]:
    return compute_metrics(
        t=r.t,
        position_error=r.position_error,
        orientation_error=r.orientation_error,
        human_force=r.human_force,
        assist_force=r.assist_force,
        kinetic_energy=r.kinetic_energy,
        human_work=r.human_work,
        dissipation=r.dissipation,
        brake_torques=r.brake_torques,
        wheel_speeds=r.wheel_speeds,
        control_feasible=r.control_feasible,
        completed=completed,
        finish_time=finish_time,
    )


def test_metrics_by_hand() -> None:
    # Three samples, one robot with two wheels, small numbers worked out on paper.
    m = compute_metrics(
        t=[0.0, 0.5, 1.0],
        position_error=[0.0, 0.3, 0.4],
        orientation_error=[math.radians(-3.0), 0.0, math.radians(4.0)],
        human_force=[[3.0, 4.0], [0.0, 0.0], [6.0, 8.0]],
        assist_force=[[[1.0, 0.0], [0.0, 2.0]], [[0.0, 0.0], [0.0, 0.0]], [[3.0, 4.0], [0.0, 0.0]]],
        kinetic_energy=[1.0, 2.0, 1.5],
        human_work=[0.0, 1.5, 2.0],
        dissipation=[0.0, 0.25, 1.0],
        brake_torques=[[[1.0, -2.0]], [[0.0, 0.0]], [[-1.0, 0.5]]],
        wheel_speeds=[[[-1.0, 1.0]], [[3.0, 0.0]], [[0.0, -2.0]]],
        control_feasible=[[True, True], [True, False], [False, False], [True, True]],
        completed=True,
        finish_time=0.9,
    )
    assert m["rms_position_error_m"] == pytest.approx(math.sqrt((0.09 + 0.16) / 3))
    assert m["max_position_error_m"] == pytest.approx(0.4)
    assert m["rms_orientation_error_deg"] == pytest.approx(math.sqrt(25.0 / 3))
    assert m["max_orientation_error_deg"] == pytest.approx(4.0)
    assert m["completed"] is True
    assert m["time_to_finish_s"] == 0.9
    assert m["duration_s"] == 1.0
    assert m["human_work_J"] == 2.0
    assert m["mean_human_force_N"] == pytest.approx(5.0)  # (5 + 0 + 10) / 3
    assert m["peak_human_force_N"] == pytest.approx(10.0)
    assert m["mean_assist_force_N"] == pytest.approx(8.0 / 3)  # (1 + 2) + 0 + 5
    assert m["infeasible_fraction"] == 0.5  # steps 2 and 3 of 4
    # KE - KE0 + diss - work: 0, 1 + 0.25 - 1.5 = -0.25, 0.5 + 1 - 2 = -0.5.
    assert m["energy_balance_error_J"] == pytest.approx(0.5)
    # tau * phi_dot: -1, -2, 0, 0, 0, -1 -> max 0.
    assert m["max_brake_power_W"] == 0.0


def test_metrics_not_completed_and_positive_brake_power() -> None:
    m = compute_metrics(
        t=[0.0, 1.0],
        position_error=[0.1, 0.1],
        orientation_error=[0.0, 0.0],
        human_force=[[0.0, 0.0], [0.0, 0.0]],
        assist_force=np.zeros((2, 1, 2)),
        kinetic_energy=[0.0, 0.0],
        human_work=[0.0, 0.0],
        dissipation=[0.0, 0.0],
        brake_torques=[[[2.0]], [[0.0]]],
        wheel_speeds=[[[0.5]], [[1.0]]],
        control_feasible=np.ones((3, 1), dtype=bool),
        completed=False,
        finish_time=0.7,
    )
    assert m["time_to_finish_s"] is None
    assert m["completed"] is False
    assert m["max_brake_power_W"] == 1.0  # a torque along the motion would be caught
    assert m["infeasible_fraction"] == 0.0
    json.dumps(m, allow_nan=False)  # JSON-safe


def assert_identical(a: Result, b: Result) -> None:
    for name in ARRAY_FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype, name
        assert x.shape == y.shape, name
        np.testing.assert_array_equal(x, y, err_msg=name, strict=True)
    assert (a.controller, a.scenario, a.seed, a.version, a.metrics) == (
        b.controller,
        b.scenario,
        b.seed,
        b.version,
        b.metrics,
    )


def test_save_load_is_exact(tmp_path: Path) -> None:
    r = synthetic()
    out = r.save(tmp_path / "run")
    assert sorted(p.name for p in out.iterdir()) == ["COMPLETE", "arrays.npz", "meta.json"]
    # Nothing temporary is left next to it.
    assert [p.name for p in tmp_path.iterdir()] == ["run"]
    assert_identical(load_result(out), r)


def test_save_refuses_to_clobber_unless_asked(tmp_path: Path) -> None:
    synthetic(seed=1).save(tmp_path / "run")
    with pytest.raises(FileExistsError, match="already exists"):
        synthetic(seed=2).save(tmp_path / "run")
    r2 = synthetic(seed=2)
    r2.save(tmp_path / "run", overwrite=True)
    assert_identical(load_result(tmp_path / "run"), r2)
    assert [p.name for p in tmp_path.iterdir()] == ["run"]


def test_nonfinite_metric_is_saved_as_null(tmp_path: Path) -> None:
    r = synthetic()
    r.metrics["time_to_finish_s"] = float("nan")
    loaded = load_result(r.save(tmp_path / "run"))
    assert loaded.metrics["time_to_finish_s"] is None


def test_missing_directory(tmp_path: Path) -> None:
    with pytest.raises(ResultError, match=r"no such result directory"):
        load_result(tmp_path / "nothing")


def test_partial_write_without_marker_is_refused(tmp_path: Path) -> None:
    d = synthetic().save(tmp_path / "run")
    (d / "COMPLETE").unlink()
    with pytest.raises(ResultError) as info:
        load_result(d)
    assert str(info.value) == f"{d}: not a complete result (no COMPLETE marker): the write was interrupted"


def test_truncated_arrays_are_refused(tmp_path: Path) -> None:
    d = synthetic().save(tmp_path / "run")
    size = os.path.getsize(d / "arrays.npz")
    with open(d / "arrays.npz", "r+b") as fh:
        fh.truncate(size // 2)
    with pytest.raises(ResultError) as info:
        load_result(d)
    assert str(info.value) == f"{d / 'arrays.npz'}: corrupt or truncated (checksum does not match COMPLETE)"


def test_edited_meta_is_refused(tmp_path: Path) -> None:
    d = synthetic().save(tmp_path / "run")
    meta = json.loads((d / "meta.json").read_text())
    meta["seed"] = 99
    (d / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ResultError, match=r"meta\.json: corrupt or truncated"):
        load_result(d)


def test_missing_file_and_garbage_marker(tmp_path: Path) -> None:
    d = synthetic().save(tmp_path / "run")
    (d / "COMPLETE").write_text("not json")
    with pytest.raises(ResultError, match=r"COMPLETE: corrupt marker"):
        load_result(d)
    d2 = synthetic().save(tmp_path / "run2")
    (d2 / "meta.json").unlink()
    with pytest.raises(ResultError) as info:
        load_result(d2)
    assert str(info.value) == f"{d2 / 'meta.json'}: missing"


def test_failed_save_leaves_nothing(tmp_path: Path) -> None:
    r = synthetic()
    r.metrics["bad"] = object()  # not JSON: the write fails half-way
    with pytest.raises(TypeError):
        r.save(tmp_path / "run")
    assert list(tmp_path.iterdir()) == []


def test_result_error_is_a_value_error() -> None:
    assert issubclass(ResultError, ValueError)
