"""Write and read real rosbag2 bags (MCAP or sqlite3) with the ``rosbags`` library.

Messages are serialized with the rosbags typestore of ROS 2 Kilted (``Stores.ROS2_KILTED``), so the
bags carry Kilted type hashes (RIHS01) and message definitions and open in ``ros2 bag``, Foxglove,
rosbags and the independent ``mcap`` reader. By job:

- :mod:`~dcdea_ros.bag_io.codec`: the typestore, canonical CDR of raw DDS bytes, QoS records;
- :mod:`~dcdea_ros.bag_io.writing`: :class:`BagWriter` (bounded-loss flushing: the chunk
  interval; the MCAP fast path; metadata.yaml), :func:`write_offline_bag` and :func:`write_device_bag`
  (an instrument's measured rows, dropouts and dcdea/truth);
- :mod:`~dcdea_ros.bag_io.reading`: :func:`read_series`, :func:`read_messages`, :func:`bag_summary`;
- :mod:`~dcdea_ros.bag_io.recovery`: the streamed MCAP record reader and :func:`recover_bag`.

Our messages have one production encoder, ``msg_defs.wire`` (the bytes sim_node publishes);
``from dcdea_ros.bag_io import X`` keeps working for every name below.
"""

from dcdea_ros.bag_io.codec import (canonical_cdr, from_rclpy, qos_from_rclpy, qos_from_spec, rclpy_message_class,
                                    reencoded, ros_type_name, typestore)
from dcdea_ros.bag_io.reading import BagSeries, TopicSeries, bag_summary, read_messages, read_series
from dcdea_ros.bag_io.recovery import MCAP_MAGIC, RECOVER_BATCH, recover_bag
from dcdea_ros.bag_io.writing import (DEFAULT_CHUNK_INTERVAL_S, DEFAULT_CHUNK_SIZE_BYTES, ROS_DISTRO, STORAGES,
                                      BagWriteError, BagWriter, write_device_bag,
                                      write_offline_bag)

__all__ = [
    "BagWriteError", "BagWriter", "DEFAULT_CHUNK_INTERVAL_S", "DEFAULT_CHUNK_SIZE_BYTES", "ROS_DISTRO", "STORAGES",
    "TopicSeries", "BagSeries", "typestore", "ros_type_name", "from_rclpy", "canonical_cdr", "reencoded",
    "rclpy_message_class", "qos_from_rclpy", "qos_from_spec", "read_messages", "read_series", "recover_bag",
    "bag_summary", "write_device_bag", "write_offline_bag", "MCAP_MAGIC", "RECOVER_BATCH",
]
