"""Canonical CDR without decoding: find a message's real CDR length, zero its padding, trim.

``rclpy.serialization.serialize_message`` (and so what DDS delivers) leaves uninitialised
alignment bytes and can append bytes past the real end of the message (seen with
``JointState(effort=[])`` and non-ASCII joint names); rosbags' reader rejects the trailing
bytes, and the garbage would make two recordings of the same run differ byte for byte.  The
rosbags typestore writes the same layout with zeros in the padding and nothing after the end.

:func:`trim` walks the bytes with the type's layout (compiled once per type from the typestore's
field definitions): it checks every length against the buffer, zeroes the alignment bytes,
drops what follows the last field and writes the canonical encapsulation header.  The result is
byte for byte what ``typestore.serialize_cdr(typestore.deserialize_cdr(data))`` gives
(``tests/test_cdr.py`` checks it for every recorded type), at a fraction of the cost: the bytes
are never turned into Python objects.  Anything the walker does not handle (big-endian or
XCDR2 encapsulation, wstring) raises :class:`Unsupported`; malformed data raises ``ValueError``.
"""

from __future__ import annotations

import struct
from typing import Any

__all__ = ["Unsupported", "Layout", "layout", "trim"]

#: Encapsulation header rosbags writes: CDR little endian, options 0.
HEADER = b"\x00\x01\x00\x00"

_SIZES = {
    "bool": 1, "byte": 1, "char": 1, "octet": 1, "int8": 1, "uint8": 1,
    "int16": 2, "uint16": 2, "int32": 4, "uint32": 4, "float32": 4,
    "int64": 8, "uint64": 8, "float64": 8,
}

# op codes of a compiled layout
_FIXED, _STRING, _PRIM_SEQ, _STRING_SEQ, _STRUCT_SEQ, _STRING_ARRAY, _STRUCT_ARRAY = range(7)


class Unsupported(ValueError):
    """The bytes use an encoding the walker does not handle (the caller falls back to decoding)."""


def _compile(typename: str, store: Any) -> list[tuple]:
    """The op list of one message type, nested structures inlined (alignment is absolute)."""
    ops: list[tuple] = []
    for _name, (kind, arg) in store.fielddefs[typename][1]:
        ops.extend(_compile_node(kind, arg, store))
    return ops


def _compile_node(kind: Any, arg: Any, store: Any) -> list[tuple]:
    from rosbags.interfaces import Nodetype

    if kind == Nodetype.BASE:
        base = arg[0]
        if base == "string":
            return [(_STRING,)]
        if base in _SIZES:
            return [(_FIXED, _SIZES[base], _SIZES[base])]
        raise Unsupported(f"CDR type {base!r} is not handled")
    if kind == Nodetype.NAME:
        return _compile(arg, store)
    (ekind, earg), length = arg
    if ekind == Nodetype.BASE and earg[0] in _SIZES:
        size = _SIZES[earg[0]]
        if kind == Nodetype.ARRAY:
            return [(_FIXED, size, size * length)] if length else []
        return [(_PRIM_SEQ, size)]
    if ekind == Nodetype.BASE and earg[0] == "string":
        return [(_STRING_ARRAY, length)] if kind == Nodetype.ARRAY else [(_STRING_SEQ,)]
    if ekind == Nodetype.BASE:
        raise Unsupported(f"CDR type {earg[0]!r} is not handled")
    sub = _compile_node(ekind, earg, store)
    return [(_STRUCT_ARRAY, sub, length)] if kind == Nodetype.ARRAY else [(_STRUCT_SEQ, sub)]


class Layout:
    """The compiled layout of one message type; :meth:`trim` canonicalises its CDR bytes."""

    def __init__(self, typename: str, store: Any) -> None:
        self.typename = typename
        self.ops = _compile(typename, store)
        # A type without strings or sequences has one length and fixed padding positions.
        self.fixed: tuple[int, list[tuple[int, int]]] | None = None
        if all(op[0] == _FIXED for op in self.ops):
            pads: list[tuple[int, int]] = []
            end = _walk(self.ops, b"", 4, pads, check=False)
            self.fixed = (end, pads)

    def end(self, data: bytes | memoryview, pads: list[tuple[int, int]]) -> int:
        """Offset just past the last field of ``data`` (padding ranges appended to ``pads``)."""
        if self.fixed is not None:
            end, fixed_pads = self.fixed
            if len(data) < end:
                raise ValueError(f"{self.typename}: {len(data)} bytes, the message needs {end}")
            pads.extend(fixed_pads)
            return end
        return _walk(self.ops, data, 4, pads, check=True)

    def trim(self, data: bytes | memoryview) -> bytes:
        """The canonical CDR bytes of ``data`` (see the module docstring)."""
        n = len(data)
        if n < 4:
            raise ValueError(f"{self.typename}: {n} bytes, no CDR header")
        if data[0] != 0 or data[1] != 1:
            raise Unsupported(f"{self.typename}: encapsulation {bytes(data[:2]).hex()} is not CDR little endian")
        fixed = self.fixed
        if fixed is not None and not fixed[1]:  # fixed length, no padding (Float64, Clock, ...)
            end = fixed[0]
            if n < end:
                raise ValueError(f"{self.typename}: {n} bytes, the message needs {end}")
            if data[2] or data[3]:
                return HEADER + bytes(data[4:end])
            return bytes(data) if n == end else bytes(data[:end])
        pads: list[tuple[int, int]] = []
        end = self.end(data, pads)
        dirty = data[2] or data[3]
        if not dirty:
            for a, b in pads:
                if any(data[a:b]):
                    dirty = True
                    break
        if not dirty:
            return bytes(data) if end == n else bytes(data[:end])
        out = bytearray(data[:end])
        out[0:4] = HEADER
        for a, b in pads:
            out[a:b] = bytes(b - a)
        return bytes(out)


_UNPACK_U32 = struct.Struct("<I").unpack_from


def _u32(data: bytes | memoryview, pos: int) -> int:
    try:
        return _UNPACK_U32(data, pos)[0]
    except struct.error:
        raise ValueError(f"truncated: a length at byte {pos} past the end ({len(data)} bytes)") from None


def _align(pos: int, align: int, pads: list[tuple[int, int]]) -> int:
    rem = (pos - 4) % align  # alignment is relative to the end of the 4-byte header
    if rem:
        new = pos + align - rem
        pads.append((pos, new))
        return new
    return pos


def _string(data: bytes | memoryview, pos: int, pads: list[tuple[int, int]]) -> int:
    pos = _align(pos, 4, pads)
    n = _u32(data, pos)
    pos += 4
    if n == 0 or pos + n > len(data):
        raise ValueError(f"string of length {n} at byte {pos} does not fit ({len(data)} bytes)")
    if data[pos + n - 1] != 0:
        raise ValueError(f"string at byte {pos} is not NUL-terminated")
    bytes(data[pos:pos + n - 1]).decode("utf-8")  # rosbags decodes strings as UTF-8
    return pos + n


def _walk(ops: list[tuple], data: bytes | memoryview, pos: int, pads: list[tuple[int, int]], *, check: bool) -> int:
    for op in ops:
        code = op[0]
        if code == _FIXED:
            pos = _align(pos, op[1], pads) + op[2]
            if check and pos > len(data):
                raise ValueError(f"truncated: a field ends at byte {pos}, past the end ({len(data)} bytes)")
        elif code == _STRING:
            pos = _string(data, pos, pads)
        elif code == _PRIM_SEQ:
            pos = _align(pos, 4, pads)
            count = _u32(data, pos)
            pos += 4
            if count:
                pos = _align(pos, op[1], pads) + count * op[1]
                if pos > len(data):
                    raise ValueError(f"truncated: a sequence of {count} ends at byte {pos} ({len(data)} bytes)")
        elif code == _STRING_SEQ or code == _STRING_ARRAY:
            if code == _STRING_SEQ:
                pos = _align(pos, 4, pads)
                count = _u32(data, pos)
                pos += 4
            else:
                count = op[1]
            if count * 5 > len(data) - pos:  # each string takes at least 5 bytes
                raise ValueError(f"truncated: {count} strings at byte {pos} ({len(data)} bytes)")
            for _ in range(count):
                pos = _string(data, pos, pads)
        else:  # _STRUCT_SEQ / _STRUCT_ARRAY
            if code == _STRUCT_SEQ:
                pos = _align(pos, 4, pads)
                count = _u32(data, pos)
                pos += 4
                if count > len(data) - pos:  # every element takes at least one byte
                    raise ValueError(f"truncated: {count} elements at byte {pos} ({len(data)} bytes)")
            else:
                count = op[2]
            for _ in range(count):
                pos = _walk(op[1], data, pos, pads, check=check)
    return pos


_LAYOUTS: dict[tuple[int, str], Layout] = {}


def layout(typename: str, store: Any) -> Layout:
    """The (cached) compiled layout of ``typename`` in the rosbags typestore ``store``."""
    key = (id(store), typename)
    got = _LAYOUTS.get(key)
    if got is None:
        got = _LAYOUTS[key] = Layout(typename, store)
    return got


def trim(data: bytes | memoryview, typename: str, store: Any) -> bytes:
    """Canonical CDR bytes of ``data`` (a ``typename`` message); see the module docstring."""
    return layout(typename, store).trim(data)
