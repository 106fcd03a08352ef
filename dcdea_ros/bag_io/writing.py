"""Writing bags: :class:`BagWriter` (bounded-loss flushing, the MCAP fast path, metadata.yaml
snapshots) and :func:`write_offline_bag` (an offline run as the bag the live device records).

Durability (the *chunk interval*)
---------------------------------
A :class:`BagWriter` keeps the messages of the current chunk in memory and writes them out at
least every ``chunk_interval_s`` seconds of wall time (and whenever a chunk exceeds
``chunk_size_bytes``), then flushes the file (``fsync`` optional) and rewrites a snapshot of
``metadata.yaml``.  After a ``SIGKILL`` or a power cut:

- ``sqlite3`` bags open as they are, up to the last committed chunk;
- ``mcap`` bags lack the summary and footer: the independent ``mcap`` stream reader reads every
  flushed chunk, and :func:`dcdea_ros.bag_io.recovery.recover_bag` (like ``ros2 bag reindex``)
  writes a complete copy.

A clean :meth:`BagWriter.close` (what the recorder does on SIGINT/SIGTERM) loses nothing.
Messages are encoded once, by ``msg_defs.wire`` (the bytes sim_node publishes) or by the
typestore (:mod:`dcdea_ros.bag_io.codec`).
"""

from __future__ import annotations

import errno
import math
import os
import sqlite3
import struct
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from rosbags.interfaces import Qos
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.rosbag2.metadata import dump_qos_v9

from dcdea_ros import cdr
from dcdea_ros.bag_io.codec import from_rclpy, qos_from_rclpy, qos_from_spec, reencoded, ros_type_name, typestore

__all__ = ["BagWriteError", "BagWriter", "DEFAULT_CHUNK_INTERVAL_S", "DEFAULT_CHUNK_SIZE_BYTES", "ROS_DISTRO",
           "STORAGES", "write_device_bag", "write_offline_bag", "write_metadata"]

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


class BagWriteError(RuntimeError):
    """A bag cannot be created or written (unwritable path, disk full, existing bag, ...)."""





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
                    ready.append((t_ns, reencoded(data, self._types[topic], self._store)))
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
            return reencoded(data, self._types[topic], self._store)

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
        write_metadata(self.path, self.storage, w.storage.path.name, topics,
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


def write_metadata(bag: Path, storage: str, fname: str, topics: list[tuple[dict, int]], start_ns: int,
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




def _offline_topics(bag: BagWriter, scene: Any, namespace: str, with_clock: bool, truth: bool) -> tuple[list, dict]:
    """Register the live device's output topics (then /clock, then dcdea/truth) in ``bag``: (the
    output topic keys, topic key -> topic name)."""
    from msg_defs import interface as api

    has_leg = bool(getattr(scene, "has_leg", False))
    keys = [s.key for s in api.SCALAR_OUTPUTS] + ["rod_state", "state"] + (["joint_states"] if has_leg else [])
    names = {}
    for key in keys + (["clock"] if with_clock else []) + (["truth"] if truth else []):
        spec = api.topic(key)
        names[key] = api.absolute_name(namespace, spec.name)
        bag.add_topic(names[key], spec.type_name, qos_from_spec(spec.qos))
    if getattr(scene, "name", None):
        bag.set_custom_data("dcdea_ros.scene", str(scene.name))
    return keys, names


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

    out_wire = wire.OutputWire(bool(getattr(scene, "has_leg", False)), joint_prefix)  # sim_node's bytes
    labels = [label for label, _ in api.STATE_FIELDS]
    with BagWriter(path, storage=storage, chunk_interval_s=chunk_interval_s) as bag:
        keys, names = _offline_topics(bag, scene, namespace, with_clock, truth=False)
        for out in outputs_series:
            t_ns = int(round(out.t_s * 1e9))
            if with_clock:
                bag.write_raw(names["clock"], t_ns, wire.clock_bytes(t_ns), checked=True)
            values = api.output_values(out)
            data = out_wire.fill_row([values[label] for label in labels], t_ns, keys)
            for key in keys:
                bag.write_raw(names[key], t_ns, data[key], checked=True)
        return bag.counts()


def write_device_bag(path: str | os.PathLike, scene: Any, samples: Iterable[Any], dt_ns: int, *,
                     storage: str = "mcap", namespace: str = "", with_clock: bool = True, truth: bool = True,
                     joint_prefix: str = "", chunk_interval_s: float = DEFAULT_CHUNK_INTERVAL_S) -> dict[str, int]:
    """Write the device's reads (an instrument or faults: ``dcdea_ros.offline.DeviceSample``, each
    with ``k``, the measured ``row``, the ``truth`` row and the ``dropped`` labels) as sim_node
    publishes them, at simulated time ``k * dt_ns``: every output topic with the measured value
    (stamped ``row[0]``), none of the topics that carry a dropped-out signal (``dcdea/state``
    stays, NaN for it), ``/clock`` when ``with_clock``, and with ``truth`` the true row on
    ``dcdea/truth`` (``dcdea/state``'s layout, after the outputs, as sim_node's
    ``publish_truth:=true``).  The topics and QoS are :func:`write_offline_bag`'s (plus
    dcdea/truth).  Returns the message count per topic."""
    from msg_defs import wire

    from dcdea_ros.device import topics_without

    out_wire = wire.OutputWire(bool(getattr(scene, "has_leg", False)), joint_prefix)
    with BagWriter(path, storage=storage, chunk_interval_s=chunk_interval_s) as bag:
        keys, names = _offline_topics(bag, scene, namespace, with_clock, truth)
        for s in samples:
            t_ns = int(s.k) * int(dt_ns)
            if with_clock:
                bag.write_raw(names["clock"], t_ns, wire.clock_bytes(t_ns), checked=True)
            sent = topics_without(keys, s.dropped) if s.dropped else keys
            stamp_ns = int(round(s.row[0] * 1e9))
            data = out_wire.fill_row(s.row, stamp_ns, sent)
            for key in sent:
                bag.write_raw(names[key], t_ns, data[key], checked=True)
            if truth:
                bag.write_raw(names["truth"], t_ns, out_wire.fill_row(s.truth, stamp_ns, ("state",))["state"],
                              checked=True)
        return bag.counts()
