"""Build rclpy QoS profiles from the interface's plain-data QoS specs."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from msg_defs.interface import QosSpec, TopicSpec

__all__ = ["to_qos_profile", "qos_for", "sensor_subscriber_qos"]


def to_qos_profile(spec: QosSpec) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=spec.depth,
        reliability=(ReliabilityPolicy.RELIABLE if spec.reliability == "reliable"
                     else ReliabilityPolicy.BEST_EFFORT),
        durability=(DurabilityPolicy.VOLATILE if spec.durability == "volatile"
                    else DurabilityPolicy.TRANSIENT_LOCAL),
    )


def qos_for(topic: TopicSpec) -> QoSProfile:
    """The profile both sides use for ``topic`` (subscribers may choose best-effort, see below)."""
    return to_qos_profile(topic.qos)


def sensor_subscriber_qos(depth: int = 5) -> QoSProfile:
    """Best-effort profile for live viewers of output topics; matches the reliable publisher."""
    return to_qos_profile(QosSpec("best_effort", depth))
