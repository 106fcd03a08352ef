"""controller_node logic in-process (an rclpy node, no other process): presets, grid sampling,
live parameter validation."""

from __future__ import annotations

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402

from sim_core.waveforms import PRESETS  # noqa: E402


@pytest.fixture
def controller():
    from dcdea_ros.controller_node import ControllerNode
    from dcdea_ros.testing import claim_domain_id
    claim = claim_domain_id()  # its own domain: the node's publishers must not reach another test's graph
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=claim.domain_id)
    made = []

    def make(*overrides):
        node = ControllerNode(context=ctx, parameter_overrides=list(overrides))
        made.append(node)
        return node

    yield make
    for n in made:
        n.destroy_node()
    rclpy.try_shutdown(context=ctx)
    claim.release()


def test_preset_loads_fields_and_explicit_fields_win(controller):
    node = controller(Parameter("preset", value="energetic_1hz"), Parameter("amplitude_v", value=2000.0))
    assert node.get_parameter("frequency_hz").value == PRESETS["energetic_1hz"].frequency_hz
    assert node.waveform.amplitude_v == 2000.0
    assert node.get_parameter("amplitude_v").value == 2000.0


def test_samples_on_the_publish_grid_with_exact_levels(controller):
    node = controller(Parameter("preset", value="leg_energy_recovery"), Parameter("publish_rate_hz", value=100.0))
    w = PRESETS["leg_energy_recovery"]
    for tick in range(0, 400):
        assert node.value_at_tick(tick) == w.value(tick * 0.01)
        assert set(node.value_at_tick(tick)) <= {0.0, 3000.0}
    # the passive gap 1.0-1.2 s: both off
    assert node.value_at_tick(110) == (0.0, 0.0)


def test_live_changes_validate_and_apply(controller):
    node = controller(Parameter("preset", value="energetic_1hz"))
    assert not node.set_parameters([Parameter("duty_ratio_top", value=1.5)])[0].successful  # range
    assert not node.set_parameters([Parameter("waveform", value="triangle")])[0].successful  # choices
    assert node.set_parameters([Parameter("waveform", value="sine_half_wave")])[0].successful
    assert node.waveform.kind == "sine_half_wave"
    assert node.set_parameters([Parameter("preset", value="characterisation_0p25hz")])[0].successful
    assert node.waveform == PRESETS["characterisation_0p25hz"]
    assert node.get_parameter("frequency_hz").value == 0.25


def test_on_clock_answers_each_tick_once_and_repeats_only_for_a_new_reader():
    """Lockstep with lockstep_period_steps > 1: /clock(11..19 ms) fall in the tick /clock(10 ms)
    answered and get no answer; an exact repeat of 10 ms is answered again only when a command
    reader matched after the answer (it may be the simulator's, which missed it). Any extra answer
    would complete the simulator's next handshake with stale commands."""
    from std_msgs.msg import Float64

    from dcdea_ros.controller_node import ControllerNode
    from dcdea_ros.testing import claim_domain_id, wait_until

    with claim_domain_id() as claim:
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=claim.domain_id)
        try:
            node = ControllerNode(context=ctx, parameter_overrides=[
                Parameter("use_sim_time", value=True), Parameter("publish_rate_hz", value=100.0)])
            ms = 1_000_000
            node._tick(1, 10 * ms)
            assert node.published == 1
            for k in range(11, 20):
                node._tick(1, k * ms)
            node._tick(1, 10 * ms)  # a repeat, no new reader: the reliable answer is on its way
            assert (node.published, node.repeated) == (1, 0)
            reader = rclpy.create_node("reader", context=ctx)
            subs = [reader.create_subscription(Float64, p.topic_name, lambda _m: None, 1) for p in node._pubs]
            wait_until(lambda: all(p.get_subscription_count() == 1 for p in node._pubs), 30, "the reader to match")
            node._tick(1, 10 * ms)  # a reader matched since: it may be the simulator's, send again
            node._tick(1, 10 * ms)
            assert (node.published, node.repeated) == (1, 1)
            node._tick(1, 15 * ms)
            node._tick(2, 20 * ms)
            assert (node.published, node.repeated) == (2, 1)
            del subs
            reader.destroy_node()
            node.destroy_node()
        finally:
            rclpy.try_shutdown(context=ctx)


def test_edge_schedule_publishes_at_each_edge_and_keeps_alive():
    """Edge mode without DDS: the exact switching instants of the square pair, a keep-alive after
    at most keep_alive_s, and the duration's end; a constant pair is keep-alives only."""
    from dcdea_ros.controller_node import EdgeSchedule
    from sim_core.waveforms import constant_pair

    w = PRESETS["leg_energy_recovery"]  # 0.5 Hz: top on 0-1 s, bottom on 1.2-2 s
    sched = EdgeSchedule(w, keep_alive_s=0.1, anchor_s=5.0, end_s=7.5)
    t, instants = 5.0, []
    while t < 7.5:
        t, edge = sched.next_after(t)
        instants.append((round(t - 5.0, 9), edge))
    edges = [x for x, e in instants if e]
    assert edges[:3] == [1.0, 1.2, 2.0] and edges[-1] == 2.5  # the last: the duration's end
    assert all(b - a <= 0.1 + 1e-9 for (a, _), (b, _) in zip(instants, instants[1:]))
    assert 25 <= len(instants) <= 25 + 4  # keep-alives over 2.5 s, the edges between them, the end
    assert sched.value(5.0 + 1.0) == (0.0, 0.0) and sched.value(5.0 + 1.2) == (0.0, 3000.0)
    const = EdgeSchedule(constant_pair(2500.0, 0.0), keep_alive_s=0.2)
    assert const.next_after(0.0) == (0.2, False)


def test_controller_in_edge_mode_publishes_a_few_times_a_second(controller):
    """Default publish_rate_hz 0 on the wall clock: one publish at start, then edges and
    keep-alives only (no 1 kHz timer)."""
    node = controller(Parameter("preset", value="leg_energy_recovery"))
    assert node.published == 1 and node._timer is not None
    assert node._timer.timer_period_ns <= 100_000_000  # the next instant: within keep_alive_s
    fixed = controller(Parameter("preset", value="leg_energy_recovery"), Parameter("publish_rate_hz", value=500.0))
    assert fixed._timer.timer_period_ns == 2_000_000


def test_on_clock_the_clock_thread_answers_without_an_executor():
    """use_sim_time: /clock is taken by the node's own thread (dcdea_clock), not by an executor:
    with nothing spinning the controller, a /clock stamp is answered on both command topics, the
    node clock follows /clock (the time source is fed), the node holds one /clock subscription
    (rclpy's own is dropped), and destroy_node ends the thread."""
    import threading

    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64

    from dcdea_ros.controller_node import ControllerNode
    from dcdea_ros.testing import claim_domain_id, wait_until
    from msg_defs.interface import topic
    from msg_defs.qos import qos_for

    with claim_domain_id() as claim:
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=claim.domain_id)
        peer = None
        try:
            node = ControllerNode(context=ctx, parameter_overrides=[
                Parameter("use_sim_time", value=True), Parameter("publish_rate_hz", value=100.0),
                Parameter("preset", value="leg_energy_recovery")])
            thread = node._clock_thread
            assert thread in threading.enumerate() and thread.name == "dcdea_clock"
            assert len([s for s in node.subscriptions if s.topic_name == "/clock"]) == 1
            peer = rclpy.create_node("peer", context=ctx)
            got: dict[str, list[float]] = {p.topic_name: [] for p in node._pubs}
            subs = [peer.create_subscription(Float64, p.topic_name, (lambda m, n=p.topic_name: got[n].append(m.data)),
                                             qos_for(topic(f"{ch}_voltage_cmd")))
                    for p, ch in zip(node._pubs, ("top", "bottom"))]
            clock_pub = peer.create_publisher(Clock, "/clock", qos_for(topic("clock")))
            executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
            executor.add_node(peer)  # the peer only: the controller is spun by no one
            wait_until(lambda: clock_pub.get_subscription_count() == 1
                       and all(p.get_subscription_count() == 1 for p in node._pubs), 30, "discovery")
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = 0, 250_000_000  # tick 25 of 100 Hz: top on, bottom off
            clock_pub.publish(msg)

            def answered():
                executor.spin_once(timeout_sec=0.05)
                return all(got.values())

            wait_until(answered, 30, "the answer to /clock(0.25 s)")
            assert [got[p.topic_name] for p in node._pubs] == [[3000.0], [0.0]]
            assert node.published == 1
            assert node.get_clock().now().nanoseconds == 250_000_000
            del subs
            node.destroy_node()
            assert not thread.is_alive()
        finally:
            if peer is not None:
                peer.destroy_node()
            rclpy.try_shutdown(context=ctx)
