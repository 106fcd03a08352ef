"""Deterministic controller-in-the-loop: the simulator owns /clock and advances in lockstep with
the controller (use_sim_time), as fast as possible (real_time_factor 0).

ros2 launch dcdea_ros lockstep.launch.py control_rate_hz:=1000.0 controller_rate_hz:=100.0 period_steps:=10
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description():
    share = get_package_share_directory("dcdea_ros")
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="",
                              description='device namespace (e.g. leg_left); empty = the root namespace'),
        DeclareLaunchArgument("scene", default_value="leg_energy_recovery",
                              description='scene name (config/scenes) or a scene YAML path'),
        DeclareLaunchArgument("real_time_factor", default_value="0.0",
                              description='simulated seconds per wall second; 0 = as fast as possible'),
        DeclareLaunchArgument("control_rate_hz", default_value="1000.0",
                              description='model steps per simulated second [Hz]'),
        DeclareLaunchArgument("controller_rate_hz", default_value="1000.0",
                              description='controller publish rate [Hz] (period_steps = control_rate_hz / this)'),
        DeclareLaunchArgument("period_steps", default_value="1",
                              description='control steps per lockstep handshake'),
        Node(package="dcdea_ros", executable="sim_node", name="dcdea_sim",
             namespace=LaunchConfiguration("namespace"), output="screen",
             parameters=[os.path.join(share, "config", "ros", "lockstep_sim.yaml"), {
                 "scene": LaunchConfiguration("scene"),
                 "real_time_factor": ParameterValue(LaunchConfiguration("real_time_factor"), value_type=float),
                 "control_rate_hz": ParameterValue(LaunchConfiguration("control_rate_hz"), value_type=float),
                 "lockstep_period_steps": ParameterValue(LaunchConfiguration("period_steps"), value_type=int),
             }]),
        Node(package="dcdea_ros", executable="controller_node", name="dcdea_controller",
             namespace=LaunchConfiguration("namespace"), output="screen",
             parameters=[os.path.join(share, "config", "ros", "controller.yaml"), {
                 "use_sim_time": True,
                 "publish_rate_hz": ParameterValue(LaunchConfiguration("controller_rate_hz"), value_type=float),
             }]),
    ])
