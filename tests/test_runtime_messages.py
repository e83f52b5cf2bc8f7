"""The wire schema: exact round trips, clear refusals of bad or foreign messages, packed Results."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("msgpack")  # the wire schema (extra "runtime")

import msgpack

from passivebot.control import ControlOutput
from passivebot.observation import RobotObservation
from passivebot.result import ARRAY_FIELDS
from passivebot.runtime.messages import (
    SCHEMA_VERSION,
    CommandMsg,
    MessageError,
    ObservationMsg,
    StatusMsg,
    decode,
    encode,
    pack_array,
    pack_result,
    unpack_array,
    unpack_result,
)

any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)


def bits(values: tuple[float, ...]) -> tuple[bytes, ...]:
    return tuple(struct.pack("<d", v) for v in values)


def observation(**kw: object) -> ObservationMsg:
    d: dict[str, object] = {
        "seq": 3,
        "stamp": 123,
        "robot": 1,
        "step": 7,
        "t": 0.14,
        "wheel_angles": (0.1, 0.2, 0.3),
        "wheel_speeds": (1.0, -2.0, 0.5),
        "joint_angle": 0.25,
        "odometry": (1.0, 2.0, 0.5),
        "valid": True,
    }
    d.update(kw)
    return ObservationMsg(**d)  # type: ignore[arg-type]


def raw(msg: ObservationMsg) -> dict[str, object]:
    return msgpack.unpackb(encode(msg))


@settings(max_examples=60, deadline=None)
@given(st.tuples(any_float, any_float, any_float), any_float, st.integers(0, 2**62))
def test_observation_round_trip_is_bit_exact(speeds: tuple[float, float, float], joint: float, seq: int) -> None:
    msg = observation(wheel_speeds=speeds, joint_angle=joint, seq=seq)
    back = decode(encode(msg), ObservationMsg)
    assert isinstance(back, ObservationMsg)
    assert bits(back.wheel_speeds) == bits(speeds) and bits((back.joint_angle,)) == bits((joint,))
    assert back.seq == seq and back.step == msg.step and back.stamp == msg.stamp


def test_observation_converts_both_ways() -> None:
    obs = RobotObservation(1, 0.5, np.array([0.1, 0.2, 0.3]), np.array([1.0, 2.0, 3.0]), 0.2, np.array([1.0, 2.0, 0.1]))
    msg = ObservationMsg.from_observation(obs, seq=0, step=4, stamp=99)
    back = decode(encode(msg), ObservationMsg).to_observation()  # type: ignore[union-attr]
    assert back.index == 1 and back.t == 0.5 and back.joint_angle == 0.2 and back.valid
    np.testing.assert_array_equal(back.wheel_speeds, obs.wheel_speeds)
    np.testing.assert_array_equal(back.odometry, obs.odometry)


def test_command_round_trip_carries_the_control_output() -> None:
    out = ControlOutput(
        np.array([0.1, 0.0, 5.6]), np.array([1.0, -2.0]), np.array([0.5, -1.5]), np.array([0.5, -0.5]), True
    )
    msg = CommandMsg.from_output(
        out, seq=1, robot=0, step=2, t=0.04, safe=False, obs_stamp=10, obs_received=11, stamp=12
    )
    back = decode(encode(msg), CommandMsg)
    assert back == msg
    o = back.to_output()
    for name in ("commands", "virtual_force", "brake_force", "assist"):
        np.testing.assert_array_equal(getattr(o, name), getattr(out, name))
    assert o.feasible is True


def test_status_round_trip() -> None:
    msg = StatusMsg(0, 5, 1, "ready", 4242, ("a/robot/1/sensors",), ("a/robot/1/command",), {"cmd_sent": 3})
    assert decode(encode(msg)) == msg


def test_unknown_version_is_refused_naming_both_versions() -> None:
    d = raw(observation())
    d["v"] = SCHEMA_VERSION + 1
    with pytest.raises(MessageError) as e:
        decode(msgpack.packb(d))
    assert (
        str(e.value) == f"v: unsupported schema version {SCHEMA_VERSION + 1}; this node speaks version {SCHEMA_VERSION}"
    )


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        ({"type": "telemetry"}, "type: unknown message type 'telemetry'; known: command, observation, status"),
        ({"step": 1.5}, "step: must be an int, got 1.5"),
        ({"valid": 1}, "valid: must be a bool, got 1"),
        ({"wheel_angles": [0.1, 0.2]}, "wheel_angles: must be a list of 3 floats, got [0.1, 0.2]"),
        ({"odometry": [1, 2, 3]}, "odometry: must be a list of 3 floats, got [1, 2, 3]"),
        ({"extra": 1}, "observation: missing field(s) [], unexpected field(s) ['extra']"),
        ({"seq": -1}, "seq: must be >= 0, got -1"),
    ],
)
def test_bad_fields_are_refused_with_the_field_named(edit: dict[str, object], message: str) -> None:
    d = raw(observation())
    d.update(edit)
    with pytest.raises(MessageError) as e:
        decode(msgpack.packb(d))
    assert str(e.value) == message


def test_missing_fields_and_garbage_are_refused() -> None:
    d = raw(observation())
    del d["joint_angle"], d["stamp"]
    with pytest.raises(MessageError, match=r"^header: missing field\(s\) stamp$"):
        decode(msgpack.packb(d))
    d = raw(observation())
    del d["joint_angle"]
    with pytest.raises(MessageError, match=r"missing field\(s\) \['joint_angle'\]"):
        decode(msgpack.packb(d))
    with pytest.raises(MessageError, match="^payload: must be a msgpack map, got list$"):
        decode(msgpack.packb([1, 2]))
    with pytest.raises(MessageError, match="^payload: not a msgpack message"):
        decode(b"\xc1")
    with pytest.raises(MessageError, match="^type: expected 'command', got 'observation'$"):
        decode(encode(observation()), CommandMsg)


def test_a_nan_command_is_well_formed_the_receiver_judges_it() -> None:
    out = ControlOutput(np.array([math.nan, 0.0, 0.0]), np.zeros(2), np.zeros(2), np.zeros(2), False)
    msg = CommandMsg.from_output(out, seq=0, robot=0, step=0, t=0.0, safe=False, obs_stamp=0, obs_received=0)
    back = decode(encode(msg), CommandMsg)
    assert math.isnan(back.commands[0])  # type: ignore[union-attr]


@pytest.mark.parametrize("dtype", ["<f8", ">f8", "<i8", "bool", "<f4"])
def test_arrays_pack_losslessly(dtype: str) -> None:
    a = (np.arange(24).reshape(2, 3, 4) * 0.37).astype(dtype)
    if a.dtype.kind == "f":
        a[0, 0, 0] = np.nan
    b = unpack_array(msgpack.unpackb(msgpack.packb(pack_array(a))))
    assert b.shape == a.shape
    # Big-endian input comes back little-endian, the same values.
    assert b.dtype == (a.dtype.newbyteorder("<") if a.dtype.byteorder == ">" else a.dtype)
    assert a.tobytes() == b.astype(a.dtype).tobytes()
    with pytest.raises(MessageError, match="object dtype"):
        unpack_array({"dtype": "|O", "shape": [1], "data": b"\0" * 8})


def test_a_result_round_trips_bit_for_bit() -> None:
    from passivebot.scenario import load_scenario
    from passivebot.sim import simulate

    r = simulate(load_scenario("single").with_overrides({"dt": 0.01, "control_period": 0.02, "duration": 0.5}))
    r.metrics["nan_metric"] = math.nan  # a JSON file would turn this into null
    b = unpack_result(pack_result(r))
    for name in ARRAY_FIELDS:
        np.testing.assert_array_equal(getattr(b, name), getattr(r, name), strict=True)
    assert math.isnan(b.metrics.pop("nan_metric")) and math.isnan(r.metrics.pop("nan_metric"))
    assert b.metrics == r.metrics and b.scenario == r.scenario
    assert (b.controller, b.seed, b.version) == (r.controller, r.seed, r.version)
    d = msgpack.unpackb(pack_result(r))
    d["v"] = 99
    with pytest.raises(MessageError, match="^result: unsupported layout version 99; this reader speaks 1$"):
        unpack_result(msgpack.packb(d))
