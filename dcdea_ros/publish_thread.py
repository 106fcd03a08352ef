"""Publish a device's outputs from a thread of their own, so that the stepping thread never waits
for delivery to a reader.

Fast DDS publishes synchronously (rmw_fastrtps' default): ``Publisher.publish`` sends to every
matched reader in the calling thread. A reader killed with SIGKILL stays matched until its
participant's lease runs out (20 s by default) and, over shared memory, every sample sent to it
costs the sender a re-created port segment, a blocking health check of a dead listener and a
growing list of unacknowledged changes (docs/REALTIME.md, "A dead reader"). On the stepping
thread that took a 1 kHz device down to 40-600 steps/s for those 20 s.

``OutputSender`` takes the CDR bytes of a publish instant (``submit``: a deque append, no wait)
and a thread of its own publishes them in order. A healthy publish takes ~10 us and goes through
rclpy's ``publish`` (which holds the GIL). Once a publish has taken longer than
``SLOW_PUBLISH_S`` (a reader gone bad), the thread publishes everything through
``rcl_publish_serialized_message`` via ctypes, which **releases the GIL** for the call, for
``SLOW_HOLD_S`` (longer than Fast DDS's 20 s lease) once ``SLOW_COUNT`` publishes of one
publisher within ``SLOW_WINDOW_S`` were slow (a queue that backs up is not a trigger: under plain
load the GIL-releasing path, slower, would only make it back up more): a second Python thread
publishing through rclpy would stall the stepping thread all the same. (Always through ctypes, every
publish gives the GIL away and waits to get it back from the stepping thread: at 1 kHz publishing
the sending thread then kept up with only ~730 instants a second.) So a few slow publishes are
paid with the GIL held per episode. The queue is bounded (``max_pending`` instants): when
delivery falls behind, the oldest instant waiting is dropped and counted (``dropped``), never the
stepping thread.

sim_node uses it free-running by default (``DCDEA_PUBLISH_THREAD=0`` publishes from the
stepping thread instead) and publishes only through rclpy's ``publish``: the switch to the
GIL-releasing path below is off unless ``DCDEA_PUBLISH_GIL_FREE=1``. That path is what made
tests/ros/test_bad_input.py miss output rows (measured under load, three busy loops beside the
test on the 2 cores): with it never taken, 10 of 10 runs passed; forced from the start, 2 of 7
failed (one reader's last rows were those of t = 0.012-0.062 s, received after rows of later
seconds); with the switch, 1 of 10 failed (after the switch the test's reader got no row for 35 s
of simulated time while the sender published 44 706 instants, 0 dropped, 0 errors). Why a publish
made through ``rcl_publish_serialized_message`` without the GIL loses or reorders a live reader's
samples while the same call with the GIL held does not is not found (the node's other rcl calls
then run concurrently with it). Without it, a dead reader still costs the stepping thread nothing
it cannot catch up (bench_dead_reader, docs/REALTIME.md): the sending thread is slow, not the steps.

The ctypes call uses rclpy internals (``Publisher.handle.pointer``, the ``rcl_publisher_t``
address, and librcl's C API, tested with rclpy 9.1.2 of ROS 2 Kilted); this module is the one
place that does.
"""

from __future__ import annotations

import collections
import ctypes
import math
import threading
import time
from typing import Any, Callable, Sequence

__all__ = ["OutputSender", "publish_raw_releasing_gil", "MAX_PENDING", "DIAG_MAX_PENDING", "QUEUE_S",
           "sender_queue_instants", "SLOW_PUBLISH_S", "SLOW_COUNT", "SLOW_WINDOW_S", "SLOW_GRACE_S", "SLOW_HOLD_S",
           "ENV_VAR", "GIL_FREE_ENV_VAR", "publish_thread_enabled", "gil_free_enabled"]

#: A publish slower than this is slow [s] (healthy: ~10 us); SLOW_COUNT of one publisher within
#: SLOW_WINDOW_S switch the sending thread to the GIL-releasing path (a VM stall delays one publish,
#: a newly matched reader makes each writer's first send to it slow once, a dead reader every one).
SLOW_PUBLISH_S = 0.005
SLOW_COUNT = 3
SLOW_WINDOW_S = 1.0
#: Slow publishes in the first seconds of a sender are not counted: discovery and the first sends to
#: each reader (SHM ports opened) make several slow ones then.
SLOW_GRACE_S = 5.0
#: ... for this long after the last slow publish [s] (Fast DDS drops a dead participant after 20 s).
SLOW_HOLD_S = 30.0

#: Publish instants that may wait for the sending thread, at least (with 64, a loaded machine, load
#: ~15, dropped 16-133 instants a second with no dead reader at all).
MAX_PENDING = 256
#: Wall seconds of outputs at the control rate (the highest publish rate) that may wait: more than
#: the 50-300 ms stalls of a shared VM, so that a loaded machine delays the outputs (as publishing on
#: the stepping thread did) rather than drops them; a dead reader costs the live ones at most this
#: much staleness.
QUEUE_S = 1.0


def sender_queue_instants(control_rate_hz: float) -> int:
    """The queue of a device's sender: ``QUEUE_S`` of publish instants at the control rate, at least
    ``MAX_PENDING``."""
    return max(MAX_PENDING, int(round(QUEUE_S * control_rate_hz)))
#: Diagnostics reports that may wait for theirs (a sender of their own: a stalled output writer never
#: holds them up; at 1 Hz, a minute of reports).
DIAG_MAX_PENDING = 60


class _Allocator(ctypes.Structure):  # rcutils_allocator_t
    _fields_ = [("allocate", ctypes.c_void_p), ("deallocate", ctypes.c_void_p),
                ("reallocate", ctypes.c_void_p), ("zero_allocate", ctypes.c_void_p), ("state", ctypes.c_void_p)]


class _SerializedMessage(ctypes.Structure):  # rcutils_uint8_array_t (rmw_serialized_message_t)
    _fields_ = [("buffer", ctypes.c_char_p), ("buffer_length", ctypes.c_size_t),
                ("buffer_capacity", ctypes.c_size_t), ("allocator", _Allocator)]


_lib: list[Any] = []


def _rcl_publish_serialized():
    if not _lib:
        fn = ctypes.CDLL("librcl.so").rcl_publish_serialized_message  # loaded by rclpy already
        fn.argtypes = [ctypes.c_void_p, ctypes.POINTER(_SerializedMessage), ctypes.c_void_p]
        fn.restype = ctypes.c_int
        _lib.append(fn)
    return _lib[0]


def publish_raw_releasing_gil(publisher, data: bytes) -> None:
    """``publisher.publish(data)`` for CDR bytes, with the GIL released during the middleware call."""
    msg = _SerializedMessage(data, len(data), len(data), _Allocator())
    handle = publisher.handle
    with handle:  # keeps the rcl publisher alive for the call
        ret = _rcl_publish_serialized()(handle.pointer, ctypes.byref(msg), None)
    if ret != 0:
        raise RuntimeError(f"rcl_publish_serialized_message on {publisher.topic_name}: rcl error {ret}")


#: The environment variable that turns sim_node's sending thread off (``0``); on by default (free-running).
ENV_VAR = "DCDEA_PUBLISH_THREAD"
#: The environment variable that lets the sending thread switch to the GIL-releasing path (``1``); off by
#: default (the module docstring says why).
GIL_FREE_ENV_VAR = "DCDEA_PUBLISH_GIL_FREE"


def _env(name: str, environ) -> str:
    import os

    return (os.environ if environ is None else environ).get(name, "").strip()


def publish_thread_enabled(environ=None) -> bool:
    """Whether sim_node publishes from a sending thread (free-running): yes unless ``DCDEA_PUBLISH_THREAD=0``."""
    return _env(ENV_VAR, environ) != "0"


def gil_free_enabled(environ=None) -> bool:
    """Whether sim_node's sending thread may switch to the GIL-releasing path (``DCDEA_PUBLISH_GIL_FREE=1``)."""
    return _env(GIL_FREE_ENV_VAR, environ) == "1"


def _rclpy_publish(publisher, data: bytes) -> None:
    publisher.publish(data)


class OutputSender:
    """A thread that publishes what ``submit`` hands it, in order; bounded, never blocking the caller.
    ``gil_free``: whether repeated slow publishes switch it to ``publish_releasing_gil`` (else they are
    only counted)."""

    def __init__(self, max_pending: int = MAX_PENDING, name: str = "dcdea_publish", on_error=None,
                 publish: Callable[[Any, bytes], None] | None = None,
                 publish_releasing_gil: Callable[[Any, bytes], None] | None = None,
                 clock: Callable[[], float] = time.monotonic, gil_free: bool = True) -> None:
        if max_pending < 1:
            raise ValueError(f"max_pending: {max_pending!r} must be >= 1")
        self.max_pending = int(max_pending)
        self._publish = publish if publish is not None else _rclpy_publish
        self._publish_gil_free = publish_releasing_gil if publish_releasing_gil is not None \
            else publish_raw_releasing_gil
        self._clock = clock
        self._gil_free = bool(gil_free)
        self._gil_free_until = -math.inf
        self.slow_publishes = 0  # publishes that took longer than SLOW_PUBLISH_S (GIL held)
        self._slow_times: dict[int, collections.deque] = {}  # per publisher (id): its last slow publishes
        self.gil_free_episodes = 0
        self._grace_until = math.inf  # set at the first submit
        self._queue: collections.deque = collections.deque()
        self._cond = threading.Condition(threading.Lock())
        self._stop = False
        self._on_error = on_error
        self.submitted = 0  # publish instants handed over
        self.dropped = 0  # instants dropped waiting (delivery fell behind)
        self.sent = 0  # instants published
        self.errors = 0
        self.max_waiting = 0  # most instants seen waiting at a submit
        self._flushing = 0  # callers waiting in flush()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, items: Sequence[tuple[Any, bytes]]) -> None:
        """Queue one publish instant: ``[(publisher, cdr bytes), ...]``; drops the oldest when full."""
        with self._cond:
            q = self._queue
            if len(q) >= self.max_pending:
                q.popleft()
                self.dropped += 1
            q.append(items)
            if self.submitted == 0:
                self._grace_until = self._clock() + SLOW_GRACE_S
            self.submitted += 1
            if len(q) > self.max_waiting:
                self.max_waiting = len(q)
            self._cond.notify()

    @property
    def waiting(self) -> int:
        return len(self._queue)

    def _run(self) -> None:
        from dcdea_ros.pacing import name_os_thread

        name_os_thread(self._thread.name)
        while True:
            with self._cond:
                while not self._queue and not self._stop:
                    self._cond.wait()
                if self._stop and not self._queue:
                    return
                items = self._queue.popleft()
            try:
                for pub, data in items:
                    if self._clock() < self._gil_free_until:
                        self._publish_gil_free(pub, data)
                        continue
                    t0 = self._clock()
                    self._publish(pub, data)
                    t1 = self._clock()
                    if t1 - t0 > SLOW_PUBLISH_S and t1 > self._grace_until:
                        self.slow_publishes += 1
                        slow = self._slow_times.setdefault(id(pub), collections.deque(maxlen=SLOW_COUNT))
                        slow.append(t1)
                        if self._gil_free and len(slow) == SLOW_COUNT and t1 - slow[0] <= SLOW_WINDOW_S:
                            self._gil_free_until = t1 + SLOW_HOLD_S
                            self.gil_free_episodes += 1
                            slow.clear()
                self.sent += 1
            except Exception as exc:  # noqa: BLE001 - after shutdown, or a middleware error: counted, never fatal
                self.errors += 1
                if self._on_error is not None:
                    self._on_error(exc)
            if self._flushing:
                with self._cond:
                    self._cond.notify_all()

    def flush(self, timeout_s: float | None = None) -> bool:
        """Wait until every instant submitted so far is published (or dropped, or failed); False on
        timeout. (simulation_interfaces' step_simulation answers only after its outputs are out.)"""
        with self._cond:
            target = self.submitted
            self._flushing += 1
            try:
                return self._cond.wait_for(lambda: self.sent + self.errors + self.dropped >= target
                                           or not self._thread.is_alive(), timeout_s)
            finally:
                self._flushing -= 1

    def close(self, timeout_s: float = 2.0) -> None:
        """Publish what is waiting (up to ``timeout_s``), then end the thread. Idempotent."""
        with self._cond:
            self._stop = True
            self._cond.notify()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)

    def counters(self) -> dict[str, int]:
        return {"publish_instants_submitted": self.submitted, "publish_instants_dropped": self.dropped,
                "publish_instants_sent": self.sent, "publish_errors": self.errors,
                "publish_max_waiting": self.max_waiting, "publish_slow": self.slow_publishes,
                "publish_gil_free_episodes": self.gil_free_episodes}
