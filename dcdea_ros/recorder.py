"""Record the virtual device's topics to a rosbag2 bag (``ros2 run dcdea_ros recorder``).

Parameters (all read at start):

- ``topics`` (string[], default ``[]``): topics to record.  Empty = every device topic of
  ``msg_defs`` (commands, outputs, ``diagnostics``, ``/clock``) under each of ``namespaces``, and,
  with ``discover``, those of any other device that appears on the graph.  Relative names resolve
  against the recorder's namespace.
- ``namespaces`` (string[], default ``[]`` = the recorder's own namespace): devices to record,
  e.g. ``['/leg_left', '/leg_right']``.
- ``discover`` (bool, default true): with empty ``topics``, also record the device topics of
  namespaces that show up later (graph scanned every 0.5 s).
- ``output`` (string, default ``dcdea_bag_<date>_<time>``): bag directory; must not exist.
- ``storage`` (``mcap`` | ``sqlite3``, default ``mcap``).
- ``chunk_interval_s`` (float, default 1.0 s of wall time): the bag is written out, flushed and
  its ``metadata.yaml`` refreshed at least this often, so a SIGKILL loses at most the last
  interval (see ``dcdea_ros.bag_io``).  ``fsync`` (bool, default false) adds an fsync.
- ``use_sim_time``: log times come from ``/clock`` (messages are stamped with their receive time
  on the node's clock, as ``ros2 bag record`` does).

Prints ``recorder: matched <topic>`` on stdout when a topic's subscription first matches a
publisher (tools wait on it rather than sleeping).

SIGINT / SIGTERM: stop subscribing, take every message already delivered, close the bag, exit 0.
An unwritable ``output`` or a full disk: an error naming the path and the OS error, exit 1; the
device, a separate node, is not affected.
"""

from __future__ import annotations

import sys
import time
from datetime import datetime
from typing import Any

import rclpy
import rclpy.executors
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from dcdea_ros.bag_io import DEFAULT_CHUNK_INTERVAL_S, STORAGES, BagWriteError, BagWriter, rclpy_message_class
from dcdea_ros.ros_params import accept_integers_for_doubles
from dcdea_ros.shutdown import init_ros, stop_requested
from msg_defs import interface as api
from msg_defs.qos import qos_for

__all__ = ["Recorder", "device_topics", "main", "RECORD_QOS"]

#: What the recorder subscribes with: reliable (matches the device's reliable publishers, so the
#: middleware retransmits) with a deep queue so a burst never overwrites unread samples.
RECORD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE)
DISCOVERY_PERIOD_S = 0.5
DRAIN_MAX_S = 2.0


def device_topics(namespace: str) -> dict[str, api.TopicSpec]:
    """Absolute topic name -> spec of every device topic under ``namespace`` (plus /clock)."""
    return {api.absolute_name(namespace, spec.name): spec for spec in api.TOPICS}


def _match_device_topic(name: str, type_names: list[str]) -> api.TopicSpec | None:
    for spec in api.TOPICS:
        if spec.type_name not in type_names:
            continue
        if spec.name.startswith("/"):
            if name == spec.name:
                return spec
        elif name.endswith("/" + spec.name):
            return spec
    return None


class Recorder(Node):
    """The recorder node: raw subscriptions -> :class:`dcdea_ros.bag_io.BagWriter`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("dcdea_recorder", **kwargs)
        accept_integers_for_doubles(self, ["chunk_interval_s"])  # chunk_interval_s:=1
        ro = dict(read_only=True)
        self.declare_parameter("topics", [""], ParameterDescriptor(
            description="topics to record; empty = every device topic", **ro))
        self.declare_parameter("namespaces", [""], ParameterDescriptor(
            description="device namespaces to record; empty = the recorder's own", **ro))
        self.declare_parameter("discover", True, ParameterDescriptor(
            description="also record devices that appear later (with empty topics)", **ro))
        self.declare_parameter("output", "", ParameterDescriptor(
            description="bag directory (must not exist); default dcdea_bag_<date>_<time>", **ro))
        self.declare_parameter("storage", "mcap", ParameterDescriptor(
            description="rosbag2 storage plugin: mcap | sqlite3", **ro))
        self.declare_parameter("chunk_interval_s", DEFAULT_CHUNK_INTERVAL_S, ParameterDescriptor(
            description="[s] wall time between chunk flushes; bounds what a SIGKILL loses",
            floating_point_range=[FloatingPointRange(from_value=0.01, to_value=3600.0)], **ro))
        self.declare_parameter("fsync", False, ParameterDescriptor(
            description="fsync the bag file at every chunk flush", **ro))

        topics = [t for t in self.get_parameter("topics").value if t]
        # a relative namespace resolves under the recorder's own, as a relative topic name would
        namespaces = [n if n.startswith("/") else self.resolve_topic_name(n)
                      for n in self.get_parameter("namespaces").value if n] or [self.get_namespace()]
        self._discover = bool(self.get_parameter("discover").value) and not topics
        output = self.get_parameter("output").value or datetime.now().strftime("dcdea_bag_%Y%m%d_%H%M%S")
        storage = self.get_parameter("storage").value
        if storage not in STORAGES:
            raise BagWriteError(f"parameter storage: {storage!r} is not one of {sorted(STORAGES)}")

        self.failed: BagWriteError | None = None
        self.received = 0
        self.matched: set[str] = set()  # topics whose subscription has matched a publisher
        self._subs: dict[str, Any] = {}
        self.writer = BagWriter(output, storage=storage,
                                chunk_interval_s=float(self.get_parameter("chunk_interval_s").value),
                                fsync=bool(self.get_parameter("fsync").value))
        self.writer.open()  # raises BagWriteError with the path and the OS error
        self.get_logger().info(f"recording to {self.writer.path} ({storage}, "
                               f"chunk interval {self.writer.chunk_interval_s:g} s)")

        self._pending: dict[str, api.TopicSpec | None] = {}
        if topics:
            known = {}
            for ns in namespaces:
                known.update(device_topics(ns))
            for name in topics:
                full = self.resolve_topic_name(name) if not name.startswith("/") else name
                self._pending[full] = known.get(full) or _match_device_topic(
                    full, [s.type_name for s in api.TOPICS])
        else:
            for ns in namespaces:
                for full, spec in device_topics(ns).items():
                    self._pending[full] = spec
        self._subscribe_pending()
        if self._discover or any(spec is None for spec in self._pending.values()):
            self._scan_timer = self.create_timer(DISCOVERY_PERIOD_S, self._scan_graph)

    # -- subscriptions --
    def _subscribe(self, name: str, type_name: str, qos: QoSProfile | None = None) -> None:
        if name in self._subs:
            return
        try:
            msg_cls = rclpy_message_class(type_name)
            self.writer.add_topic(name, type_name, qos)
        except BagWriteError as err:
            self._on_failure(err)
            return
        except (ImportError, AttributeError, ValueError) as err:
            self.get_logger().warning(f"not recording {name}: cannot import {type_name} ({err})")
            return

        def callback(data: bytes, topic: str = name) -> None:
            self._on_message(topic, data)

        self._subs[name] = self.create_subscription(msg_cls, name, callback, RECORD_QOS, raw=True)
        self.get_logger().debug(f"recording {name} [{type_name}]")

    def _subscribe_pending(self) -> None:
        for name, spec in list(self._pending.items()):
            if spec is not None:
                self._subscribe(name, spec.type_name, qos_for(spec))
                del self._pending[name]

    def _scan_graph(self) -> None:
        if self.failed is not None:
            return
        for name, types in self.get_topic_names_and_types():
            if name in self._subs:
                continue
            if name in self._pending:  # an explicitly requested topic of a non-device type
                if types:
                    self._subscribe(name, types[0])
                    self._pending.pop(name, None)
                continue
            if self._discover:
                spec = _match_device_topic(name, types)
                if spec is not None:
                    self._subscribe(name, spec.type_name, qos_for(spec))
        if not self._discover and not self._pending:
            self._scan_timer.cancel()  # every requested topic is subscribed: nothing left to look for

    # -- data --
    def _on_message(self, topic: str, data: bytes) -> None:
        if self.failed is not None:
            return
        self.received += 1
        try:
            self.writer.write_raw(topic, self.get_clock().now().nanoseconds, data)
        except BagWriteError as err:
            self._on_failure(err)
        except ValueError as err:  # undecodable sample: skip it, keep recording
            self.get_logger().warning(f"dropping a sample on {topic}: {err}", throttle_duration_sec=5.0)

    def _on_failure(self, err: BagWriteError) -> None:
        if self.failed is None:
            self.failed = err
            self.get_logger().error(f"{err}; recording stopped (the device is not affected)")
            for sub in self._subs.values():
                self.destroy_subscription(sub)
            self._subs.clear()

    def tick(self) -> None:
        """Report newly matched topics; flush when the chunk interval has elapsed (from the spin loop)."""
        for name, sub in self._subs.items():
            if name not in self.matched and sub.get_publisher_count() > 0:
                self.matched.add(name)
                print(f"recorder: matched {name}", flush=True)  # tools (dcdea_ros.testing) wait on it
        if self.failed is None and self.writer.is_open:
            try:
                self.writer.maybe_flush()
            except BagWriteError as err:
                self._on_failure(err)

    def close(self) -> dict[str, int]:
        """Close the bag; returns messages per topic."""
        counts = self.writer.counts() if self.writer.is_open else {}
        try:
            self.writer.close()
        except BagWriteError as err:
            self._on_failure(err)
        return counts


def main(argv: list[str] | None = None) -> int:
    """Console script ``recorder`` / ``ros2 run dcdea_ros recorder``."""
    argv = sys.argv if argv is None else argv
    if not init_ros("recorder", argv):  # also the stop-signal rule of dcdea_ros.shutdown
        return 2
    node = None
    try:
        try:
            node = Recorder()
        except BagWriteError as err:
            print(f"recorder: error: {err}", file=sys.stderr, flush=True)
            return 1
        executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        while not stop_requested() and node.failed is None:
            executor.spin_once(timeout_sec=0.05)
            node.tick()
        if node.failed is None:
            # Take what the middleware already holds: spin until 0.1 s pass with nothing new
            # (at most DRAIN_MAX_S, in case publishers keep going).
            start = idle_since = time.monotonic()
            seen = node.received
            while time.monotonic() - idle_since < 0.1 and time.monotonic() - start < DRAIN_MAX_S:
                executor.spin_once(timeout_sec=0.02)
                if node.received != seen:
                    idle_since, seen = time.monotonic(), node.received
        counts = node.close()
        if node.failed is not None:
            print(f"recorder: error: {node.failed}", file=sys.stderr, flush=True)
            return 1
        total = sum(counts.values())
        node.get_logger().info(f"closed {node.writer.path}: {total} messages on {len(counts)} topics")
        print(f"recorder: wrote {total} messages on {len(counts)} topics to {node.writer.path}", flush=True)
        return 0
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    raise SystemExit(main())
