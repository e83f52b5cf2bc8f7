"""The runtime with real processes on 127.0.0.1: lockstep equals simulate(), faults, safety, cleanup.

Every test starts its own supervisor, plant and robot processes (Zenoh peers on loopback).
Runs are short (the paper scenario at a 10 ms plant step, 50 Hz control, a brisk human) and
seeded, so the whole file takes well under a minute on two cores.
"""

from __future__ import annotations

import math
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("zenoh")
psutil = pytest.importorskip("psutil")

from passivebot.result import ARRAY_FIELDS  # noqa: E402
from passivebot.runtime.faults import LINK_COMMAND, LINK_OBSERVATION, drop_draw  # noqa: E402
from passivebot.runtime.supervisor import RuntimeFailure, RuntimeRun, SupervisorEvent, run_runtime  # noqa: E402
from passivebot.runtime.watchdog import safe_brake_commands  # noqa: E402
from passivebot.scenario import Scenario, load_scenario  # noqa: E402
from passivebot.sim import simulate  # noqa: E402

FAST = {"dt": 0.01, "control_period": 0.02, "record_rate": 25.0, "human.speed": 0.6}
PERIOD = FAST["control_period"]
# Lockstep deadline of these runs: generous, so a loaded CI host never turns a slow answer into a
# miss (a robot that is dead or whose message was lost is never waited for anyway).
SLACK = 10.0
MCAP_DIR = Path(tempfile.mkdtemp(prefix="passivebot-test-mcap-"))


def paper(duration: float) -> Scenario:
    return load_scenario("paper").with_overrides({**FAST, "duration": duration})


def gone(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def popen_as_from_a_terminal(args: list[str], **kwargs: Any) -> subprocess.Popen[bytes]:
    """``Popen`` with SIGINT at its default disposition in the child, as a terminal's Ctrl-C finds it.

    A shell's background job without job control (``bash -c 'make test &'``) starts with SIGINT
    ignored, every process under it inherits that, and Python then leaves SIGINT ignored (it
    raises ``KeyboardInterrupt`` only where the parent left SIGINT at its default): a supervisor
    started so ignores the test's Ctrl-C and finishes its run (exit 0). A Python handler set
    here is reset to the default by ``exec``; the parent's own handler is put back at once.
    """
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return subprocess.Popen(args, **kwargs)
    finally:
        signal.signal(signal.SIGINT, previous)


def all_pids(run: RuntimeRun) -> list[int]:
    return [pid for pids in run.pids.values() for pid in pids]


@cache
def lockstep_run() -> tuple[RuntimeRun, list[Any]]:
    """A fault-free lockstep run, with every socket of every node seen while it ran."""
    seen: list[tuple[int | str, Any]] = []
    box: dict[str, Any] = {}

    def target() -> None:
        # The plant also writes its MCAP log here (checked below, when mcap is installed).
        box["run"] = run_runtime(paper(3.0), mcap=MCAP_DIR / "lockstep.mcap", deadline=SLACK)

    th = threading.Thread(target=target)
    th.start()
    me = psutil.Process()
    while th.is_alive():
        # This process is the supervisor: its sockets count too.
        seen.extend(("supervisor", c) for c in me.net_connections(kind="inet"))
        for child in me.children(recursive=True):
            try:
                if any("passivebot.runtime" in part for part in child.cmdline()):
                    seen.extend((child.pid, c) for c in child.net_connections(kind="inet"))
            except psutil.Error:  # it ended between the listing and the look
                pass
        time.sleep(0.05)
    th.join()
    return box["run"], seen


def test_lockstep_equals_in_process_simulation_bit_for_bit() -> None:
    run, _ = lockstep_run()
    ref = simulate(paper(3.0), compiled=False)  # the Python loop, which the runtime runs
    for name in ARRAY_FIELDS:
        np.testing.assert_array_equal(getattr(run.result, name), getattr(ref, name), err_msg=name, strict=True)
    assert run.result.metrics == ref.metrics
    assert run.result.scenario == ref.scenario and run.result.controller == ref.controller
    # Every step was really served over the network, none by the watchdog.
    steps = run.stats["control_steps"]
    assert steps == ref.control_feasible.shape[0]
    for k, r in enumerate(run.stats["robots"]):
        assert r["cmd_fresh"] == steps and r["safe_steps"] == 0 and r["deadline_misses"] == 0
        assert run.robot_counters(k)["cmd_sent"] == steps


def test_only_loopback_sockets_and_each_robot_declares_only_its_own_keys() -> None:
    run, seen = lockstep_run()
    pids = set(all_pids(run))
    # Sockets of the supervisor, the plant and both robots were observed while the run went on.
    assert {pid for pid, _ in seen} == pids | {"supervisor"}, (seen, run.pids)
    sup_port = int(run.config.supervisor_endpoint.rsplit(":", 1)[1])
    assert ("127.0.0.1", sup_port) in {
        (c.laddr.ip, c.laddr.port) for p, c in seen if p == "supervisor" and c.status == psutil.CONN_LISTEN
    }
    listening = [c for _, c in seen if c.status == psutil.CONN_LISTEN]
    assert listening, "the plant listens"
    for pid, c in seen:
        assert c.type == socket.SOCK_STREAM, (pid, c)  # no UDP: scouting is off
        assert c.laddr.ip == "127.0.0.1", (pid, c)
        if c.raddr:
            assert c.raddr.ip == "127.0.0.1", (pid, c)
    # Only the supervisor and the plant listen (robots only connect).
    plant_pid = run.pids["plant"][0]
    assert {pid for pid, c in seen if c.status == psutil.CONN_LISTEN} == {plant_pid, "supervisor"}, (seen, run.pids)
    keys = run.config.keys
    assert len(run.statuses) == 2
    for st in run.statuses.values():
        k = st.robot
        assert st.subscriptions == (keys.sensors(k),)
        assert st.publications == (keys.command(k), keys.status(k))
        assert st.pid in run.pids[f"robot {k}"] and st.state == "stopped"


def test_the_plant_logs_raw_messages_and_the_same_result_to_mcap() -> None:
    pytest.importorskip("mcap")
    pytest.importorskip("foxglove")
    from passivebot.runtime.mcap_log import SCENE_TOPIC, mcap_topics, read_mcap_result

    run, _ = lockstep_run()
    path = MCAP_DIR / "lockstep.mcap"
    back = read_mcap_result(path)
    for name in ARRAY_FIELDS:
        np.testing.assert_array_equal(getattr(back, name), getattr(run.result, name), err_msg=name, strict=True)
    assert back.metrics == run.result.metrics
    topics = mcap_topics(path)
    for k, r in enumerate(run.stats["robots"]):
        assert topics[f"/robot{k}/sensors"] == r["obs_sent"] > 0
        assert topics[f"/robot{k}/command"] == r["cmd_arrived"] > 0
    assert topics[SCENE_TOPIC] == len(run.result.t)


def test_every_process_ends_after_success() -> None:
    run, _ = lockstep_run()
    assert len(all_pids(run)) == 3
    assert all(gone(pid) for pid in all_pids(run))
    assert [e.kind for e in run.events if e.kind in ("died", "killed")] == []


@cache
def kill_run() -> RuntimeRun:
    return run_runtime(paper(8.0), faults=["kill:1@5"], deadline=SLACK)


def test_killed_robot_goes_to_the_safe_state_within_the_bound_and_the_run_goes_on() -> None:
    run = kill_run()
    r, s = run.result, run.stats
    assert r.t[-1] == pytest.approx(8.0)  # the run completed its duration
    for name in ARRAY_FIELDS:
        assert np.all(np.isfinite(getattr(r, name).astype(float))), name
    bound = s["watchdog_bound_s"]
    assert bound == pytest.approx(run.config.watchdog.timeout + PERIOD)
    trips = [e for e in s["watchdog_events"] if e["robot"] == 1]
    assert len(trips) == 1 and trips[0]["state"] == "safe"
    assert 5.0 < trips[0]["t"] <= 5.0 + bound + 1e-9
    assert not [e for e in s["watchdog_events"] if e["robot"] == 0]
    # From the bound on, robot 1's brakes follow the safe law exactly: c = min(b |phi_dot|, c_max).
    law = s["robots"][1]
    after = r.t >= 5.0 + bound - 1e-9
    expect = safe_brake_commands(r.wheel_speeds[after, 1], law["safe_damping"], law["safe_max_command"])
    np.testing.assert_array_equal(r.brake_commands[after, 1], expect)
    assert np.all(r.brake_commands[after, 1] <= law["safe_max_command"])
    assert np.all(r.brake_torques[after, 1] * r.wheel_speeds[after, 1] <= 1e-12)  # passive (eq. 1)
    # Before the kill it was the controller's commands, which differ from the safe law.
    before = r.t < 5.0
    assert not np.array_equal(
        r.brake_commands[before, 1],
        safe_brake_commands(r.wheel_speeds[before, 1], law["safe_damping"], law["safe_max_command"]),
    )
    # Robot 0 carried on: every step answered over the network, never safe.
    assert s["robots"][0]["cmd_fresh"] == s["control_steps"] and s["robots"][0]["safe_steps"] == 0
    assert np.any(r.brake_commands[after, 0] > law["safe_max_command"])


def test_supervisor_reports_the_death() -> None:
    run = kill_run()
    pid = run.pids["robot 1"][0]
    kinds = [(e.kind, e.process, e.pid) for e in run.events]
    assert ("killed", "robot 1", pid) in kinds
    assert ("lost", "robot 1", pid) in kinds  # its liveliness token went away
    assert not any(e.process == "robot 0" and e.kind in ("killed", "died") for e in run.events)
    assert run.stats["fault_events"] == [
        {"t": pytest.approx(5.0), "kind": "kill", "robot": 1, "ok": True, "detail": "killed"}
    ]
    assert gone(pid)


def test_message_loss_counts_reconcile_exactly_with_the_injection() -> None:
    rate = 0.2
    scen = paper(3.0)
    run = run_runtime(scen, faults=[f"loss:{rate}"], deadline=SLACK)
    s = run.stats
    steps = s["control_steps"]
    total_dropped = 0
    for k, r in enumerate(s["robots"]):
        robot = run.robot_counters(k)
        assert r["obs_attempted"] == steps
        # The drops are exactly those the seeded draws call for, recounted independently.
        exp_obs = sum(drop_draw(scen.seed, LINK_OBSERVATION, k, i) < rate for i in range(steps))
        assert r["obs_dropped"] == exp_obs
        assert r["obs_sent"] == steps - exp_obs == robot["obs_received"]
        assert robot["obs_skipped"] == 0  # lockstep: one observation outstanding at a time
        assert robot["cmd_sent"] == robot["obs_received"] == r["cmd_arrived"]
        exp_cmd = sum(drop_draw(scen.seed, LINK_COMMAND, k, i) < rate for i in range(r["cmd_arrived"]))
        assert r["cmd_dropped"] == exp_cmd
        assert r["cmd_fresh"] == r["cmd_arrived"] - exp_cmd
        assert r["deadline_misses"] == 0  # a lost message is known lost: never waited for
        total_dropped += exp_obs + exp_cmd
    # The injection really bites, at about the asked rate (2 robots x 2 links).
    sent = sum(r["obs_attempted"] + r["cmd_arrived"] for r in s["robots"])
    assert 0.1 < total_dropped / sent < 0.3
    assert np.all(np.isfinite(run.result.object_pose))


@cache
def fault_run() -> RuntimeRun:
    return run_runtime(paper(3.0), faults=["nan:0@1", "kill:1@1", "restart:1@2"], deadline=SLACK)


def test_nan_command_is_rejected_at_once_and_recovery_needs_fresh_valid_commands() -> None:
    run = fault_run()
    r, s = run.result, run.stats
    ev = [e for e in s["watchdog_events"] if e["robot"] == 0]
    assert [e["state"] for e in ev] == ["safe", "armed"]
    assert ev[0]["reason"] == "invalid command (commands: not finite)"
    assert 1.0 - 1e-9 <= ev[0]["t"] <= 1.0 + PERIOD
    recover = run.config.watchdog.recover
    assert ev[1]["t"] - ev[0]["t"] == pytest.approx(recover * PERIOD)
    assert s["robots"][0]["watchdog_invalid"] == 1 and run.robot_counters(0)["nan_injected"] == 1
    law = s["robots"][0]
    during = (r.t >= ev[0]["t"] - 1e-9) & (r.t < ev[1]["t"] - 1e-9)
    assert during.any()
    np.testing.assert_array_equal(
        r.brake_commands[during, 0],
        safe_brake_commands(r.wheel_speeds[during, 0], law["safe_damping"], law["safe_max_command"]),
    )
    assert np.all(np.isfinite(r.brake_commands))


def test_restarted_robot_rejoins() -> None:
    run = fault_run()
    s = run.stats
    first, second = run.pids["robot 1"]
    kinds = [(e.kind, e.pid) for e in run.events if e.process == "robot 1"]
    assert ("killed", first) in kinds and ("restarted", second) in kinds and ("alive", second) in kinds
    ev = [e for e in s["watchdog_events"] if e["robot"] == 1]
    assert [e["state"] for e in ev] == ["safe", "armed"]
    assert ev[0]["t"] <= 1.0 + s["watchdog_bound_s"] + 1e-9
    assert 2.0 <= ev[1]["t"] <= 2.0 + (run.config.watchdog.recover + 1) * PERIOD + 1e-9
    new = run.statuses[second].counters
    assert new["obs_received"] > 0.9 * (3.0 - 2.0) / PERIOD
    assert all(gone(p) for p in all_pids(run))


def test_free_running_measures_latency_and_the_injected_delay() -> None:
    delay = 0.005
    t0 = time.monotonic()
    run = run_runtime(paper(2.0), mode="free", faults=[f"delay:{delay * 1e3:g}ms"])
    wall = time.monotonic() - t0
    s = run.stats
    lat = s["latency"]
    assert s["wall_time_s"] >= 0.95 * 2.0 and wall >= 2.0  # paced by the wall clock
    assert lat["cmd"]["count"] == lat["obs"]["count"] == lat["round_trip"]["count"] > 0
    delivered = sum(r["cmd_arrived"] - r["cmd_dropped"] for r in s["robots"])
    assert delivered - 2 * len(s["robots"]) <= lat["cmd"]["count"] <= delivered
    assert lat["cmd"]["p50_ms"] >= delay * 1e3  # the injected delay is in the measured latency
    # A round trip contains both one-way trips, so each of its quantiles dominates theirs.
    for q in ("p50_ms", "p95_ms", "p99_ms", "max_ms"):
        assert lat["round_trip"][q] >= lat["obs"][q] and lat["round_trip"][q] >= lat["cmd"][q]
    assert isinstance(s["deadline_misses"], int) and s["deadline_misses"] >= 0
    assert math.isfinite(run.result.metrics["rms_position_error_m"])


def test_every_process_ends_when_the_plant_fails() -> None:
    started: list[SupervisorEvent] = []
    box: dict[str, Any] = {}

    def target() -> None:
        try:
            run_runtime(paper(30.0), on_event=started.append)
        except RuntimeFailure as exc:
            box["error"] = exc

    th = threading.Thread(target=target)
    th.start()
    end = time.monotonic() + 60
    while sum(e.kind == "alive" and e.process.startswith("robot") for e in started) < 2:
        assert time.monotonic() < end and th.is_alive(), [e for e in started if e.kind == "died"]
        time.sleep(0.02)
    pids = {e.process: e.pid for e in started if e.kind == "started"}
    time.sleep(0.3)
    assert pids["plant"] is not None
    psutil.Process(pids["plant"]).send_signal(signal.SIGKILL)
    th.join(30)
    assert not th.is_alive()
    assert str(box["error"]).startswith("plant exited with status -9")
    assert len(pids) == 3 and all(gone(p) for p in pids.values() if p is not None)


@pytest.mark.parametrize(
    "sig",
    [pytest.param(signal.SIGINT, id="SIGINT"), pytest.param(signal.SIGTERM, id="SIGTERM", marks=pytest.mark.slow)],
)
def test_every_process_ends_on_ctrl_c_of_the_supervisor(sig: signal.Signals) -> None:
    args = ["-m", "passivebot", "runtime", "paper", "--duration", "30"]
    for key, val in FAST.items():
        args += ["--set", f"{key}={val}"]
    sup = popen_as_from_a_terminal([sys.executable, *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    children: list[Any] = []
    try:
        end = time.monotonic() + 30
        while len(children) < 3:
            assert time.monotonic() < end and sup.poll() is None
            children = psutil.Process(sup.pid).children(recursive=True)
            time.sleep(0.05)
        time.sleep(1.0)  # the run is under way
        sup.send_signal(sig)
        _, err = sup.communicate(timeout=30)
        assert sup.returncode == 130, err
        assert err.decode().strip().splitlines()[-1] == "error: interrupted"
        assert all(gone(c.pid) for c in children)
    finally:
        if sup.poll() is None:
            sup.kill()
            sup.wait()
        for c in children:
            if not gone(c.pid):
                c.kill()
