"""Write and read real rosbag2 bags (MCAP or sqlite3) with the ``rosbags`` library.

Messages are serialized with the rosbags typestore of ROS 2 Kilted (``Stores.ROS2_KILTED``), so the
bags carry Kilted type hashes (RIHS01) and message definitions and open in ``ros2 bag``, Foxglove,
rosbags and the independent ``mcap`` reader.  ``rclpy.serialization.serialize_message`` is never
used for writing: it may return padding past the real CDR length, which rosbags rejects
(``docs``: DESIGN.md, Bags).  Raw bytes received from DDS are checked with the typestore and
decoded and re-encoded by the typestore (see :func:`canonical_cdr`).

Durability (the *chunk interval*)
---------------------------------
A :class:`BagWriter` keeps the messages of the current chunk in memory and writes them out at
least every ``chunk_interval_s`` seconds of wall time (and whenever a chunk exceeds
``chunk_size_bytes``), then flushes the file (``fsync`` optional) and rewrites a snapshot of
``metadata.yaml``.  After a ``SIGKILL`` or a power cut:

- ``sqlite3`` bags open as they are, up to the last committed chunk;
- ``mcap`` bags lack the summary and footer: the independent ``mcap`` stream reader reads every
  flushed chunk, and :func:`recover_bag` (like ``ros2 bag reindex``) writes a complete copy.

A clean :meth:`BagWriter.close` (what the recorder does on SIGINT/SIGTERM) loses nothing.
"""

from __future__ import annotations

import errno
import math
import os
import sqlite3
import struct
import time
from collections import defaultdict
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import Nodetype, Qos, QosDurability, QosHistory, QosLiveliness
from rosbags.interfaces import QosReliability, QosTime
from rosbags.rosbag2 import Reader, StoragePlugin, Writer, WriterError
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.typesys import Stores, get_typestore

from dcdea_ros import cdr

__all__ = [
    "BagWriteError",
    "BagWriter",
    "DEFAULT_CHUNK_INTERVAL_S",
    "DEFAULT_CHUNK_SIZE_BYTES",
    "STORAGES",
    "TopicSeries",
    "BagSeries",
    "typestore",
    "ros_type_name",
    "from_rclpy",
    "serialize",
    "canonical_cdr",
    "rclpy_message_class",
    "qos_from_rclpy",
    "read_messages",
    "read_series",
    "recover_bag",
    "bag_summary",
    "write_offline_bag",
    "offline_messages",
]

#: Default wall-clock interval between chunk flushes [s]; bounds what a SIGKILL can lose.
DEFAULT_CHUNK_INTERVAL_S = 1.0
#: A chunk is also written out when its uncompressed size exceeds this [bytes] (rosbags' own
#: limit is 1 MiB; MCAP's usual chunk size is 768 KiB..4 MiB).
DEFAULT_CHUNK_SIZE_BYTES = 768 * 1024
#: The ROS 2 distribution the bags are written for (metadata.yaml ``ros_distro``; the type hashes
#: and message definitions are Kilted's).
ROS_DISTRO = "kilted"
#: Storage plugin names accepted by ``storage=`` (the rosbag2 names).
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}

_TYPESTORE = None


def typestore():
    """The shared rosbags typestore of ROS 2 Kilted."""
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_KILTED)
    return _TYPESTORE


class BagWriteError(RuntimeError):
    """A bag cannot be created or written (unwritable path, disk full, existing bag, ...)."""


# ---------------------------------------------------------------------------------------------
# rclpy message -> rosbags message


def ros_type_name(msg_or_cls: Any) -> str:
    """ROS type name ``pkg/msg/Type`` of an rclpy message instance or class."""
    cls = msg_or_cls if isinstance(msg_or_cls, type) else type(msg_or_cls)
    module = cls.__module__.split(".")  # e.g. std_msgs.msg._float64
    if len(module) >= 2 and module[1] in ("msg", "srv", "action"):
        return f"{module[0]}/{module[1]}/{cls.__name__}"
    # rosbags classes are named pkg__msg__Type
    if "__" in cls.__name__:
        return cls.__name__.replace("__", "/")
    raise TypeError(f"not a ROS message class: {cls!r}")


_DTYPES = {
    "bool": np.bool_, "byte": np.uint8, "char": np.uint8, "octet": np.uint8,
    "int8": np.int8, "uint8": np.uint8, "int16": np.int16, "uint16": np.uint16,
    "int32": np.int32, "uint32": np.uint32, "int64": np.int64, "uint64": np.uint64,
    "float32": np.float32, "float64": np.float64,
}


def _scalar(value: Any, base: str) -> Any:
    if base in ("byte", "char", "octet") and isinstance(value, (bytes, bytearray)):
        return value[0] if value else 0
    if base == "string" or base == "wstring":
        return str(value)
    if base == "bool":
        return bool(value)
    if base.startswith("float"):
        return float(value)
    return int(value)


def _convert(value: Any, node: tuple, store) -> Any:
    kind, arg = node
    if kind == Nodetype.BASE:
        return _scalar(value, arg[0])
    if kind == Nodetype.NAME:
        return from_rclpy(value, store, typename=arg)
    # ARRAY or SEQUENCE: arg = (element node, length)
    elem, _length = arg
    if elem[0] == Nodetype.BASE and elem[1][0] in _DTYPES:
        if isinstance(value, (bytes, bytearray)):
            return np.frombuffer(bytes(value), dtype=np.uint8).copy()
        items = [_scalar(v, elem[1][0]) for v in value] if not isinstance(value, np.ndarray) else value
        return np.asarray(items, dtype=_DTYPES[elem[1][0]])
    return [_convert(v, elem, store) for v in value]


def from_rclpy(msg: Any, store=None, *, typename: str | None = None) -> Any:
    """Convert an rclpy message (or a rosbags message, returned as is) to a rosbags message."""
    store = store or typestore()
    typename = typename or ros_type_name(msg)
    cls = store.types[typename]
    if isinstance(msg, cls):
        return msg
    _consts, fields = store.fielddefs[typename]
    return cls(**{name: _convert(getattr(msg, name), node, store) for name, node in fields})


def serialize(msg: Any, store=None) -> bytes:
    """CDR bytes of an rclpy or rosbags message, serialized by the rosbags typestore."""
    store = store or typestore()
    typename = ros_type_name(msg)
    return bytes(store.serialize_cdr(from_rclpy(msg, store, typename=typename), typename))


def rclpy_message_class(typename: str) -> type:
    """The rclpy message class of ``pkg/msg/Type``."""
    import importlib

    pkg, kind, name = typename.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def canonical_cdr(data: bytes, typename: str, store=None) -> bytes:
    """The typestore's own CDR bytes for the message ``data`` encodes.

    ``serialize_message`` (and so possibly DDS) leaves uninitialised alignment bytes and may
    append garbage past the real length (e.g. ``JointState(effort=[])``, non-ASCII names);
    rosbags rejects such data, and the garbage would make bags differ run to run.  The bytes are
    walked with the type's layout, their padding zeroed and the tail dropped
    (:func:`dcdea_ros.cdr.trim`, no decoding); an encoding the walker does not handle is decoded
    and re-encoded: by the typestore when it accepts the bytes, else by rclpy.
    """
    store = store or typestore()
    try:
        return cdr.trim(data, typename, store)
    except ValueError:  # cdr.Unsupported, or malformed: let a decoder decide (and name the error)
        return _reencoded(data, typename, store)


def _reencoded(data: bytes, typename: str, store) -> bytes:
    """Decode with the typestore (or rclpy) and re-encode with the typestore."""
    try:
        msg = store.deserialize_cdr(data, typename)
    except Exception:  # noqa: BLE001 - size mismatch: let rclpy decode it
        from rclpy.serialization import deserialize_message

        try:
            msg = from_rclpy(deserialize_message(bytes(data), rclpy_message_class(typename)), store,
                             typename=typename)
        except Exception as err:  # noqa: BLE001
            raise ValueError(f"not a CDR message of type {typename} ({len(data)} bytes): {err}") from err
    return bytes(store.serialize_cdr(msg, typename))


def qos_from_rclpy(profile: Any) -> Qos:
    """rosbags Qos record of an ``rclpy.qos.QoSProfile`` (for the bag's offered_qos_profiles)."""
    def dur(d) -> QosTime:
        ns = int(getattr(d, "nanoseconds", 0) or 0)
        if ns <= 0 or ns >= 2**63 - 1:
            return QosTime(2147483647, 4294967295)  # "infinite", as rosbag2 writes it
        return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)

    return Qos(
        history=QosHistory(int(profile.history)),
        depth=int(profile.depth),
        reliability=QosReliability(int(profile.reliability)),
        durability=QosDurability(int(profile.durability)),
        deadline=dur(profile.deadline),
        lifespan=dur(profile.lifespan),
        liveliness=QosLiveliness(int(profile.liveliness)),
        liveliness_lease_duration=dur(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


# ---------------------------------------------------------------------------------------------
# Writer


def _os_error_text(err: BaseException) -> str:
    if isinstance(err, OSError) and err.errno is not None:
        name = errno.errorcode.get(err.errno, str(err.errno))
        return f"{err.strerror or err} [{name}]"
    return str(err)


class BagWriter:
    """A rosbag2 bag being written, with a bounded-loss flush policy (see the module docstring).

    ``BagWriter(path, storage="mcap", chunk_interval_s=1.0)``; ``add_topic(topic, msgtype, qos)``,
    then ``write(topic, t_ns, msg)`` (rclpy or rosbags message) or ``write_raw(topic, t_ns, cdr)``;
    ``close()``.  A context manager.  Every failure is a :class:`BagWriteError` whose message names
    the path and the OS error; after one, the writer is ``failed`` and refuses further writes.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        storage: str = "mcap",
        chunk_interval_s: float = DEFAULT_CHUNK_INTERVAL_S,
        chunk_size_bytes: int = DEFAULT_CHUNK_SIZE_BYTES,
        fsync: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if storage not in STORAGES:
            raise BagWriteError(f"storage must be one of {sorted(STORAGES)}, got {storage!r}")
        if not (chunk_interval_s > 0 and math.isfinite(chunk_interval_s)):
            raise BagWriteError(f"chunk_interval_s must be a positive number, got {chunk_interval_s!r}")
        self.path = Path(path)
        self.storage = storage
        self.chunk_interval_s = float(chunk_interval_s)
        self.chunk_size_bytes = int(chunk_size_bytes)
        self.fsync = bool(fsync)
        self._clock = clock
        self._store = typestore()
        self._writer: Writer | None = None
        self._connections: dict[str, Any] = {}
        self._types: dict[str, str] = {}
        self._layouts: dict[str, cdr.Layout] = {}
        self._fast: _FastMcap | None = None
        self._last_flush = clock()
        self.failed: BagWriteError | None = None
        self.message_count = 0
        self.bytes_written = 0  # CDR payload bytes
        self.flush_count = 0

    # -- lifecycle --
    def open(self) -> "BagWriter":
        parent = self.path.parent if str(self.path.parent) else Path(".")
        if self.path.exists():
            raise BagWriteError(f"cannot create bag {self.path}: it exists already (rosbag2 never overwrites)")
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise BagWriteError(f"cannot create bag {self.path}: {_os_error_text(err)}") from err
        if not os.access(parent, os.W_OK | os.X_OK):
            raise BagWriteError(f"cannot create bag {self.path}: directory {parent} is not writable")
        writer = Writer(self.path, version=9, storage_plugin=STORAGES[self.storage])
        try:
            writer.open()
        except (OSError, WriterError, sqlite3.Error) as err:
            raise BagWriteError(f"cannot create bag {self.path}: {_os_error_text(err)}") from err
        self._writer = writer
        self._fast = _FastMcap.attach(writer)
        self._last_flush = self._clock()
        return self

    def __enter__(self) -> "BagWriter":
        return self.open() if self._writer is None else self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._writer is not None

    @property
    def topics(self) -> dict[str, str]:
        """topic -> message type of every registered connection."""
        return dict(self._types)

    def counts(self) -> dict[str, int]:
        """Messages written per topic so far."""
        assert self._writer is not None or self.failed is not None
        w = self._writer
        if w is None:
            return {}
        return {c.topic: w.counts[c.id] for c in w.connections}

    def check_topic(self, topic: str, msgtype: str) -> None:
        """Raise :class:`BagWriteError` if ``topic`` could not be recorded as ``msgtype``
        (unknown type, or the topic is registered with another type); registers nothing."""
        self._check()
        if topic in self._types and self._types[topic] != msgtype:
            raise BagWriteError(f"topic {topic} already recorded as {self._types[topic]}, not {msgtype}")
        if msgtype not in self._store.types:
            raise BagWriteError(f"unknown message type {msgtype!r} for topic {topic}")

    def add_topic(self, topic: str, msgtype: str, qos: Qos | Any | None = None) -> None:
        """Register a topic; ``msgtype`` as ``pkg/msg/Type``; ``qos`` rclpy or rosbags profile."""
        self.check_topic(topic, msgtype)
        if topic in self._connections:
            return
        profiles = []
        if qos is not None:
            profiles = [qos if isinstance(qos, Qos) else qos_from_rclpy(qos)]
        try:
            conn = self._writer.add_connection(topic, msgtype, typestore=self._store, offered_qos_profiles=profiles)
        except (OSError, sqlite3.Error) as err:
            self._fail(err)
        self._connections[topic] = conn
        self._types[topic] = msgtype
        self._layouts[topic] = cdr.layout(msgtype, self._store)

    def set_custom_data(self, key: str, value: str) -> None:
        """A ``custom_data`` entry of ``metadata.yaml`` (and of every snapshot from now on)."""
        self._check()
        self._writer.set_custom_data(key, str(value))

    def write(self, topic: str, t_ns: int, msg: Any) -> None:
        """Serialize ``msg`` with the typestore and append it at log time ``t_ns`` [ns]."""
        typename = self._types.get(topic) or ros_type_name(msg)
        if topic not in self._connections:
            self.add_topic(topic, typename)
        data = self._store.serialize_cdr(from_rclpy(msg, self._store, typename=typename), typename)
        self.write_raw(topic, t_ns, data, checked=True)

    def write_raw(self, topic: str, t_ns: int, data: bytes | memoryview, *, checked: bool = False) -> None:
        """Append already serialized CDR bytes (made canonical unless ``checked``)."""
        self._check()
        if not checked:
            data = self._canonical(topic, data)
        try:
            self._writer.write(self._connections[topic], int(t_ns), data)
        except (OSError, sqlite3.Error) as err:
            self._fail(err)
        self.message_count += 1
        self.bytes_written += len(data)
        self.maybe_flush()

    def write_batch(self, topic: str, items: Iterable[tuple[int, bytes]], *, msgtype: str | None = None,
                    qos: Qos | Any | None = None) -> list[str]:
        """Append ``(log time [ns], raw CDR)`` samples of one topic, each made canonical; the topic
        is registered (as ``msgtype``, with ``qos``) at its first sample, so a topic that never
        delivers leaves no empty channel.  Undecodable samples are skipped: returns their errors."""
        self._check()
        if topic not in self._connections:
            if msgtype is None:
                raise BagWriteError(f"topic {topic} is not registered and has no message type")
            self.add_topic(topic, msgtype, qos)
        conn = self._connections[topic]
        trim = self._layouts[topic].trim
        errors: list[str] = []
        ready: list[tuple[int, bytes]] = []
        for t_ns, data in items:
            try:
                ready.append((t_ns, trim(data)))
            except ValueError:
                try:
                    ready.append((t_ns, _reencoded(data, self._types[topic], self._store)))
                except ValueError as err:
                    errors.append(str(err))
        try:
            if self._fast is not None:
                self._fast.write_many(conn, ready)
            else:
                write = self._writer.write
                for t_ns, data in ready:
                    write(conn, t_ns, data)
        except (OSError, sqlite3.Error) as err:
            self._fail(err)
        self.message_count += len(ready)
        self.bytes_written += sum(len(d) for _, d in ready)
        self.maybe_flush()
        return errors

    def _canonical(self, topic: str, data: bytes | memoryview) -> bytes:
        try:
            return self._layouts[topic].trim(data)
        except ValueError:
            return _reencoded(data, self._types[topic], self._store)

    def maybe_flush(self) -> bool:
        """Flush when the chunk interval has elapsed or the chunk is full; True if flushed."""
        if self._writer is None:
            return False
        now = self._clock()
        storage = self._writer.storage
        full = self.storage == "mcap" and storage.chunk.bio.tell() >= self.chunk_size_bytes
        if full or now - self._last_flush >= self.chunk_interval_s:
            self.flush()
            return True
        return False

    def flush_due_in(self) -> float:
        """Seconds (on the writer's clock) until :meth:`maybe_flush` flushes for the chunk interval;
        ``inf`` when not open.  A loop that blocks waiting for data caps its wait with it."""
        if self._writer is None:
            return math.inf
        return self._last_flush + self.chunk_interval_s - self._clock()

    def flush(self) -> None:
        """Write the pending chunk, flush (and fsync) the file, rewrite metadata.yaml."""
        self._check()
        storage = self._writer.storage
        try:
            if self.storage == "mcap":
                if storage.chunk.msgs:
                    storage.close_chunk()
                storage.bio.flush()
                if self.fsync:
                    os.fsync(storage.bio.fileno())
            else:
                storage.conn.commit()
            self._write_metadata_snapshot()
        except (OSError, sqlite3.Error) as err:
            self._fail(err)
        self._last_flush = self._clock()
        self.flush_count += 1

    def close(self) -> None:
        """Finish the bag: last chunk, summary/footer (mcap) or commit (sqlite3), metadata.yaml."""
        writer, self._writer = self._writer, None
        if writer is None:
            return
        if self.failed is not None:
            try:
                writer.close()  # best effort: everything already flushed stays readable
            except Exception:  # noqa: BLE001
                try:
                    writer.abort()
                except Exception:  # noqa: BLE001
                    pass
            return
        try:
            _close_for_distro(writer, self.path)
        except (OSError, sqlite3.Error) as err:
            self.failed = BagWriteError(f"cannot finish bag {self.path}: {_os_error_text(err)}")
            raise self.failed from err

    # -- internals --
    def _check(self) -> None:
        if self.failed is not None:
            raise self.failed
        if self._writer is None:
            raise BagWriteError(f"bag {self.path} is not open")

    def _fail(self, err: BaseException):
        self.failed = BagWriteError(f"cannot write bag {self.path}: {_os_error_text(err)}")
        raise self.failed from err

    def _write_metadata_snapshot(self) -> None:
        """metadata.yaml as rosbag2 would write it on close, for the data flushed so far."""
        w = self._writer
        count = sum(w.counts.values())
        topics = [({"name": c.topic, "type": c.msgtype, "serialization_format": c.ext.serialization_format,
                    "offered_qos_profiles": dump_qos_v9(c.ext.offered_qos_profiles),
                    "type_description_hash": c.digest}, w.counts[c.id]) for c in w.connections]
        _write_metadata(self.path, self.storage, w.storage.path.name, topics,
                        w.min_timestamp if count else 0,
                        max(0, w.max_timestamp - w.min_timestamp) if count else 0,
                        {**w.custom_data, "dcdea_ros.incomplete": "true"})


class _FastMcap:
    """Message records appended straight to the pending chunk of a rosbags MCAP writer.

    ``rosbags.rosbag2.Writer.write`` costs a few microseconds per message (a connection lookup
    in a list of dataclasses, a BytesIO per record); the recorder writes batches of already
    canonical samples of one topic, so this writes each record with one ``struct`` call and keeps
    the writer's own bookkeeping (chunk index, statistics, counts, time range) exactly as
    ``Writer.write`` + ``McapWriter.write`` would.  Used only when the writer has the expected
    internals (:meth:`attach` checks them; else ``Writer.write`` is used).
    """

    _RECORD = struct.Struct("<BQHIQQ")  # opcode 0x05, record length, channel, sequence, log and publish time
    _HEAD_LEN = 2 + 4 + 8 + 8

    def __init__(self, writer: Writer) -> None:
        self.writer = writer
        self.storage = writer.storage

    @classmethod
    def attach(cls, writer: Writer) -> "_FastMcap | None":
        try:
            from rosbags.rosbag2.storage_mcap import McapWriter
        except ImportError:  # pragma: no cover - another rosbags layout
            return None
        st = writer.storage
        needed = ("chunk", "channel_stats", "message_start_time", "message_end_time", "close_chunk")
        chunk_fields = ("bio", "msgs", "message_start_time", "message_end_time")
        if (isinstance(st, McapWriter) and writer.compression_mode.name == "NONE"
                and all(hasattr(st, n) for n in needed) and all(hasattr(st.chunk, n) for n in chunk_fields)
                and hasattr(writer, "counts") and hasattr(writer, "min_timestamp")):
            return cls(writer)
        return None

    def write_many(self, conn: Any, items: list[tuple[int, bytes]]) -> None:
        if not items:
            return
        st, w = self.storage, self.writer
        cid = conn.id
        chunk = st.chunk
        bio, offsets = chunk.bio, chunk.msgs[cid]
        pack, head = self._RECORD.pack, self._HEAD_LEN
        tell, write = bio.tell, bio.write
        for t_ns, data in items:
            offsets.append((t_ns, tell()))
            write(pack(0x05, head + len(data), cid, 0, t_ns, t_ns))
            write(data)
        times = [t for t, _ in items]
        lo, hi, n = min(times), max(times), len(items)
        chunk.message_start_time = min(lo, chunk.message_start_time)
        chunk.message_end_time = max(hi, chunk.message_end_time)
        st.message_start_time = min(lo, st.message_start_time)
        st.message_end_time = max(hi, st.message_end_time)
        st.channel_stats[cid] += n
        w.counts[cid] += n
        w.min_timestamp = min(lo, w.min_timestamp)
        w.max_timestamp = max(hi, w.max_timestamp)
        if bio.tell() > 2**20:  # as McapWriter.write does
            st.close_chunk()


def _for_distro(metadata_text: str) -> str:
    return metadata_text.replace("ros_distro: rosbags", f"ros_distro: {ROS_DISTRO}")


def _close_for_distro(writer: Writer, bag: Path) -> None:
    """``writer.close()``, with :data:`ROS_DISTRO` as the ``ros_distro`` of the metadata it writes
    into the storage file (mcap metadata record, sqlite3 metadata table) and into metadata.yaml
    (rosbags names itself there)."""
    storage = writer.storage
    storage_close = storage.close
    storage.close = lambda version, metadata: storage_close(version, _for_distro(metadata))
    writer.close()
    meta = bag / "metadata.yaml"
    text = meta.read_text("utf8")
    if _for_distro(text) != text:
        tmp = bag / "metadata.yaml.tmp"
        tmp.write_text(_for_distro(text), "utf8")
        tmp.replace(meta)


def _write_metadata(bag: Path, storage: str, fname: str, topics: list[tuple[dict, int]], start_ns: int,
                    duration_ns: int, custom: dict[str, str]) -> None:
    """Write ``bag/metadata.yaml`` (rosbag2 version 9) atomically (temp file + rename).
    topics: (topic_metadata, message_count) per topic."""
    count = sum(n for _, n in topics)
    info = {
        "version": 9,
        "storage_identifier": storage,
        "relative_file_paths": [fname],
        "duration": {"nanoseconds": duration_ns},
        "starting_time": {"nanoseconds_since_epoch": start_ns},
        "message_count": count,
        "topics_with_message_count": [{"topic_metadata": meta, "message_count": n} for meta, n in topics],
        "compression_format": "",
        "compression_mode": "",
        "files": [{
            "path": fname,
            "starting_time": {"nanoseconds_since_epoch": start_ns},
            "duration": {"nanoseconds": duration_ns},
            "message_count": count,
        }],
        "custom_data": custom,
        "ros_distro": ROS_DISTRO,
    }
    text = _dump_yaml({"rosbag2_bagfile_information": info})
    tmp = bag / "metadata.yaml.tmp"
    tmp.write_text(text, "utf8")
    tmp.replace(bag / "metadata.yaml")


def _dump_yaml(data: dict) -> str:
    """Block-style YAML; PyYAML's C emitter when it has one (a snapshot per chunk flush: ruamel
    took ~0.1 s for a two-device bag's metadata)."""
    import yaml

    dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
    return yaml.dump(data, Dumper=dumper, default_flow_style=False, sort_keys=False, width=1000)


# ---------------------------------------------------------------------------------------------
# Reading


def read_messages(path: str | os.PathLike, topics: Iterable[str] | None = None) -> Iterator[tuple[str, int, Any]]:
    """Yield ``(topic, log_time_ns, rosbags message)`` in log-time order (rosbags reader)."""
    wanted = set(topics) if topics is not None else None
    with Reader(Path(path)) as reader:
        for conn, t_ns, msg in _decoded(reader, wanted):
            yield conn.topic, t_ns, msg


def _decoded(reader: Reader, wanted: set[str] | None) -> Iterator[tuple[Any, int, Any]]:
    """``(connection, log_time_ns, message)`` of an open reader, for the wanted topics (None: all)."""
    store = typestore()
    conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
    for conn, t_ns, raw in reader.messages(connections=conns):
        yield conn, t_ns, store.deserialize_cdr(raw, conn.msgtype)


@dataclass
class TopicSeries:
    """One topic as arrays: log time ``t_s`` [s] and one array per numeric field.

    ``std_msgs/Float64`` -> ``data``; ``sensor_msgs/JointState`` -> ``<joint>.position``,
    ``<joint>.velocity``, ``<joint>.effort`` and ``stamp_s``; ``rosgraph_msgs/Clock`` ->
    ``clock_s``; ``std_msgs/Float64MultiArray`` whose ``layout.dim[0].label`` is a comma-separated
    list of the values (``dcdea/state``) -> one array per label, else ``data`` (2-D); other
    types: ``t_s`` (and ``stamp_s`` if stamped) only, the messages in ``messages``.
    """

    topic: str
    msgtype: str
    t_s: np.ndarray
    fields: dict[str, np.ndarray]
    messages: list[Any] = field(default_factory=list, repr=False)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.fields[key]

    def __len__(self) -> int:
        return len(self.t_s)


BagSeries = dict  # topic -> TopicSeries


def _stamp_s(stamp: Any) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def read_series(path: str | os.PathLike, topics: Iterable[str] | None = None,
                keep_messages: bool = False) -> dict[str, TopicSeries]:
    """Every (chosen) topic of a bag as a :class:`TopicSeries`, keyed by topic name."""
    times: dict[str, list[int]] = defaultdict(list)
    values: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    kept: dict[str, list[Any]] = defaultdict(list)
    label_lists: dict[str, list[str]] = {}  # a state layout's label string, split once
    wanted = set(topics) if topics is not None else None
    with Reader(Path(path)) as reader:
        types = {c.topic: c.msgtype for c in reader.connections if wanted is None or c.topic in wanted}
        for conn, t_ns, msg in _decoded(reader, wanted):
            topic = conn.topic
            times[topic].append(t_ns)
            vals = values[topic]
            if conn.msgtype == "std_msgs/msg/Float64":
                vals["data"].append(msg.data)
            elif conn.msgtype == "sensor_msgs/msg/JointState":
                vals["stamp_s"].append(_stamp_s(msg.header.stamp))
                for i, name in enumerate(msg.name):
                    for part in ("position", "velocity", "effort"):
                        arr = getattr(msg, part)
                        vals[f"{name}.{part}"].append(float(arr[i]) if i < len(arr) else math.nan)
            elif conn.msgtype == "std_msgs/msg/Float64MultiArray":
                if msg.layout.dim:
                    text = msg.layout.dim[0].label
                    labels = label_lists.get(text) or label_lists.setdefault(text, text.split(","))
                else:
                    labels = []
                if len(labels) == len(msg.data) and len(labels) > 1:
                    for label, value in zip(labels, msg.data):
                        vals[label].append(float(value))
                else:
                    vals["data"].append(np.asarray(msg.data, dtype=float))
            elif conn.msgtype == "rosgraph_msgs/msg/Clock":
                vals["clock_s"].append(_stamp_s(msg.clock))
            elif hasattr(msg, "header") and hasattr(msg.header, "stamp"):
                vals["stamp_s"].append(_stamp_s(msg.header.stamp))
            if keep_messages:
                kept[topic].append(msg)
    return {
        topic: TopicSeries(
            topic, msgtype,
            np.asarray(times.get(topic, []), dtype=np.int64) * 1e-9,
            {k: np.asarray(v, dtype=float) for k, v in values.get(topic, {}).items()},
            kept.get(topic, []),
        )
        for topic, msgtype in types.items()
    }


def bag_summary(path: str | os.PathLike) -> dict[str, Any]:
    """Storage, file size [bytes], message count, duration [s] and per-topic counts of a bag."""
    path = Path(path)
    with Reader(path) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        storage = "mcap" if any(path.glob("*.mcap")) else "sqlite3"
        duration = reader.duration * 1e-9 if reader.message_count else 0.0
        n = reader.message_count
    size = sum(p.stat().st_size for p in path.iterdir() if p.is_file())
    return {"path": str(path), "storage": storage, "bytes": size, "messages": n,
            "duration_s": duration, "topics": counts}


# ---------------------------------------------------------------------------------------------
# Recovery after SIGKILL


MCAP_MAGIC = b"\x89MCAP0\r\n"
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x03, 0x04, 0x05, 0x06
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_MESSAGE_HEAD = struct.Struct("<HIQQ")


def _mcap_str(buf: bytes | memoryview, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    end = pos + 4 + n
    if end > len(buf):
        raise ValueError("string past the end of its record")
    return bytes(buf[pos + 4:end]).decode("utf-8"), end


def _mcap_records(buf: bytes | memoryview) -> Iterator[tuple[int, memoryview]]:
    """``(opcode, body)`` of every complete record in ``buf`` (stops at a cut-off one)."""
    view = memoryview(buf)
    pos, n = 0, len(view)
    while pos + 9 <= n:
        op = view[pos]
        (length,) = _U64.unpack_from(view, pos + 1)
        if pos + 9 + length > n:
            return
        yield op, view[pos + 9:pos + 9 + length]
        pos += 9 + length


def _chunk_records(body: memoryview) -> Iterator[tuple[int, memoryview]]:
    """The records inside one complete Chunk record (uncompressed, or zstd / lz4 when the
    libraries are there; a CRC mismatch or an unknown compression yields nothing)."""
    import zlib

    _start, _end, size = struct.unpack_from("<QQQ", body, 0)
    (crc,) = _U32.unpack_from(body, 24)
    compression, pos = _mcap_str(body, 28)
    (clen,) = _U64.unpack_from(body, pos)
    data = body[pos + 8:pos + 8 + clen]
    if compression == "zstd":
        try:
            import zstandard
        except ImportError:
            return
        data = memoryview(zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=size))
    elif compression == "lz4":
        try:
            import lz4.frame
        except ImportError:
            return
        data = memoryview(lz4.frame.decompress(bytes(data)))
    elif compression:
        return
    if crc and zlib.crc32(data) != crc:
        return
    yield from _mcap_records(data)


def _stream_mcap(file: Path) -> Iterator[tuple[str, Any]]:
    """Every complete record of a possibly truncated MCAP file, streamed: ``("schema", (id,
    name))``, ``("channel", (id, schema id, topic, metadata))``, ``("message", (channel id,
    log time, data))``.  Memory: one record at a time (at most a chunk, ~1 MiB).  Reads the
    MCAP format itself (no ``mcap`` package needed); ends quietly at the first cut-off record."""
    with open(file, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            return
        size = os.fstat(f.fileno()).st_size
        while True:
            head = f.read(9)
            if len(head) < 9:
                return
            op = head[0]
            (length,) = _U64.unpack_from(head, 1)
            if length > size - f.tell():
                return  # cut off (or a garbage length: never allocate it)
            body = f.read(length)
            if len(body) < length:
                return  # cut off
            try:
                if op == _OP_CHUNK:
                    for inner_op, inner in _chunk_records(memoryview(body)):
                        yield from _mcap_item(inner_op, inner)
                elif op in (_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE):
                    yield from _mcap_item(op, memoryview(body))
            except (ValueError, struct.error):  # a malformed record: what came before stands
                return


def _mcap_item(op: int, body: memoryview) -> Iterator[tuple[str, Any]]:
    if op == _OP_MESSAGE:
        cid, _seq, log_time, _pub = _MESSAGE_HEAD.unpack_from(body, 0)
        yield "message", (cid, log_time, bytes(body[_MESSAGE_HEAD.size:]))
    elif op == _OP_SCHEMA:
        (sid,) = _U16.unpack_from(body, 0)
        name, _pos = _mcap_str(body, 2)
        yield "schema", (sid, name)
    elif op == _OP_CHANNEL:
        cid, sid = struct.unpack_from("<HH", body, 0)
        topic, pos = _mcap_str(body, 4)
        _encoding, pos = _mcap_str(body, pos)
        (mlen,) = _U32.unpack_from(body, pos)
        pos += 4
        end, meta = pos + mlen, {}
        while pos < end:
            key, pos = _mcap_str(body, pos)
            meta[key], pos = _mcap_str(body, pos)
        yield "channel", (cid, sid, topic, meta)


#: Messages of one channel written to the recovered bag at a time.
RECOVER_BATCH = 1000


def recover_bag(src: str | os.PathLike, dst: str | os.PathLike | None = None) -> Path:
    """Make a complete bag from one cut short (SIGKILL): every flushed chunk, nothing more.

    ``src`` is the bag directory.  sqlite3 bags only get a fresh ``metadata.yaml`` (their committed
    rows are intact) and are returned as ``src``.  MCAP bags are re-written to ``dst`` (default
    ``<src>_recovered``) and ``dst`` is returned.  Like ``ros2 bag reindex``, without ROS.  The MCAP
    file is streamed (memory stays about one chunk, whatever the bag's size) and read without the
    ``mcap`` package; messages keep their order in the file (the recorder writes them in log-time
    order per topic).
    """
    from rosbags.rosbag2.metadata import parse_qos

    src = Path(src)
    files = sorted(src.glob("*.mcap"))
    if not files:
        db3 = sorted(src.glob("*.db3"))
        if not db3:
            raise FileNotFoundError(f"no .mcap or .db3 file in {src}")
        _rewrite_sqlite_metadata(src, db3[0])
        return src
    dst = Path(dst) if dst is not None else src.with_name(src.name + "_recovered")
    schemas: dict[int, str] = {}
    topics: dict[int, str] = {}
    pending: list[tuple[int, bytes]] = []
    pending_cid = None
    with BagWriter(dst, storage="mcap", chunk_interval_s=3600.0) as out:
        def flush_pending() -> None:
            if pending:
                out.write_batch(topics[pending_cid], pending)
                pending.clear()

        for kind, item in _stream_mcap(files[0]):
            if kind == "message":
                cid, t_ns, data = item
                if cid not in topics:
                    continue  # a channel that never made it to disk
                if cid != pending_cid or len(pending) >= RECOVER_BATCH:
                    flush_pending()
                    pending_cid = cid
                pending.append((t_ns, data))
            elif kind == "schema":
                schemas[item[0]] = item[1]
            else:
                cid, sid, topic, meta = item
                if sid not in schemas or cid in topics:
                    continue
                qos_text = meta.get("offered_qos_profiles", "")
                try:
                    qos = parse_qos(qos_text) if qos_text else []
                except Exception:  # noqa: BLE001
                    qos = []
                flush_pending()
                out.add_topic(topic, schemas[sid], qos[0] if qos else None)
                topics[cid] = topic
        flush_pending()
    return dst


def _rewrite_sqlite_metadata(bag: Path, db3: Path) -> None:
    from ruamel.yaml import YAML

    con = sqlite3.connect(f"file:{db3}?mode=ro", uri=True)
    try:
        topics = con.execute(
            "SELECT id, name, type, serialization_format, offered_qos_profiles, type_description_hash FROM topics"
        ).fetchall()
        counts = dict(con.execute("SELECT topic_id, COUNT(*) FROM messages GROUP BY topic_id").fetchall())
        tmin, tmax = con.execute("SELECT MIN(timestamp), MAX(timestamp) FROM messages").fetchone()
    finally:
        con.close()
    count = sum(counts.values())
    yaml = YAML(typ="safe")
    meta = [({"name": name, "type": typ, "serialization_format": fmt,
              "offered_qos_profiles": yaml.load(qos) if qos else [], "type_description_hash": digest},
             counts.get(tid, 0)) for tid, name, typ, fmt, qos, digest in topics]
    _write_metadata(bag, "sqlite3", db3.name, meta, tmin or 0, (tmax - tmin) if count else 0,
                    {"dcdea_ros.recovered": "true"})


# ---------------------------------------------------------------------------------------------
# Offline runs -> bag (``dcdea simulate ... --bag OUT``)


def offline_messages(outputs: Any, *, has_leg: bool, joint_prefix: str = "",
                     store=None) -> list[tuple[str, Any]]:
    """``[(topic key, rosbags message)]`` the live device publishes for one ``Outputs``.

    The rclpy-free twin of ``msg_defs.convert.output_messages`` as rosbags objects (for a reader
    of your own); a test checks that both give the same CDR bytes.  Stamped with ``Outputs.t_s``.
    The bag writers here (``write_offline_bag``, the in-process device) write the same bytes
    straight from ``msg_defs.wire``.
    """
    from msg_defs import interface as api
    from msg_defs.interface import STATE_FIELDS

    store = store or typestore()
    T = store.types
    values = api.output_values(outputs)
    sec, nsec = divmod(int(round(outputs.t_s * 1e9)), 1_000_000_000)

    def header(frame_id: str):
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                        frame_id=frame_id)

    def joint(name: str, frame_id: str, pos: str, vel: str, eff: str):
        return T["sensor_msgs/msg/JointState"](
            header=header(frame_id), name=[joint_prefix + name], position=np.array([values[pos]]),
            velocity=np.array([values[vel]]), effort=np.array([values[eff]]))

    f64 = T["std_msgs/msg/Float64"]
    msgs: list[tuple[str, Any]] = [(key, f64(data=values[label])) for key, label in api.SCALAR_LABELS.items()]
    msgs.append(("rod_state", joint(api.ROD_JOINT_NAME, api.BASE_FRAME_ID,
                                    "stroke_m", "velocity_m_per_s", "actuator_force_n")))
    names = [label for label, _ in STATE_FIELDS]
    dim = T["std_msgs/msg/MultiArrayDimension"](label=",".join(names), size=len(names), stride=len(names))
    msgs.append(("state", T["std_msgs/msg/Float64MultiArray"](
        layout=T["std_msgs/msg/MultiArrayLayout"](dim=[dim], data_offset=0),
        data=np.array([values[n] for n in names], dtype=np.float64))))
    if has_leg:
        msgs.append(("joint_states", joint(api.KNEE_JOINT_NAME, "", "knee_angle_rad",
                                           "knee_velocity_rad_per_s", "knee_torque_nm")))
    return msgs


def write_offline_bag(path: str | os.PathLike, scene: Any, outputs_series: Iterable[Any], *,
                      storage: str = "mcap", namespace: str = "", with_clock: bool = True,
                      joint_prefix: str = "",
                      chunk_interval_s: float = DEFAULT_CHUNK_INTERVAL_S) -> dict[str, int]:
    """Write an offline sim_core run as the bag the live device would have produced.

    ``outputs_series`` is an iterable of ``sim_core.simulator.Outputs`` (one per publish
    instant, e.g. every 4 ms for the device's 250 Hz).  Every message is stamped, and logged, at
    the simulated time ``Outputs.t_s``; topics, types and QoS are those of ``msg_defs`` under
    ``namespace`` (e.g. ``"/leg_left"``); ``/clock`` is added when ``with_clock``.  Needs neither
    DDS nor any ROS package (rosbags only), and runs as fast as the core.  Returns the message count per topic.
    """
    from msg_defs import interface as api
    from msg_defs import wire

    has_leg = bool(getattr(scene, "has_leg", False))
    out_wire = wire.OutputWire(has_leg, joint_prefix)  # the bytes sim_node publishes (canonical)
    labels = [label for label, _ in api.STATE_FIELDS]
    keys = [s.key for s in api.SCALAR_OUTPUTS] + ["rod_state", "state"] + (["joint_states"] if has_leg else [])
    with BagWriter(path, storage=storage, chunk_interval_s=chunk_interval_s) as bag:
        names = {}
        for key in keys + (["clock"] if with_clock else []):
            spec = api.topic(key)
            names[key] = api.absolute_name(namespace, spec.name)
            bag.add_topic(names[key], spec.type_name, _qos_from_spec(spec.qos))
        if getattr(scene, "name", None):
            bag._writer.set_custom_data("dcdea_ros.scene", str(scene.name))
        for out in outputs_series:
            t_ns = int(round(out.t_s * 1e9))
            if with_clock:
                bag.write_raw(names["clock"], t_ns, wire.clock_bytes(t_ns), checked=True)
            values = api.output_values(out)
            data = out_wire.fill_row([values[label] for label in labels], t_ns, keys)
            for key in keys:
                bag.write_raw(names[key], t_ns, data[key], checked=True)
        return bag.counts()


def _qos_from_spec(spec: Any) -> Qos:
    """rosbags Qos of a ``msg_defs.interface.QosSpec`` (keep-last, no deadline/lifespan)."""
    inf = QosTime(2147483647, 4294967295)
    return Qos(
        history=QosHistory.KEEP_LAST, depth=int(spec.depth),
        reliability=QosReliability.RELIABLE if spec.reliability == "reliable" else QosReliability.BEST_EFFORT,
        durability=QosDurability.VOLATILE if spec.durability == "volatile" else QosDurability.TRANSIENT_LOCAL,
        deadline=inf, lifespan=inf, liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=inf,
        avoid_ros_namespace_conventions=False,
    )
