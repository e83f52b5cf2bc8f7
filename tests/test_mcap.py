"""MCAP logs: the Result reads back bit for bit, the scene is what was drawn.

The runtime plant's log (raw messages too) is checked in ``test_runtime_processes.py``, on a run
that test file makes anyway.
"""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mcap")
pytest.importorskip("msgpack")
pytest.importorskip("foxglove")

from mcap.reader import make_reader
from typer.testing import CliRunner

from passivebot.cli import app
from passivebot.result import ARRAY_FIELDS, Result
from passivebot.runtime.mcap_log import (
    FORCE_SCALE,
    RESULT_TOPIC,
    SCENE_TOPIC,
    arrow_geometry,
    force_arrows,
    mcap_topics,
    read_mcap_result,
    scene_updates,
    write_mcap,
)
from passivebot.runtime.messages import MessageError
from passivebot.scenario import Scenario, load_scenario
from passivebot.sim import simulate

FAST = {"dt": 0.01, "control_period": 0.02, "record_rate": 25.0, "human.speed": 0.6}


def scenario(duration: float = 1.0) -> Scenario:
    return load_scenario("paper").with_overrides({**FAST, "duration": duration})


@cache
def result() -> Result:
    return simulate(scenario())


def assert_same(a: Result, b: Result) -> None:
    for name in ARRAY_FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name, strict=True)
    assert a.metrics == b.metrics and a.scenario == b.scenario
    assert (a.controller, a.seed, a.version) == (b.controller, b.seed, b.version)


def test_in_process_run_round_trips_through_mcap(tmp_path: Path) -> None:
    r = result()
    path = write_mcap(tmp_path / "run.mcap", r)
    assert_same(read_mcap_result(path), r)
    assert mcap_topics(path) == {SCENE_TOPIC: len(r.t), RESULT_TOPIC: 1}


def test_scene_messages_are_foxglove_scene_updates_at_the_sample_times(tmp_path: Path) -> None:
    r = result()
    path = write_mcap(tmp_path / "run.mcap", r)
    expected = scene_updates(r)
    with open(path, "rb") as fh:
        msgs = [(s, c, m) for s, c, m in make_reader(fh).iter_messages(topics=[SCENE_TOPIC])]
    assert {s.name if s else None for s, _, _ in msgs} == {"foxglove.SceneUpdate"}
    assert {c.message_encoding for _, c, _ in msgs} == {"protobuf"}
    assert [m.log_time for _, _, m in msgs] == [round(t * 1e9) for t in r.t]
    # What the file holds is exactly what was drawn, sample by sample.
    assert [m.data for _, _, m in msgs] == [u.encode() for _, u in expected]
    assert len({m.data for _, _, m in msgs}) == len(msgs)  # the scene moves


def test_force_arrows_start_where_the_forces_act_and_scale_with_them() -> None:
    r = result()
    i = len(r.t) // 2
    arrows = {name: (o, f) for name, o, f in force_arrows(r, i)}
    assert set(arrows) == {
        "human_force",
        "robot0/virtual_force",
        "robot0/brake_force",
        "robot1/virtual_force",
        "robot1/brake_force",
    }
    x, y, th = r.object_pose[i]
    hx, hy = r.scenario["human"]["handle"]
    np.testing.assert_allclose(
        arrows["human_force"][0], [x + math.cos(th) * hx - math.sin(th) * hy, y + math.sin(th) * hx + math.cos(th) * hy]
    )
    np.testing.assert_array_equal(arrows["human_force"][1], r.human_force[i])
    for k in range(2):
        np.testing.assert_array_equal(arrows[f"robot{k}/brake_force"][0], r.robot_pose[i, k, :2])
        np.testing.assert_array_equal(arrows[f"robot{k}/virtual_force"][1], r.virtual_force[i, k])
    assert arrow_geometry((0.0, -2 * FORCE_SCALE)) == (-math.pi / 2, 2.0)
    yaw, length = arrow_geometry((3.0, 4.0))
    assert length == 5.0 / FORCE_SCALE and yaw == math.atan2(4.0, 3.0)


def test_a_file_without_a_result_is_refused(tmp_path: Path) -> None:
    import foxglove

    ctx = foxglove.Context()
    w = foxglove.open_mcap(str(tmp_path / "empty.mcap"), context=ctx)
    w.close()
    with pytest.raises(MessageError, match=f"expected one message on {RESULT_TOPIC}, found 0$"):
        read_mcap_result(tmp_path / "empty.mcap")


def test_cli_run_mcap_writes_the_same_result_as_simulate(tmp_path: Path) -> None:
    args = ["run", "paper", "--duration", "1", "--mcap", str(tmp_path / "cli.mcap")]
    for key, val in FAST.items():
        args += ["--set", f"{key}={val}"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    assert_same(read_mcap_result(tmp_path / "cli.mcap"), result())
