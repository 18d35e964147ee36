"""Input QoS: the sensor-data profile by default (best effort, keep last 5)."""

from __future__ import annotations

from typing import Any

from tadf_ros.ros.parameters import ParameterSpec, ParameterValues

QOS_PARAMETERS = [
    ParameterSpec(
        'qos.reliability',
        'best_effort',
        'reliability of the input subscriptions; '
        'best_effort matches reliable and best-effort publishers alike',
        choices=('best_effort', 'reliable'),
    ),
    ParameterSpec('qos.depth', 5, 'history depth of the input subscriptions', 1, 1000),
]


def input_qos(values: ParameterValues) -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    reliability = (
        ReliabilityPolicy.RELIABLE
        if values.qos.reliability == 'reliable'
        else ReliabilityPolicy.BEST_EFFORT
    )
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=int(values.qos.depth),
        reliability=reliability,
        durability=DurabilityPolicy.VOLATILE,
    )


def latched_qos() -> Any:
    """Reliable, transient local, depth 1: what a driver that latches its camera_info offers.
    A volatile subscription never gets a message published before it existed, so the latest-
    received streams subscribe with this profile too."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
    )


def output_qos(depth: int = 10) -> Any:
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)


def overridable() -> Any:
    """QoS overriding options of a subscription or publisher: its reliability, depth and
    history can be set per topic by parameters (qos_overrides.<topic>.<kind>.<policy>)."""
    from rclpy.qos_overriding_options import QoSOverridingOptions

    return QoSOverridingOptions.with_default_policies()
