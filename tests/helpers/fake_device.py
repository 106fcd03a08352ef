"""A stand-in device for recorder tests: publishes a few device topics under a namespace.

    python tests/helpers/fake_device.py NAMESPACE RATE_HZ [COUNT]

Publishes ``dcdea/stroke`` (Float64, value = sample index) and ``joint_states`` (knee, with an
empty effort: the CDR padding case) at RATE_HZ, COUNT samples (0 = forever); prints
``ready`` once both have a subscriber, and ``alive <n>`` every 100 samples.
"""

import signal
import sys

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from dcdea_ros.shutdown import spin_until_shutdown
from msg_defs import interface as api
from msg_defs.qos import qos_for


def main() -> int:
    ns, rate, count = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]) if len(sys.argv) > 3 else 0
    rclpy.init()
    signal.signal(signal.SIGTERM, lambda *_: rclpy.try_shutdown())
    node = Node("fake_device", namespace=ns)
    stroke = node.create_publisher(Float64, api.topic("stroke").name, qos_for(api.topic("stroke")))
    joints = node.create_publisher(JointState, api.topic("joint_states").name, qos_for(api.topic("joint_states")))
    state = {"n": 0, "ready": False}

    def tick():
        if not state["ready"]:
            if stroke.get_subscription_count() and joints.get_subscription_count():
                state["ready"] = True
                print("ready", flush=True)
            return
        n = state["n"]
        if count and n >= count:
            return
        stroke.publish(Float64(data=float(n)))
        js = JointState(name=[api.KNEE_JOINT_NAME], position=[float(n)], velocity=[0.0], effort=[])
        js.header.stamp = node.get_clock().now().to_msg()
        joints.publish(js)
        state["n"] = n + 1
        if state["n"] % 100 == 0:
            print(f"alive {state['n']}", flush=True)

    node.create_timer(1.0 / rate, tick)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        spin_until_shutdown(executor)
    finally:
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
