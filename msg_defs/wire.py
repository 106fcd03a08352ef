"""The device's hot-path messages as CDR bytes, built and read without rclpy's message objects.

In a lockstep loop every handshake publishes ``/clock``, the outputs and two commands, and
each message handed to ``Publisher.publish`` as an object is converted field by field from
Python to C before Fast DDS serialises it; each message taken as an object is built back field
by field. For the messages of one handshake that conversion is a measurable share of the
loop's CPU (docs/RECORDING.md). rclpy also publishes ``bytes`` as they are and takes them
``raw``, so the hot path uses this module instead:

* :class:`OutputWire` is :class:`msg_defs.convert.OutputMessages` in bytes: the same messages
  from the same ``STATE_FIELDS`` row, each a template built once (names, frame ids, the
  ``dcdea/state`` layout) with only the numbers packed in per publish;
* :func:`float64_bytes` and :func:`clock_bytes` are one ``struct`` call each;
* :func:`read_float64` and :func:`read_clock_ns` read what they know (little-endian CDR, the
  encoding of every rmw of ROS 2) and return ``None`` for anything else, so the caller can
  fall back to ``rclpy.serialization.deserialize_message`` and lose nothing.

The bytes are canonical CDR: little endian (encapsulation ``00 01 00 00``), alignment relative
to the payload, zero padding, nothing after the last field. That is byte for byte what the
rosbags typestore writes and what ``dcdea_ros.cdr.trim`` makes of rclpy's own bytes
(``tests/test_wire.py`` checks both, and that rclpy reads them back into the messages
``OutputMessages`` builds). Pure Python: no ROS import.
"""

from __future__ import annotations

import struct
from typing import Iterable, Sequence

from msg_defs.interface import (BASE_FRAME_ID, KNEE_JOINT_NAME, ROD_JOINT_NAME, SCALAR_LABELS,
                                STATE_FIELDS)

__all__ = ["HEADER", "float64_bytes", "clock_bytes", "read_float64", "read_clock_ns", "read_float64_array",
           "OutputWire"]

#: Encapsulation header: plain CDR, little endian, options 0.
HEADER = b"\x00\x01\x00\x00"

_FLOAT64 = struct.Struct("<4sd")
_CLOCK = struct.Struct("<4siI")
_F64_AT = struct.Struct("<d")
_STAMP_AT = struct.Struct("<iI")


def float64_bytes(value: float) -> bytes:
    """``std_msgs/Float64`` with ``data = value``."""
    return _FLOAT64.pack(HEADER, value)


def clock_bytes(t_ns: int) -> bytes:
    """``rosgraph_msgs/Clock`` at ``t_ns`` (non-negative nanoseconds)."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return _CLOCK.pack(HEADER, sec, nsec)


def read_float64(data: bytes) -> float | None:
    """``data`` of a serialised ``std_msgs/Float64``; None when not little-endian plain CDR."""
    if len(data) >= 12 and data[:2] == b"\x00\x01":
        return _F64_AT.unpack_from(data, 4)[0]
    return None


def read_clock_ns(data: bytes) -> int | None:
    """The stamp of a serialised ``rosgraph_msgs/Clock`` in nanoseconds; None when not
    little-endian plain CDR."""
    if len(data) >= 12 and data[:2] == b"\x00\x01":
        sec, nsec = _STAMP_AT.unpack_from(data, 4)
        return sec * 1_000_000_000 + nsec
    return None


_U32 = struct.Struct("<I")


def read_float64_array(data: bytes) -> tuple[float, ...] | None:
    """``data`` of a serialised ``std_msgs/Float64MultiArray`` (its layout skipped); None when not
    little-endian plain CDR or when a length runs past the end."""
    if len(data) < 16 or data[:2] != b"\x00\x01":
        return None
    end = len(data)
    pos = 4
    (n_dims,) = _U32.unpack_from(data, pos)
    pos += 4
    for _ in range(n_dims):  # MultiArrayDimension: string label, uint32 size, uint32 stride
        if pos + 4 > end:
            return None
        (n,) = _U32.unpack_from(data, pos)
        pos += 4 + n
        pos += -(pos - 4) % 4
        pos += 8
    pos += 4  # layout.data_offset
    if pos + 4 > end:
        return None
    (n,) = _U32.unpack_from(data, pos)
    pos += 4
    pos += -(pos - 4) % 8
    if pos + 8 * n > end:
        return None
    return struct.unpack_from(f"<{n}d", data, pos)


class _Cdr:
    """A canonical little-endian CDR writer that remembers where it put the numbers."""

    def __init__(self) -> None:
        self.buf = bytearray()

    def align(self, n: int) -> None:
        self.buf += bytes(-len(self.buf) % n)

    def u32(self, value: int) -> None:
        self.align(4)
        self.buf += struct.pack("<I", value)

    def stamp(self) -> int:
        """int32 sec + uint32 nanosec (zero); the offset of sec in the message."""
        self.align(4)
        at = len(self.buf)
        self.buf += bytes(8)
        return at + len(HEADER)

    def string(self, text: str) -> None:
        # as rclpy does (rosidl assigns a C string): a string ends at its first NUL
        data = text.split("\x00", 1)[0].encode("utf-8")
        self.u32(len(data) + 1)
        self.buf += data + b"\x00"

    def strings(self, texts: Sequence[str]) -> None:
        self.u32(len(texts))
        for text in texts:
            self.string(text)

    def f64_seq(self, n: int) -> int:
        """A sequence of ``n`` zero float64; the offset of its first element in the message."""
        self.u32(n)
        self.align(8)
        at = len(self.buf)
        self.buf += bytes(8 * n)
        return at + len(HEADER)

    def message(self) -> bytearray:
        return bytearray(HEADER) + self.buf


class _JointStateWire:
    """``sensor_msgs/JointState`` of one joint: the template and where its four numbers go."""

    def __init__(self, frame_id: str, name: str, at: tuple[int, int, int]) -> None:
        w = _Cdr()
        self._stamp_at = w.stamp()
        w.string(frame_id)
        w.strings([name])
        self._p_at, self._v_at, self._e_at = (w.f64_seq(1) for _ in range(3))
        self._buf = w.message()
        self._row_at = at

    def fill(self, row: Sequence[float], sec: int, nsec: int) -> bytes:
        buf = self._buf
        _STAMP_AT.pack_into(buf, self._stamp_at, sec, nsec)
        p, v, e = self._row_at
        _F64_AT.pack_into(buf, self._p_at, row[p])
        _F64_AT.pack_into(buf, self._v_at, row[v])
        _F64_AT.pack_into(buf, self._e_at, row[e])
        return bytes(buf)


class OutputWire:
    """``OutputMessages`` as CDR bytes: ``fill_row(row, stamp_ns, keys)`` -> {topic key: bytes}.

    The messages are those of ``msg_defs.convert.output_messages`` (same layout label, joint
    names, frame ids and values) for the row of floats in ``STATE_FIELDS`` order."""

    def __init__(self, has_leg: bool, joint_prefix: str = "", frame_prefix: str = ""):
        labels = [label for label, _ in STATE_FIELDS]
        at = {label: j for j, label in enumerate(labels)}
        self.has_leg = has_leg
        # dcdea/state: Float64MultiArray, one dimension labelled with the fields, then the row
        w = _Cdr()
        w.u32(1)  # layout.dim: one MultiArrayDimension
        w.string(",".join(labels))
        w.u32(len(labels))  # size
        w.u32(len(labels))  # stride
        w.u32(0)  # layout.data_offset
        w.u32(len(labels))
        w.align(8)
        self._state_prefix = bytes(w.message())
        self._state_row = struct.Struct(f"<{len(labels)}d")
        self._joints = {
            "rod_state": _JointStateWire(frame_prefix + BASE_FRAME_ID, joint_prefix + ROD_JOINT_NAME,
                                         (at["stroke_m"], at["velocity_m_per_s"], at["actuator_force_n"])),
        }
        if has_leg:
            self._joints["joint_states"] = _JointStateWire(
                "", joint_prefix + KNEE_JOINT_NAME,
                (at["knee_angle_rad"], at["knee_velocity_rad_per_s"], at["knee_torque_nm"]))
        self._scalar_at = {key: at[label] for key, label in SCALAR_LABELS.items()}
        self.keys = (*self._scalar_at, "rod_state", "state", *(("joint_states",) if has_leg else ()))

    def fill_row(self, row: Sequence[float], stamp_ns: int, keys: Iterable[str] | None = None) -> dict[str, bytes]:
        """The bytes of ``keys`` (default: every output of this device) for ``row`` at ``stamp_ns``."""
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        out = {}
        for key in self.keys if keys is None else keys:
            if key == "state":
                out[key] = self._state_prefix + self._state_row.pack(*row)
            elif key in self._joints:
                out[key] = self._joints[key].fill(row, sec, nsec)
            else:
                out[key] = _FLOAT64.pack(HEADER, row[self._scalar_at[key]])
        return out
