"""dcdea_ros: the virtual DCDEA as a ROS 2 device (nodes, recorder, bringup, launch).

Imports run one way: ``sim_core`` (physics, no ROS) <- ``msg_defs`` (interface) <- ``dcdea_ros``.
Importing this package imports nothing from rclpy; the node modules do.
"""

__version__ = "0.1.0"
