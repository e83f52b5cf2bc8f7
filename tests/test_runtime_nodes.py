"""Robot node and transport, in this process: input validation never crashes, loopback-only config."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

pytest.importorskip("zenoh")

from passivebot.control import make_controller
from passivebot.runtime.config import RunConfig
from passivebot.runtime.messages import CommandMsg, ObservationMsg, encode
from passivebot.runtime.robot_node import RobotNode
from passivebot.runtime.transport import (
    Keys,
    RecordingSession,
    check_loopback_endpoint,
    free_port,
    loopback_endpoint,
    session_config,
)
from passivebot.scenario import build_path, build_plan, load_scenario
from passivebot.sim import Simulation

SCEN = load_scenario("paper").with_overrides({"dt": 0.01, "control_period": 0.02})


@pytest.fixture
def node(tmp_path: Path) -> Iterator[RobotNode]:
    ep = loopback_endpoint(free_port())
    hub = RecordingSession(listen=(ep,), connect=())
    cfg = RunConfig(
        run_id="nodetest",
        scenario=SCEN.model_dump(mode="json"),
        controller="distributed",
        mode="lockstep",
        supervisor_endpoint=ep,
        plant_endpoint=ep,
        out_dir=str(tmp_path),
        faults=("nan:0@0.1",),
        max_obs_age=0.5,
    )
    n = RobotNode(cfg, 0)
    try:
        yield n
    finally:
        n.session.close()
        hub.close()


def obs_msg(step: int = 0, **edit: object) -> ObservationMsg:
    sim = Simulation(SCEN)
    msg = ObservationMsg.from_observation(sim.observations()[0], seq=step, step=step)
    return ObservationMsg(**{**msg.__dict__, **edit})


def answer(node: RobotNode, msg: ObservationMsg, received: int | None = None) -> CommandMsg:
    cmd = node.handle(encode(msg), msg.stamp + 1000 if received is None else received)
    assert cmd is not None
    return cmd


def test_a_valid_observation_gets_the_controllers_own_answer(node: RobotNode) -> None:
    msg = obs_msg()
    cmd = answer(node, msg)
    ref = make_controller("distributed", build_plan(SCEN, "distributed", path=build_path(SCEN)), 0)
    ref.reset()
    out = ref.step(msg.to_observation())
    assert not cmd.safe and cmd.step == 0 and cmd.robot == 0
    assert cmd.commands == tuple(out.commands) and cmd.virtual_force == tuple(out.virtual_force)
    assert cmd.obs_stamp == msg.stamp and cmd.obs_received == msg.stamp + 1000
    assert max(cmd.commands) > 0  # it really brakes (not the released safe output)


@pytest.mark.parametrize(
    ("edit", "counter"),
    [
        ({"wheel_speeds": (math.nan, 0.0, 0.0)}, "obs_nonfinite"),
        ({"odometry": (0.0, math.inf, 0.0)}, "obs_nonfinite"),
        ({"valid": False}, "obs_nonfinite"),
        ({"robot": 1}, "obs_stale"),
    ],
)
def test_bad_observations_get_the_safe_output(node: RobotNode, edit: dict[str, object], counter: str) -> None:
    cmd = answer(node, obs_msg(**edit))  # type: ignore[arg-type]
    assert cmd.safe and cmd.commands == (0.0, 0.0, 0.0) and not cmd.feasible
    assert node.counters[counter] == 1 and node.counters["safe_outputs"] == 1


def test_old_or_repeated_observations_are_stale(node: RobotNode) -> None:
    assert not answer(node, obs_msg(step=3)).safe
    assert answer(node, obs_msg(step=3)).safe  # a repeat
    assert answer(node, obs_msg(step=2)).safe  # out of order
    old = obs_msg(step=4)
    assert answer(node, old, received=old.stamp + int(0.6e9)).safe  # older than max_obs_age
    assert node.counters["obs_stale"] == 3
    assert not answer(node, obs_msg(step=5)).safe  # and it recovers on a fresh one


def test_garbage_is_counted_not_answered(node: RobotNode) -> None:
    assert node.handle(b"\x93\x01\x02", time.monotonic_ns()) is None
    assert node.handle(json.dumps({"v": 1}).encode(), time.monotonic_ns()) is None
    assert node.counters["obs_undecodable"] == 2 and node.counters["obs_received"] == 2


def test_nan_fault_is_injected_once_at_its_time(node: RobotNode) -> None:
    cmds = [answer(node, obs_msg(step=s, t=s * 0.02)) for s in range(10)]
    nan_steps = [c.step for c in cmds if any(math.isnan(x) for x in c.commands)]
    assert nan_steps == [5] and node.counters["nan_injected"] == 1


def test_node_declares_only_its_own_keys(node: RobotNode) -> None:
    keys = Keys("nodetest")
    assert node.session.subscriptions == [keys.sensors(0)]
    assert node.session.publications == [keys.command(0), keys.status(0)]
    assert node.session.tokens == [keys.alive(0)]


@pytest.mark.parametrize(
    "bad",
    [
        "tcp/0.0.0.0:7447",
        "tcp/[::]:7447",
        "udp/127.0.0.1:7447",
        "tcp/localhost:7447",
        "tcp/10.0.0.1:7447",
        "tcp/127.0.0.1:0",
    ],
)
def test_only_loopback_tcp_endpoints_are_accepted(bad: str) -> None:
    with pytest.raises(ValueError) as e:
        check_loopback_endpoint(bad)
    assert str(e.value) == f"endpoint: must be tcp/127.0.0.1:PORT (loopback only), got {bad!r}"
    with pytest.raises(ValueError):
        session_config([bad], [])
    assert check_loopback_endpoint("tcp/127.0.0.1:7447") == "tcp/127.0.0.1:7447"


def test_session_config_turns_every_kind_of_scouting_off() -> None:
    c = session_config(["tcp/127.0.0.1:7000"], ["tcp/127.0.0.1:7001"])
    assert json.loads(c.get_json("mode")) == "peer"
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False
    assert json.loads(c.get_json("scouting/gossip/enabled")) is False
    assert json.loads(c.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7000"]
    assert json.loads(c.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7001"]


def test_run_config_round_trips_and_is_validated(tmp_path: Path) -> None:
    cfg = RunConfig(
        "abc123", {"x": 1}, "free", "free", "tcp/127.0.0.1:1000", "tcp/127.0.0.1:1001", str(tmp_path), ("loss:0.1",)
    )
    assert RunConfig.load(cfg.save(tmp_path / "c.json")) == cfg
    with pytest.raises(ValueError, match="^mode: must be one of lockstep, free, got 'fast'$"):
        RunConfig("abc", {}, "free", "fast", "tcp/127.0.0.1:1", "tcp/127.0.0.1:2", ".")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="loopback only"):
        RunConfig("abc", {}, "free", "free", "tcp/0.0.0.0:1", "tcp/127.0.0.1:2", ".")
