"""One robot's controller as its own process: ``python -m passivebot.runtime.robot_node CONFIG K``.

The node subscribes to robot ``K``'s sensor key only, answers each observation with one brake
command on robot ``K``'s command key, reports its state on its status key, and holds a
liveliness token while it runs. It never sees another robot's messages.

When observations queue up (a busy host), only the newest is answered; the others are counted
as skipped. Every input is checked: an undecodable message is counted and ignored (there is no step to
answer); an observation for another robot, an old one (``step`` not newer than the last
answered, or older than ``max_obs_age`` on the wall clock), or one holding a non-finite number
is answered with the controller's safe output (brakes released) flagged ``safe``, and a
controller that raises is answered the same way: the node never crashes on its input.

It stops on SIGTERM or SIGINT (reporting its counters in a last ``stopped`` status) and when
its parent process goes away (no orphans).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from passivebot.brakes import allocate_brakes
from passivebot.control import ControlOutput, RobotController, make_controller
from passivebot.runtime.config import RunConfig
from passivebot.runtime.faults import FaultEvent, parse_faults
from passivebot.runtime.messages import CommandMsg, MessageError, ObservationMsg, StatusMsg, decode, encode, finite
from passivebot.runtime.transport import RecordingSession
from passivebot.scenario import build_path, build_plan, scenario_from_dict

__all__ = ["RobotNode", "die_with_parent", "main"]

# How often an idle node repeats its "ready" status (the supervisor may subscribe late), s.
_READY_EVERY = 0.25


def die_with_parent() -> None:
    """Ask Linux to send SIGTERM to this process when its parent dies (no orphans); no-op elsewhere."""
    if sys.platform.startswith("linux"):
        import ctypes

        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


class RobotNode:
    """Robot ``index``'s node: its controller behind its own keys.

    Parameters
    ----------
    config : RunConfig
    index : int
        The robot.
    """

    def __init__(self, config: RunConfig, index: int) -> None:
        scenario = scenario_from_dict(config.scenario)
        n = len(scenario.robots)
        if not 0 <= index < n:
            raise ValueError(f"index: must be in [0, {n}), got {index}")
        self.config = config
        self.index = index
        plan = build_plan(scenario, config.controller, path=build_path(scenario))
        self.controller: RobotController = make_controller(config.controller, plan, index)
        self.controller.reset()
        # Load the compiled brake allocation now, before the node says it is alive: numba's
        # start-up (about a second in a cold process) must not delay the first command.
        robot = plan.robots[index]
        allocate_brakes(robot, np.zeros(robot.n_wheels), np.zeros(2))
        self._nan_events: list[FaultEvent] = list(parse_faults(config.faults).events_for(index, "nan"))
        self.counters = {
            "obs_received": 0,
            "obs_undecodable": 0,
            "obs_stale": 0,
            "obs_skipped": 0,
            "obs_nonfinite": 0,
            "controller_errors": 0,
            "cmd_sent": 0,
            "safe_outputs": 0,
            "nan_injected": 0,
        }
        self._inbox: queue.SimpleQueue[tuple[bytes, int]] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._last_step = -1
        self._cmd_seq = 0
        self._status_seq = 0
        keys = config.keys
        self.session = RecordingSession(listen=(), connect=(config.supervisor_endpoint, config.plant_endpoint))
        try:
            self.session.subscribe(keys.sensors(index), self._on_sample)
            self._cmd_pub = self.session.publisher(keys.command(index))
            self._status_pub = self.session.publisher(keys.status(index))
            # Declared last: a peer that sees the token has already seen the subscription.
            self.session.token(keys.alive(index))
        except BaseException:
            self.session.close()
            raise

    def _on_sample(self, sample: Any) -> None:
        self._inbox.put((sample.payload.to_bytes(), time.monotonic_ns()))

    def stop(self) -> None:
        """Ask the loop to end (safe from a signal handler)."""
        self._stop.set()

    def _status(self, state: str) -> None:
        msg = StatusMsg(
            seq=self._status_seq,
            stamp=time.monotonic_ns(),
            robot=self.index,
            state=state,  # type: ignore[arg-type]
            pid=os.getpid(),
            subscriptions=tuple(self.session.subscriptions),
            publications=tuple(self.session.publications),
            counters=dict(self.counters),
        )
        self._status_seq += 1
        self._status_pub.put(encode(msg))

    def _decide(self, msg: ObservationMsg, received: int) -> tuple[ControlOutput, bool]:
        """The output for one observation, and whether it is the safe one."""
        c = self.controller
        age = (received - msg.stamp) * 1e-9
        if msg.robot != self.index or msg.step <= self._last_step or age > self.config.max_obs_age:
            self.counters["obs_stale"] += 1
            return c.safe_output(), True
        scalars = (msg.t, msg.joint_angle, *msg.wheel_angles, *msg.wheel_speeds, *msg.odometry)
        if not finite(scalars) or not msg.valid:
            self.counters["obs_nonfinite"] += 1
            c.reset()  # no stale joint-rate history across a sensor dropout
            return c.safe_output(), True
        try:
            return c.step(msg.to_observation()), False
        except Exception:  # a controller bug must not take the robot's node down
            self.counters["controller_errors"] += 1
            c.reset()
            return c.safe_output(), True

    def handle(self, data: bytes, received: int) -> CommandMsg | None:
        """Answer one raw observation (None when it cannot even be decoded)."""
        self.counters["obs_received"] += 1
        try:
            msg = decode(data, ObservationMsg)
        except MessageError:
            self.counters["obs_undecodable"] += 1
            return None
        assert isinstance(msg, ObservationMsg)
        out, safe = self._decide(msg, received)
        if safe:
            self.counters["safe_outputs"] += 1
        else:
            self._last_step = msg.step
        cmd = CommandMsg.from_output(
            out,
            seq=self._cmd_seq,
            robot=self.index,
            step=msg.step,
            t=msg.t,
            safe=safe,
            obs_stamp=msg.stamp,
            obs_received=received,
        )
        if self._nan_events and msg.t >= self._nan_events[0].t - 1e-9:
            # Fault injection: a broken controller (the plant's watchdog must catch it).
            self._nan_events.pop(0)
            self.counters["nan_injected"] += 1
            cmd = CommandMsg(**{**cmd.__dict__, "commands": (float("nan"), *cmd.commands[1:])})
        return cmd

    def run(self) -> None:
        """Serve observations until stopped or orphaned; then report ``stopped`` and close."""
        parent = os.getppid()
        last_ready = 0.0
        try:
            while not self._stop.is_set():
                try:
                    data, received = self._inbox.get(timeout=0.05)
                except queue.Empty:
                    if os.getppid() != parent:
                        break  # the supervisor is gone
                    now = time.monotonic()
                    if self.counters["obs_received"] == 0 and now - last_ready > _READY_EVERY:
                        self._status("ready")
                        last_ready = now
                    continue
                # Behind (free-running on a busy host)? Act on the newest observation only: an
                # answer to an older one would reach the brakes later than it is useful.
                while True:
                    try:
                        newer = self._inbox.get_nowait()
                    except queue.Empty:
                        break
                    self.counters["obs_received"] += 1
                    self.counters["obs_skipped"] += 1
                    data, received = newer
                cmd = self.handle(data, received)
                if cmd is not None:
                    self._cmd_pub.put(encode(cmd))
                    self._cmd_seq += 1
                    self.counters["cmd_sent"] += 1
        finally:
            with contextlib.suppress(Exception):
                self._status("stopped")
                time.sleep(0.05)  # let the last status leave before the session closes
            self.session.close()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: ``CONFIG INDEX``."""
    die_with_parent()
    parser = argparse.ArgumentParser(prog="python -m passivebot.runtime.robot_node")
    parser.add_argument("config", help="RunConfig JSON written by the supervisor")
    parser.add_argument("index", type=int, help="robot index")
    args = parser.parse_args(argv)
    node = RobotNode(RunConfig.load(args.config), args.index)
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: node.stop())
    node.run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
