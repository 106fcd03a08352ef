"""Solver events reach diagnostics and the log; a fatal one leaves the node running in the core's
safe state (inputs at 0 V, finite outputs) until the reset service."""

from __future__ import annotations

import math
import signal

import pytest

from ros_harness import diag_status

pytestmark = pytest.mark.ros


def test_non_fatal_event_is_reported(launch, graph):
    sim = launch("dcdea_ros.sim_node", "-p", "scene:=bare", "-p", "material.dielectric_strength_v_per_m:=1.0e6",
                 "-p", "command_timeout_s:=0.0")
    log = graph.state_log()
    diag = graph.diagnostics()
    top, _ = graph.command_publishers()
    graph.wait_for_device(log, (top,))
    graph.publish(top, 3000.0)
    graph.spin_until(lambda: (diag_status(diag, ": solver events") or (0, "", {}))[2]
                     .get("count_dielectric_breakdown"), 60, "the breakdown event in diagnostics")
    level, message, _ = diag_status(diag, ": solver events")
    assert level == 1 and "dielectric_breakdown" in message
    assert diag_status(diag, ": simulator")[2]["safe_state"] == "False"
    assert sim.stop(signal.SIGINT) == 0
    assert "solver event dielectric_breakdown" in sim.output()


def test_fatal_event_enters_the_safe_state_and_reset_leaves_it(launch, graph):
    from std_srvs.srv import Trigger
    from msg_defs.interface import service
    # explicit Euler at 20 ms is beyond its stability limit for this scene: 'unstable'/'non_finite'
    sim = launch("dcdea_ros.sim_node", "-p", "scene:=bare", "-p", "solver:=euler", "-p", "control_rate_hz:=50.0",
                 "-p", "publish_rate_hz:=50.0", "-p", "command_timeout_s:=0.0", "-p", "diagnostics_rate_hz:=10.0")
    log = graph.state_log()
    diag = graph.diagnostics()
    top, _ = graph.command_publishers()
    graph.wait_for_device(log, (top,))
    graph.publish(top, 3000.0)
    graph.spin_until(lambda: (diag_status(diag, ": simulator") or (0, "", {}))[0] == 2, 60, "ERROR: safe state")
    assert diag_status(diag, ": simulator")[2]["safe_state"] == "True"
    t = log.t()
    graph.spin_for_sim_time(log, t + 0.5)
    assert all(math.isfinite(v) for r in log.rows for v in r.values())
    assert log.last("top_supply_voltage_v") == 0.0, "safe state forces the inputs to 0 V"
    client = graph.node.create_client(Trigger, service("reset").name)
    graph.spin_until(lambda: client.service_is_ready(), 30, "the reset service")
    future = client.call_async(Trigger.Request())
    graph.spin_until(future.done, 30, "reset")
    assert future.result().success
    graph.spin_until(lambda: diag_status(diag, ": simulator")[2]["resets"] == "1", 30, "the reset")
    assert sim.alive()
    assert sim.stop(signal.SIGTERM) == 0
    assert "safe state" in sim.output()
