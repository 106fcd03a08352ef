"""msg_defs.wire: the hot path's CDR bytes are the messages OutputMessages builds (rclpy reads them
back equal), canonical (what cdr.trim makes of rclpy's own bytes, what the typestore writes), and
the readers return None for what they do not know instead of guessing."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from dcdea_ros import bag_io, cdr
from msg_defs import convert, wire
from msg_defs.interface import STATE_FIELDS

pytest.importorskip("std_msgs.msg")
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

STORE = bag_io.typestore()
TYPENAMES = {"state": "std_msgs/msg/Float64MultiArray", "rod_state": "sensor_msgs/msg/JointState",
             "joint_states": "sensor_msgs/msg/JointState"}

finite = st.floats(allow_nan=False, allow_infinity=False)
names = st.text(max_size=9)  # any unicode: every string length and so every alignment after it


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


@settings(max_examples=60, deadline=None)
@given(st.booleans(), names, names, st.lists(finite, min_size=len(STATE_FIELDS), max_size=len(STATE_FIELDS)),
       st.integers(0, 2**31 * 10**9 - 1))
@example(True, "j\x00x", "\x00", [0.0] * len(STATE_FIELDS), 0)  # rclpy ends a string at its NUL: so do we
def test_output_bytes_are_the_output_messages(has_leg, joint_prefix, frame_prefix, row, stamp_ns):
    msgs = convert.OutputMessages(has_leg, joint_prefix, frame_prefix).fill_row(row, stamp_ns)
    byts = wire.OutputWire(has_leg, joint_prefix, frame_prefix).fill_row(row, stamp_ns)
    assert list(byts) == list(wire.OutputWire(has_leg).keys)
    assert set(byts) == set(msgs)
    for key, msg in msgs.items():
        data = byts[key]
        assert isinstance(data, bytes)
        typename = TYPENAMES.get(key, "std_msgs/msg/Float64")
        assert data == cdr.trim(serialize_message(msg), typename, STORE), key  # what rclpy sends, canonical
        if "\x00" not in joint_prefix + frame_prefix:  # a CDR string ends at its first NUL (rclpy's too)
            assert deserialize_message(data, type(msg)) == msg, key
        assert bytes(STORE.serialize_cdr(STORE.deserialize_cdr(data, typename), typename)) == data, key


def test_only_the_keys_asked_for_and_non_finite_values_go_through():
    row = [float("nan")] * len(STATE_FIELDS)
    out = wire.OutputWire(True).fill_row(row, 0, ["state", "joint_states"])
    assert list(out) == ["state", "joint_states"]
    back = deserialize_message(out["state"], convert.OutputMessages(True).fill_row(row, 0)["state"].__class__)
    assert all(math.isnan(v) for v in back.data)


@settings(max_examples=100, deadline=None)
@given(st.floats(allow_nan=True, allow_infinity=True))
def test_float64_round_trips_through_rclpy(value):
    data = wire.float64_bytes(value)
    assert _same(deserialize_message(data, Float64).data, value)
    assert _same(wire.read_float64(serialize_message(Float64(data=value))), value)
    assert _same(wire.read_float64(data), value)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**31 * 10**9 - 1))
def test_clock_round_trips_through_rclpy(t_ns):
    data = wire.clock_bytes(t_ns)
    msg = deserialize_message(data, Clock)
    assert msg.clock.sec * 1_000_000_000 + msg.clock.nanosec == t_ns
    assert wire.read_clock_ns(serialize_message(msg)) == t_ns
    assert data == cdr.trim(serialize_message(msg), "rosgraph_msgs/msg/Clock", STORE)


@pytest.mark.parametrize("data", [
    b"", b"\x00\x01\x00\x00", b"\x00\x01\x00\x00" + bytes(7),   # too short
    b"\x00\x00\x00\x00" + struct.pack(">d", 1.5),                # big-endian CDR
    b"\x00\x07\x00\x00" + struct.pack("<d", 1.5),                # XCDR2: not read here
])
def test_readers_return_none_for_what_they_do_not_read(data):
    assert wire.read_float64(data) is None
    assert wire.read_clock_ns(data) is None


def test_the_nodes_fall_back_to_rclpy_for_an_encoding_wire_does_not_read():
    """A big-endian command or /clock (another vendor's DDS) is read by rclpy, not lost."""
    from dcdea_ros.sim_node import _command_value

    clock_stamp_ns = convert.clock_from_cdr  # what controller_node calls on a /clock taken raw

    big = b"\x00\x00\x00\x00" + struct.pack(">d", -2.5)
    assert wire.read_float64(big) is None
    assert _command_value(big) == -2.5
    assert _command_value(wire.float64_bytes(1500.0)) == 1500.0
    assert _command_value(Float64(data=7.0)) == 7.0  # the executor's path: a message
    assert clock_stamp_ns(b"\x00\x00\x00\x00" + struct.pack(">iI", 3, 250))[0] == 3_000_000_250
    assert clock_stamp_ns(wire.clock_bytes(42)) == (42, None)


@settings(max_examples=80, deadline=None)
@given(st.lists(st.tuples(names, st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1)), max_size=3),
       st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=30))
def test_read_float64_array_skips_any_layout(dims, data):
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    msg = Float64MultiArray(data=data)
    msg.layout.dim = [MultiArrayDimension(label=lb, size=sz, stride=st_) for lb, sz, st_ in dims]
    got = wire.read_float64_array(serialize_message(msg))
    assert got is not None and len(got) == len(data)
    assert all(_same(a, b) for a, b in zip(got, data))


def test_read_float64_array_refuses_a_truncated_message():
    row = [1.0] * len(STATE_FIELDS)
    data = wire.OutputWire(False).fill_row(row, 0, ["state"])["state"]
    assert wire.read_float64_array(data) == tuple(row)
    for cut in (8, 40, len(data) - 1):
        assert wire.read_float64_array(data[:cut]) is None
