"""The plant as its own process: ``python -m passivebot.runtime.plant_node CONFIG``.

It runs the very loop of the in-process simulation (:class:`passivebot.sim.Simulation`) but
gets the robots' decisions over Zenoh instead of from objects in the process. It is written
so that a hardware bridge can take its place: all it needs from the robots is one command per
observation on their own keys, and everything that protects the hardware (the
:class:`~passivebot.runtime.watchdog.Watchdog`, the fault injection) lives here, beside the
brakes.

At each control step it (1) asks the supervisor for any kill or restart due at this simulated
time and waits until it is done; (2) publishes each robot's observation (unless the loss
injection drops it, or the robot is not alive); (3) gathers commands:

* ``lockstep``: it waits until every robot it sent an observation to has answered that step,
  its answer was dropped, its liveliness token went away, or ``deadline`` (wall clock) passed;
* ``free``: it takes the newest command that has arrived, and keeps the scenario's control
  rate in wall-clock time; so a command acts one control period after its observation at the
  earliest, as on a sampled real system, and one that has not arrived by the next control
  instant is a deadline miss;

(4) feeds them to the watchdog, which gives each robot's applied decision; (5) advances the
plant to the next control step. At the end it writes ``result.msgpack`` (the Result, lossless),
``stats.json`` (counters, latencies, watchdog and fault events) and, if asked, an MCAP log.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from passivebot.control import ControlOutput
from passivebot.result import Result
from passivebot.runtime.config import RunConfig
from passivebot.runtime.faults import (
    LINK_COMMAND,
    LINK_OBSERVATION,
    FaultPlan,
    delay_draw,
    drop_draw,
    parse_faults,
)
from passivebot.runtime.messages import (
    CommandMsg,
    MessageError,
    ObservationMsg,
    decode,
    encode,
    pack_result,
)
from passivebot.runtime.robot_node import die_with_parent
from passivebot.runtime.transport import RecordingSession
from passivebot.runtime.watchdog import SafeBrake, Watchdog
from passivebot.scenario import scenario_from_dict
from passivebot.sim import Simulation

__all__ = ["CommandInbox", "PlantNode", "latency_summary", "main"]

RESULT_FILE = "result.msgpack"
STATS_FILE = "stats.json"


def latency_summary(samples_ns: Sequence[int]) -> dict[str, float | int | None]:
    """``count``, ``p50_ms``, ``p95_ms``, ``p99_ms``, ``max_ms`` of latencies in ns (None when empty)."""
    if not samples_ns:
        return {"count": 0, "p50_ms": None, "p95_ms": None, "p99_ms": None, "max_ms": None}
    ms = np.asarray(samples_ns, dtype=float) * 1e-6
    p50, p95, p99 = np.percentile(ms, [50, 95, 99])
    return {
        "count": len(ms),
        "p50_ms": float(p50),
        "p95_ms": float(p95),
        "p99_ms": float(p99),
        "max_ms": float(ms.max()),
    }


class CommandInbox:
    """Commands as they reach the plant's brake drivers, after the injected loss and delay.

    All of the plant's shared state is guarded by :attr:`cond` (Zenoh callbacks run on
    Zenoh's threads); the main loop waits on it.

    Parameters
    ----------
    n_robots : int
    faults : FaultPlan
    seed : int
        Seed of the loss and delay draws.
    """

    def __init__(self, n_robots: int, faults: FaultPlan, seed: int) -> None:
        self.cond = threading.Condition()
        self.faults = faults
        self.seed = seed
        self.arrived = [0] * n_robots
        self.dropped = [0] * n_robots
        self.undecodable = [0] * n_robots
        self.alive: set[int] = set()
        # Per robot: (release time ns, arrival ns, message or None when dropped, step).
        self._pending: list[list[tuple[int, int, CommandMsg | None, int]]] = [[] for _ in range(n_robots)]

    def on_command(self, robot: int, data: bytes) -> None:
        """A raw command from robot ``robot``'s key (called on Zenoh's thread)."""
        now = time.monotonic_ns()
        f = self.faults
        with self.cond:
            i = self.arrived[robot]
            self.arrived[robot] += 1
            try:
                msg = decode(data, CommandMsg)
            except MessageError:
                self.undecodable[robot] += 1
                return
            assert isinstance(msg, CommandMsg)
            if f.loss > 0 and drop_draw(self.seed, LINK_COMMAND, robot, i) < f.loss:
                self.dropped[robot] += 1
                # A tombstone, so a lockstep plant stops waiting for an answer that was lost.
                self._pending[robot].append((now, now, None, msg.step))
            else:
                extra = delay_draw(self.seed, LINK_COMMAND, robot, i, f.delay, f.jitter) if f.delay or f.jitter else 0.0
                self._pending[robot].append((now + round(extra * 1e9), now, msg, msg.step))
            self.cond.notify_all()

    def on_alive(self, robot: int, alive: bool) -> None:
        """Liveliness change of robot ``robot`` (called on Zenoh's thread)."""
        with self.cond:
            if alive:
                self.alive.add(robot)
            else:
                self.alive.discard(robot)
            self.cond.notify_all()

    def take(self, robot: int, now: int) -> list[tuple[int, CommandMsg | None, int]]:
        """Pop robot ``robot``'s entries released by ``now``: (release ns, message, step). Hold :attr:`cond`."""
        ready = [e for e in self._pending[robot] if e[0] <= now]
        if ready:
            self._pending[robot] = [e for e in self._pending[robot] if e[0] > now]
        return [(e[0], e[2], e[3]) for e in sorted(ready)]

    def next_release(self) -> int | None:
        """Earliest pending release time, ns (hold :attr:`cond`)."""
        times = [e[0] for p in self._pending for e in p]
        return min(times) if times else None


class PlantNode:
    """The plant process: simulation, watchdog, fault injection, logs.

    Parameters
    ----------
    config : RunConfig
    """

    def __init__(self, config: RunConfig) -> None:
        self.config = config
        scenario = scenario_from_dict(config.scenario)
        self.scenario = scenario
        self.sim = Simulation(scenario, config.controller)
        n = self.sim.n_robots
        self.n = n
        self.faults = parse_faults(config.faults)
        self.faults.check_robots(n)
        k = self.sim.params.n_wheels
        share = scenario.object.mass / n
        laws = [
            SafeBrake.from_robot(
                mass=r.mass + share,
                wheel_radius=r.layout.wheel_radius,
                n_wheels=k,
                max_brake_torque=r.layout.max_brake_torque,
                params=config.watchdog,
            )
            for r in scenario.robots
        ]
        self.watchdog = Watchdog(laws, [r.layout.max_brake_torque for r in scenario.robots], k, config.watchdog)
        self.inbox = CommandInbox(n, self.faults, scenario.seed)
        self.obs_attempted = [0] * n
        self.obs_dropped = [0] * n
        self.obs_sent = [0] * n
        self.obs_not_alive = [0] * n
        self.deadline_misses = [0] * n
        self.late = [0] * n
        self.fresh = [0] * n
        self.lat_obs: list[int] = []
        self.lat_cmd: list[int] = []
        self.lat_rtt: list[int] = []
        self.fault_log: list[dict[str, Any]] = []
        self.overruns = 0
        self._replies: dict[int, dict[str, Any]] = {}
        self._obs_seq = [0] * n
        self._last_applied = [-1] * n
        self._sent_steps: list[set[int]] = [set() for _ in range(n)]
        self._answered: list[set[int]] = [set() for _ in range(n)]
        self._logger: Any = None
        keys = config.keys
        self.keys = keys
        self.session = RecordingSession(listen=(config.plant_endpoint,), connect=(config.supervisor_endpoint,))
        try:
            self.session.watch_liveliness(keys.alive_robots, self._on_alive)
            self.session.subscribe(keys.commands, self._on_command)
            self.session.subscribe(keys.reply, self._on_reply)
            self._sensor_pubs = [self.session.publisher(keys.sensors(j)) for j in range(n)]
            self._request_pub = self.session.publisher(keys.request)
            self.session.token(keys.alive_plant)
            if config.mcap is not None:
                from passivebot.runtime.mcap_log import McapRecorder

                self._logger = McapRecorder(config.mcap)
        except BaseException:
            self.session.close()
            raise

    # ------------------------------------------------------------------ Zenoh callbacks

    @staticmethod
    def _robot_of(key: str) -> int | None:
        parts = key.split("/")
        try:
            return int(parts[parts.index("robot") + 1])
        except (ValueError, IndexError):
            return None

    def _on_alive(self, key: str, alive: bool) -> None:
        j = self._robot_of(key)
        if j is not None and 0 <= j < self.n:
            self.inbox.on_alive(j, alive)

    def _on_command(self, sample: Any) -> None:
        j = self._robot_of(str(sample.key_expr))
        if j is None or not 0 <= j < self.n:
            return
        data = sample.payload.to_bytes()
        if self._logger is not None:
            self._logger.raw(f"/robot{j}/command", data, self.sim.t)
        self.inbox.on_command(j, data)

    def _on_reply(self, sample: Any) -> None:
        try:
            d = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
        except Exception:  # a bad reply is ignored; the request then times out
            return
        if isinstance(d, dict) and isinstance(d.get("id"), int):
            with self.inbox.cond:
                self._replies[d["id"]] = d
                self.inbox.cond.notify_all()

    # ------------------------------------------------------------------ steps

    def wait_alive(self, robots: set[int], timeout: float, *, alive: bool = True) -> bool:
        """Wait until every robot of ``robots`` is (or is not) alive; False on timeout."""
        end = time.monotonic() + timeout
        with self.inbox.cond:
            while True:
                ok = robots <= self.inbox.alive if alive else not (robots & self.inbox.alive)
                left = end - time.monotonic()
                if ok or left <= 0:
                    return ok
                self.inbox.cond.wait(left)

    def _faults_due(self, t: float, done: set[int]) -> None:
        for i, e in enumerate(self.faults.events):
            if i in done or e.kind == "nan" or e.t > t + 1e-9:
                continue
            done.add(i)
            self._request_pub.put(msgpack.packb({"id": i, "action": e.kind, "robot": e.robot, "t": t}))
            end = time.monotonic() + self.config.startup_timeout
            with self.inbox.cond:
                while i not in self._replies and time.monotonic() < end:
                    self.inbox.cond.wait(end - time.monotonic())
                reply = self._replies.get(i, {"ok": False, "detail": "no reply from the supervisor"})
            # Let the liveliness view catch up, so no deadline is spent waiting for a dead robot.
            self.wait_alive({e.robot}, 5.0, alive=e.kind == "restart")
            self.fault_log.append(
                {
                    "t": t,
                    "kind": e.kind,
                    "robot": e.robot,
                    "ok": bool(reply.get("ok")),
                    "detail": str(reply.get("detail", "")),
                }
            )

    def _publish(self, step: int, observations: Sequence[Any]) -> None:
        f = self.faults
        with self.inbox.cond:
            alive = set(self.inbox.alive)
        for j, obs in enumerate(observations):
            if j not in alive:
                self.obs_not_alive[j] += 1
                continue
            i = self.obs_attempted[j]
            self.obs_attempted[j] += 1
            if f.loss > 0 and drop_draw(self.inbox.seed, LINK_OBSERVATION, j, i) < f.loss:
                self.obs_dropped[j] += 1
                continue
            msg = ObservationMsg.from_observation(obs, seq=self._obs_seq[j], step=step)
            self._obs_seq[j] += 1
            data = encode(msg)
            self._sensor_pubs[j].put(data)
            self.obs_sent[j] += 1
            self._sent_steps[j].add(step)
            if self._logger is not None:
                self._logger.raw(f"/robot{j}/sensors", data, obs.t)

    def _deliver(self, j: int, release: int, msg: CommandMsg) -> None:
        self.lat_obs.append(msg.obs_received - msg.obs_stamp)
        self.lat_cmd.append(release - msg.stamp)
        self.lat_rtt.append(release - msg.obs_stamp)
        self._answered[j].add(msg.step)

    def _collect_lockstep(self, step: int) -> list[CommandMsg | None]:
        got: list[CommandMsg | None] = [None] * self.n
        waiting = {j for j in range(self.n) if step in self._sent_steps[j]}
        end = time.monotonic_ns() + round(self.config.deadline * 1e9)
        inbox = self.inbox
        with inbox.cond:
            while True:
                now = time.monotonic_ns()
                for j in range(self.n):
                    for release, msg, s in inbox.take(j, now):
                        if s != step:
                            self.late[j] += 1  # an answer to an older step: not fresh
                        elif msg is None:
                            waiting.discard(j)  # lost by the injection: nothing to wait for
                        else:
                            self._deliver(j, release, msg)
                            got[j] = msg
                            waiting.discard(j)
                waiting &= inbox.alive  # a dead robot will not answer
                if not waiting:
                    break
                if now >= end:
                    for j in waiting:
                        self.deadline_misses[j] += 1
                    break
                nxt = inbox.next_release()
                until = end if nxt is None else min(end, nxt)
                inbox.cond.wait(max(until - now, 0) * 1e-9 + 1e-4)
        for j in range(self.n):  # this step is settled; keep the sets small
            self._sent_steps[j].discard(step)
            self._answered[j].discard(step)
        return got

    def _collect_free(self, step: int) -> list[CommandMsg | None]:
        got: list[CommandMsg | None] = [None] * self.n
        now = time.monotonic_ns()
        with self.inbox.cond:
            for j in range(self.n):
                for release, msg, _ in self.inbox.take(j, now):
                    if msg is None:
                        continue
                    self._deliver(j, release, msg)
                    if got[j] is None or msg.step > got[j].step:  # type: ignore[union-attr]
                        got[j] = msg
        # The previous step's answer had to be here by now.
        for j in range(self.n):
            prev = step - 1
            if prev in self._sent_steps[j] and prev not in self._answered[j]:
                self.deadline_misses[j] += 1
            self._sent_steps[j].discard(prev - 1)
            self._answered[j] = {s for s in self._answered[j] if s >= prev}
        return got

    def run(self) -> Result:
        """Wait for the robots, run the loop to the end, write the outputs; the Result."""
        cfg, sim = self.config, self.sim
        if not self.wait_alive(set(range(self.n)), cfg.startup_timeout):
            with self.inbox.cond:
                missing = sorted(set(range(self.n)) - self.inbox.alive)
            raise RuntimeError(f"robots {missing} not alive within {cfg.startup_timeout:g} s")
        lockstep = cfg.mode == "lockstep"
        period_ns = round(sim.scenario.control_period * 1e9)
        done_events: set[int] = set()
        t_start = time.monotonic_ns()
        wall0 = time.monotonic()
        while not sim.done:
            if sim.control_due:
                step, t = sim.control_step, sim.t
                self._faults_due(t, done_events)
                observations = sim.observations()
                self._publish(step, observations)
                got = self._collect_lockstep(step) if lockstep else self._collect_free(step)
                outputs: list[ControlOutput] = []
                for j, msg in enumerate(got):
                    fresh = msg is not None and (msg.step == step if lockstep else msg.step > self._last_applied[j])
                    if fresh:
                        assert msg is not None
                        self._last_applied[j] = msg.step
                        self.fresh[j] += 1
                    self.watchdog.offer(t, msg, j, fresh=fresh)
                    outputs.append(self.watchdog.output(j, observations[j].wheel_speeds))
                sim.apply(outputs)
            sim.advance()
            if not lockstep and sim.control_due:
                # Keep the control rate in wall-clock time.
                wait = t_start + sim.control_step * period_ns - time.monotonic_ns()
                if wait > 0:
                    time.sleep(wait * 1e-9)
                else:
                    self.overruns += 1
        result = sim.finish()
        self._write(result, time.monotonic() - wall0)
        return result

    def stats(self, wall_time: float) -> dict[str, Any]:
        """Counters, latencies and events of the run (what ``stats.json`` holds)."""
        ib, wd = self.inbox, self.watchdog
        robots = [
            {
                "obs_attempted": self.obs_attempted[j],
                "obs_dropped": self.obs_dropped[j],
                "obs_sent": self.obs_sent[j],
                "obs_not_alive": self.obs_not_alive[j],
                "cmd_arrived": ib.arrived[j],
                "cmd_dropped": ib.dropped[j],
                "cmd_undecodable": ib.undecodable[j],
                "cmd_fresh": self.fresh[j],
                "cmd_late": self.late[j],
                "deadline_misses": self.deadline_misses[j],
                "watchdog_invalid": wd.invalid[j],
                "watchdog_stale": wd.stale[j],
                "safe_steps": wd.safe_steps[j],
                "safe_damping": wd.safe_laws[j].damping,
                "safe_max_command": wd.safe_laws[j].max_command,
            }
            for j in range(self.n)
        ]
        return {
            "mode": self.config.mode,
            "faults": list(self.faults.specs),
            "loss_seed": self.inbox.seed,
            "control_steps": int(self.sim.control_step) + 1,
            "wall_time_s": wall_time,
            "overruns": self.overruns,
            "deadline_misses": int(sum(self.deadline_misses)),
            "watchdog_timeout_s": self.watchdog.params.timeout,
            "watchdog_bound_s": self.watchdog.bound(self.scenario.control_period),
            "latency": {
                "obs": latency_summary(self.lat_obs),
                "cmd": latency_summary(self.lat_cmd),
                "round_trip": latency_summary(self.lat_rtt),
            },
            "robots": robots,
            "watchdog_events": [asdict(e) for e in wd.events],
            "fault_events": self.fault_log,
            "plant_subscriptions": list(self.session.subscriptions),
        }

    def _write(self, result: Result, wall_time: float) -> None:
        out = Path(self.config.out_dir)
        out.mkdir(parents=True, exist_ok=True)
        tmp = out / (RESULT_FILE + ".tmp")
        tmp.write_bytes(pack_result(result))
        tmp.replace(out / RESULT_FILE)  # whole or absent
        (out / STATS_FILE).write_text(json.dumps(self.stats(wall_time), indent=1), encoding="utf-8")
        if self._logger is not None:
            self._logger.finish(result)
            self._logger = None

    def close(self) -> None:
        """Close the session (and an unfinished log)."""
        if self._logger is not None:
            with contextlib.suppress(Exception):
                self._logger.close()
        self.session.close()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: ``CONFIG``."""
    die_with_parent()
    parser = argparse.ArgumentParser(prog="python -m passivebot.runtime.plant_node")
    parser.add_argument("config", help="RunConfig JSON written by the supervisor")
    args = parser.parse_args(argv)

    def _terminate(*_: Any) -> None:
        raise SystemExit(143)

    signal.signal(signal.SIGTERM, _terminate)
    node = PlantNode(RunConfig.load(args.config))
    try:
        node.run()
    finally:
        node.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
