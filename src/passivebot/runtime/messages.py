"""The runtime's wire schema: small, versioned messages serialised with msgpack.

Every message is a msgpack map with these header fields:

``v`` : int
    Schema version, :data:`SCHEMA_VERSION`. A message of another version is refused with a
    :class:`MessageError` that names both versions (never silently misread).
``type`` : str
    ``"observation"``, ``"command"`` or ``"status"``.
``seq`` : int
    The sender's sequence number on that key, 0, 1, 2, ... (gaps reveal losses).
``stamp`` : int
    Sender's ``time.monotonic_ns()`` when sent (CLOCK_MONOTONIC: one clock for every process
    on the host, so one-way latencies between processes are meaningful), ns.

Bodies (floats are IEEE doubles, so a round trip is bit exact):

``observation`` (plant -> robot k, key ``.../robot/k/sensors``)
    ``robot`` int, ``step`` int (control step), ``t`` float (simulated time, s),
    ``wheel_angles`` [k] rad, ``wheel_speeds`` [k] rad/s, ``joint_angle`` rad,
    ``odometry`` [3] (m, m, rad), ``valid`` bool.
``command`` (robot k -> plant, key ``.../robot/k/command``)
    ``robot``, ``step`` (the observation's step it answers), ``t``, ``commands`` [k] N m,
    ``virtual_force``, ``brake_force``, ``assist`` [2] N (world frame), ``feasible`` bool,
    ``safe`` bool (the controller's own safe output), ``obs_stamp`` and ``obs_received``
    (the answered observation's send stamp and the robot's receive time, ns).
``status`` (robot k -> supervisor, key ``.../robot/k/status``)
    ``robot``, ``state`` (``"ready"`` or ``"stopped"``), ``pid`` int, ``subscriptions`` and
    ``publications`` (every key expression the node declared), ``counters`` map str -> int.

Decoding checks the header, the field set, the types and the lengths; it does not judge values
(a NaN in a command is a well-formed message): that is the receiver's job.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import msgpack
import numpy as np
from numpy.typing import NDArray

from passivebot.control import ControlOutput
from passivebot.observation import RobotObservation

if TYPE_CHECKING:
    from passivebot.result import Result

__all__ = [
    "RESULT_PACK_VERSION",
    "SCHEMA_VERSION",
    "CommandMsg",
    "MessageError",
    "ObservationMsg",
    "StatusMsg",
    "decode",
    "encode",
    "finite",
    "pack_array",
    "pack_result",
    "unpack_array",
    "unpack_result",
]

#: Version of the wire schema; bump on any incompatible change.
SCHEMA_VERSION = 1

_HEADER = ("v", "type", "seq", "stamp")


class MessageError(ValueError):
    """A message that cannot be decoded: not msgpack, wrong version, missing or bad field."""


def _floats(name: str, value: Any, n: int) -> tuple[float, ...]:
    if not isinstance(value, list | tuple) or len(value) != n or not all(isinstance(x, float) for x in value):
        raise MessageError(f"{name}: must be a list of {n} floats, got {value!r}")
    return tuple(value)


def _float(name: str, value: Any) -> float:
    if not isinstance(value, float):
        raise MessageError(f"{name}: must be a float, got {value!r}")
    return value


def _int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise MessageError(f"{name}: must be an int, got {value!r}")
    return value


def _bool(name: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise MessageError(f"{name}: must be a bool, got {value!r}")
    return value


def _str_list(name: str, value: Any) -> tuple[str, ...]:
    if not isinstance(value, list | tuple) or not all(isinstance(x, str) for x in value):
        raise MessageError(f"{name}: must be a list of strings, got {value!r}")
    return tuple(value)


def _tolist(a: Any) -> list[float]:
    return [float(x) for x in np.asarray(a, dtype=float).ravel()]


#: Field kinds of the wire schema and their checks; a ``floats`` field has a fixed length or
#: takes the length of the list in another field (``("floats", "wheel_speeds")``).
_CHECKS = {"int": _int, "float": _float, "bool": _bool, "strs": _str_list}
Spec = dict[str, tuple[str, int | str | None]]


def _wire_body(msg: Any) -> dict[str, Any]:
    """The body of a message (every field but the header's ``seq`` and ``stamp``), msgpack-ready."""
    out: dict[str, Any] = {}
    for f in fields(msg):
        if f.name in ("seq", "stamp"):
            continue
        v = getattr(msg, f.name)
        out[f.name] = list(v) if isinstance(v, tuple) else dict(v) if isinstance(v, dict) else v
    return out


def _parse_fields(spec: Spec, d: dict[str, Any]) -> dict[str, Any]:
    """Check the fields of ``spec`` in ``d``, in the spec's order (the first bad one is named)."""
    out: dict[str, Any] = {}
    for name, (kind, n) in spec.items():
        if kind == "floats":
            if isinstance(n, str):  # the length of another list field
                n = len(d[n]) if isinstance(d[n], list) else -1
            out[name] = _floats(name, d[name], int(n or 0))
        else:
            out[name] = _CHECKS[kind](name, d[name])
    return out


@dataclass(frozen=True)
class ObservationMsg:
    """Robot ``robot``'s sensor readings at control step ``step`` (plant -> robot)."""

    TYPE: ClassVar[str] = "observation"
    seq: int
    stamp: int
    robot: int
    step: int
    t: float
    wheel_angles: tuple[float, ...]
    wheel_speeds: tuple[float, ...]
    joint_angle: float
    odometry: tuple[float, float, float]
    valid: bool

    @classmethod
    def from_observation(
        cls, obs: RobotObservation, *, seq: int, step: int, stamp: int | None = None
    ) -> ObservationMsg:
        """Wrap a plant observation (``stamp`` defaults to now)."""
        return cls(
            seq=seq,
            stamp=time.monotonic_ns() if stamp is None else stamp,
            robot=int(obs.index),
            step=step,
            t=float(obs.t),
            wheel_angles=tuple(_tolist(obs.wheel_angles)),
            wheel_speeds=tuple(_tolist(obs.wheel_speeds)),
            joint_angle=float(obs.joint_angle),
            odometry=tuple(_tolist(obs.odometry)),  # type: ignore[arg-type]
            valid=bool(obs.valid),
        )

    def to_observation(self) -> RobotObservation:
        """The :class:`RobotObservation` a controller accepts."""
        return RobotObservation(
            index=self.robot,
            t=self.t,
            wheel_angles=np.array(self.wheel_angles, dtype=float),
            wheel_speeds=np.array(self.wheel_speeds, dtype=float),
            joint_angle=self.joint_angle,
            odometry=np.array(self.odometry, dtype=float),
            valid=self.valid,
        )

    _SPEC: ClassVar[Spec] = {
        "robot": ("int", None),
        "step": ("int", None),
        "t": ("float", None),
        "wheel_angles": ("floats", "wheel_speeds"),
        "wheel_speeds": ("floats", "wheel_speeds"),
        "joint_angle": ("float", None),
        "odometry": ("floats", 3),
        "valid": ("bool", None),
    }

    def _body(self) -> dict[str, Any]:
        return _wire_body(self)

    @classmethod
    def _parse(cls, seq: int, stamp: int, d: dict[str, Any]) -> ObservationMsg:
        return cls(seq=seq, stamp=stamp, **_parse_fields(cls._SPEC, d))


@dataclass(frozen=True)
class CommandMsg:
    """Robot ``robot``'s brake magnitudes answering observation ``step`` (robot -> plant)."""

    TYPE: ClassVar[str] = "command"
    seq: int
    stamp: int
    robot: int
    step: int
    t: float
    commands: tuple[float, ...]
    virtual_force: tuple[float, float]
    brake_force: tuple[float, float]
    assist: tuple[float, float]
    feasible: bool
    safe: bool
    obs_stamp: int
    obs_received: int

    @classmethod
    def from_output(
        cls,
        out: ControlOutput,
        *,
        seq: int,
        robot: int,
        step: int,
        t: float,
        safe: bool,
        obs_stamp: int,
        obs_received: int,
        stamp: int | None = None,
    ) -> CommandMsg:
        """Wrap a controller's output (``stamp`` defaults to now)."""
        return cls(
            seq=seq,
            stamp=time.monotonic_ns() if stamp is None else stamp,
            robot=robot,
            step=step,
            t=float(t),
            commands=tuple(_tolist(out.commands)),
            virtual_force=tuple(_tolist(out.virtual_force)),  # type: ignore[arg-type]
            brake_force=tuple(_tolist(out.brake_force)),  # type: ignore[arg-type]
            assist=tuple(_tolist(out.assist)),  # type: ignore[arg-type]
            feasible=bool(out.feasible),
            safe=safe,
            obs_stamp=obs_stamp,
            obs_received=obs_received,
        )

    def to_output(self) -> ControlOutput:
        """The :class:`~passivebot.control.ControlOutput` it carries."""
        return ControlOutput(
            commands=np.array(self.commands, dtype=float),
            virtual_force=np.array(self.virtual_force, dtype=float),
            brake_force=np.array(self.brake_force, dtype=float),
            assist=np.array(self.assist, dtype=float),
            feasible=self.feasible,
        )

    _SPEC: ClassVar[Spec] = {
        "robot": ("int", None),
        "step": ("int", None),
        "t": ("float", None),
        "commands": ("floats", "commands"),
        "virtual_force": ("floats", 2),
        "brake_force": ("floats", 2),
        "assist": ("floats", 2),
        "feasible": ("bool", None),
        "safe": ("bool", None),
        "obs_stamp": ("int", None),
        "obs_received": ("int", None),
    }

    def _body(self) -> dict[str, Any]:
        return _wire_body(self)

    @classmethod
    def _parse(cls, seq: int, stamp: int, d: dict[str, Any]) -> CommandMsg:
        return cls(seq=seq, stamp=stamp, **_parse_fields(cls._SPEC, d))


@dataclass(frozen=True)
class StatusMsg:
    """A robot node's state, its declared key expressions and its counters (robot -> supervisor)."""

    TYPE: ClassVar[str] = "status"
    seq: int
    stamp: int
    robot: int
    state: Literal["ready", "stopped"]
    pid: int
    subscriptions: tuple[str, ...]
    publications: tuple[str, ...]
    counters: dict[str, int] = field(default_factory=dict)

    def _body(self) -> dict[str, Any]:
        return _wire_body(self)

    @classmethod
    def _parse(cls, seq: int, stamp: int, d: dict[str, Any]) -> StatusMsg:
        state = d["state"]
        if state not in ("ready", "stopped"):
            raise MessageError(f"state: must be 'ready' or 'stopped', got {state!r}")
        counters = d["counters"]
        if not isinstance(counters, dict) or not all(
            isinstance(key, str) and isinstance(val, int) and not isinstance(val, bool) for key, val in counters.items()
        ):
            raise MessageError(f"counters: must map strings to ints, got {counters!r}")
        return cls(
            seq=seq,
            stamp=stamp,
            robot=_int("robot", d["robot"]),
            state=state,
            pid=_int("pid", d["pid"]),
            subscriptions=_str_list("subscriptions", d["subscriptions"]),
            publications=_str_list("publications", d["publications"]),
            counters=dict(counters),
        )


Message = ObservationMsg | CommandMsg | StatusMsg

_TYPES: dict[str, type[ObservationMsg] | type[CommandMsg] | type[StatusMsg]] = {
    cls.TYPE: cls for cls in (ObservationMsg, CommandMsg, StatusMsg)
}
_FIELDS = {name: frozenset(f.name for f in fields(cls)) - {"seq", "stamp"} for name, cls in _TYPES.items()}


def encode(msg: Message) -> bytes:
    """The msgpack bytes of ``msg`` (header + body)."""
    return msgpack.packb({"v": SCHEMA_VERSION, "type": msg.TYPE, "seq": msg.seq, "stamp": msg.stamp, **msg._body()})


def decode(data: bytes | bytearray | memoryview, expect: type[Message] | None = None) -> Message:
    """Parse and check one message.

    Parameters
    ----------
    data : bytes
        The payload.
    expect : type, optional
        Refuse any other message type.

    Raises
    ------
    MessageError
        Not msgpack, not a map, an unknown version or type, a missing or unexpected field, or
        a field of the wrong type or length. The message names the problem.
    """
    try:
        d = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True)
    except Exception as exc:
        raise MessageError(f"payload: not a msgpack message ({type(exc).__name__}: {exc})") from None
    if not isinstance(d, dict):
        raise MessageError(f"payload: must be a msgpack map, got {type(d).__name__}")
    missing = [h for h in _HEADER if h not in d]
    if missing:
        raise MessageError(f"header: missing field(s) {', '.join(missing)}")
    if d["v"] != SCHEMA_VERSION:
        raise MessageError(f"v: unsupported schema version {d['v']!r}; this node speaks version {SCHEMA_VERSION}")
    kind = d["type"]
    cls = _TYPES.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise MessageError(f"type: unknown message type {kind!r}; known: {', '.join(sorted(_TYPES))}")
    if expect is not None and cls is not expect:
        raise MessageError(f"type: expected {expect.TYPE!r}, got {kind!r}")
    body = {key: val for key, val in d.items() if key not in _HEADER}
    want = _FIELDS[kind]
    if set(body) != want:
        extra, lost = sorted(set(body) - want), sorted(want - set(body))
        raise MessageError(f"{kind}: missing field(s) {lost}, unexpected field(s) {extra}")
    seq, stamp = _int("seq", d["seq"]), _int("stamp", d["stamp"])
    if seq < 0:
        raise MessageError(f"seq: must be >= 0, got {seq}")
    return cls._parse(seq, stamp, body)


def finite(values: tuple[float, ...]) -> bool:
    """True when every value is a finite float."""
    return all(math.isfinite(x) for x in values)


# --------------------------------------------------------------------------- whole results

#: Version of the packed-Result layout (:func:`pack_result`).
RESULT_PACK_VERSION = 1


def _plain(value: Any) -> Any:
    """Numpy scalars to Python ones (exact), recursively; msgpack packs the rest as is."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def pack_array(a: NDArray[Any]) -> dict[str, Any]:
    """An array as ``{"dtype", "shape", "data"}`` (little-endian raw bytes: lossless)."""
    arr = np.ascontiguousarray(a)
    dtype = arr.dtype.newbyteorder("<") if arr.dtype.byteorder == ">" else arr.dtype
    return {"dtype": dtype.str, "shape": list(arr.shape), "data": arr.astype(dtype, copy=False).tobytes()}


def unpack_array(d: Any) -> NDArray[Any]:
    """Inverse of :func:`pack_array` (a fresh, writeable array)."""
    if not isinstance(d, dict) or set(d) != {"dtype", "shape", "data"}:
        raise MessageError(f"array: must be a map with dtype, shape, data, got {type(d).__name__}")
    dtype = np.dtype(d["dtype"])
    if dtype.hasobject:
        raise MessageError(f"array: object dtype {d['dtype']!r} refused")
    return np.frombuffer(d["data"], dtype=dtype).reshape(d["shape"]).copy()


def pack_result(result: Result) -> bytes:
    """Every field of a :class:`~passivebot.result.Result`, losslessly, as msgpack bytes.

    Floats stay IEEE doubles (NaN and inf included), so :func:`unpack_result` returns arrays
    and metrics equal bit for bit.
    """
    from passivebot.result import ARRAY_FIELDS

    return msgpack.packb(
        {
            "v": RESULT_PACK_VERSION,
            "type": "result",
            "arrays": {name: pack_array(getattr(result, name)) for name in ARRAY_FIELDS},
            "controller": result.controller,
            "scenario": _plain(result.scenario),
            "seed": int(result.seed),
            "version": result.version,
            "metrics": _plain(result.metrics),
        }
    )


def unpack_result(data: bytes | bytearray | memoryview) -> Result:
    """Inverse of :func:`pack_result`.

    Raises
    ------
    MessageError
        Not a packed result, another layout version, or a missing array.
    """
    from passivebot.result import ARRAY_FIELDS, Result

    try:
        d = msgpack.unpackb(bytes(data), raw=False)
    except Exception as exc:
        raise MessageError(f"result: not msgpack ({type(exc).__name__}: {exc})") from None
    if not isinstance(d, dict) or d.get("type") != "result":
        raise MessageError("result: not a packed Result")
    if d.get("v") != RESULT_PACK_VERSION:
        raise MessageError(
            f"result: unsupported layout version {d.get('v')!r}; this reader speaks {RESULT_PACK_VERSION}"
        )
    arrays = d["arrays"]
    missing = [name for name in ARRAY_FIELDS if name not in arrays]
    if missing:
        raise MessageError(f"result: missing arrays {', '.join(missing)}")
    return Result(
        **{name: unpack_array(arrays[name]) for name in ARRAY_FIELDS},
        controller=d["controller"],
        scenario=d["scenario"],
        seed=d["seed"],
        version=d["version"],
        metrics=d["metrics"],
    )
