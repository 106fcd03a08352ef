"""One virtual device: sim_node only (drive it with your own controller).

ros2 launch dcdea_ros sim.launch.py namespace:=leg_left scene:=bare
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    params = os.path.join(get_package_share_directory("dcdea_ros"), "config", "ros", "sim.yaml")
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="",
                              description='device namespace (e.g. leg_left); empty = the root namespace'),
        DeclareLaunchArgument("scene", default_value="leg_energy_recovery",
                              description='scene name (config/scenes) or a scene YAML path'),
        DeclareLaunchArgument("use_sim_time", default_value="false",
                              description='true: the node follows /clock'),
        Node(package="dcdea_ros", executable="sim_node", name="dcdea_sim",
             namespace=LaunchConfiguration("namespace"), output="screen",
             parameters=[params, {"scene": LaunchConfiguration("scene"),
                                  "use_sim_time": LaunchConfiguration("use_sim_time")}]),
    ])
