"""The controller node over DDS (antagonistic square waves, live parameters), and the sim-time
hooks: /clock ownership and lockstep runs that repeat exactly."""

from __future__ import annotations

import signal

import pytest

from ros_harness import diag_value

pytestmark = pytest.mark.ros


def _set(graph, node_name, params):
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    client = AsyncParameterClient(graph.node, node_name)
    graph.spin_until(client.services_are_ready, 30, f"{node_name} parameter services")
    future = client.set_parameters([Parameter(k, value=v) for k, v in params.items()])
    graph.spin_until(future.done, 30, "set_parameters")
    return [r.successful for r in future.result().results]


def test_controller_drives_antagonistic_square_waves_with_live_parameters(launch, graph):
    sim = launch("dcdea_ros.sim_node", "-p", "scene:=bare", "-p", "publish_rate_hz:=1000.0")
    ctl = launch("dcdea_ros.controller_node", "-p", "preset:=energetic_1hz", "-p", "publish_rate_hz:=500.0")
    log = graph.state_log()
    graph.wait_for_device(log)
    graph.spin_until(lambda: log.last("top_supply_voltage_v") == 3000.0, 60, "the controller's top phase")
    t0 = log.t()

    def on_runs(key):
        """Durations [simulated s] of the complete runs at 3000 V of one channel since t0."""
        rows = [r for r in log.rows if r["t_s"] >= t0]
        edges = [(b["t_s"], b[key] == 3000.0) for a, b in zip(rows, rows[1:]) if a[key] != b[key]]
        return [t1 - t0_ for (t0_, up), (t1, _) in zip(edges, edges[1:]) if up]

    # a condition, not a time share: three complete on-runs of each channel
    graph.spin_until(lambda: len(on_runs("top_supply_voltage_v")) >= 3
                     and len(on_runs("bottom_supply_voltage_v")) >= 3, 120, "three cycles")
    rows = [r for r in log.rows if r["t_s"] >= t0]
    levels = {(r["top_supply_voltage_v"], r["bottom_supply_voltage_v"]) for r in rows}
    assert levels <= {(3000.0, 0.0), (0.0, 3000.0), (3000.0, 3000.0), (0.0, 0.0)}
    both = sum(1 for r in rows if r["top_supply_voltage_v"] and r["bottom_supply_voltage_v"])
    assert both < 0.05 * len(rows), "antagonistic: both on only while an edge crosses the two topics"
    # duty ratio 0.5 of a 1 s cycle each: the median on-run (one stalled edge of the wall-timed
    # controller moves one run, not the median)
    for key in ("top_supply_voltage_v", "bottom_supply_voltage_v"):
        runs = sorted(on_runs(key))
        assert 0.4 < runs[len(runs) // 2] < 0.6, (key, runs)

    assert _set(graph, "/dcdea_controller", {"amplitude_v": 1500.0}) == [True]
    assert _set(graph, "/dcdea_controller", {"duty_ratio_top": 1.5}) == [False]
    graph.spin_until(lambda: log.last("top_supply_voltage_v") == 1500.0
                     or log.last("bottom_supply_voltage_v") == 1500.0, 30, "the new amplitude")
    assert ctl.stop(signal.SIGINT) == 0, ctl.output()
    assert sim.stop(signal.SIGINT) == 0, sim.output()


def _lockstep_run(launch, graph, run: int, t_end: float):
    from msg_defs.interface import absolute_name, topic
    log = graph.state_log()
    diag = graph.diagnostics()
    # every run's log stays subscribed: t=0 waits for all of them (else a fast start outruns
    # the new log's discovery and it misses the first samples)
    readers = sum(1 for s in graph.node.subscriptions if s.topic_name == absolute_name("/", topic("state").name))
    sim = launch("dcdea_ros.sim_node", "-p", "scene:=leg_energy_recovery", "-p", "publish_clock:=true",
                 "-p", "lockstep:=true", "-p", "real_time_factor:=0.0", "-p", "publish_rate_hz:=1000.0",
                 "-p", "diagnostics_rate_hz:=5.0", "-p", f"lockstep_wait_for_subscribers:={readers}",
                 name=f"sim{run}")
    ctl = launch("dcdea_ros.controller_node", "-p", "use_sim_time:=true", "-p", "preset:=energetic_1hz",
                 "-p", "publish_rate_hz:=1000.0", name=f"ctl{run}")
    graph.spin_for_sim_time(log, t_end, timeout_s=120)
    graph.spin_until(lambda: diag_value(diag, ": clock", "lockstep_handshakes") not in (None, "0"), 30, "diag")
    assert ctl.stop() == 0 and sim.stop() == 0
    return {round(r["t_s"], 6): r for r in log.rows}, diag


def test_lockstep_runs_repeat_exactly_and_own_the_clock(launch, graph, domain_id):
    from rosgraph_msgs.msg import Clock
    clocks = []
    graph.node.create_subscription(Clock, "/clock", clocks.append, 10)
    first, diag1 = _lockstep_run(launch, graph, 1, 1.5)
    assert clocks, "/clock was not published"
    assert int(diag_value(diag1, ": clock", "lockstep_timeouts")) == 0
    second, diag2 = _lockstep_run(launch, graph, 2, 1.5)
    assert int(diag_value(diag2, ": clock", "lockstep_timeouts")) == 0
    common = sorted(set(first) & set(second))
    assert common[0] == 0.0 and len(common) > 1000, (common[:1], len(common))
    assert any(first[t]["top_supply_voltage_v"] == 3000.0 for t in common)
    assert any(first[t]["bottom_supply_voltage_v"] == 3000.0 for t in common)
    for t in common:
        assert first[t] == second[t], t


def test_lockstep_waits_for_subscribers_before_t0(launch, graph):
    """lockstep_wait_for_subscribers: nothing (no /clock, no state) before the dcdea/state reader
    is matched, then the reader gets state(0) and /clock(0) first (a volatile reader only gets what
    is published after the writer matched it)."""
    from rosgraph_msgs.msg import Clock
    clocks = []
    clock_sub = graph.node.create_subscription(Clock, "/clock", clocks.append, 1000)
    sim = launch("dcdea_ros.sim_node", "-p", "scene:=bare", "-p", "publish_clock:=true", "-p", "lockstep:=true",
                 "-p", "lockstep_wait_for_controller:=false", "-p", "lockstep_timeout_s:=0.001",
                 "-p", "real_time_factor:=0.0", "-p", "publish_rate_hz:=1000.0",
                 "-p", "lockstep_wait_for_subscribers:=1")
    graph.spin_until(lambda: clock_sub.get_publisher_count() >= 1, 60, "the /clock publisher to match")
    graph.spin_until(lambda: "waiting for 1 matched subscription(s) of dcdea/state" in sim.output(), 60,
                     "the simulator to hold t=0")
    for _ in range(20):
        graph.executor.spin_once(timeout_sec=0.01)
    assert not clocks, "/clock published before dcdea/state had a matched reader"
    log = graph.state_log()
    graph.spin_for_sim_time(log, 0.05)
    assert log.rows[0]["t_s"] == 0.0
    assert clocks[0].clock.sec == 0 and clocks[0].clock.nanosec == 0
    assert sim.stop() == 0, sim.output()


def test_controller_publishes_at_edges_with_a_keep_alive(launch, graph):
    """Default (publish_rate_hz 0), wall clock: a 1 Hz square pair gives the commands at each edge
    and a keep-alive every keep_alive_s, far inside the device's 0.5 s watchdog, instead of a
    1 kHz stream (the count is bounded above; load only makes it smaller)."""
    import time as _time

    from std_msgs.msg import Float64

    from msg_defs.interface import absolute_name, topic
    from msg_defs.qos import qos_for
    got = {"top": [], "bottom": []}
    for ch in got:
        spec = topic(f"{ch}_voltage_cmd")
        graph.node.create_subscription(Float64, absolute_name("/", spec.name),
                                       lambda m, ch=ch: got[ch].append((_time.monotonic(), m.data)), qos_for(spec))
    ctl = launch("dcdea_ros.controller_node", "-p", "preset:=energetic_1hz", "-p", "keep_alive_s:=0.1")

    def changes(ch):
        return [t for (t, v), (_, w) in zip(got[ch], got[ch][1:]) if v != w]

    graph.spin_until(lambda: len(changes("top")) >= 5, 60, "five edges of the top command")
    top = got["top"]
    ch = changes("top")
    window = ch[-1] - ch[0]
    n = sum(1 for t, _ in top if ch[0] <= t <= ch[-1])
    assert n <= window / 0.1 * 1.3 + 6, (n, window)  # keep-alives and edges, not 1 kHz
    assert {v for _, v in top} == {0.0, 3000.0} and {v for _, v in got["bottom"]} == {0.0, 3000.0}
    gaps = [b - a for (a, _), (b, _) in zip(top, top[1:])]
    assert max(gaps) < 0.5, max(gaps)  # inside the device's command_timeout_s
    # the edges come every half period (1 Hz, duty 0.5): loose bounds, the wall clock of a busy box;
    # from the second edge on (the first can come late while the node starts on a loaded machine:
    # 0.28 s before the next one once, with a demo beside the suite; the later ones keep the schedule)
    assert all(0.3 < b - a < 0.7 for a, b in zip(ch[1:], ch[2:])), ch
    assert ctl.stop(signal.SIGINT) == 0, ctl.output()
