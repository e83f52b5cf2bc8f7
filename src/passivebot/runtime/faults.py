"""Fault injection for the runtime: parse ``--fault`` specs and decide, reproducibly, what to drop.

Spec grammar (one fault per ``--fault``; times are simulated seconds, an ``s`` suffix is allowed):

``loss:RATE``
    Each observation the plant sends and each command it receives is dropped with probability
    ``RATE`` in [0, 1]. The decision for the ``i``-th message on a link is a pure function of
    ``(seed, link, robot, i)`` (:func:`drop_draw`), so the same run drops the same messages
    and a test can recount the drops independently.
``delay:D`` and ``jitter:J``
    Commands reach the plant's controller input ``D + U(0, J)`` late (``ms``, ``us`` or ``s``;
    a bare number is seconds); the draw is again a pure function of the message index.
``kill:ROBOT@TIME``, ``restart:ROBOT@TIME``
    The supervisor SIGKILLs (or starts again) robot ``ROBOT``'s process when the simulation
    reaches ``TIME``.
``nan:ROBOT@TIME``
    Robot ``ROBOT`` puts a NaN in its first brake command at or after ``TIME`` (a broken
    controller); the plant's watchdog must reject it.

The injection happens at the plant, on both links, because the plant (where a real robot's
brake driver and radio sit) is where losses and delays are observed; a dropped observation is
therefore never waited for, and a dropped command is counted on arrival.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "LINK_COMMAND",
    "LINK_OBSERVATION",
    "FaultEvent",
    "FaultPlan",
    "FaultSpecError",
    "delay_draw",
    "drop_draw",
    "parse_faults",
]

#: Link ids used in the loss and delay draws.
LINK_OBSERVATION = 0
LINK_COMMAND = 1

EventKind = Literal["kill", "restart", "nan"]


class FaultSpecError(ValueError):
    """A ``--fault`` spec that cannot be parsed; the message names the spec."""


@dataclass(frozen=True)
class FaultEvent:
    """A fault at a simulated time.

    Attributes
    ----------
    kind : {"kill", "restart", "nan"}
    robot : int
        Robot index.
    t : float
        Simulated time, s.
    """

    kind: EventKind
    robot: int
    t: float


@dataclass(frozen=True)
class FaultPlan:
    """Every fault of one run.

    Attributes
    ----------
    loss : float
        Drop probability of each message, in [0, 1].
    delay : float
        Fixed extra latency of each command, s.
    jitter : float
        Upper bound of the uniform extra latency of each command, s.
    events : tuple of FaultEvent
        Sorted by time.
    specs : tuple of str
        The specs it was parsed from.
    """

    loss: float = 0.0
    delay: float = 0.0
    jitter: float = 0.0
    events: tuple[FaultEvent, ...] = ()
    specs: tuple[str, ...] = ()

    def check_robots(self, n_robots: int) -> None:
        """Refuse an event naming a robot that the scenario does not have.

        Raises
        ------
        FaultSpecError
        """
        for e in self.events:
            if e.robot >= n_robots:
                raise FaultSpecError(
                    f"--fault '{e.kind}:{e.robot}@{e.t:g}': robot {e.robot} does not exist "
                    f"(the scenario has robots 0..{n_robots - 1})"
                )

    def events_for(self, robot: int, kind: EventKind) -> tuple[FaultEvent, ...]:
        """The events of one kind for one robot."""
        return tuple(e for e in self.events if e.robot == robot and e.kind == kind)


_DURATION = re.compile(r"^([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)(ms|us|s)?$")
_AT = re.compile(r"^([0-9]+)@([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)s?$")
_UNITS = {None: 1.0, "s": 1.0, "ms": 1e-3, "us": 1e-6}


def _duration(spec: str, text: str) -> float:
    m = _DURATION.match(text)
    if m is None:
        raise FaultSpecError(f"--fault {spec!r}: expected a duration such as 5ms, 0.5s or 200us, got {text!r}")
    return float(m.group(1)) * _UNITS[m.group(2)]


def parse_faults(specs: Sequence[str]) -> FaultPlan:
    """Parse ``--fault`` specs (grammar in the module docstring).

    Raises
    ------
    FaultSpecError
        One line naming the first bad spec and what was expected.
    """
    loss = delay = jitter = 0.0
    events: list[FaultEvent] = []
    for spec in specs:
        kind, sep, arg = spec.partition(":")
        kind = kind.strip().lower()
        arg = arg.strip()
        if not sep or not arg:
            raise FaultSpecError(
                f"--fault {spec!r}: expected KIND:ARG with KIND one of loss, delay, jitter, kill, restart, nan"
            )
        if kind == "loss":
            try:
                rate = float(arg[:-1]) / 100.0 if arg.endswith("%") else float(arg)
            except ValueError:
                rate = math.nan
            if not 0.0 <= rate <= 1.0:
                raise FaultSpecError(f"--fault {spec!r}: loss rate must be a number in [0, 1] (or 0%..100%)")
            loss = rate
        elif kind in ("delay", "jitter"):
            value = _duration(spec, arg)
            if kind == "delay":
                delay = value
            else:
                jitter = value
        elif kind in ("kill", "restart", "nan"):
            m = _AT.match(arg)
            if m is None:
                raise FaultSpecError(f"--fault {spec!r}: expected {kind}:ROBOT@TIME, e.g. {kind}:1@5")
            events.append(FaultEvent(kind, int(m.group(1)), float(m.group(2))))  # type: ignore[arg-type]
        else:
            raise FaultSpecError(
                f"--fault {spec!r}: unknown fault {kind!r}; known: loss, delay, jitter, kill, restart, nan"
            )
    events.sort(key=lambda e: (e.t, e.robot, e.kind))
    return FaultPlan(loss=loss, delay=delay, jitter=jitter, events=tuple(events), specs=tuple(specs))


def _uniforms(seed: int, link: int, robot: int, index: int) -> NDArray[np.float64]:
    # A fresh counter-based stream per message: the draw depends on nothing but its key, not on
    # the order in which messages happen to arrive.
    return np.random.default_rng([seed, 0x5EED, link, robot, index]).random(2)


def drop_draw(seed: int, link: int, robot: int, index: int) -> float:
    """The uniform number in [0, 1) compared with the loss rate for message ``index`` of a link.

    The message is dropped when the draw is below the rate.
    """
    return float(_uniforms(seed, link, robot, index)[0])


def delay_draw(seed: int, link: int, robot: int, index: int, delay: float, jitter: float) -> float:
    """Extra latency ``delay + U(0, jitter)`` of message ``index`` of a link, s."""
    return delay + jitter * float(_uniforms(seed, link, robot, index)[1])
