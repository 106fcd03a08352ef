"""Several devices in one TF tree: what a real sim_node publishes is named as in its URDF.

Without robot_state_publisher: the URDF that devices.launch.py gives a device's
robot_state_publisher (dcdea_ros.urdf_gen.device_setup) is parsed, and the joint names of
joint_states and rod_state and rod_state's frame_id received from a real sim_node started with
that setup's parameters must be the URDF's driven joints and its root link.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest

from dcdea_ros.urdf_gen import device_setup
from msg_defs.interface import absolute_name, topic
from ros_harness import START_TIMEOUT_S

pytestmark = pytest.mark.ros
SIM = "dcdea_ros.sim_node"


def test_published_joint_and_frame_names_match_the_devices_urdf(launch, graph):
    from sensor_msgs.msg import JointState
    from msg_defs.qos import qos_for

    setups = [device_setup(ns) for ns in ("leg_left", "leg_right")]
    received: dict[tuple[str, str], list] = {}
    for d in setups:
        args = ["-r", f"__ns:=/{d['namespace']}"] + [a for k, v in d["sim_params"].items() for a in ("-p", f"{k}:={v}")]
        launch(SIM, *args, name=d["namespace"])
        for key in ("joint_states", "rod_state"):
            spec = topic(key)
            msgs = received[(d["namespace"], key)] = []
            graph.node.create_subscription(JointState, absolute_name("/" + d["namespace"], spec.name), msgs.append,
                                           qos_for(spec))
    graph.spin_until(lambda: all(len(m) >= 3 for m in received.values()), START_TIMEOUT_S,
                     "joint_states and rod_state from both devices")
    for d in setups:
        robot = ET.fromstring(d["robot_description"])
        joints = {j.get("name"): j for j in robot.iter("joint")}
        driven = {n for n, j in joints.items() if j.get("type") != "fixed" and j.find("mimic") is None}
        children = {j.find("child").get("link") for j in joints.values()}
        root = [link.get("name") for link in robot.iter("link") if link.get("name") not in children]
        ns = d["namespace"]
        published = set()
        for key in ("joint_states", "rod_state"):
            for msg in received[(ns, key)]:
                published |= set(msg.name)
                assert set(msg.name) <= driven, (ns, key, list(msg.name), driven)
        assert published == driven, (ns, published, driven)  # robot_state_publisher gets every driven joint
        for msg in received[(ns, "rod_state")]:
            assert [msg.header.frame_id] == root, (ns, msg.header.frame_id, root)
    # and the two devices share no link or joint name (one TF tree)
    a, b = ({e.get("name") for e in ET.fromstring(d["robot_description"]).iter() if e.tag in ("link", "joint")}
            for d in setups)
    assert not a & b
