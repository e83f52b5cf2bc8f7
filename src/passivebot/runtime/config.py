"""The wiring of one runtime run, handed by the supervisor to every node as a JSON file."""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

from passivebot.errors import check_positive
from passivebot.runtime.transport import Keys, check_loopback_endpoint
from passivebot.runtime.watchdog import WatchdogParams

__all__ = ["MODES", "RunConfig"]

#: Run modes: the plant waits for every command (``lockstep``) or keeps wall-clock time (``free``).
MODES = ("lockstep", "free")

Mode = Literal["lockstep", "free"]


@dataclass(frozen=True)
class RunConfig:
    """Everything a node needs to join a run.

    Attributes
    ----------
    run_id : str
        Unique per run; the key expressions live under ``passivebot/<run_id>``.
    scenario : dict
        ``Scenario.model_dump(mode="json")``.
    controller : str
        Controller name.
    mode : {"lockstep", "free"}
    supervisor_endpoint, plant_endpoint : str
        ``tcp/127.0.0.1:PORT`` where the supervisor and the plant listen.
    faults : tuple of str
        ``--fault`` specs (parsed by every node with :func:`~passivebot.runtime.faults.parse_faults`).
    deadline : float
        Lockstep: the longest wall-clock wait for a step's commands, s.
    startup_timeout : float
        Longest wall-clock wait for the nodes to come up, s.
    max_obs_age : float
        A robot treats an observation older than this (wall clock, since it was sent) as stale, s.
    watchdog : WatchdogParams
    out_dir : str
        Where the plant writes ``result.msgpack`` and ``stats.json``.
    mcap : str or None
        MCAP file the plant writes, if any.
    """

    run_id: str
    scenario: dict[str, Any]
    controller: str
    mode: Mode
    supervisor_endpoint: str
    plant_endpoint: str
    out_dir: str
    faults: tuple[str, ...] = ()
    deadline: float = 1.0
    startup_timeout: float = 30.0
    max_obs_age: float = 1.0
    watchdog: WatchdogParams = field(default_factory=WatchdogParams)
    mcap: str | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode: must be one of {', '.join(MODES)}, got {self.mode!r}")
        check_loopback_endpoint(self.supervisor_endpoint)
        check_loopback_endpoint(self.plant_endpoint)
        check_positive("deadline", self.deadline)
        check_positive("startup_timeout", self.startup_timeout)
        check_positive("max_obs_age", self.max_obs_age)
        if not isinstance(self.run_id, str) or not self.run_id.isalnum():
            raise ValueError(f"run_id: must be a non-empty alphanumeric string, got {self.run_id!r}")

    @property
    def keys(self) -> Keys:
        """The run's key expressions."""
        return Keys(self.run_id)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write as JSON."""
        p = Path(path)
        p.write_text(json.dumps(asdict(self), indent=1), encoding="utf-8")
        return p

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> RunConfig:
        """Read a file written by :meth:`save`."""
        d = json.loads(Path(path).read_text(encoding="utf-8"))
        d["faults"] = tuple(d["faults"])
        d["watchdog"] = WatchdogParams(**d["watchdog"])
        return cls(**d)
