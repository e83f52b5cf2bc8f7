"""MCAP logs of a run, viewable in Foxglove, that read back to the same :class:`Result`.

Topics (log times are simulated time, ns):

``/scene`` (``foxglove.SceneUpdate``, one per recorded sample)
    The object (a box at the representative point's pose), each robot (a cylinder at its
    centre), the path (a line strip), and force arrows: the human's force at the handle, each
    robot's virtual force and brake force (world frame, drawn from the robot's centre, 1 m per
    ``FORCE_SCALE`` N). All in frame ``world``.
``/robotK/sensors``, ``/robotK/command`` (message encoding ``msgpack``)
    The raw runtime messages as they crossed the plant's network interface (runtime runs only).
``/passivebot/result`` (message encoding ``msgpack``, one message)
    The whole Result, lossless (:func:`passivebot.runtime.messages.pack_result`), so
    :func:`read_mcap_result` returns arrays and metrics equal bit for bit.

Needs the ``log`` extra (``mcap``, ``foxglove-sdk``); both are imported only here.
"""

from __future__ import annotations

import math
import os
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from passivebot.result import Result
from passivebot.runtime.messages import MessageError, pack_result, unpack_result

__all__ = [
    "FORCE_SCALE",
    "RESULT_TOPIC",
    "SCENE_TOPIC",
    "McapRecorder",
    "mcap_topics",
    "read_mcap_result",
    "write_mcap",
]

RESULT_TOPIC = "/passivebot/result"
SCENE_TOPIC = "/scene"
#: Newtons drawn as one metre of arrow.
FORCE_SCALE = 50.0

_RAW_SCHEMA_NAME = "passivebot.runtime.v1"


def _ns(t: float) -> int:
    return max(0, round(float(t) * 1e9))


def _quat(yaw: float) -> Any:
    from foxglove.messages import Quaternion

    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def _pose(x: float, y: float, yaw: float, z: float = 0.0) -> Any:
    from foxglove.messages import Pose, Vector3

    return Pose(position=Vector3(x=float(x), y=float(y), z=z), orientation=_quat(yaw))


def arrow_geometry(force: Sequence[float]) -> tuple[float, float]:
    """Yaw (rad) and length (m, ``|F| / FORCE_SCALE``) of the arrow drawn for a world-frame force (N)."""
    fx, fy = float(force[0]), float(force[1])
    return math.atan2(fy, fx), math.hypot(fx, fy) / FORCE_SCALE


def force_arrows(result: Result, i: int) -> list[tuple[str, tuple[float, float], tuple[float, float]]]:
    """The force arrows of sample ``i``: ``(name, origin (x, y) m, force (f_x, f_y) N)``, world frame.

    The human's force starts at the handle (the scenario's ``human.handle``, object frame, moved
    with the object's pose); each robot's virtual and brake forces start at its centre.
    """
    human = result.scenario.get("human", {}) if isinstance(result.scenario, dict) else {}
    hx, hy = (float(v) for v in human.get("handle", (0.0, 0.0)))
    x, y, th = (float(v) for v in result.object_pose[i])
    c, s = math.cos(th), math.sin(th)
    out = [("human_force", (x + c * hx - s * hy, y + s * hx + c * hy), _xy(result.human_force[i]))]
    for k in range(result.n_robots):
        origin = _xy(result.robot_pose[i, k, :2])
        out.append((f"robot{k}/virtual_force", origin, _xy(result.virtual_force[i, k])))
        out.append((f"robot{k}/brake_force", origin, _xy(result.brake_force[i, k])))
    return out


def _xy(v: Any) -> tuple[float, float]:
    return float(v[0]), float(v[1])


def _arrow(origin: Sequence[float], force: Sequence[float], color: Any, z: float) -> Any | None:
    from foxglove.messages import ArrowPrimitive

    yaw, length = arrow_geometry(force)
    if not math.isfinite(length) or length < 1e-4:
        return None
    head = min(0.05, 0.5 * length)
    return ArrowPrimitive(
        pose=_pose(origin[0], origin[1], yaw, z),
        shaft_length=length - head,
        shaft_diameter=0.01,
        head_length=head,
        head_diameter=0.03,
        color=color,
    )


def scene_updates(result: Result) -> list[tuple[int, Any]]:
    """One ``(log time ns, SceneUpdate)`` per recorded sample of ``result``."""
    from foxglove.messages import (
        Color,
        CubePrimitive,
        CylinderPrimitive,
        LinePrimitive,
        LinePrimitiveLineType,
        Point3,
        SceneEntity,
        SceneUpdate,
        Timestamp,
    )

    obj = result.scenario.get("object", {}) if isinstance(result.scenario, dict) else {}
    size = obj.get("size") or (1.0, 0.5)
    grey, blue, red, green, orange = (
        Color(r=0.6, g=0.6, b=0.6, a=0.8),
        Color(r=0.2, g=0.4, b=0.9, a=1.0),
        Color(r=0.9, g=0.2, b=0.2, a=1.0),
        Color(r=0.2, g=0.7, b=0.3, a=1.0),
        Color(r=1.0, g=0.6, b=0.1, a=1.0),
    )
    path = LinePrimitive(
        type=LinePrimitiveLineType.LineStrip,
        pose=_pose(0.0, 0.0, 0.0),
        thickness=0.01,
        scale_invariant=False,
        points=[Point3(x=float(p[0]), y=float(p[1]), z=0.0) for p in result.path_points],
        color=green,
    )
    out: list[tuple[int, Any]] = []
    for i, t in enumerate(result.t):
        ns = _ns(t)
        stamp = Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)
        x, y, th = (float(v) for v in result.object_pose[i])
        entities = [
            SceneEntity(timestamp=stamp, frame_id="world", id="path", lines=[path]),
            SceneEntity(
                timestamp=stamp,
                frame_id="world",
                id="object",
                cubes=[CubePrimitive(pose=_pose(x, y, th, 0.05), size=_vec(size[0], size[1], 0.1), color=grey)],
            ),
        ]
        arrows = {name: (origin, force) for name, origin, force in force_arrows(result, i)}
        human_arrow = _arrow(*arrows["human_force"], orange, 0.12)
        entities.append(
            SceneEntity(
                timestamp=stamp, frame_id="world", id="human_force", arrows=[human_arrow] if human_arrow else []
            )
        )
        for k in range(result.n_robots):
            rx, ry, psi = (float(v) for v in result.robot_pose[i, k])
            forces = [
                _arrow(*arrows[f"robot{k}/virtual_force"], blue, 0.15),
                _arrow(*arrows[f"robot{k}/brake_force"], red, 0.16),
            ]
            entities.append(
                SceneEntity(
                    timestamp=stamp,
                    frame_id="world",
                    id=f"robot{k}",
                    cylinders=[
                        CylinderPrimitive(
                            pose=_pose(rx, ry, psi, 0.05),
                            size=_vec(0.4, 0.4, 0.1),
                            bottom_scale=1.0,
                            top_scale=1.0,
                            color=blue,
                        )
                    ],
                    arrows=[a for a in forces if a is not None],
                )
            )
        out.append((ns, SceneUpdate(entities=entities)))
    return out


def _vec(x: float, y: float, z: float) -> Any:
    from foxglove.messages import Vector3

    return Vector3(x=float(x), y=float(y), z=float(z))


class McapRecorder:
    """An MCAP file being written: raw messages as they happen, the scene and Result at the end.

    Parameters
    ----------
    path : path
        The file (replaced if it exists).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        import foxglove

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fg = foxglove
        self._ctx = foxglove.Context()
        self._writer: Any = foxglove.open_mcap(str(self.path), allow_overwrite=True, context=self._ctx)
        self._raw: dict[str, Any] = {}
        self._lock = threading.Lock()

    def _channel(self, topic: str) -> Any:
        with self._lock:
            ch = self._raw.get(topic)
            if ch is None:
                schema = self._fg.Schema(name=_RAW_SCHEMA_NAME, encoding="", data=b"")
                ch = self._fg.Channel(topic, message_encoding="msgpack", schema=schema, context=self._ctx)
                self._raw[topic] = ch
            return ch

    def raw(self, topic: str, data: bytes, t: float) -> None:
        """Log one raw message on ``topic`` at simulated time ``t`` (s); thread-safe."""
        self._channel(topic).log(bytes(data), log_time=_ns(t))

    def finish(self, result: Result) -> Path:
        """Write the scene and the Result, and close the file."""
        from foxglove.channels import SceneUpdateChannel

        scene = SceneUpdateChannel(SCENE_TOPIC, context=self._ctx)
        for ns, update in scene_updates(result):
            scene.log(update, log_time=ns)
        end = _ns(result.t[-1]) if len(result.t) else 0
        self._channel(RESULT_TOPIC).log(pack_result(result), log_time=end)
        self.close()
        return self.path

    def close(self) -> None:
        """Close the file (idempotent)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def write_mcap(path: str | os.PathLike[str], result: Result) -> Path:
    """Write ``result`` (an in-process run) as an MCAP log: the scene and the Result."""
    return McapRecorder(path).finish(result)


def mcap_topics(path: str | os.PathLike[str]) -> dict[str, int]:
    """Message count per topic of an MCAP file."""
    from mcap.reader import make_reader

    counts: dict[str, int] = {}
    with open(path, "rb") as fh:
        for _, channel, _ in make_reader(fh).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


def read_mcap_result(path: str | os.PathLike[str]) -> Result:
    """The Result stored in an MCAP log by :class:`McapRecorder` or :func:`write_mcap`.

    Raises
    ------
    passivebot.runtime.messages.MessageError
        If the file holds no (or more than one) Result.
    """
    from mcap.reader import make_reader

    found: list[bytes] = []
    with open(path, "rb") as fh:
        for _, _, message in make_reader(fh).iter_messages(topics=[RESULT_TOPIC]):
            found.append(message.data)
    if len(found) != 1:
        raise MessageError(f"{path}: expected one message on {RESULT_TOPIC}, found {len(found)}")
    return unpack_result(found[0])
