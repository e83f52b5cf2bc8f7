"""Zenoh on loopback only: session configuration, key expressions, and a session that records
what it declares.

Every session is a Zenoh *peer* with explicit ``tcp/127.0.0.1:PORT`` endpoints; multicast and
gossip scouting are off, so nothing is discovered and nothing binds a non-loopback address.
The topology is explicit and minimal:

* the supervisor listens on its port;
* the plant listens on its port and connects to the supervisor;
* each robot listens nowhere and connects to the supervisor and to the plant.

Robots have no link to each other (the controllers exchange no messages, as in the paper).

Key expressions (``RUN`` is a per-run id, so two runs on one host never mix):

``passivebot/RUN/robot/K/sensors``   plant -> robot K observations
``passivebot/RUN/robot/K/command``   robot K -> plant brake commands
``passivebot/RUN/robot/K/status``    robot K -> supervisor status
``passivebot/RUN/alive/robot/K``     robot K's liveliness token
``passivebot/RUN/alive/plant``       the plant's liveliness token
``passivebot/RUN/supervisor/request``  plant -> supervisor (fault actions at simulated times)
``passivebot/RUN/supervisor/reply``    supervisor -> plant
"""

from __future__ import annotations

import ipaddress
import json
import socket
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "Keys",
    "RecordingSession",
    "check_loopback_endpoint",
    "free_port",
    "loopback_endpoint",
    "session_config",
]


@dataclass(frozen=True)
class Keys:
    """The key expressions of one run (see the module docstring)."""

    run: str

    @property
    def root(self) -> str:
        """``passivebot/RUN``."""
        return f"passivebot/{self.run}"

    def sensors(self, robot: int) -> str:
        """Robot ``robot``'s observation key."""
        return f"{self.root}/robot/{robot}/sensors"

    def command(self, robot: int) -> str:
        """Robot ``robot``'s command key."""
        return f"{self.root}/robot/{robot}/command"

    def status(self, robot: int) -> str:
        """Robot ``robot``'s status key."""
        return f"{self.root}/robot/{robot}/status"

    def alive(self, robot: int) -> str:
        """Robot ``robot``'s liveliness token."""
        return f"{self.root}/alive/robot/{robot}"

    @property
    def alive_robots(self) -> str:
        """Every robot's liveliness token."""
        return f"{self.root}/alive/robot/*"

    @property
    def alive_plant(self) -> str:
        """The plant's liveliness token."""
        return f"{self.root}/alive/plant"

    @property
    def commands(self) -> str:
        """Every robot's command key."""
        return f"{self.root}/robot/*/command"

    @property
    def statuses(self) -> str:
        """Every robot's status key."""
        return f"{self.root}/robot/*/status"

    @property
    def request(self) -> str:
        """Plant -> supervisor requests."""
        return f"{self.root}/supervisor/request"

    @property
    def reply(self) -> str:
        """Supervisor -> plant replies."""
        return f"{self.root}/supervisor/reply"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def loopback_endpoint(port: int) -> str:
    """``tcp/127.0.0.1:PORT``."""
    if isinstance(port, bool) or not isinstance(port, int) or not 0 < port < 65536:
        raise ValueError(f"port: must be an int in 1..65535, got {port!r}")
    return f"tcp/127.0.0.1:{port}"


def check_loopback_endpoint(endpoint: str) -> str:
    """``endpoint`` if it is ``tcp/<loopback IPv4>:PORT``, else ``ValueError`` naming it."""
    proto, _, rest = endpoint.partition("/")
    host, _, port = rest.rpartition(":")
    try:
        ok = proto == "tcp" and ipaddress.ip_address(host).is_loopback and 0 < int(port) < 65536
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(f"endpoint: must be tcp/127.0.0.1:PORT (loopback only), got {endpoint!r}")
    return endpoint


def session_config(listen: Sequence[str], connect: Sequence[str]) -> Any:
    """A Zenoh peer configuration: these loopback endpoints only, no scouting.

    Parameters
    ----------
    listen, connect : sequence of str
        ``tcp/127.0.0.1:PORT`` endpoints (checked).

    Returns
    -------
    zenoh.Config
    """
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([check_loopback_endpoint(e) for e in listen]))
    conf.insert_json5("connect/endpoints", json.dumps([check_loopback_endpoint(e) for e in connect]))
    # No discovery of any kind: multicast scouting would bind UDP on every interface, gossip
    # would make peers connect to addresses they learn from others.
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    # Keep retrying the explicit endpoints for a while rather than giving up at once.
    conf.insert_json5("connect/timeout_ms", "10000")
    return conf


@dataclass
class RecordingSession:
    """A Zenoh session that remembers every key expression it declares.

    A node declares only through it, so what it reports (:attr:`subscriptions`,
    :attr:`publications`, :attr:`tokens`) is what it really declared.

    Parameters
    ----------
    listen, connect : sequence of str
        Loopback endpoints.
    """

    listen: Sequence[str]
    connect: Sequence[str]
    subscriptions: list[str] = field(default_factory=list)
    publications: list[str] = field(default_factory=list)
    tokens: list[str] = field(default_factory=list)
    _handles: list[Any] = field(default_factory=list)
    session: Any = None

    def __post_init__(self) -> None:
        import zenoh

        self.session = zenoh.open(session_config(self.listen, self.connect))

    def subscribe(self, key: str, callback: Callable[[Any], None]) -> Any:
        """Declare a subscriber on ``key``; ``callback(sample)`` runs on Zenoh's thread."""
        sub = self.session.declare_subscriber(key, callback)
        self.subscriptions.append(key)
        self._handles.append(sub)
        return sub

    def publisher(self, key: str) -> Any:
        """Declare a publisher on ``key``."""
        import zenoh

        pub = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        self.publications.append(key)
        self._handles.append(pub)
        return pub

    def token(self, key: str) -> Any:
        """Declare a liveliness token on ``key``."""
        tok = self.session.liveliness().declare_token(key)
        self.tokens.append(key)
        self._handles.append(tok)
        return tok

    def watch_liveliness(self, key: str, callback: Callable[[str, bool], None]) -> Any:
        """Call ``callback(key, alive)`` for each token matching ``key`` (present ones included)."""
        import zenoh

        def on(sample: Any) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        sub = self.session.liveliness().declare_subscriber(key, on, history=True)
        self._handles.append(sub)
        return sub

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        if self.session is None:
            return
        for h in reversed(self._handles):
            try:
                h.undeclare()
            except Exception:  # closing must go on whatever one handle says
                pass
        self._handles.clear()
        try:
            self.session.close()
        finally:
            self.session = None
