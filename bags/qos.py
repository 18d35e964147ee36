"""QoS profiles as rosbag2 metadata (rosbags Qos) and as rclpy QoSProfile."""

from __future__ import annotations

from typing import Any

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

_ZERO = QosTime(sec=0, nsec=0)


def bag_qos(reliable: bool = True, depth: int = 10) -> Qos:
    """A rosbag2 'offered_qos_profiles' entry: keep last ``depth``, volatile."""
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=depth,
        reliability=QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
        durability=QosDurability.VOLATILE,
        deadline=_ZERO,
        lifespan=_ZERO,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_ZERO,
        avoid_ros_namespace_conventions=False,
    )


def to_rclpy(qos: Qos | None, default_depth: int = 10) -> Any:
    """The rclpy profile of a recorded one (reliable, volatile, keep last when none recorded)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    if qos is None:
        return QoSProfile(depth=default_depth, reliability=ReliabilityPolicy.RELIABLE)
    reliability = (
        ReliabilityPolicy.BEST_EFFORT
        if qos.reliability == QosReliability.BEST_EFFORT
        else ReliabilityPolicy.RELIABLE
    )
    durability = (
        DurabilityPolicy.TRANSIENT_LOCAL
        if qos.durability == QosDurability.TRANSIENT_LOCAL
        else DurabilityPolicy.VOLATILE
    )
    history = (
        HistoryPolicy.KEEP_ALL if qos.history == QosHistory.KEEP_ALL else HistoryPolicy.KEEP_LAST
    )
    return QoSProfile(
        history=history,
        depth=max(int(qos.depth) or default_depth, 1),
        reliability=reliability,
        durability=durability,
    )


def from_rclpy(profile: Any) -> Qos:
    """A rosbag2 metadata entry for an rclpy profile (e.g. a publisher's offered QoS)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

    qos = bag_qos(profile.reliability != ReliabilityPolicy.BEST_EFFORT, int(profile.depth))
    return Qos(
        history=QosHistory.KEEP_ALL
        if profile.history == HistoryPolicy.KEEP_ALL
        else QosHistory.KEEP_LAST,
        depth=qos.depth,
        reliability=qos.reliability,
        durability=QosDurability.TRANSIENT_LOCAL
        if profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
        else QosDurability.VOLATILE,
        deadline=_ZERO,
        lifespan=_ZERO,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_ZERO,
        avoid_ros_namespace_conventions=False,
    )
