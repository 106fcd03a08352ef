"""The device over real DDS: step responses against the model, offline equivalence, joint states,
namespaces, clean shutdown. Simulated time comes from the published state; no wall-clock asserts."""

from __future__ import annotations

import math
import signal

import numpy as np
import pytest

from ros_harness import diag_value

pytestmark = pytest.mark.ros

SIM = "dcdea_ros.sim_node"
DT = 1e-3


def offline_step_response(scene: str, u, t_end: float):
    from sim_core.scene import load_scene
    from sim_core.simulator import Simulator
    sim = Simulator(load_scene(scene), solver="ros2")
    d0 = sim.outputs().stroke_m
    t, d = [], []
    for k in range(int(round(t_end / DT))):
        out = sim.advance(u, DT)
        t.append(out.t_s)
        d.append(out.stroke_m)
    return d0, np.array(t), np.array(d)


@pytest.mark.parametrize("channel, sign", [(0, +1), (1, -1)], ids=["top_moves_up", "bottom_moves_down"])
def test_command_moves_stroke_within_the_predicted_time(launch, graph, channel, sign):
    u = (3000.0, 0.0) if channel == 0 else (0.0, 3000.0)
    d0, t_model, d_model = offline_step_response("bare", u, 2.0)
    delta = d_model[-1] - d0
    assert sign * delta > 1e-4, "the model itself must move the rod this way"
    threshold = d0 + 0.5 * delta
    t50 = t_model[np.argmax(sign * (d_model - threshold) >= 0)]  # model: time to half the 2 s response

    launch(SIM, "-p", "scene:=bare", "-p", "publish_rate_hz:=1000.0", "-p", "command_timeout_s:=0.0")
    log = graph.state_log()
    pubs = graph.command_publishers()
    graph.wait_for_device(log, pubs)
    graph.publish(pubs[channel], 3000.0)
    key = ("top_supply_voltage_v", "bottom_supply_voltage_v")[channel]
    graph.spin_until(lambda: log.last(key) == 3000.0, 30, "the command to be applied")
    t_apply = next(r["t_s"] for r in log.rows if r[key] == 3000.0) - DT  # start of the first step with it
    graph.spin_for_sim_time(log, t_apply + t50 + 0.1)
    rows = [r for r in log.rows if r["t_s"] > t_apply]
    assert abs(rows[0]["stroke_m"] - d0) < 0.05 * abs(delta), "device was not at rest before the command"
    crossing = next((r["t_s"] for r in rows if sign * (r["stroke_m"] - threshold) >= 0), None)
    assert crossing is not None, f"stroke never crossed {threshold:.6f} m"
    assert crossing - t_apply <= t50 + 2 * DT, (crossing - t_apply, t50)
    assert sign * (rows[-1]["stroke_m"] - d0) > 0.5 * abs(delta)


def test_published_stroke_matches_an_offline_run_of_the_same_commands(launch, graph):
    from sim_core.scene import load_scene
    from sim_core.simulator import Simulator

    launch(SIM, "-p", "scene:=bare", "-p", "publish_rate_hz:=1000.0", "-p", "command_timeout_s:=0.0")
    log = graph.state_log()
    top, bottom = graph.command_publishers()
    graph.wait_for_device(log, (top, bottom))
    t0 = log.t()
    for at, (pub, value) in [(0.05, (top, 3000.0)), (0.35, (bottom, 2000.0)), (0.36, (top, 0.0)),
                             (0.6, (top, 1000.0)), (0.8, (bottom, 0.0))]:
        graph.spin_for_sim_time(log, t0 + at)
        graph.publish(pub, value)
    graph.spin_for_sim_time(log, t0 + 1.0)

    rows = sorted(log.rows, key=lambda r: r["t_s"])
    ks = [int(round(r["t_s"] / DT)) for r in rows]
    assert ks == list(range(ks[0], ks[0] + len(ks))), "samples missing: cannot replay the exact sequence"
    assert rows[0]["top_supply_voltage_v"] == rows[0]["bottom_supply_voltage_v"] == 0.0
    assert {r["top_supply_voltage_v"] for r in rows} == {0.0, 3000.0, 1000.0}

    sim = Simulator(load_scene("bare"), solver="ros2")
    for _ in range(ks[0]):  # nothing was commanded before the first sample: 0 V
        sim.advance((0.0, 0.0), DT)
    assert sim.outputs().stroke_m == pytest.approx(rows[0]["stroke_m"], abs=1e-12)
    worst = 0.0
    for r in rows[1:]:
        out = sim.advance((r["top_supply_voltage_v"], r["bottom_supply_voltage_v"]), DT)
        assert out.t_s == pytest.approx(r["t_s"], abs=1e-9)
        worst = max(worst, abs(out.stroke_m - r["stroke_m"]), abs(out.current_a[0] - r["top_current_a"]) * 1e3)
    assert worst < 1e-12, worst


def test_joint_states_are_well_formed(launch, graph):
    from sensor_msgs.msg import JointState
    from msg_defs.convert import ns_from_stamp
    from msg_defs.interface import KNEE_JOINT_NAME, ROD_JOINT_NAME, topic
    from msg_defs.qos import qos_for

    launch(SIM, "-p", "scene:=leg_energy_recovery", "-p", "joint_prefix:=left_")
    log = graph.state_log()
    diag = graph.diagnostics()
    joints, rods = [], []
    graph.node.create_subscription(JointState, topic("joint_states").name, joints.append,
                                   qos_for(topic("joint_states")))
    graph.node.create_subscription(JointState, topic("rod_state").name, rods.append, qos_for(topic("rod_state")))
    top, _ = graph.command_publishers()
    graph.wait_for_device(log, (top,))
    graph.publish(top, 3000.0)
    graph.spin_until(lambda: len(joints) > 100 and diag_value(diag, ": clock", "stamp_epoch_ns"), 60,
                     "100 joint states and diagnostics")
    epoch = int(diag_value(diag, ": clock", "stamp_epoch_ns"))
    knee_by_t = {round(r["t_s"], 6): r for r in log.rows}
    stamps = []
    for msg in joints:
        assert list(msg.name) == [f"left_{KNEE_JOINT_NAME}"]
        assert len(msg.position) == len(msg.velocity) == len(msg.effort) == 1
        assert all(math.isfinite(v) for v in (*msg.position, *msg.velocity, *msg.effort))
        stamps.append(ns_from_stamp(msg.header.stamp))
        row = knee_by_t.get(round((stamps[-1] - epoch) * 1e-9, 6))
        if row is not None:
            assert msg.position[0] == row["knee_angle_rad"] and msg.effort[0] == row["knee_torque_nm"]
    assert all(b > a for a, b in zip(stamps, stamps[1:])), "stamps must increase"
    assert max(msg.position[0] for msg in joints) - min(msg.position[0] for msg in joints) > 1e-3, "knee moves"
    assert sum(1 for m in joints if round((ns_from_stamp(m.header.stamp) - epoch) * 1e-9, 6) in knee_by_t) > 50
    for msg in rods:
        assert list(msg.name) == [f"left_{ROD_JOINT_NAME}"] and msg.header.frame_id == "dcdea_base"


def test_two_namespaced_devices_do_not_cross_talk(launch, graph):
    common = ("-p", "scene:=bare", "-p", "command_timeout_s:=0.0")
    procs = [launch(SIM, *common, "-r", "__ns:=/leg_left", name="left"),
             launch(SIM, *common, "-r", "__ns:=/leg_right", name="right")]
    left, right = graph.state_log("leg_left"), graph.state_log("leg_right")
    ltop, lbottom = graph.command_publishers("leg_left")
    rtop, rbottom = graph.command_publishers("leg_right")
    # conditions, each with a safety net only: both processes started (two start-ups at once on a
    # loaded machine take long), then discovery of their topics
    graph.spin_until(lambda: all("control," in p.output() for p in procs), 600, "both devices to start")
    graph.wait_for_device(left, (ltop, lbottom), timeout_s=300)
    graph.wait_for_device(right, (rtop, rbottom), timeout_s=300)
    l0, r0 = left.last("stroke_m"), right.last("stroke_m")
    graph.publish(ltop, 3000.0)
    graph.publish(rbottom, 2500.0)
    graph.spin_until(lambda: left.last("top_supply_voltage_v") == 3000.0
                     and right.last("bottom_supply_voltage_v") == 2500.0, 30, "both commands applied")
    t_l, t_r = left.t(), right.t()
    graph.spin_until(lambda: left.t() > t_l + 0.5 and right.t() > t_r + 0.5, 30, "0.5 s more on each")
    assert all(r["bottom_supply_voltage_v"] == 0.0 for r in left.rows)
    assert all(r["top_supply_voltage_v"] == 0.0 for r in right.rows)
    assert left.last("stroke_m") > l0 + 1e-4 and right.last("stroke_m") < r0 - 1e-4


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_shuts_down_cleanly_with_status_0(launch, graph, sig):
    sim = launch(SIM, "-p", "scene:=bare")
    log = graph.state_log()
    graph.wait_for_device(log)
    n = len(log.rows)
    graph.spin_until(lambda: len(log.rows) > n + 10, 30, "more samples")
    assert sim.stop(sig) == 0, sim.output()
    assert "Traceback" not in sim.output()
