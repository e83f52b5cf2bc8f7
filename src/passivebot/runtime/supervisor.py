"""The supervisor: starts the plant process and one process per robot, watches them, ends them.

:func:`run_runtime` (and the ``passivebot runtime`` command) starts the plant
(``python -m passivebot.runtime.plant_node``), waits for its liveliness token, starts every robot
(``python -m passivebot.runtime.robot_node``), and then, until the plant exits:

* carries out the plant's fault requests at their simulated times (``kill``: SIGKILL the robot's
  process; ``restart``: start it again and wait for its liveliness token), and answers;
* reports every liveliness change (Zenoh tokens) and every unexpected process death.

At the end it stops the robots (SIGTERM, then SIGKILL after a grace time) and collects their
last ``stopped`` status (their counters). Whatever happens (success, a failed node, Ctrl-C), the
``finally`` block ends every process it started and waits for it, so no process outlives it;
the children also ask Linux to signal them if the supervisor itself dies.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack

from passivebot.control import CONTROLLERS
from passivebot.result import Result
from passivebot.runtime.config import MODES, Mode, RunConfig
from passivebot.runtime.faults import parse_faults
from passivebot.runtime.messages import MessageError, StatusMsg, decode, unpack_result
from passivebot.runtime.plant_node import RESULT_FILE, STATS_FILE
from passivebot.runtime.transport import RecordingSession, free_port, loopback_endpoint
from passivebot.runtime.watchdog import WatchdogParams
from passivebot.scenario import Scenario

__all__ = ["RuntimeFailure", "RuntimeRun", "Supervisor", "SupervisorEvent", "run_runtime", "runtime_metrics"]

# Grace time between SIGTERM and SIGKILL when stopping a node, s.
_GRACE = 5.0


class RuntimeFailure(RuntimeError):
    """A runtime run that could not finish: a node failed to start or exited with an error."""


@dataclass(frozen=True)
class SupervisorEvent:
    """Something the supervisor saw.

    Attributes
    ----------
    wall : float
        Seconds since the run started (wall clock).
    kind : str
        ``started``, ``alive``, ``lost`` (liveliness token gone), ``died`` (process exited while
        the run went on), ``killed``, ``restarted``, ``stopped``.
    process : str
        ``plant`` or ``robot K``.
    pid : int or None
    detail : str
    """

    wall: float
    kind: str
    process: str
    pid: int | None
    detail: str = ""


@dataclass
class RuntimeRun:
    """What a runtime run produced.

    Attributes
    ----------
    result : Result
        The plant's recorded run.
    stats : dict
        The plant's counters, latencies, watchdog and fault events (``stats.json``).
    statuses : dict of int to StatusMsg
        Each robot process's last status, by PID.
    events : list of SupervisorEvent
    pids : dict of str to list of int
        Every PID started, by process name (a restarted robot has several).
    config : RunConfig
    workdir : pathlib.Path or None
        Where the config, the plant's outputs and the node logs are (None: a temporary
        directory, already removed).
    """

    result: Result
    stats: dict[str, Any]
    statuses: dict[int, StatusMsg]
    events: list[SupervisorEvent]
    pids: dict[str, list[int]]
    config: RunConfig
    workdir: Path | None

    def robot_counters(self, robot: int) -> dict[str, int]:
        """Robot ``robot``'s counters summed over its processes (restarts included)."""
        total: dict[str, int] = {}
        for st in self.statuses.values():
            if st.robot == robot:
                for key, val in st.counters.items():
                    total[key] = total.get(key, 0) + val
        return total


def runtime_metrics(run: RuntimeRun) -> dict[str, Any]:
    """The Result's metrics plus ``runtime_*`` keys: mode, deadline misses, latencies, deaths."""
    s = run.stats
    m: dict[str, Any] = dict(run.result.metrics)
    m["runtime_mode"] = s["mode"]
    m["runtime_deadline_misses"] = s["deadline_misses"]
    m["runtime_overruns"] = s["overruns"]
    for name in ("obs", "cmd", "round_trip"):
        for q in ("p50_ms", "p99_ms", "max_ms"):
            m[f"runtime_latency_{name}_{q}"] = s["latency"][name][q]
    m["runtime_robot_deaths"] = sum(1 for e in run.events if e.kind in ("died", "killed"))
    m["runtime_restarts"] = sum(1 for e in run.events if e.kind == "restarted")
    m["runtime_safe_steps"] = sum(r["safe_steps"] for r in s["robots"])
    m["runtime_watchdog_trips"] = sum(1 for e in s["watchdog_events"] if e["state"] == "safe")
    return m


@dataclass
class _Proc:
    name: str
    popen: subprocess.Popen[bytes]
    log: Path
    reported: bool = False


@dataclass
class Supervisor:
    """Runs one scenario on the runtime (see the module docstring and :func:`run_runtime`)."""

    scenario: Scenario
    controller: str | None = None
    mode: Mode = "lockstep"
    faults: Sequence[str] = ()
    workdir: str | os.PathLike[str] | None = None
    mcap: str | os.PathLike[str] | None = None
    deadline: float = 1.0
    startup_timeout: float = 30.0
    run_timeout: float | None = None
    watchdog: WatchdogParams = field(default_factory=WatchdogParams)
    on_event: Callable[[SupervisorEvent], None] | None = None
    python: str = sys.executable
    ports: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        name = self.scenario.controller.name if self.controller is None else self.controller
        if name not in CONTROLLERS:
            raise ValueError(f"controller: must be one of {', '.join(sorted(CONTROLLERS))}, got {name!r}")
        self.controller = name
        if self.ports is not None:
            sup, plant = (loopback_endpoint(p) for p in self.ports)  # each checked
            if sup == plant:
                raise ValueError(f"ports: the supervisor and the plant need two different ports, got {self.ports!r}")
        if self.mode not in MODES:
            raise ValueError(f"mode: must be one of {', '.join(MODES)}, got {self.mode!r}")
        parse_faults(self.faults).check_robots(len(self.scenario.robots))
        if self.watchdog.timeout < self.scenario.control_period:
            # A shorter timeout would trip between two commands that are on time.
            raise ValueError(
                f"watchdog.timeout: must be >= the control period {self.scenario.control_period:g} s, "
                f"got {self.watchdog.timeout!r}"
            )
        self.events: list[SupervisorEvent] = []
        self.statuses: dict[int, StatusMsg] = {}
        self.pids: dict[str, list[int]] = {}
        self._procs: dict[str, _Proc] = {}
        self._cond = threading.Condition()
        self._alive: set[str] = set()
        self._requests: queue.SimpleQueue[dict[str, Any]] = queue.SimpleQueue()
        self._t0 = time.monotonic()

    # ------------------------------------------------------------------ events

    def _event(self, kind: str, process: str, pid: int | None, detail: str = "") -> None:
        e = SupervisorEvent(time.monotonic() - self._t0, kind, process, pid, detail)
        with self._cond:
            self.events.append(e)
        if self.on_event is not None:
            self.on_event(e)

    def _on_alive(self, key: str, alive: bool) -> None:
        tail = key.split("/alive/", 1)[-1]  # "plant" or "robot/K"
        name = tail.replace("/", " ")
        with self._cond:
            (self._alive.add if alive else self._alive.discard)(name)
            self._cond.notify_all()
            proc = self._procs.get(name)
        self._event("alive" if alive else "lost", name, proc.popen.pid if proc else None, "liveliness token")

    def _on_status(self, sample: Any) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), StatusMsg)
        except MessageError:
            return
        assert isinstance(msg, StatusMsg)
        with self._cond:
            self.statuses[msg.pid] = msg
            self._cond.notify_all()

    def _on_request(self, sample: Any) -> None:
        try:
            d = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
        except Exception:  # not a request: ignore it (the plant will time out and say so)
            return
        if isinstance(d, dict):
            self._requests.put(d)

    def _wait(self, predicate: Callable[[], bool], timeout: float) -> bool:
        end = time.monotonic() + timeout
        with self._cond:
            while not predicate():
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    # ------------------------------------------------------------------ processes

    def _spawn(self, name: str, args: Sequence[str], workdir: Path) -> _Proc:
        log = workdir / (name.replace(" ", "") + ".log")
        with open(log, "ab") as fh:
            popen = subprocess.Popen(
                [self.python, *args],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=fh,
                # Own session: a Ctrl-C at the terminal reaches the supervisor only, which then
                # stops the nodes in order (robots never see a half-delivered SIGINT).
                start_new_session=True,
            )
        proc = _Proc(name, popen, log)
        with self._cond:
            self._procs[name] = proc
        self.pids.setdefault(name, []).append(popen.pid)
        self._event("started", name, popen.pid)
        return proc

    @staticmethod
    def _log_tail(proc: _Proc) -> str:
        try:
            lines = [ln for ln in proc.log.read_text(encoding="utf-8", errors="replace").splitlines() if ln.strip()]
        except OSError:
            return ""
        return lines[-1].strip() if lines else ""

    def _end(self, proc: _Proc, grace: float) -> None:
        p = proc.popen
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(grace)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()

    def _handle_request(self, req: dict[str, Any], cfg_path: Path, workdir: Path, reply: Any) -> None:
        action, robot = req.get("action"), req.get("robot")
        name = f"robot {robot}"
        ok, detail = False, f"unknown request {action!r}"
        proc = self._procs.get(name)
        if action == "kill":
            if proc is not None and proc.popen.poll() is None:
                proc.popen.kill()
                proc.popen.wait()
                proc.reported = True
                self._event("killed", name, proc.popen.pid, f"SIGKILL at simulated t={req.get('t', 0.0):g} s (fault)")
                ok, detail = True, "killed"
            else:
                ok, detail = False, "not running"
        elif action == "restart":
            if proc is not None and proc.popen.poll() is None:
                self._end(proc, _GRACE)
                proc.reported = True
            self._wait(lambda: name not in self._alive, 5.0)
            new = self._spawn(name, ["-m", "passivebot.runtime.robot_node", str(cfg_path), str(robot)], workdir)
            ok = self._wait(lambda: name in self._alive or new.popen.poll() is not None, self.startup_timeout)
            ok = ok and new.popen.poll() is None
            detail = "restarted" if ok else f"restart failed: {self._log_tail(new)}"
            self._event("restarted", name, new.popen.pid, f"at simulated t={req.get('t', 0.0):g} s (fault)")
        reply.put(msgpack.packb({"id": req.get("id"), "ok": ok, "detail": detail}))

    # ------------------------------------------------------------------ run

    def run(self) -> RuntimeRun:
        """Start, supervise and end the nodes; the plant's result and everyone's reports.

        Raises
        ------
        RuntimeFailure
            A node did not come up, the plant exited with an error, or ``run_timeout`` passed.
        """
        # Without a workdir the config, logs and outputs live in a temporary directory that is
        # removed at the end (the Result and stats are read into memory first).
        temp = tempfile.TemporaryDirectory(prefix="passivebot-run-") if self.workdir is None else None
        try:
            return self._run(Path(temp.name) if temp is not None else Path(self.workdir))  # type: ignore[arg-type]
        finally:
            if temp is not None:
                temp.cleanup()

    def _run(self, workdir: Path) -> RuntimeRun:
        workdir.mkdir(parents=True, exist_ok=True)
        if self.ports is not None:
            sup_port, plant_port = self.ports
        else:
            sup_port = free_port()
            plant_port = free_port()
            while plant_port == sup_port:
                plant_port = free_port()
        assert self.controller is not None
        cfg = RunConfig(
            run_id=uuid.uuid4().hex[:12],
            scenario=self.scenario.model_dump(mode="json"),
            controller=self.controller,
            mode=self.mode,
            supervisor_endpoint=loopback_endpoint(sup_port),
            plant_endpoint=loopback_endpoint(plant_port),
            out_dir=str(workdir / "plant"),
            faults=tuple(self.faults),
            deadline=self.deadline,
            startup_timeout=self.startup_timeout,
            watchdog=self.watchdog,
            mcap=None if self.mcap is None else str(Path(self.mcap).resolve()),
        )
        cfg_path = cfg.save(workdir / "config.json")
        keys = cfg.keys
        session = RecordingSession(listen=(cfg.supervisor_endpoint,), connect=())
        try:
            session.watch_liveliness(f"{keys.root}/alive/**", self._on_alive)
            session.subscribe(keys.statuses, self._on_status)
            session.subscribe(keys.request, self._on_request)
            reply = session.publisher(keys.reply)
            n = len(self.scenario.robots)
            plant = self._spawn("plant", ["-m", "passivebot.runtime.plant_node", str(cfg_path)], workdir)
            if not self._wait(lambda: "plant" in self._alive or plant.popen.poll() is not None, self.startup_timeout):
                raise RuntimeFailure(f"plant not alive within {self.startup_timeout:g} s")
            if plant.popen.poll() is not None:
                raise RuntimeFailure(
                    f"plant exited at start (status {plant.popen.returncode}): {self._log_tail(plant)}"
                )
            for k in range(n):
                self._spawn(f"robot {k}", ["-m", "passivebot.runtime.robot_node", str(cfg_path), str(k)], workdir)
            end = None if self.run_timeout is None else time.monotonic() + self.run_timeout
            while plant.popen.poll() is None:
                try:
                    req = self._requests.get(timeout=0.02)
                except queue.Empty:
                    req = None
                if req is not None:
                    self._handle_request(req, cfg_path, workdir, reply)
                for proc in list(self._procs.values()):
                    if proc.name != "plant" and not proc.reported and proc.popen.poll() is not None:
                        proc.reported = True
                        self._event("died", proc.name, proc.popen.pid, f"exit status {proc.popen.returncode}")
                if end is not None and time.monotonic() > end:
                    raise RuntimeFailure(f"run did not finish within {self.run_timeout:g} s")
            if plant.popen.returncode != 0:
                raise RuntimeFailure(f"plant exited with status {plant.popen.returncode}: {self._log_tail(plant)}")
            result = unpack_result((workdir / "plant" / RESULT_FILE).read_bytes())
            import json

            stats = json.loads((workdir / "plant" / STATS_FILE).read_text(encoding="utf-8"))
            self._stop_robots()
            kept = workdir if self.workdir is not None else None
            return RuntimeRun(result, stats, dict(self.statuses), list(self.events), dict(self.pids), cfg, kept)
        finally:
            for proc in self._procs.values():
                self._end(proc, 2.0)
            session.close()

    def _stop_robots(self) -> None:
        robots = [p for p in self._procs.values() if p.name != "plant" and p.popen.poll() is None]
        for p in robots:
            p.popen.send_signal(signal.SIGTERM)
        for p in robots:
            try:
                p.popen.wait(_GRACE)
            except subprocess.TimeoutExpired:
                p.popen.kill()
                p.popen.wait()
            p.reported = True
            self._event("stopped", p.name, p.popen.pid, f"exit status {p.popen.returncode}")
        pids = {p.popen.pid for p in robots if p.popen.returncode == 0}

        def have_all() -> bool:
            return all(pid in self.statuses and self.statuses[pid].state == "stopped" for pid in pids)

        self._wait(have_all, 2.0)


def run_runtime(
    scenario: Scenario,
    controller: str | None = None,
    *,
    mode: Mode = "lockstep",
    faults: Sequence[str] = (),
    workdir: str | os.PathLike[str] | None = None,
    mcap: str | os.PathLike[str] | None = None,
    deadline: float = 1.0,
    startup_timeout: float = 30.0,
    run_timeout: float | None = None,
    watchdog: WatchdogParams | None = None,
    on_event: Callable[[SupervisorEvent], None] | None = None,
    ports: tuple[int, int] | None = None,
) -> RuntimeRun:
    """Run ``scenario`` with one process per robot and a plant process, over Zenoh on loopback.

    Parameters
    ----------
    scenario : Scenario
    controller : str, optional
        Controller name (default: the scenario's).
    mode : {"lockstep", "free"}
        ``lockstep``: the plant waits for every command (equals :func:`passivebot.sim.simulate`
        bit for bit without faults); ``free``: wall-clock control rate, latencies measured.
    faults : sequence of str
        ``--fault`` specs (:mod:`passivebot.runtime.faults`).
    workdir : path, optional
        Where the config, outputs and node logs go (default: a new temporary directory).
    mcap : path, optional
        MCAP log the plant writes.
    deadline : float
        Lockstep: longest wait for one step's commands, s (wall clock).
    startup_timeout : float
        Longest wait for a node to come up, s.
    run_timeout : float, optional
        Give up (and end every node) after this long, s.
    watchdog : WatchdogParams, optional
    on_event : callable, optional
        Called with each :class:`SupervisorEvent` as it happens.
    ports : (int, int), optional
        The supervisor's and the plant's TCP ports on 127.0.0.1 (default: free ones, found at start).

    Raises
    ------
    ValueError
        An unknown controller or mode, or bad ports.
    passivebot.runtime.faults.FaultSpecError
        A bad fault spec.
    RuntimeFailure
        A node failed.
    """
    return Supervisor(
        scenario,
        controller,
        mode=mode,
        faults=tuple(faults),
        workdir=workdir,
        mcap=mcap,
        deadline=deadline,
        startup_timeout=startup_timeout,
        run_timeout=run_timeout,
        watchdog=watchdog or WatchdogParams(),
        on_event=on_event,
        ports=ports,
    ).run()
