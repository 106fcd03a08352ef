"""Two devices side by side (/leg_left, /leg_right), each with its own controller."""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch_ros.actions import Node


def generate_launch_description():
    share = get_package_share_directory("dcdea_ros")
    sim_yaml = os.path.join(share, "config", "ros", "sim.yaml")
    ctl_yaml = os.path.join(share, "config", "ros", "controller.yaml")
    nodes = []
    for ns in ("leg_left", "leg_right"):
        nodes.append(Node(package="dcdea_ros", executable="sim_node", name="dcdea_sim", namespace=ns,
                          output="screen", parameters=[sim_yaml, {"joint_prefix": f"{ns}_"}]))
        nodes.append(Node(package="dcdea_ros", executable="controller_node", name="dcdea_controller",
                          namespace=ns, output="screen", parameters=[ctl_yaml]))
    return LaunchDescription(nodes)
