"""A corrupted or truncated result directory gives a clear ResultError, never a half-read result.

Byte flips and truncations anywhere in ``arrays.npz``, ``meta.json`` or ``COMPLETE`` are fuzzed
twice: as they come (the checksums catch them) and re-signed (the marker rewritten to match,
as a careless tool would), where the zip CRC, the JSON parser and the shape/type checks of
:func:`passivebot.result.load_result` must catch them. The only allowed outcomes are a
:class:`ResultError` or a result equal, array for array, to what was saved.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from passivebot.result import ARRAY_FIELDS, Result, ResultError, load_result
from passivebot.scenario import load_scenario
from passivebot.sim import simulate

FUZZ = settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> tuple[Result, Path]:
    scenario = load_scenario("paper").with_overrides({"duration": 0.05, "dt": 0.005, "control_period": 0.005})
    result = simulate(scenario)
    d = tmp_path_factory.mktemp("res") / "r"
    result.save(d)
    return result, d


def _resign(d: Path) -> None:
    marker = {name: hashlib.sha256((d / name).read_bytes()).hexdigest() for name in ("arrays.npz", "meta.json")}
    (d / "COMPLETE").write_text(json.dumps(marker))


def _same(a: Result, b: Result) -> bool:
    return all(np.array_equal(getattr(a, n), getattr(b, n)) for n in ARRAY_FIELDS) and (
        a.scenario,
        a.seed,
        a.controller,
        a.metrics,
    ) == (b.scenario, b.seed, b.controller, b.metrics)


@FUZZ
@given(
    name=st.sampled_from(["arrays.npz", "meta.json", "COMPLETE"]),
    where=st.floats(0.0, 1.0, exclude_max=True),
    op=st.sampled_from(["flip", "truncate", "zero", "append"]),
    resign=st.booleans(),
)
def test_corruption_is_refused_or_harmless(
    saved: tuple[Result, Path], tmp_path: Path, name: str, where: float, op: str, resign: bool
) -> None:
    original, src = saved
    d = tmp_path / f"c{np.random.default_rng().integers(1 << 62)}"
    shutil.copytree(src, d)
    f = d / name
    data = bytearray(f.read_bytes())
    i = int(where * len(data))
    if op == "flip":
        data[i] ^= 0x5A
    elif op == "truncate":
        del data[i:]
    elif op == "zero":
        data[i : i + 64] = bytes(len(data[i : i + 64]))
    else:
        data += b"\x00garbage"
    f.write_bytes(bytes(data))
    if resign and name != "COMPLETE":
        _resign(d)
    try:
        loaded = load_result(d)
    except ResultError as exc:
        assert str(d) in str(exc)
        assert "\n" not in str(exc)
        return
    # Survived only if the damage changed nothing that is read (e.g. JSON whitespace).
    assert _same(loaded, original), f"{op} of {name} at byte {i} loaded a different result"


def _rewrite_arrays(d: Path, **changes: np.ndarray) -> None:
    with np.load(d / "arrays.npz") as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays.update(changes)
    with open(d / "arrays.npz", "wb") as fh:
        np.savez(fh, **arrays)
    _resign(d)


@pytest.mark.parametrize(
    ("field", "make", "message"),
    [
        ("t", lambda a: a[:-1], "object_pose must have shape"),
        ("brake_torques", lambda a: a[:, :, :2], "brake_torques must have shape"),
        ("attachments", lambda a: a[:1], "robot_pose must have shape"),
        ("feasible", lambda a: a.astype(float), "feasible must have dtype bool, got float64"),
        ("human_work", lambda a: a.astype(np.float32), "human_work must have dtype float64, got float32"),
        ("t", lambda a: a[:0], "t is empty"),
        ("wheel_speeds", lambda a: a[0], "has the wrong rank"),
        ("max_brake_torque", lambda a: a[:1], "max_brake_torque must have shape (2,), got (1,)"),
    ],
)
def test_resigned_inconsistent_arrays_are_refused(
    saved: tuple[Result, Path], tmp_path: Path, field: str, make: object, message: str
) -> None:
    _, src = saved
    d = tmp_path / "r"
    shutil.copytree(src, d)
    with np.load(d / "arrays.npz") as npz:
        arr = npz[field]
    _rewrite_arrays(d, **{field: make(arr)})  # type: ignore[operator]
    with pytest.raises(ResultError, match="arrays.npz: ") as info:
        load_result(d)
    assert message in str(info.value)


def test_resigned_missing_array_is_refused(saved: tuple[Result, Path], tmp_path: Path) -> None:
    _, src = saved
    d = tmp_path / "r"
    shutil.copytree(src, d)
    with np.load(d / "arrays.npz") as npz:
        arrays = {k: npz[k] for k in npz.files if k != "progress"}
    with open(d / "arrays.npz", "wb") as fh:
        np.savez(fh, **arrays)
    _resign(d)
    with pytest.raises(ResultError, match="missing arrays progress$"):
        load_result(d)


def test_resigned_pickled_array_is_refused(saved: tuple[Result, Path], tmp_path: Path) -> None:
    _, src = saved
    d = tmp_path / "r"
    shutil.copytree(src, d)
    _rewrite_arrays(d, t=np.array([{"evil": 1}], dtype=object))
    with pytest.raises(ResultError, match="unreadable"):
        load_result(d)


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("seed", "0", "seed must be a int, got '0'"),
        ("seed", True, "seed must be a int, got True"),
        ("controller", 3, "controller must be a str, got 3"),
        ("metrics", [], "metrics must be a dict, got []"),
        ("scenario", None, "scenario must be a dict, got None"),
        ("format", 99, "format must be 1, got 99"),
    ],
)
def test_resigned_meta_of_wrong_type_is_refused(
    saved: tuple[Result, Path], tmp_path: Path, key: str, value: object, message: str
) -> None:
    _, src = saved
    d = tmp_path / "r"
    shutil.copytree(src, d)
    meta = json.loads((d / "meta.json").read_text())
    meta[key] = value
    (d / "meta.json").write_text(json.dumps(meta))
    _resign(d)
    with pytest.raises(ResultError) as info:
        load_result(d)
    assert message in str(info.value)


def test_intact_copy_loads_exactly(saved: tuple[Result, Path], tmp_path: Path) -> None:
    original, src = saved
    d = tmp_path / "r"
    shutil.copytree(src, d)
    assert _same(load_result(d), original)
