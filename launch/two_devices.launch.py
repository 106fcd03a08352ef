"""Two devices side by side (default /leg_left, /leg_right), each with its own controller and, when
installed, robot_state_publisher (devices.launch.py with two namespaces).

ros2 launch dcdea_ros two_devices.launch.py namespaces:=leg_a,leg_b scene:=leg_squat controller_rate_hz:=100.0
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration


def generate_launch_description():
    devices = os.path.join(get_package_share_directory("dcdea_ros"), "launch", "devices.launch.py")
    args = (("namespaces", "leg_left,leg_right", "the two device namespaces, comma-separated"),
            ("scene", "leg_energy_recovery", "scene of both devices"),
            ("controller_rate_hz", "1000.0", "command publish rate of both controllers [Hz]"),
            ("robot_state_publisher", "auto", "auto | true | false (see devices.launch.py)"))
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text) for name, default, text in args]
        + [IncludeLaunchDescription(PythonLaunchDescriptionSource(devices),
                                    launch_arguments={name: LaunchConfiguration(name) for name, _, _ in args}.items())])
