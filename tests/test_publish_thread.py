"""dcdea_ros.publish_thread: the outputs' publishing thread (bounded, never blocking the caller) and
its GIL-releasing raw publish, over real DDS."""

from __future__ import annotations

import threading
import time

import pytest

from dcdea_ros.publish_thread import OutputSender, publish_raw_releasing_gil
from dcdea_ros.testing import claim_domain_id, ros_context


def test_submit_never_waits_for_a_stuck_publish_and_drops_the_oldest():
    """A publish that blocks (a dead reader, a stalled middleware): submit still returns at once;
    the queue keeps the newest max_pending instants, the rest are counted as dropped; delivery
    resumes in order when the publish returns."""
    release, watchdog_fired = threading.Event(), threading.Event()
    sent: list[bytes] = []

    def publish(pub, data):
        release.wait()
        sent.append(data)

    def watchdog():  # only if submit blocked (the test would otherwise hang)
        if not release.wait(30.0):
            watchdog_fired.set()
            release.set()

    threading.Thread(target=watchdog, daemon=True).start()
    sender = OutputSender(max_pending=4, publish=publish)
    sender.submit([(None, b"0")])
    while sender.waiting:  # the thread took instant 0 and is stuck publishing it
        time.sleep(0.001)
    for i in range(1, 21):
        sender.submit([(None, str(i).encode()), (None, b"x")])
    assert not watchdog_fired.is_set()
    assert sender.waiting == 4 and sender.dropped == 16 and sender.submitted == 21
    release.set()
    sender.close(10.0)
    assert sent == [b"0"] + [v for i in range(17, 21) for v in (str(i).encode(), b"x")]
    assert sender.counters()["publish_instants_sent"] == 5 and sender.errors == 0


def test_flush_returns_only_after_everything_submitted_is_published():
    """flush waits for the instants handed over before it (slow publishes), and times out on a stuck one."""
    sent: list[bytes] = []
    gate = threading.Event()

    def publish(pub, data):
        time.sleep(0.002)
        if data == b"stuck":
            gate.wait()
        sent.append(data)

    sender = OutputSender(max_pending=1000, publish=publish)
    for i in range(50):
        sender.submit([(None, str(i).encode())])
    assert sender.flush(30.0)
    assert sent == [str(i).encode() for i in range(50)]  # all of them, in order, before flush returned
    sender.submit([(None, b"stuck")])
    assert not sender.flush(0.05)
    gate.set()
    assert sender.flush(30.0) and sent[-1] == b"stuck"
    sender.close()


def test_an_error_is_counted_and_reported_never_raised():
    seen = []

    def publish(pub, data):
        raise RuntimeError("publisher gone")

    sender = OutputSender(publish=publish, on_error=seen.append)
    sender.submit([(None, b"a")])
    sender.close(5.0)
    assert sender.errors == 1 and isinstance(seen[0], RuntimeError)
    with pytest.raises(ValueError, match="max_pending"):
        OutputSender(max_pending=0)


@pytest.mark.ros
def test_raw_publish_delivers_the_same_bytes_as_rclpy():
    """publish_raw_releasing_gil (rcl through ctypes) and Publisher.publish(bytes) put the same CDR on
    the wire: a raw subscription receives both byte for byte."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64

    from msg_defs.interface import topic
    from msg_defs.qos import qos_for

    spec = topic("stroke")
    with claim_domain_id() as claim, ros_context(claim.domain_id) as node:
        got: list[bytes] = []
        node.create_subscription(Float64, spec.name, got.append, qos_for(spec), raw=True)
        pub = node.create_publisher(Float64, spec.name, qos_for(spec))
        ex = SingleThreadedExecutor(context=node.context)
        ex.add_node(node)
        deadline = time.monotonic() + 30
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        data = [serialize_message(Float64(data=v)) for v in (1.5, -2.25, 1e300)]
        publish_raw_releasing_gil(pub, data[0])
        pub.publish(data[1])
        sender = OutputSender()
        sender.submit([(pub, data[2])])
        while len(got) < 3 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        sender.close()
        ex.shutdown()
        assert got == data
        pub.destroy()
        with pytest.raises(Exception):
            publish_raw_releasing_gil(pub, data[0])  # a destroyed publisher: an error, not a crash


def test_repeated_slow_publishes_of_one_writer_switch_to_the_gil_releasing_path():
    """Healthy publishes go through rclpy's publish; SLOW_COUNT slow ones of one writer within
    SLOW_WINDOW_S (after the start-up grace) switch to the GIL-releasing path for SLOW_HOLD_S;
    scattered slow ones (a VM stall, a first send to a new reader) do not."""
    from dcdea_ros import publish_thread as pt

    clock = [0.0]
    via: list[tuple[str, bytes]] = []
    slow = {b"slow"}

    def publish(pub, data):
        via.append(("rclpy", data))
        clock[0] += 0.01 if data in slow else 1e-5

    def free(pub, data):
        via.append(("ctypes", data))

    sender = OutputSender(publish=publish, publish_releasing_gil=free, clock=lambda: clock[0])

    def send(items):
        sender.submit(items)
        while sender.sent < sender.submitted:  # processed before the clock moves on
            time.sleep(0.001)

    send([("a", b"slow")])  # during the grace: not counted
    clock[0] += pt.SLOW_GRACE_S + 1
    for _ in range(pt.SLOW_COUNT - 1):
        send([("a", b"slow"), ("b", b"slow")])  # two writers, each below the count
        clock[0] += 0.2
    send([("b", b"ok")])
    assert sender.gil_free_episodes == 0 and {v for v, _ in via} == {"rclpy"}
    send([("a", b"slow")])  # the third slow one of writer a within the window
    send([("a", b"ok"), ("b", b"ok")])
    sender.close(5.0)
    assert sender.gil_free_episodes == 1
    assert via[-3:] == [("rclpy", b"slow"), ("ctypes", b"ok"), ("ctypes", b"ok")]


def test_without_gil_free_slow_publishes_are_counted_and_stay_on_rclpy():
    """sim_node's sender (``gil_free=False`` unless DCDEA_PUBLISH_GIL_FREE=1): the same slow pattern
    that switches the sender above is only counted; every publish goes through rclpy's publish."""
    from dcdea_ros import publish_thread as pt

    clock = [0.0]
    via: list[str] = []

    def publish(pub, data):
        via.append("rclpy")
        clock[0] += 0.01 if data == b"slow" else 1e-5

    sender = OutputSender(publish=publish, publish_releasing_gil=lambda pub, data: via.append("ctypes"),
                          clock=lambda: clock[0], gil_free=False)
    sender.submit([("a", b"ok")])
    clock[0] += pt.SLOW_GRACE_S + 1
    for _ in range(2 * pt.SLOW_COUNT):
        sender.submit([("a", b"slow")])
    sender.submit([("a", b"ok")])
    sender.close(5.0)
    assert sender.slow_publishes == 2 * pt.SLOW_COUNT and sender.gil_free_episodes == 0
    assert set(via) == {"rclpy"} and len(via) == 2 * pt.SLOW_COUNT + 2


def test_the_environment_switches():
    from dcdea_ros.publish_thread import gil_free_enabled, publish_thread_enabled

    assert publish_thread_enabled({}) and publish_thread_enabled({"DCDEA_PUBLISH_THREAD": "1"})
    assert not publish_thread_enabled({"DCDEA_PUBLISH_THREAD": "0"})
    assert not gil_free_enabled({}) and gil_free_enabled({"DCDEA_PUBLISH_GIL_FREE": "1"})
