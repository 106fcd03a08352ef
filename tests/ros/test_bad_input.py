"""Every bad-input rule over DDS, in simulated time: reject non-finite and hold, clamp, ramp to
0 V after the timeout, survive a 10 kHz flood (latest wins); ranges refused by rclpy; never a
non-finite output; clean exit afterwards."""

from __future__ import annotations

import math
import signal
import time

import pytest

from msg_defs.interface import absolute_name
from ros_harness import diag_status, diag_value

pytestmark = pytest.mark.ros

DT = 1e-3
TIMEOUT_S, RAMP = 0.3, 10000.0


def _set_params(graph, params):
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    client = AsyncParameterClient(graph.node, "/dcdea_sim")
    graph.spin_until(client.services_are_ready, 30, "the parameter services")
    future = client.set_parameters([Parameter(k, value=v) for k, v in params.items()])
    graph.spin_until(future.done, 30, "set_parameters")
    return [r.successful for r in future.result().results]


def test_bad_input_rules(launch, graph):
    # the watchdog is off until its own section: the device runs in real time while this process
    # waits, so under load the sections before it could otherwise outlast TIMEOUT_S
    sim = launch("dcdea_ros.sim_node", "-p", "scene:=bare", "-p", "publish_rate_hz:=1000.0",
                 "-p", "max_voltage_v:=3000.0", "-p", "command_timeout_s:=0.0",
                 "-p", f"timeout_ramp_v_per_s:={RAMP}", "-p", "diagnostics_rate_hz:=20.0")
    log = graph.state_log()
    diag = graph.diagnostics()
    top, bottom = graph.command_publishers()
    graph.wait_for_device(log, (top, bottom))

    def top_applied(v):
        graph.spin_until(lambda: log.last("top_supply_voltage_v") == v, 30, f"top supply {v} V")

    def diag_count(ch, key):
        v = diag_value(diag, f": {ch} command", key)
        return None if v is None else float(v)

    # non-finite: rejected, last good value held
    graph.publish(top, 2000.0)
    top_applied(2000.0)
    graph.spin_until(lambda: diag_count("top", "received") is not None, 30, "diagnostics")
    for bad in (math.nan, math.inf, -math.inf):  # one at a time: commands are keep-last-1
        before = diag_count("top", "received")
        graph.publish(top, bad)
        graph.spin_until(lambda: diag_count("top", "received") > before, 30, f"command {bad} received")
    graph.spin_until(lambda: diag_count("top", "rejected_non_finite") == 3, 30, "3 rejections in diagnostics")
    t_mark = log.t()
    graph.spin_for_sim_time(log, t_mark + 0.05)
    off = [(r["t_s"], r["top_supply_voltage_v"]) for r in log.rows
           if r["t_s"] > t_mark - 0.05 and r["top_supply_voltage_v"] != 2000.0]
    assert not off, f"t_mark {t_mark}: {off[:10]} ({len(off)} rows)"

    # clamping, with the live limit rclpy enforces
    graph.publish(top, -100.0)
    top_applied(0.0)
    graph.publish(top, 5000.0)
    top_applied(3000.0)
    assert _set_params(graph, {"max_voltage_v": 2500.0}) == [True]
    top_applied(2500.0)  # lowering the limit clamps the held value at once
    assert _set_params(graph, {"publish_rate_hz": 1e9}) == [False]  # out of range: refused
    assert _set_params(graph, {"electrical.series_resistance_ohm": 1e6}) == [False]  # read-only
    assert _set_params(graph, {"control_rate_hz": 500.0}) == [False]  # read-only
    graph.publish(top, 5000.0)
    top_applied(2500.0)
    graph.spin_until(lambda: diag_count("top", "clamped_over_limit") == 2
                     and diag_count("top", "clamped_negative") == 1, 30, "clamp counters")

    # timeout: hold for TIMEOUT_S of simulated time, then a linear ramp to 0 V. On the bottom
    # channel, which has had no command yet (no watchdog before its first command): enabling the
    # watchdog cannot start a timeout there, whatever the time spent above (top's may start)
    assert _set_params(graph, {"command_timeout_s": TIMEOUT_S}) == [True]
    graph.publish(bottom, 1500.0)
    graph.spin_until(lambda: log.last("bottom_supply_voltage_v") == 1500.0, 30, "bottom supply 1500 V")
    t_first = next(r["t_s"] for r in log.rows if r["bottom_supply_voltage_v"] == 1500.0)
    graph.spin_until(lambda: log.last("bottom_supply_voltage_v") == 0.0, 30, "bottom ramped to 0 V")
    graph.spin_until(lambda: diag_count("bottom", "timeouts") == 1
                     and diag_value(diag, ": bottom command", "timed_out") == "True", 30, "the timeout in diagnostics")
    for r in log.rows:
        if r["t_s"] >= t_first:
            expected = max(0.0, min(1500.0, 1500.0 - RAMP * (r["t_s"] - t_first - TIMEOUT_S)))
            assert abs(r["bottom_supply_voltage_v"] - expected) <= RAMP * DT + 1e-9, (r["t_s"] - t_first, r)
    assert any(0 < r["bottom_supply_voltage_v"] < 1500.0 for r in log.rows), "a ramp, not a step"

    # flood: 10 kHz for 1 s wall on the bottom channel (catch-up bursts every ms); the last value wins
    start, i = time.monotonic(), 0
    while (elapsed := time.monotonic() - start) < 1.0:
        while i < 10000 * elapsed:
            graph.publish(bottom, float(i % 2000))
            i += 1
        time.sleep(0.001)
    graph.publish(bottom, 1234.0)
    try:
        graph.spin_until(lambda: log.last("bottom_supply_voltage_v") == 1234.0, 30, "the last flood value applied")
    except AssertionError as exc:
        tail = [(r["t_s"], r["bottom_supply_voltage_v"]) for r in log.rows[-5:]]
        raise AssertionError(f"{exc}: {len(log.rows)} rows, the last {tail}; {diag_status(diag, ': simulator')}; "
                             f"{diag_status(diag, ': bottom command')}") from None
    graph.spin_until(lambda: (diag_count("bottom", "floods") or 0) >= 1, 30,
                     f"the flood in diagnostics ({i} sent; {diag_status(diag, ': bottom command')})")
    assert i > 9000, f"the flood only reached {i} messages"

    # the device kept running and never published a non-finite value
    t_mark = log.t()
    graph.spin_for_sim_time(log, t_mark + 0.1)
    assert all(math.isfinite(v) for r in log.rows for v in r.values())
    level, message, values = diag_status(diag, ": simulator")
    assert values["non_finite_outputs"] == "0" and values["step_errors"] == "0"
    assert sim.stop(signal.SIGTERM) == 0, sim.output()
    out = sim.output()
    for needle in ("rejected (non-finite)", "clamped", "ramping to 0 V", "flood"):
        assert needle in out, f"no warning containing {needle!r} in the log"


def test_a_bad_command_is_reported_on_its_own_channel_only(launch, graph):
    launch("dcdea_ros.sim_node", "-p", "scene:=bare", "-p", "command_timeout_s:=0.0",
           "-p", "diagnostics_rate_hz:=20.0")
    log = graph.state_log()
    history: list = []
    diag = graph.diagnostics(history=history)
    top, bottom = graph.command_publishers()
    graph.wait_for_device(log, (top, bottom))
    graph.publish(bottom, 1000.0)  # a good command on bottom, a bad one on top
    graph.publish(top, -5.0)

    def flagged(ch, array):
        return any(name.endswith(f": {ch} command") and "bad commands" in status[1] for name, status in array.items())

    graph.spin_until(lambda: any(flagged("top", a) for a in history), 30, "top's bad-command report")
    assert diag_value(diag, ": top command", "clamped_negative") == "1"
    assert not any(flagged("bottom", a) for a in history), "the clamp on top was reported on bottom too"


def test_two_publishers_and_a_wrong_type_are_reported(launch, graph, domain_id):
    """Two nodes publishing one command topic: WARN naming both; a String publisher on the other:
    named (it never matches); a non-finite command after the watchdog ramped to 0 V says 0 V is
    applied, not the last good value."""
    import rclpy
    from std_msgs.msg import Float64, String

    from msg_defs.interface import topic
    from msg_defs.qos import qos_for
    sim = launch("dcdea_ros.sim_node", "-p", "scene:=bare", "-p", "diagnostics_rate_hz:=20.0",
                 "-p", "command_timeout_s:=0.2", "-p", "warn_throttle_s:=0.0")
    log = graph.state_log()
    diag = graph.diagnostics()
    top, bottom = graph.command_publishers()
    second = rclpy.create_node("second_controller", context=graph.context)
    other = rclpy.Context()  # one participant holds one type per topic: the String talker is another
    rclpy.init(context=other, domain_id=domain_id)
    talker = rclpy.create_node("talker", context=other)
    try:
        spec = topic("top_voltage_cmd")
        second.create_publisher(Float64, absolute_name("/", spec.name), qos_for(spec))
        talker.create_publisher(String, absolute_name("/", topic("bottom_voltage_cmd").name), 10)
        graph.wait_for_device(log, (top, bottom))

        def status(ch):
            return diag_status(diag, f": {ch} command") or (None, "", {})

        # the publishers' node names follow their discovery (unknown at first): wait for both
        graph.spin_until(lambda: "2 publishers" in status("top")[1] and "/second_controller" in status("top")[1]
                         and "/dcdea_test_observer" in status("top")[1], 60, "two publishers reported by name")
        level, message, values = status("top")
        assert level == 1 and "/dcdea_test_observer" in message and "/second_controller" in message
        assert values["publishers"] == "2"
        graph.spin_until(lambda: "/talker (std_msgs/msg/String)" in status("bottom")[2].get(
            "other_type_publishers", ""), 60, "the String publisher reported")
        assert status("bottom")[0] == 1
        graph.publish(top, 2500.0)
        graph.spin_until(lambda: log.last("top_supply_voltage_v") == 2500.0, 30, "top at 2500 V")
        graph.spin_until(lambda: log.last("top_supply_voltage_v") == 0.0, 30, "the watchdog ramp to 0 V")
        graph.publish(top, math.nan)
        graph.spin_until(lambda: "rejected (non-finite); applied: 0 V" in sim.output(), 30,
                         f"the warning saying what is applied:\n{sim.output()[-2000:]}")
        assert "last good command 2500 V ramped down" in sim.output()
    finally:
        second.destroy_node()
        talker.destroy_node()
        rclpy.try_shutdown(context=other)
    assert sim.stop(signal.SIGINT) == 0, sim.output()
