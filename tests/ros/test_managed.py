"""sim_node -p managed:=true over real DDS, driven through the standard lifecycle_msgs services
(<node>/change_state, <node>/get_state) as ``ros2 lifecycle set`` does."""

from __future__ import annotations

import time

import pytest

pytestmark = pytest.mark.ros

SIM = "dcdea_ros.sim_node"


class Lifecycle:
    def __init__(self, graph, node: str = "/dcdea_sim"):
        from lifecycle_msgs.srv import ChangeState, GetState

        self.graph = graph
        self.change = graph.node.create_client(ChangeState, f"{node}/change_state")
        self.get = graph.node.create_client(GetState, f"{node}/get_state")
        graph.spin_until(lambda: self.change.service_is_ready() and self.get.service_is_ready(), 60,
                         "the lifecycle services")
        # service_is_ready says the request reaches the node; the node's answer can still be lost while
        # its response writer has not matched our reader yet (a fresh-clone CI run waited 30 s for the
        # first get_state). A get_state (no side effect) again every 5 s until one is answered
        deadline = time.monotonic() + 60
        while True:
            try:
                self.state(timeout_s=5.0)
                break
            except AssertionError:
                if time.monotonic() > deadline:
                    raise

    def state(self, timeout_s: float = 30.0) -> str:
        from lifecycle_msgs.srv import GetState

        fut = self.get.call_async(GetState.Request())
        self.graph.spin_until(fut.done, timeout_s, "get_state")
        return fut.result().current_state.label

    def set(self, transition_id: int) -> bool:
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        fut = self.change.call_async(ChangeState.Request(transition=Transition(id=transition_id)))
        self.graph.spin_until(fut.done, 60, f"change_state {transition_id}")
        return fut.result().success


def _spin(graph, s: float) -> None:
    end = time.monotonic() + s
    graph.spin_until(lambda: time.monotonic() > end, s + 5, "a moment")


def test_outputs_only_when_active_deactivate_ramps_to_0_v_and_ignores_commands(launch, graph):
    from lifecycle_msgs.msg import Transition

    sim = launch(SIM, "-p", "managed:=true", "-p", "scene:=mass_dashpot", "-p", "publish_rate_hz:=1000.0",
                 "-p", "command_timeout_s:=0.0", "-p", "timeout_ramp_v_per_s:=10000.0")
    log = graph.state_log()
    pubs = graph.command_publishers()
    lc = Lifecycle(graph)
    assert lc.state() == "unconfigured"
    _spin(graph, 0.5)
    assert not log.rows
    assert lc.set(Transition.TRANSITION_CONFIGURE) and lc.state() == "inactive"
    _spin(graph, 0.5)
    assert not log.rows, "outputs before activate"
    assert lc.set(Transition.TRANSITION_ACTIVATE) and lc.state() == "active"
    graph.wait_for_device(log, pubs)
    graph.publish(pubs[0], 3000.0)
    graph.spin_until(lambda: log.last("top_supply_voltage_v") == 3000.0, 30, "the command applied")
    n = len(log.rows)
    assert lc.set(Transition.TRANSITION_DEACTIVATE) and lc.state() == "inactive"
    graph.spin_until(lambda: log.last("top_supply_voltage_v") == 0.0, 30, "the ramp to 0 V")
    rows = log.rows[n:]
    ramp = [(a["t_s"], a["top_supply_voltage_v"], b["t_s"], b["top_supply_voltage_v"]) for a, b in zip(rows, rows[1:])
            if 0.0 < b["top_supply_voltage_v"] < a["top_supply_voltage_v"] < 3000.0]  # within the ramp
    assert len(ramp) > 100  # 3000 V at 10 kV/s: 0.3 s of 1 ms samples (best-effort: some may be lost)
    for t0, v0, t1, v1 in ramp:
        assert (v1 - v0) / (t1 - t0) == pytest.approx(-10000.0, rel=1e-6)
    graph.publish(pubs[0], 2000.0)
    graph.publish(pubs[1], 2000.0)
    t_cmd = log.t()
    graph.spin_for_sim_time(log, t_cmd + 0.3)
    assert all(r["top_supply_voltage_v"] == 0.0 and r["bottom_supply_voltage_v"] == 0.0
               for r in log.rows if r["t_s"] >= t_cmd), "a command was applied while inactive"
    # active again: from 0 V, commands accepted
    assert lc.set(Transition.TRANSITION_ACTIVATE)
    graph.publish(pubs[1], 1500.0)
    graph.spin_until(lambda: log.last("bottom_supply_voltage_v") == 1500.0, 30, "a command after re-activation")
    assert lc.set(Transition.TRANSITION_DEACTIVATE)
    assert lc.set(Transition.TRANSITION_CLEANUP) and lc.state() == "unconfigured"
    from msg_defs.interface import topic

    graph.spin_until(lambda: graph.node.count_publishers("/" + topic("state").name) == 0, 30,
                     "the state publisher released")
    quiet = {"n": -1, "since": time.monotonic()}

    def fell_quiet():  # what was in flight arrives, then nothing more
        if len(log.rows) != quiet["n"]:
            quiet.update(n=len(log.rows), since=time.monotonic())
        return time.monotonic() - quiet["since"] > 0.5

    graph.spin_until(fell_quiet, 30, "no outputs after cleanup")
    assert lc.set(Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
    assert sim.proc.wait(30) == 0, sim.output()


def test_a_bad_scene_fails_configure_with_the_reason_and_stays_unconfigured(launch, graph):
    from lifecycle_msgs.msg import Transition

    sim = launch(SIM, "-p", "managed:=true", "-p", "scene:=no_such_scene")
    lc = Lifecycle(graph)
    assert not lc.set(Transition.TRANSITION_CONFIGURE)
    assert lc.state() == "unconfigured"
    graph.spin_until(lambda: "configure failed" in sim.output(), 10, "the reason in the log")
    line = next(ln for ln in sim.output().splitlines() if "configure failed" in ln)
    assert "no_such_scene" in line
    assert sim.alive()
    assert lc.set(Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
    assert sim.proc.wait(30) == 0, sim.output()


def test_managed_false_is_the_plain_node(launch, graph):
    launch(SIM, "-p", "scene:=bare")
    log = graph.state_log()
    graph.wait_for_device(log)
    names = {n for n, _ in graph.node.get_service_names_and_types()}
    assert "/dcdea_sim/get_simulation_state" in names or any("simulation" in n for n in names)
    assert "/dcdea_sim/change_state" not in names
