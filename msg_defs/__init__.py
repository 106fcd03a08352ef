"""The device's ROS interface: names, types, units, QoS, frames (``interface``, pure data),
rclpy QoS profiles (``qos``), converters core -> messages (``convert``), the hot path's messages
as CDR bytes (``wire``), README table (``table``).

``msg_defs.interface``, ``msg_defs.wire`` and ``msg_defs.table`` import no ROS package;
``convert`` and ``qos`` need the message packages / rclpy.qos (never ``rclpy.node``).
"""

from msg_defs.interface import *  # noqa: F401,F403
from msg_defs.interface import __all__ as _interface_all

__all__ = list(_interface_all)
