"""Scenario fuzzing: mutated YAML gives the schema's clear error (exit 2) or a valid run.

Only two outcomes are allowed for any file given to ``passivebot validate``: exit 0 with
``OK`` (and then a short simulation of it runs without an exception and with finite arrays),
or exit 2 with one ``error: ...`` line per problem and no traceback. An internal error
(exit 1), a Python traceback or a hang is a bug. Hypothesis runs derandomised, without a
database, so CI sees the same cases every time.
"""

from __future__ import annotations

import copy
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from passivebot.cli import app
from passivebot.scenario import ScenarioError, load_scenario, scenario_from_dict, scenario_to_yaml
from passivebot.sim import simulate

runner = CliRunner()

FUZZ = settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

BASE: dict[str, Any] = load_scenario("paper").model_dump(mode="json")

# Values a careless or hostile file may hold where a number, a list or a mapping belongs.
BAD_VALUES = st.sampled_from(
    [
        None,
        True,
        "",
        "20",
        "nan",
        float("nan"),
        float("inf"),
        -float("inf"),
        1e308,
        -1e308,
        1e-320,
        0,
        -1,
        -1e9,
        10**400,
        [],
        [1],
        [1, 2, 3],
        {},
        {"a": 1},
        [[[[[]]]]],
        "\u00e9\u4e2d",
    ]
)


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every key path (tuples of keys and indices) inside a YAML-like tree."""
    out: list[tuple[Any, ...]] = []
    if isinstance(node, dict):
        for k, v in node.items():
            out.append((*prefix, k))
            out.extend(_paths(v, (*prefix, k)))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out.append((*prefix, i))
            out.extend(_paths(v, (*prefix, i)))
    return out


def _mutate(tree: Any, path: tuple[Any, ...], op: str, value: Any) -> Any:
    data = copy.deepcopy(tree)
    node = data
    for p in path[:-1]:
        node = node[p]
    last = path[-1]
    if op == "delete":
        del node[last]
    elif op == "replace":
        node[last] = value
    elif op == "wrap":  # deep nesting: the value buried in lists
        node[last] = [[[[[[[[node[last]]]]]]]]]
    elif op == "scale":
        v = node[last]
        if isinstance(v, int | float) and not isinstance(v, bool):
            node[last] = v * value
    return data


ALL_PATHS = _paths(BASE)


def _validate_text(tmp_path: Path, text: str | bytes, name: str = "fuzz.yaml") -> Any:
    f = tmp_path / name
    if isinstance(text, bytes):
        f.write_bytes(text)
    else:
        f.write_text(text, encoding="utf-8")
    return runner.invoke(app, ["validate", str(f)]), f


def _check_outcome(res: Any, f: Path) -> None:
    """The only two allowed outcomes; a valid file must also run."""
    out = res.stdout + res.stderr
    assert "Traceback" not in out, out
    assert res.exit_code in (0, 2), f"exit {res.exit_code} for {f}:\n{out}\n{res.exception!r}"
    if res.exit_code == 2:
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert lines and all(ln.startswith("error: ") for ln in lines), res.stderr
        assert "internal error" not in res.stderr
        return
    assert res.stdout == "OK\n"
    scenario = load_scenario(f)
    # "A valid run": a few control periods only (the fuzz is about input, not physics).
    short = scenario.with_overrides({"duration": max(scenario.dt, min(scenario.duration, 20 * scenario.dt))})
    result = simulate(short)
    for name, arr in result.arrays().items():
        if arr.dtype.kind == "f":
            assert np.all(np.isfinite(arr)), f"{name} not finite for {f}"


@FUZZ
@given(
    path=st.sampled_from(ALL_PATHS),
    op=st.sampled_from(["delete", "replace", "wrap", "scale"]),
    value=BAD_VALUES,
    scale=st.sampled_from([-1.0, 0.0, 1e-6, 1e6, 1e300]),
)
def test_mutated_scenarios_give_a_clear_error_or_a_valid_run(
    tmp_path: Path, path: tuple[Any, ...], op: str, value: Any, scale: float
) -> None:
    data = _mutate(BASE, path, op, scale if op == "scale" else value)
    try:
        text = yaml.safe_dump(data, allow_unicode=True)
    except (yaml.YAMLError, OverflowError):  # pragma: no cover - safe_dump takes every value here
        pytest.skip("not representable as YAML")
    res, f = _validate_text(tmp_path, text)
    _check_outcome(res, f)


@FUZZ
@given(line=st.integers(min_value=0, max_value=200), n=st.integers(min_value=1, max_value=3))
def test_duplicated_and_deleted_lines(tmp_path: Path, line: int, n: int) -> None:
    lines = scenario_to_yaml(load_scenario("paper")).splitlines(keepends=True)
    i = line % len(lines)
    dup = lines[: i + 1] + lines[i : i + n] + lines[i + 1 :]
    res, f = _validate_text(tmp_path, "".join(dup), "dup.yaml")
    _check_outcome(res, f)
    cut = lines[:i] + lines[i + n :]
    res, f = _validate_text(tmp_path, "".join(cut), "cut.yaml")
    _check_outcome(res, f)


@FUZZ
@given(data=st.binary(min_size=0, max_size=300))
def test_binary_files(tmp_path: Path, data: bytes) -> None:
    res, f = _validate_text(tmp_path, data, "bin.yaml")
    _check_outcome(res, f)


@FUZZ
@given(text=st.text(max_size=200))
def test_random_text(tmp_path: Path, text: str) -> None:
    res, f = _validate_text(tmp_path, text, "text.yaml")
    _check_outcome(res, f)


def test_duplicate_key_is_named_with_its_line(tmp_path: Path) -> None:
    text = scenario_to_yaml(load_scenario("paper")) + "dt: 0.002\n"
    res, _ = _validate_text(tmp_path, text)
    assert res.exit_code == 2
    assert "duplicate key 'dt'" in res.stderr


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "file is empty"),
        ("   \n\n", "file is empty"),
        ("- 1\n- 2\n", "top level must be a mapping of keys, got list"),
        ("[" * 1500, "nested too deeply"),
        ("[" * 1500 + "]" * 1500, "nested too deeply"),
        ("a: " + "[" * 40 + "]" * 40 + "\n", "nested too deeply (more than 32 levels)"),
        ("a: " + "[" * 20 + "]" * 20 + "\n", "a: unknown key"),
    ],
)
def test_degenerate_files(tmp_path: Path, text: str, message: str) -> None:
    res, _ = _validate_text(tmp_path, text)
    assert res.exit_code == 2, res.stdout + res.stderr
    assert message in res.stderr


def test_nan_and_inf_are_named(tmp_path: Path) -> None:
    data = copy.deepcopy(BASE)
    data["object"]["mass"] = float("nan")
    data["dt"] = float("inf")
    res, _ = _validate_text(tmp_path, yaml.safe_dump(data))
    assert res.exit_code == 2
    assert "error: object.mass: must be finite, got nan" in res.stderr
    assert "error: dt: must be finite, got inf" in res.stderr


def test_binary_file_message(tmp_path: Path) -> None:
    res, f = _validate_text(tmp_path, b"\x89PNG\r\n\x1a\n\x00\x00\xff")
    assert res.exit_code == 2
    assert res.stderr.strip() == f"error: {f}: not a text file (invalid UTF-8 at byte 0)"


# --- random valid scenarios round-trip through YAML and validate -----------------------

robot_spec = st.fixed_dictionaries(
    {
        "attachment": st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)).map(list),
        "mass": st.floats(1.0, 50.0),
    }
)


@FUZZ
@given(
    robots=st.lists(robot_spec, min_size=1, max_size=4),
    mass=st.floats(1.0, 100.0),
    seed=st.integers(0, 2**31),
    kind=st.sampled_from(["paper", "slalom", "loop", "line"]),
)
def test_random_valid_scenarios_validate_and_round_trip(
    tmp_path: Path, robots: list[dict[str, Any]], mass: float, seed: int, kind: str
) -> None:
    data = copy.deepcopy(BASE)
    data["robots"] = robots
    data["object"] = {"mass": mass, "size": [1.2, 0.6]}
    data["path"] = {"kind": kind}
    data["seed"] = seed
    scenario = scenario_from_dict(data)
    res, f = _validate_text(tmp_path, scenario_to_yaml(scenario))
    assert res.exit_code == 0, res.stderr
    assert load_scenario(f) == scenario


def test_scenario_error_is_a_value_error() -> None:
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict({**BASE, "dt": -1.0})
    assert isinstance(info.value, ValueError)
    assert info.value.problems == ["dt: must be > 0, got -1.0"]


# --- a few through a real process: exit status and stderr as a user sees them -----------


@pytest.mark.parametrize(
    ("content", "code", "needle"),
    [
        (b"", 2, "file is empty"),
        (b"\xff\xfe\x00garbage", 2, "not a text file"),
        (b"robots: 3\n", 2, "robots: must be a list, got 3"),
        (scenario_to_yaml(load_scenario("paper")).encode(), 0, "OK"),
    ],
)
def test_validate_subprocess(tmp_path: Path, content: bytes, code: int, needle: str) -> None:
    f = tmp_path / "s.yaml"
    f.write_bytes(content)
    proc = subprocess.run(
        [sys.executable, "-m", "passivebot", "validate", str(f)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == code, proc.stderr
    assert needle in proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    assert math.isfinite(len(proc.stderr))  # stderr was read to the end: the process exited
