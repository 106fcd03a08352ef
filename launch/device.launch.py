"""One virtual device with the paper's duty-ratio controller (sim_node + controller_node).

ros2 launch dcdea_ros device.launch.py namespace:=leg_left preset:=leg_energy_recovery
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    share = get_package_share_directory("dcdea_ros")
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="",
                              description='device namespace (e.g. leg_left); empty = the root namespace'),
        DeclareLaunchArgument("scene", default_value="leg_energy_recovery",
                              description='scene name (config/scenes) or a scene YAML path'),
        DeclareLaunchArgument("preset", default_value="leg_energy_recovery",
                              description='controller preset ("" = the controller.yaml fields)'),
        Node(package="dcdea_ros", executable="sim_node", name="dcdea_sim",
             namespace=LaunchConfiguration("namespace"), output="screen",
             parameters=[os.path.join(share, "config", "ros", "sim.yaml"),
                         {"scene": LaunchConfiguration("scene")}]),
        Node(package="dcdea_ros", executable="controller_node", name="dcdea_controller",
             namespace=LaunchConfiguration("namespace"), output="screen",
             parameters=[os.path.join(share, "config", "ros", "controller.yaml"),
                         {"preset": LaunchConfiguration("preset")}]),
    ])
